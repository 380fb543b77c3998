//! Bearer tokens and roles: who the caller is, compared in constant time, never logged.

use crate::config::TokenLists;
use crate::error::ApiError;
use axum::http::request::Parts;
use std::fmt;
use subtle::ConstantTimeEq;

/// What a token may do; each role includes the ones below it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    /// Read and watch.
    Viewer,
    /// Also command, take the control lease, e-stop.
    Operator,
    /// Also override another operator's lease.
    Admin,
}

impl Role {
    /// The lowercase name used in the interface.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Operator => "operator",
            Role::Admin => "admin",
        }
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Who a token belongs to: its role and a name that identifies it without revealing it
/// (`operator-2` is the second operator token of the configuration). Lease holders are named
/// this way.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Principal {
    /// The token's role.
    pub role: Role,
    /// `{role}-{n}`, n counting from 1 in the order of the configuration.
    pub name: std::sync::Arc<str>,
}

/// Every accepted token with its owner.
#[derive(Clone, Default)]
pub struct TokenTable {
    entries: Vec<(Vec<u8>, Principal)>,
}

impl fmt::Debug for TokenTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "TokenTable({} tokens)", self.entries.len())
    }
}

impl TokenTable {
    /// The table of a configuration's token lists.
    pub fn new(lists: &TokenLists) -> Self {
        let mut entries = Vec::new();
        for (list, role) in [
            (&lists.admin, Role::Admin),
            (&lists.operator, Role::Operator),
            (&lists.viewer, Role::Viewer),
        ] {
            entries.extend(list.iter().enumerate().map(|(i, t)| {
                let name = format!("{role}-{}", i + 1).into();
                (t.as_bytes().to_vec(), Principal { role, name })
            }));
        }
        Self { entries }
    }

    /// The owner of `token`, or `None`. Every entry is compared in constant time (and all of
    /// them are visited) so the timing tells nothing about which bytes matched; a token listed
    /// under several roles gets the highest.
    pub fn identify(&self, token: &str) -> Option<Principal> {
        let token = token.as_bytes();
        let mut found: Option<&Principal> = None;
        for (known, owner) in &self.entries {
            if bool::from(known.as_slice().ct_eq(token))
                && found.is_none_or(|f| f.role < owner.role)
            {
                found = Some(owner);
            }
        }
        found.cloned()
    }

    /// The role of `token`, or `None` (see [`Self::identify`]).
    pub fn role_of(&self, token: &str) -> Option<Role> {
        self.identify(token).map(|p| p.role)
    }

    /// The caller from a request: `Authorization: Bearer <token>`; for a WebSocket upgrade
    /// (browsers cannot set headers on those) `?token=` too. A token in any other URL is not
    /// accepted: URLs end up in logs, histories and `Referer` headers, and a link that acts
    /// with its bearer's rights is one click from a cross-site request.
    pub fn authenticate(&self, parts: &Parts) -> Result<Principal, ApiError> {
        if let Some(token) = bearer(parts) {
            return self.identify(&token).ok_or(ApiError::Unauthorized);
        }
        let raw = is_websocket_upgrade(parts)
            .then(|| query_token(parts))
            .flatten()
            .ok_or(ApiError::Unauthorized)?;
        // As sent (a URL-safe token), or percent-encoded, as `encodeURIComponent` and URL
        // libraries send a token with `+`, `/` or `=` (`+` is no space here: this is a URL,
        // not a form).
        self.identify(raw)
            .or_else(|| {
                let decoded = percent_encoding::percent_decode_str(raw)
                    .decode_utf8()
                    .ok()?;
                self.identify(&decoded)
            })
            .ok_or(ApiError::Unauthorized)
    }
}

fn bearer(parts: &Parts) -> Option<String> {
    let value = parts
        .headers
        .get(axum::http::header::AUTHORIZATION)?
        .to_str()
        .ok()?;
    let (scheme, token) = value.split_once(' ')?;
    scheme
        .eq_ignore_ascii_case("bearer")
        .then(|| token.trim().to_string())
}

/// Whether the request asks to become a WebSocket.
/// A WebSocket handshake: a GET with `Upgrade: websocket` (a POST with that header is no
/// handshake, and gets no query token).
fn is_websocket_upgrade(parts: &Parts) -> bool {
    parts.method == axum::http::Method::GET
        && parts
            .headers
            .get(axum::http::header::UPGRADE)
            .and_then(|v| v.to_str().ok())
            .is_some_and(|v| v.eq_ignore_ascii_case("websocket"))
}

/// The `token` of the request's query, as it stands in the URL.
fn query_token(parts: &Parts) -> Option<&str> {
    let query = parts.uri.query()?;
    query.split('&').find_map(|pair| {
        let (key, value) = pair.split_once('=')?;
        (key == "token").then_some(value)
    })
}

/// Whether a request may come from the page it says it comes from: no `Origin` (not a
/// browser, or a same-origin `GET`), an origin whose host is the request's `Host`, or one of
/// the configuration's `allowed` origins.
pub fn origin_allowed(headers: &axum::http::HeaderMap, allowed: &[String]) -> bool {
    let Some(origin) = headers.get(axum::http::header::ORIGIN) else {
        return true;
    };
    let Ok(origin) = origin.to_str() else {
        return false;
    };
    if allowed.iter().any(|a| a == origin) {
        return true;
    }
    let host = headers
        .get(axum::http::header::HOST)
        .and_then(|h| h.to_str().ok());
    let origin_host = origin
        .strip_prefix("http://")
        .or_else(|| origin.strip_prefix("https://"));
    matches!((origin_host, host), (Some(o), Some(h)) if o.eq_ignore_ascii_case(h))
}

/// Refuses a browser's WebSocket from a page of another site (cross-site WebSocket hijacking:
/// a browser sends the `?token=` of a link, or cookies, whatever page opens the socket); see
/// [`origin_allowed`].
pub fn check_origin(headers: &axum::http::HeaderMap, allowed: &[String]) -> Result<(), ApiError> {
    if origin_allowed(headers, allowed) {
        Ok(())
    } else {
        Err(ApiError::ForeignOrigin(
            "WebSocket from another site's page refused (Origin does not match the server)".into(),
        ))
    }
}

/// The authenticated caller, as a handler argument; rejects with 401 on no or bad token.
#[derive(Debug, Clone)]
pub struct Caller {
    /// The caller's role.
    pub role: Role,
    /// The caller's token name, e.g. `operator-1`.
    pub name: std::sync::Arc<str>,
}

impl Caller {
    /// `Ok` if the caller has at least `needed`, else 403.
    pub fn require(&self, needed: Role) -> Result<(), ApiError> {
        if self.role >= needed {
            Ok(())
        } else {
            Err(ApiError::Forbidden {
                needed,
                held: self.role,
            })
        }
    }
}

impl<S> axum::extract::FromRequestParts<S> for Caller
where
    S: Send + Sync,
    std::sync::Arc<TokenTable>: axum::extract::FromRef<S>,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        let table: std::sync::Arc<TokenTable> = axum::extract::FromRef::from_ref(state);
        table.authenticate(parts).map(|p| Caller {
            role: p.role,
            name: p.name,
        })
    }
}

/// A caller with at least the operator role, checked before anything else of the request is
/// read: a viewer sending a command gets 403 whatever its body holds.
#[derive(Debug, Clone)]
pub struct Operator(pub Caller);

impl<S> axum::extract::FromRequestParts<S> for Operator
where
    S: Send + Sync,
    std::sync::Arc<TokenTable>: axum::extract::FromRef<S>,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        let caller = Caller::from_request_parts(parts, state).await?;
        caller.require(Role::Operator)?;
        Ok(Self(caller))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> TokenTable {
        TokenTable::new(&TokenLists {
            admin: vec!["adm".into()],
            operator: vec!["op1".into(), "op2".into(), "b64+/x=".into()],
            viewer: vec!["view".into(), "50%off".into()],
        })
    }

    fn parts(uri: &str, auth: Option<&str>) -> Parts {
        let mut builder = axum::http::Request::builder().uri(uri);
        if let Some(a) = auth {
            builder = builder.header("authorization", a);
        }
        builder.body(()).expect("request").into_parts().0
    }

    #[test]
    fn roles_are_ordered() {
        assert!(Role::Viewer < Role::Operator && Role::Operator < Role::Admin);
    }

    #[test]
    fn tokens_map_to_their_roles() {
        let t = table();
        assert_eq!(t.role_of("adm"), Some(Role::Admin));
        assert_eq!(t.role_of("op2"), Some(Role::Operator));
        assert_eq!(t.role_of("view"), Some(Role::Viewer));
        assert_eq!(t.role_of("op"), None);
        assert_eq!(t.identify("op2").map(|p| p.name), Some("operator-2".into()));
        assert_eq!(t.identify("adm").map(|p| p.name), Some("admin-1".into()));
        assert_eq!(t.role_of(""), None);
    }

    #[test]
    fn header_tokens_are_accepted_and_query_tokens_only_on_websockets() {
        let t = table();
        let role = |p: Result<Principal, ApiError>| p.map(|p| p.role);
        assert_eq!(
            role(t.authenticate(&parts("/x", Some("Bearer op1")))),
            Ok(Role::Operator)
        );
        assert_eq!(
            role(t.authenticate(&parts("/x", Some("bearer view")))),
            Ok(Role::Viewer)
        );
        // A query token counts on a WebSocket upgrade only.
        assert_eq!(
            t.authenticate(&parts("/x?a=1&token=adm", None)),
            Err(ApiError::Unauthorized)
        );
        let mut upgrade = parts("/x?a=1&token=adm", None);
        upgrade
            .headers
            .insert("upgrade", "websocket".parse().expect("header"));
        assert_eq!(role(t.authenticate(&upgrade)), Ok(Role::Admin));
        // A token with `+`, `/` or `=`, percent-encoded as a browser sends it, or as it stands;
        // and a `%` that stands for itself.
        let socket = |uri: &str| {
            let mut p = parts(uri, None);
            p.headers
                .insert("upgrade", "websocket".parse().expect("header"));
            role(t.authenticate(&p))
        };
        assert_eq!(socket("/x?token=b64%2B%2Fx%3D"), Ok(Role::Operator));
        assert_eq!(socket("/x?token=b64+/x="), Ok(Role::Operator));
        assert_eq!(socket("/x?token=50%off"), Ok(Role::Viewer));
        assert_eq!(socket("/x?token=50%25off"), Ok(Role::Viewer));
        assert_eq!(
            socket("/x?token=b64%20%2Fx%3D"),
            Err(ApiError::Unauthorized)
        );
        // Not on a POST that carries the header: that is no handshake.
        upgrade.method = axum::http::Method::POST;
        assert_eq!(t.authenticate(&upgrade), Err(ApiError::Unauthorized));
        assert_eq!(
            t.authenticate(&parts("/x", None)),
            Err(ApiError::Unauthorized)
        );
        assert_eq!(
            t.authenticate(&parts("/x", Some("Basic op1"))),
            Err(ApiError::Unauthorized)
        );
        assert_eq!(
            t.authenticate(&parts("/x", Some("Bearer nope"))),
            Err(ApiError::Unauthorized)
        );
    }

    #[test]
    fn origins_must_match_the_host_or_the_allowed_list() {
        let headers = |origin: Option<&str>| {
            let mut h = axum::http::HeaderMap::new();
            h.insert("host", "127.0.0.1:8080".parse().expect("header"));
            if let Some(o) = origin {
                h.insert("origin", o.parse().expect("header"));
            }
            h
        };
        let allowed = vec!["https://console.example".to_string()];
        assert!(check_origin(&headers(None), &allowed).is_ok());
        assert!(check_origin(&headers(Some("http://127.0.0.1:8080")), &allowed).is_ok());
        assert!(check_origin(&headers(Some("https://console.example")), &allowed).is_ok());
        assert!(check_origin(&headers(Some("http://127.0.0.1:9999")), &allowed).is_err());
        assert!(check_origin(&headers(Some("https://evil.example")), &[]).is_err());
        assert!(check_origin(&headers(Some("null")), &[]).is_err());
    }

    #[test]
    fn require_refuses_a_lower_role() {
        let caller = |role| Caller {
            role,
            name: "x-1".into(),
        };
        let viewer = caller(Role::Viewer);
        assert!(viewer.require(Role::Viewer).is_ok());
        assert!(matches!(
            viewer.require(Role::Operator),
            Err(ApiError::Forbidden { .. })
        ));
        assert!(caller(Role::Admin).require(Role::Operator).is_ok());
    }
}
