//! The OpenAPI description as served at `/openapi.json` (and read by Swagger UI at `/docs`):
//! utoipa's, from the handlers' annotations, made exact where utoipa cannot know better:
//! - each request body's schema is the contract's own JSON Schema of its message
//!   ([`proto::schema::json_schema`]), with every range and length the decoder checks, and no
//!   other fields (the body decoder, [`super::body`], refuses unknown ones);
//! - unsigned integers are `format: uint64` with their real maximum, so that a client or a
//!   schema-driven test does not take 2^63 for out of range (utoipa writes `int64`).

use proto::schema::json_schema;
use proto::{CmdRequest, Gains, MarkRequest, MissionStart, PreviewRequest};
use serde_json::Value;

/// The description served, from utoipa's.
pub fn described(openapi: &utoipa::openapi::OpenApi) -> Value {
    let Ok(mut doc) = serde_json::to_value(openapi) else {
        // Serialising utoipa's own types cannot fail; an empty description would still load.
        return Value::Object(Default::default());
    };
    let bodies = [
        ("/api/robots/{id}/cmd", "post", json_schema::<CmdRequest>()),
        ("/api/robots/{id}/gains", "put", json_schema::<Gains>()),
        (
            "/api/robots/{id}/mark",
            "post",
            json_schema::<MarkRequest>(),
        ),
        (
            "/api/robots/{id}/preview",
            "post",
            json_schema::<PreviewRequest>(),
        ),
        (
            "/api/robots/{id}/mission",
            "post",
            json_schema::<MissionStart>(),
        ),
    ];
    for (path, method, schema) in bodies {
        let pointer = format!(
            "/paths/{}/{method}/requestBody/content/application~1json/schema",
            path.replace('/', "~1")
        );
        if let Some(slot) = doc.pointer_mut(&pointer) {
            *slot = strict(schema);
        }
    }
    if let Some(paths) = doc.get_mut("paths") {
        unsigned(paths);
    }
    doc
}

/// A message's schema as an HTTP body: no `$schema` inside an OpenAPI document, no fields the
/// message does not have.
fn strict(mut schema: Value) -> Value {
    if let Value::Object(fields) = &mut schema {
        fields.remove("$schema");
        fields.insert("additionalProperties".into(), Value::Bool(false));
    }
    unsigned(&mut schema);
    schema
}

/// Every unsigned integer in `value` gets its format and maximum: schemars writes `uint64`
/// without a maximum, utoipa `int64` with `minimum: 0`.
fn unsigned(value: &mut Value) {
    match value {
        Value::Object(fields) => {
            let is_integer = |t: &Value| {
                t == "integer"
                    || t.as_array()
                        .is_some_and(|ts| ts.iter().any(|t| t == "integer"))
            };
            let from_zero = fields.get("minimum").and_then(Value::as_f64) == Some(0.0);
            let largest = match fields.get("format").and_then(Value::as_str) {
                _ if !fields.get("type").is_some_and(is_integer) => None,
                Some("uint8") => Some(u64::from(u8::MAX)),
                Some("uint16") => Some(u64::from(u16::MAX)),
                Some("uint32") => Some(u64::from(u32::MAX)),
                Some("uint64" | "uint") => Some(u64::MAX),
                // utoipa's u64 (`int64`) and usize (no format), from zero.
                Some("int64") | None if from_zero => Some(u64::MAX),
                _ => None,
            };
            if let Some(largest) = largest {
                if largest == u64::MAX {
                    fields.insert("format".into(), "uint64".into());
                }
                fields.entry("minimum").or_insert_with(|| 0.into());
                fields.entry("maximum").or_insert_with(|| largest.into());
            }
            fields.values_mut().for_each(unsigned);
        }
        Value::Array(items) => items.iter_mut().for_each(unsigned),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unsigned_integers_get_their_real_range_and_nothing_else_changes() {
        let mut v = serde_json::json!({
            "a": {"type": "integer", "format": "int64", "minimum": 0},
            "b": {"type": ["integer", "null"], "format": "uint64", "minimum": 1, "maximum": 10},
            "c": {"type": "integer", "format": "int64"},
            "d": {"type": "number", "format": "double"},
            "e": {"type": "integer", "minimum": 0},
            "f": {"type": "integer", "format": "uint32", "minimum": 0}
        });
        unsigned(&mut v);
        assert_eq!(v["a"]["format"], "uint64");
        assert_eq!(v["a"]["maximum"], serde_json::json!(u64::MAX));
        assert_eq!(v["b"]["minimum"], 1);
        assert_eq!(v["b"]["maximum"], 10);
        assert_eq!(
            v["c"],
            serde_json::json!({"type": "integer", "format": "int64"})
        );
        assert_eq!(v["d"]["format"], "double");
        assert_eq!(v["e"]["maximum"], serde_json::json!(u64::MAX));
        assert_eq!(v["f"]["maximum"], u32::MAX);
        assert_eq!(v["f"]["format"], "uint32");
    }

    #[test]
    fn a_body_schema_is_the_contract_s_with_no_other_fields() {
        let s = strict(json_schema::<Gains>());
        assert!(s.get("$schema").is_none());
        assert_eq!(s["additionalProperties"], false);
        assert_eq!(s["properties"]["kp"]["maximum"], 1000.0);
        assert_eq!(s["required"], serde_json::json!(["kp", "ki", "kd"]));
    }
}
