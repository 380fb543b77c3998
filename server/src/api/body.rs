//! Request bodies: [`JsonBody`] decodes a contract message strictly, so that every bad body
//! answers a JSON error a person can act on and nothing reaches a robot.
//!
//! - over the size limit: 413;
//! - not JSON, or not an object: 400;
//! - a field the message does not have (a typo such as `"omgea"`), a wrong type, a missing
//!   field, or a value the message refuses (a negative gain): 422.
//!
//! Unknown fields are refused here, on bodies people type, although the Zenoh side ignores
//! them for forward compatibility.

use crate::error::ApiError;
use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use proto::{CmdRequest, DriveCommand, Gains, MarkRequest, Message, MissionStart, PreviewRequest};
use serde_json::Value;

/// Largest request body, bytes. Every body of the contract is well under 1 KiB.
pub const BODY_LIMIT_BYTES: usize = 16 * 1024;

/// A message accepted as an HTTP body: its fields, to refuse the ones it does not have.
pub trait Body: Message {
    /// Every field name the message has.
    const FIELDS: &'static [&'static str];
}

impl Body for DriveCommand {
    const FIELDS: &'static [&'static str] = &["v", "omega", "seq", "source", "sent_ns"];
}

impl Body for CmdRequest {
    const FIELDS: &'static [&'static str] =
        &["v", "omega", "seq", "source", "sent_ns", "duration_ms"];
}

impl Body for Gains {
    const FIELDS: &'static [&'static str] = &["kp", "ki", "kd"];
}

impl Body for PreviewRequest {
    const FIELDS: &'static [&'static str] = &["v", "omega", "horizon_s"];
}

impl Body for MarkRequest {
    const FIELDS: &'static [&'static str] = &["note"];
}

impl Body for MissionStart {
    const FIELDS: &'static [&'static str] = &["name"];
}

/// Decodes `bytes` as a `T`, strictly (see the module docs).
pub fn decode<T: Body>(bytes: &[u8]) -> Result<T, ApiError> {
    if bytes.len() > BODY_LIMIT_BYTES {
        return Err(ApiError::TooLarge(BODY_LIMIT_BYTES));
    }
    let value: Value = serde_json::from_slice(bytes)
        .map_err(|e| ApiError::BadRequest(format!("not JSON: {e}")))?;
    if let Some(key) = duplicate_key(bytes) {
        return Err(ApiError::Unprocessable(format!(
            "the field `{}` appears more than once",
            key.chars().take(40).collect::<String>()
        )));
    }
    let Value::Object(fields) = &value else {
        return Err(ApiError::BadRequest(
            "the body must be a JSON object".into(),
        ));
    };
    if let Some(unknown) = fields.keys().find(|k| !T::FIELDS.contains(&k.as_str())) {
        return Err(ApiError::Unprocessable(format!(
            "unknown field `{unknown}`; expected {}",
            T::FIELDS.join(", ")
        )));
    }
    let message: T =
        serde_json::from_value(value).map_err(|e| ApiError::Unprocessable(e.to_string()))?;
    message
        .validate()
        .map_err(|e| ApiError::Unprocessable(e.to_string()))?;
    Ok(message)
}

/// Whether the request declares its body as JSON (`application/json`, parameters allowed).
fn declared_json(req: &Request) -> bool {
    req.headers()
        .get(axum::http::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .is_some_and(|essence| essence.trim().eq_ignore_ascii_case("application/json"))
}

/// The first key that appears twice in one object of the JSON text `bytes`, at any depth
/// (`serde_json` would silently keep the last). `None` for text that is not JSON too.
fn duplicate_key(bytes: &[u8]) -> Option<String> {
    use serde::de::{Deserializer, MapAccess, SeqAccess, Visitor};
    use std::fmt;

    /// Walks any JSON value; the error carries a repeated key.
    struct Walk;

    impl<'de> Visitor<'de> for Walk {
        type Value = ();

        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("any JSON value")
        }

        fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
            let mut seen = std::collections::HashSet::new();
            while let Some(key) = map.next_key::<String>()? {
                if !seen.insert(key.clone()) {
                    return Err(serde::de::Error::custom(DuplicateKey(key)));
                }
                map.next_value_seed(Walk)?;
            }
            Ok(())
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
            while seq.next_element_seed(Walk)?.is_some() {}
            Ok(())
        }

        fn visit_bool<E>(self, _: bool) -> Result<(), E> {
            Ok(())
        }
        fn visit_i64<E>(self, _: i64) -> Result<(), E> {
            Ok(())
        }
        fn visit_u64<E>(self, _: u64) -> Result<(), E> {
            Ok(())
        }
        fn visit_f64<E>(self, _: f64) -> Result<(), E> {
            Ok(())
        }
        fn visit_str<E>(self, _: &str) -> Result<(), E> {
            Ok(())
        }
        fn visit_unit<E>(self) -> Result<(), E> {
            Ok(())
        }
    }

    impl<'de> serde::de::DeserializeSeed<'de> for Walk {
        type Value = ();

        fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
            d.deserialize_any(Walk)
        }
    }

    /// The marker of the error that carries a repeated key.
    struct DuplicateKey(String);

    impl fmt::Display for DuplicateKey {
        fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
            write!(f, "\u{0}duplicate:{}", self.0)
        }
    }

    let mut de = serde_json::Deserializer::from_slice(bytes);
    let error = de.deserialize_any(Walk).err()?;
    let text = error.to_string();
    let key = text.strip_prefix("\u{0}duplicate:")?;
    // serde_json appends " at line L column C".
    Some(
        key.rsplit_once(" at line ")
            .map_or(key, |(k, _)| k)
            .to_owned(),
    )
}

/// A strictly decoded JSON body, which must be declared `Content-Type: application/json`
/// (415 otherwise): a browser's cross-site form can send any body but not that type without
/// asking the server first.
#[derive(Debug, Clone)]
pub struct JsonBody<T>(pub T);

impl<S, T> FromRequest<S> for JsonBody<T>
where
    S: Send + Sync,
    T: Body,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        if !declared_json(&req) {
            return Err(undeclared());
        }
        decode(&bytes_of(req, state).await?).map(JsonBody)
    }
}

/// [`JsonBody`] for a message whose every field may be left out: a request with no body at
/// all (no bytes; declared as JSON or not declared) is the message's default. Any other body
/// is taken as [`JsonBody`] takes it.
pub struct OptionalJsonBody<T>(pub T);

impl<S, T> FromRequest<S> for OptionalJsonBody<T>
where
    S: Send + Sync,
    T: Body + Default,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let declared = declared_json(&req);
        let undeclared_type = !req.headers().contains_key(axum::http::header::CONTENT_TYPE);
        let bytes = bytes_of(req, state).await?;
        if bytes.is_empty() && (declared || undeclared_type) {
            return Ok(Self(T::default()));
        }
        if !declared {
            return Err(undeclared());
        }
        decode(&bytes).map(OptionalJsonBody)
    }
}

/// The answer to a body not declared as JSON.
fn undeclared() -> ApiError {
    ApiError::UnsupportedMediaType(
        "send the body as JSON with `Content-Type: application/json` (curl: -H 'content-type: application/json')"
            .into(),
    )
}

/// The request's body, within [`BODY_LIMIT_BYTES`].
async fn bytes_of<S: Send + Sync>(req: Request, state: &S) -> Result<Bytes, ApiError> {
    Bytes::from_request(req, state).await.map_err(|e| {
        if e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::TooLarge(BODY_LIMIT_BYTES)
        } else {
            ApiError::BadRequest(e.body_text())
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::StatusCode;

    fn status<T: Body + std::fmt::Debug>(body: &str) -> StatusCode {
        decode::<T>(body.as_bytes()).map_or_else(|e| e.status(), |_| StatusCode::OK)
    }

    #[test]
    fn each_kind_of_bad_body_has_its_status() {
        assert_eq!(
            status::<DriveCommand>(r#"{"v": 0.1, "omega": 0}"#),
            StatusCode::OK
        );
        assert_eq!(
            status::<DriveCommand>(r#"{"v": 0.1,"#),
            StatusCode::BAD_REQUEST
        );
        assert_eq!(status::<DriveCommand>("[1, 2]"), StatusCode::BAD_REQUEST);
        assert_eq!(
            status::<DriveCommand>(r#"{"v": NaN, "omega": 0}"#),
            StatusCode::BAD_REQUEST
        );
        assert_eq!(
            status::<DriveCommand>(r#"{"v": 0.1, "omgea": 0}"#),
            StatusCode::UNPROCESSABLE_ENTITY
        );
        assert_eq!(
            status::<DriveCommand>(r#"{"v": "fast", "omega": 0}"#),
            StatusCode::UNPROCESSABLE_ENTITY
        );
        assert_eq!(
            status::<DriveCommand>(r#"{"v": 1e999, "omega": 0}"#),
            StatusCode::BAD_REQUEST
        );
        assert_eq!(
            status::<Gains>(r#"{"kp": -1, "ki": 0, "kd": 0}"#),
            StatusCode::UNPROCESSABLE_ENTITY
        );
        let huge = format!(
            r#"{{"v": 0.1, "omega": 0, "seq": 1{}}}"#,
            " ".repeat(BODY_LIMIT_BYTES)
        );
        assert_eq!(status::<DriveCommand>(&huge), StatusCode::PAYLOAD_TOO_LARGE);
    }

    #[test]
    fn repeated_fields_are_refused_at_any_depth() {
        assert_eq!(
            status::<DriveCommand>(r#"{"v": 0.1, "omega": 0, "v": 5}"#),
            StatusCode::UNPROCESSABLE_ENTITY
        );
        let e = decode::<DriveCommand>(br#"{"v": 0.1, "omega": 0, "v": 5}"#).expect_err("twice");
        assert!(e.to_string().contains("`v` appears more than once"), "{e}");
        assert_eq!(
            duplicate_key(br#"{"a": [{"b": 1, "b": 2}]}"#).as_deref(),
            Some("b")
        );
        assert_eq!(duplicate_key(br#"{"a": {"b": 1}, "b": {"a": 2}}"#), None);
    }

    #[test]
    fn bad_body_messages_name_the_problem() {
        let e = decode::<DriveCommand>(br#"{"v": 0.1, "omgea": 0}"#).expect_err("typo");
        assert!(e.to_string().contains("omgea"), "{e}");
        let e = decode::<Gains>(br#"{"kp": -1, "ki": 0, "kd": 0}"#).expect_err("negative");
        assert!(e.to_string().contains("kp"), "{e}");
    }
}
