//! The one HTTP error type: every failure is `{"error": "..."}` with a 4xx status.

use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::Serialize;

/// Why a request failed; each variant maps to one status code.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ApiError {
    /// No token, or one the server does not know (401).
    #[error("missing or unknown token: send `Authorization: Bearer <token>`")]
    Unauthorized,
    /// The token's role is too low (403).
    #[error("this needs the {needed} role; your token has {held}")]
    Forbidden {
        /// The role the endpoint needs.
        needed: crate::auth::Role,
        /// The caller's role.
        held: crate::auth::Role,
    },
    /// A WebSocket opened by a page of another site (403).
    #[error("{0}")]
    ForeignOrigin(String),
    /// The right role, but not the right caller: e.g. releasing another token's e-stop (403).
    #[error("{0}")]
    NotYours(String),
    /// A body not declared as JSON (415).
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// The request's `Host` is not one of the server's names (421; DNS rebinding).
    #[error("{0}")]
    MisdirectedHost(String),
    /// A request target over the limit (414).
    #[error("request target too long: at most {0} bytes")]
    UriTooLong(usize),
    /// Request headers over the limits (431).
    #[error("request headers too large: at most {bytes} bytes in {lines} lines")]
    HeadersTooLarge {
        /// Most header bytes.
        bytes: usize,
        /// Most header lines.
        lines: usize,
    },
    /// Too many requests or frames (429).
    #[error("{0}")]
    TooMany(String),
    /// No robot by that id has been seen (404); a long id is shown cut short.
    #[error("unknown robot `{}`", shorten(.0))]
    UnknownRobot(String),
    /// The robot is known but has not published a state yet (404).
    #[error("robot `{0}` has not reported a state yet")]
    NoState(String),
    /// No session by that id is indexed (404).
    #[error("unknown session `{}`: GET /api/sessions lists them", shorten(.0))]
    UnknownSession(String),
    /// No endpoint at that method and path (404).
    #[error("no endpoint {}; the API is described at /openapi.json", shorten(.0))]
    NoEndpoint(String),
    /// A malformed request (400).
    #[error("bad request: {0}")]
    BadRequest(String),
    /// A well-formed body with invalid values (422).
    #[error("invalid body: {0}")]
    Unprocessable(String),
    /// A body over the size limit (413).
    #[error("body too large: at most {0} bytes")]
    TooLarge(usize),
    /// Conflicts with the current state, e.g. another lease holder (409).
    #[error("{0}")]
    Conflict(String),
    /// The robot or a service is not available now (503).
    #[error("{0}")]
    Unavailable(String),
}

/// The longest piece of a request echoed in an error message, characters.
const ECHO_LIMIT: usize = 80;

/// `text`, cut to [`ECHO_LIMIT`] characters with an ellipsis: an error never echoes a
/// client's 10 kB back whole.
fn shorten(text: &str) -> String {
    match text.char_indices().nth(ECHO_LIMIT) {
        Some((cut, _)) => format!("{}...", &text[..cut]),
        None => text.to_owned(),
    }
}

impl ApiError {
    /// The HTTP status of this error.
    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::Forbidden { .. } | ApiError::ForeignOrigin(_) | ApiError::NotYours(_) => {
                StatusCode::FORBIDDEN
            }
            ApiError::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::MisdirectedHost(_) => StatusCode::MISDIRECTED_REQUEST,
            ApiError::TooMany(_) => StatusCode::TOO_MANY_REQUESTS,
            ApiError::UriTooLong(_) => StatusCode::URI_TOO_LONG,
            ApiError::HeadersTooLarge { .. } => StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
            ApiError::UnknownRobot(_)
            | ApiError::NoState(_)
            | ApiError::UnknownSession(_)
            | ApiError::NoEndpoint(_) => StatusCode::NOT_FOUND,
            ApiError::BadRequest(_) => StatusCode::BAD_REQUEST,
            ApiError::Unprocessable(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::TooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::Conflict(_) => StatusCode::CONFLICT,
            ApiError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
        }
    }
}

/// The JSON body of every error.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ErrorBody {
    /// A message a person can act on.
    pub error: String,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut response = (
            self.status(),
            Json(ErrorBody {
                error: self.to_string(),
            }),
        )
            .into_response();
        if matches!(self, ApiError::TooLarge(_)) {
            // The body was refused unread: the connection cannot carry another request, and
            // saying so keeps a client from sending its next request into a closing socket.
            response.headers_mut().insert(
                axum::http::header::CONNECTION,
                axum::http::HeaderValue::from_static("close"),
            );
        }
        if self == ApiError::Unauthorized {
            response.headers_mut().insert(
                axum::http::header::WWW_AUTHENTICATE,
                axum::http::HeaderValue::from_static("Bearer"),
            );
        }
        response
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::auth::Role;

    #[test]
    fn each_error_has_its_status() {
        assert_eq!(ApiError::Unauthorized.status(), StatusCode::UNAUTHORIZED);
        let forbidden = ApiError::Forbidden {
            needed: Role::Operator,
            held: Role::Viewer,
        };
        assert_eq!(forbidden.status(), StatusCode::FORBIDDEN);
        assert_eq!(
            forbidden.to_string(),
            "this needs the operator role; your token has viewer"
        );
        assert_eq!(
            ApiError::UnknownRobot("x".into()).status(),
            StatusCode::NOT_FOUND
        );
        let long = ApiError::UnknownRobot("r".repeat(10_000)).to_string();
        assert!(long.len() < 200 && long.contains("rrr..."), "{long}");
        assert_eq!(
            ApiError::BadRequest("x".into()).status(),
            StatusCode::BAD_REQUEST
        );
        assert_eq!(
            ApiError::Unprocessable("x".into()).status(),
            StatusCode::UNPROCESSABLE_ENTITY
        );
        assert_eq!(
            ApiError::TooLarge(1).status(),
            StatusCode::PAYLOAD_TOO_LARGE
        );
        assert_eq!(
            ApiError::Conflict("x".into()).status(),
            StatusCode::CONFLICT
        );
        assert_eq!(
            ApiError::Unavailable("x".into()).status(),
            StatusCode::SERVICE_UNAVAILABLE
        );
    }
}
