//! What every message shares: the [`Message`] trait, the bounded JSON decoder and [`ProtoError`].
//!
//! Decoding is three gates in order: the payload size, serde (malformed JSON, wrong types,
//! missing fields, unknown enum values), then the message's own [`Message::validate`] (finite
//! numbers, non-negative gains, ...). A payload that passes all three satisfies the contract.

use schemars::JsonSchema;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// Largest JSON payload [`Message::from_json`] accepts, bytes (64 KiB). A `RobotState` of an
/// 8-module chain is under 3 KiB; anything near this limit is a mistake or an attack.
pub const MAX_PAYLOAD_BYTES: usize = 64 * 1024;

/// Why a payload or message is refused.
#[derive(Debug, thiserror::Error)]
pub enum ProtoError {
    /// The payload is longer than the limit; it was not parsed.
    #[error("payload is {len} bytes, more than the {max}-byte limit")]
    Oversized {
        /// Payload length, bytes.
        len: usize,
        /// The limit, bytes.
        max: usize,
    },
    /// The payload is not UTF-8 (JSON must be).
    #[error("bad JSON: not UTF-8 (at byte {at})")]
    NotUtf8 {
        /// Offset of the first invalid byte.
        at: usize,
    },
    /// The payload is not a JSON object (every message is one).
    #[error("bad JSON: a message must be a JSON object")]
    NotAnObject,
    /// Malformed JSON, a wrong type, a missing field or an unknown enum value (including a
    /// `NaN` token or a number out of the `f64` range, which JSON cannot carry).
    #[error("bad JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// Well-formed, but a field breaks the contract (a non-finite number, a negative gain...).
    #[error("invalid {field}: {reason}")]
    Invalid {
        /// Path of the offending field, e.g. `"v"` or `"modules[1].wheel.left"`.
        field: String,
        /// What the field must be, e.g. `"must be finite"`.
        reason: &'static str,
    },
}

/// A message of the contract: serde, a JSON Schema, an MCAP schema name and the checks that
/// serde cannot express.
pub trait Message: Serialize + DeserializeOwned + JsonSchema {
    /// The MCAP schema name, e.g. `"msmr.RobotState"`.
    const SCHEMA_NAME: &'static str;

    /// Checks what the type system does not: finite numbers, ranges, consistent lengths.
    fn validate(&self) -> Result<(), ProtoError>;

    /// Decodes and validates a payload of at most [`MAX_PAYLOAD_BYTES`].
    fn from_json(bytes: &[u8]) -> Result<Self, ProtoError> {
        parse_json(bytes, MAX_PAYLOAD_BYTES)
    }

    /// Validates, then serialises into `buf` (cleared first), so a caller can reuse one buffer.
    ///
    /// Validation comes first because serde_json writes a non-finite `f64` as `null`, which no
    /// reader of the contract would accept.
    fn to_json_into(&self, buf: &mut Vec<u8>) -> Result<(), ProtoError> {
        self.validate()?;
        buf.clear();
        serde_json::to_writer(&mut *buf, self)?;
        Ok(())
    }

    /// Validates, then serialises into a new buffer.
    fn to_json(&self) -> Result<Vec<u8>, ProtoError> {
        let mut buf = Vec::new();
        self.to_json_into(&mut buf)?;
        Ok(buf)
    }
}

/// Decodes a `T` from at most `max_len` bytes of JSON, then validates it.
///
/// ```
/// use proto::{parse_json, DriveCommand, ProtoError, Source, MAX_PAYLOAD_BYTES};
///
/// let cmd: DriveCommand = parse_json(br#"{"v": 0.1, "omega": 0.0}"#, MAX_PAYLOAD_BYTES)?;
/// assert_eq!(cmd.source, Source::Api);
/// let err = parse_json::<DriveCommand>(br#"{"v": NaN, "omega": 0.0}"#, MAX_PAYLOAD_BYTES);
/// assert!(matches!(err, Err(ProtoError::Json(_))));
/// # Ok::<(), ProtoError>(())
/// ```
pub fn parse_json<T: Message>(bytes: &[u8], max_len: usize) -> Result<T, ProtoError> {
    if bytes.len() > max_len {
        return Err(ProtoError::Oversized {
            len: bytes.len(),
            max: max_len,
        });
    }
    // Every message is a JSON object. serde would also take a struct from an array of its
    // field values in order (`[0.1, 0.0]` as a DriveCommand): a shape no client is told about.
    // (Any other non-object is a serde error already.)
    if bytes.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'[') {
        return Err(ProtoError::NotAnObject);
    }
    // JSON is UTF-8 throughout; serde checks only the strings it keeps, so bad bytes in a
    // field it skips (an unknown one) would pass.
    let text = std::str::from_utf8(bytes).map_err(|e| ProtoError::NotUtf8 {
        at: e.valid_up_to(),
    })?;
    let message: T = serde_json::from_str(text)?;
    message.validate()?;
    Ok(message)
}

/// Reason for a NaN or infinite number.
pub(crate) const MUST_BE_FINITE: &str = "must be finite";
/// Reason for a negative or non-finite gain or limit.
pub(crate) const MUST_BE_FINITE_NON_NEGATIVE: &str = "must be finite and >= 0";
/// Reason for a zero, negative or non-finite size or rate.
pub(crate) const MUST_BE_FINITE_POSITIVE: &str = "must be finite and > 0";

/// Checks that every `(name, value)` is finite; `path` prefixes the name in the error (it is
/// only formatted on failure, so the happy path does not allocate).
pub(crate) fn check_finite<const N: usize>(
    path: impl Fn() -> String,
    fields: [(&'static str, f64); N],
) -> Result<(), ProtoError> {
    check_each(path, fields, f64::is_finite, MUST_BE_FINITE)
}

/// Checks every `(name, value)` against `ok`, reporting `reason` for the first that fails.
pub(crate) fn check_each<const N: usize>(
    path: impl Fn() -> String,
    fields: [(&'static str, f64); N],
    ok: impl Fn(f64) -> bool,
    reason: &'static str,
) -> Result<(), ProtoError> {
    match fields.into_iter().find(|&(_, value)| !ok(value)) {
        None => Ok(()),
        Some((name, _)) => {
            let prefix = path();
            let field = if prefix.is_empty() {
                name.to_owned()
            } else {
                format!("{prefix}.{name}")
            };
            Err(ProtoError::Invalid { field, reason })
        }
    }
}

/// Finite and `>= 0`.
pub(crate) fn is_finite_non_negative(value: f64) -> bool {
    value.is_finite() && value >= 0.0
}

/// Finite and `> 0`.
pub(crate) fn is_finite_positive(value: f64) -> bool {
    value.is_finite() && value > 0.0
}

/// Implements [`Message`] for a type with an inherent `validate`.
macro_rules! impl_message {
    ($ty:ty, $name:literal) => {
        impl $crate::message::Message for $ty {
            const SCHEMA_NAME: &'static str = $name;

            fn validate(&self) -> Result<(), $crate::message::ProtoError> {
                <$ty>::validate(self)
            }
        }
    };
}
pub(crate) use impl_message;

/// `Option<u64>` fields that take an integer the way JSON Schema's `integer` does: `17`, and
/// also `17.0` or `1.7e1` (a number with no fraction, as some JSON writers put every number),
/// within `0..2^64`. For `#[serde(default, deserialize_with = "...")]`.
pub fn whole_u64<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<u64>, D::Error> {
    struct Whole;
    impl serde::de::Visitor<'_> for Whole {
        type Value = Option<u64>;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a non-negative integer or null")
        }
        fn visit_unit<E: serde::de::Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_none<E: serde::de::Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Self::Value, E> {
            Ok(Some(v))
        }
        fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Self::Value, E> {
            u64::try_from(v)
                .map(Some)
                .map_err(|_| E::invalid_value(serde::de::Unexpected::Signed(v), &self))
        }
        fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Self::Value, E> {
            // 2^64 is the first f64 past u64::MAX.
            if v.fract() == 0.0 && (0.0..18_446_744_073_709_551_616.0).contains(&v) {
                Ok(Some(v as u64))
            } else {
                Err(E::invalid_value(serde::de::Unexpected::Float(v), &self))
            }
        }
    }
    d.deserialize_any(Whole)
}
