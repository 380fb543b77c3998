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

/// Every accepted token with its role.
#[derive(Clone, Default)]
pub struct TokenTable {
    entries: Vec<(Vec<u8>, Role)>,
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
            entries.extend(list.iter().map(|t| (t.as_bytes().to_vec(), role)));
        }
        Self { entries }
    }

    /// The role of `token`, or `None`. Every entry is compared in constant time (and all of
    /// them are visited) so the timing tells nothing about which bytes matched; a token listed
    /// under several roles gets the highest.
    pub fn role_of(&self, token: &str) -> Option<Role> {
        let token = token.as_bytes();
        let mut found = None;
        for (known, role) in &self.entries {
            if bool::from(known.as_slice().ct_eq(token)) {
                found = found.max(Some(*role));
            }
        }
        found
    }

    /// The caller's role from a request: `Authorization: Bearer <token>`, else `?token=`.
    pub fn authenticate(&self, parts: &Parts) -> Result<Role, ApiError> {
        let token = bearer(parts).or_else(|| query_token(parts));
        token
            .and_then(|t| self.role_of(&t))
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

fn query_token(parts: &Parts) -> Option<String> {
    let query = parts.uri.query()?;
    query.split('&').find_map(|pair| {
        let (key, value) = pair.split_once('=')?;
        // Generated and sensible tokens are URL-safe; no percent-decoding is attempted.
        (key == "token").then(|| value.to_string())
    })
}

/// The authenticated caller, as a handler argument; rejects with 401 on no or bad token.
#[derive(Debug, Clone, Copy)]
pub struct Caller {
    /// The caller's role.
    pub role: Role,
}

impl Caller {
    /// `Ok` if the caller has at least `needed`, else 403.
    pub fn require(self, needed: Role) -> Result<(), ApiError> {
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
        table.authenticate(parts).map(|role| Caller { role })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> TokenTable {
        TokenTable::new(&TokenLists {
            admin: vec!["adm".into()],
            operator: vec!["op1".into(), "op2".into()],
            viewer: vec!["view".into()],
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
        assert_eq!(t.role_of(""), None);
    }

    #[test]
    fn header_and_query_are_accepted() {
        let t = table();
        assert_eq!(
            t.authenticate(&parts("/x", Some("Bearer op1"))),
            Ok(Role::Operator)
        );
        assert_eq!(
            t.authenticate(&parts("/x", Some("bearer view"))),
            Ok(Role::Viewer)
        );
        assert_eq!(
            t.authenticate(&parts("/x?a=1&token=adm", None)),
            Ok(Role::Admin)
        );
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
    fn require_refuses_a_lower_role() {
        let viewer = Caller { role: Role::Viewer };
        assert!(viewer.require(Role::Viewer).is_ok());
        assert!(matches!(
            viewer.require(Role::Operator),
            Err(ApiError::Forbidden { .. })
        ));
        assert!(Caller { role: Role::Admin }.require(Role::Operator).is_ok());
    }
}
