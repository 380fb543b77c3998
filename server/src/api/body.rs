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
use proto::{DriveCommand, Gains, Message};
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

impl Body for Gains {
    const FIELDS: &'static [&'static str] = &["kp", "ki", "kd"];
}

/// Decodes `bytes` as a `T`, strictly (see the module docs).
pub fn decode<T: Body>(bytes: &[u8]) -> Result<T, ApiError> {
    if bytes.len() > BODY_LIMIT_BYTES {
        return Err(ApiError::TooLarge(BODY_LIMIT_BYTES));
    }
    let value: Value = serde_json::from_slice(bytes)
        .map_err(|e| ApiError::BadRequest(format!("not JSON: {e}")))?;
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

/// A strictly decoded JSON body; any content type is accepted (`curl -d` sends a form type).
#[derive(Debug, Clone)]
pub struct JsonBody<T>(pub T);

impl<S, T> FromRequest<S> for JsonBody<T>
where
    S: Send + Sync,
    T: Body,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let bytes = Bytes::from_request(req, state).await.map_err(|e| {
            if e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::TooLarge(BODY_LIMIT_BYTES)
            } else {
                ApiError::BadRequest(e.body_text())
            }
        })?;
        decode(&bytes).map(JsonBody)
    }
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
    fn bad_body_messages_name_the_problem() {
        let e = decode::<DriveCommand>(br#"{"v": 0.1, "omgea": 0}"#).expect_err("typo");
        assert!(e.to_string().contains("omgea"), "{e}");
        let e = decode::<Gains>(br#"{"kp": -1, "ki": 0, "kd": 0}"#).expect_err("negative");
        assert!(e.to_string().contains("kp"), "{e}");
    }
}
