//! Checks every request passes before it reaches a handler, each answered with a JSON error:
//!
//! - `Host` must name this server: an IP address, `localhost`, or one of `http.allowed_hosts`
//!   (a page of another site whose name resolves to this machine, DNS rebinding, gets 421);
//! - a request head within [`URI_LIMIT`] (414) and [`HEADER_BYTES_LIMIT`] /
//!   [`HEADER_COUNT_LIMIT`] (431);
//! - a body over [`crate::api::body::BODY_LIMIT_BYTES`] declared with `Expect: 100-continue`
//!   is refused at once (413), before hyper would answer `100 Continue`;
//! - a request that changes something (`POST`, `PUT`, `PATCH`, `DELETE`) from a browser page
//!   must come from the server's own origin or an allowed one (403): with tokens in headers
//!   only this is defence in depth, since a foreign page cannot read or send the token.

use crate::auth::origin_allowed;
use crate::error::ApiError;
use axum::extract::{Request, State};
use axum::http::{Method, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::IpAddr;
use std::sync::Arc;

/// Longest request target (path and query), bytes.
pub const URI_LIMIT: usize = 8 * 1024;
/// Most header bytes (names and values) a request may carry.
pub const HEADER_BYTES_LIMIT: usize = 16 * 1024;
/// Most header lines a request may carry.
pub const HEADER_COUNT_LIMIT: usize = 100;

/// What the guard needs to know.
#[derive(Debug, Clone)]
pub struct Guard {
    /// Host names allowed besides IP addresses and `localhost`, lowercase, without port.
    pub hosts: Arc<[String]>,
    /// Origins allowed besides the server's own.
    pub origins: Arc<[String]>,
}

/// Whether `host` (a `Host` header value, port and all) names this server.
pub fn host_allowed(host: &str, allowed: &[String]) -> bool {
    let name = match host.strip_prefix('[') {
        // [v6]:port
        Some(rest) => rest.split(']').next().unwrap_or(""),
        None => host.rsplit_once(':').map_or(host, |(name, _)| name),
    };
    let name = name.to_ascii_lowercase();
    name.parse::<IpAddr>().is_ok()
        || name == "localhost"
        || allowed.iter().any(|a| a.eq_ignore_ascii_case(&name))
}

/// The middleware (see the module docs).
pub async fn check(State(guard): State<Guard>, request: Request, next: Next) -> Response {
    match refuse(&guard, &request) {
        Some(error) => error.into_response(),
        None => next.run(request).await,
    }
}

fn refuse(guard: &Guard, request: &Request) -> Option<ApiError> {
    let headers = request.headers();
    if let Some(host) = headers.get(header::HOST) {
        let host = host.to_str().unwrap_or("");
        if !host_allowed(host, &guard.hosts) {
            return Some(ApiError::MisdirectedHost(format!(
                "this server does not answer to the host `{}`: use its address, or add the name \
                 to http.allowed_hosts",
                host.chars().take(80).collect::<String>()
            )));
        }
    }
    let target = request
        .uri()
        .path_and_query()
        .map_or(0, |p| p.as_str().len());
    if target > URI_LIMIT {
        return Some(ApiError::UriTooLong(URI_LIMIT));
    }
    let header_bytes: usize = headers
        .iter()
        .map(|(name, value)| name.as_str().len() + value.len())
        .sum();
    if header_bytes > HEADER_BYTES_LIMIT || headers.len() > HEADER_COUNT_LIMIT {
        return Some(ApiError::HeadersTooLarge {
            bytes: HEADER_BYTES_LIMIT,
            lines: HEADER_COUNT_LIMIT,
        });
    }
    let declared = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok());
    // Only for a client that waits for `100 Continue` before sending its body: one that sends
    // it at once would see its connection reset (the body unread) instead of this answer; the
    // body limit answers it once 16 KiB have come.
    let waits = headers
        .get(header::EXPECT)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.eq_ignore_ascii_case("100-continue"));
    if waits && declared.is_some_and(|n| n > crate::api::body::BODY_LIMIT_BYTES as u64) {
        return Some(ApiError::TooLarge(crate::api::body::BODY_LIMIT_BYTES));
    }
    let mutating = matches!(
        *request.method(),
        Method::POST | Method::PUT | Method::PATCH | Method::DELETE
    );
    if mutating && !origin_allowed(headers, &guard.origins) {
        return Some(ApiError::ForeignOrigin(
            "request from another site's page refused (Origin does not match the server)".into(),
        ));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hosts_are_addresses_localhost_or_listed_names() {
        let listed = vec!["msmr.ship.example".to_string()];
        for ok in [
            "127.0.0.1:8080",
            "127.0.0.1",
            "[::1]:8080",
            "localhost:8080",
            "LOCALHOST",
            "10.1.2.3:80",
            "msmr.ship.example:8080",
        ] {
            assert!(host_allowed(ok, &listed), "{ok}");
        }
        for bad in [
            "evil.example:8080",
            "127.0.0.1.nip.io:8080",
            "localhost.evil:80",
            "",
        ] {
            assert!(!host_allowed(bad, &listed), "{bad}");
        }
    }
}
