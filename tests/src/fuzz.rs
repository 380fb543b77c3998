//! Inputs for the fuzz tests (`decode_fuzz.rs`, `bad_input.rs`): proptest strategies for
//! arbitrary JSON, the contract's examples, and ways to damage them.

use proptest::prelude::*;
use serde_json::Value;

#[path = "../../proto/tests/common/mod.rs"]
mod contract;

/// The body of the `json {name}` example of `docs/interface.md` (compiled in), and the
/// names of the examples.
pub use contract::{EXAMPLES, golden};

/// Any JSON value: the awkward numbers (huge, tiny, negative zero, integers past 2^53), the
/// contract's words in the wrong places, nesting.
pub fn json() -> impl Strategy<Value = Value> {
    let number = prop_oneof![
        any::<f64>().prop_filter_map("JSON has no NaN or infinity", |f| {
            serde_json::Number::from_f64(f).map(Value::Number)
        }),
        prop::sample::select(vec![
            0.0, -0.0, 1e308, -1e308, 5e-324, 1e3, 1.0e-9, 0.5, 7.0
        ])
        .prop_map(Value::from),
        any::<i64>().prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
    ];
    let word = prop::sample::select(vec![
        "teleop",
        "api",
        "arm",
        "estop",
        "crawler-1",
        "sim-1",
        "Crawler",
        "",
        "NaN",
        "inf",
        "-1",
        "null",
    ]);
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::from),
        number,
        word.prop_map(Value::from),
        ".{0,24}".prop_map(Value::from),
    ];
    leaf.prop_recursive(3, 32, 4, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..4).prop_map(Value::from),
            prop::collection::btree_map("[a-z_]{1,10}", inner, 0..4)
                .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

/// `value` with the node at `path` (indices taken modulo each level's size) replaced by `with`.
pub fn replace_at(value: &mut Value, path: &[usize], with: Value) {
    let next = match (value, path.split_first()) {
        (Value::Object(map), Some((&i, rest))) if !map.is_empty() => {
            let key = map.keys().nth(i % map.len()).cloned();
            key.and_then(|k| map.get_mut(&k)).map(|v| (v, rest))
        }
        (Value::Array(items), Some((&i, rest))) if !items.is_empty() => {
            let n = items.len();
            items.get_mut(i % n).map(|v| (v, rest))
        }
        (slot, _) => {
            *slot = with;
            return;
        }
    };
    if let Some((child, rest)) = next {
        replace_at(child, rest, with);
    }
}

/// `text` with byte edits: at each position (modulo the length), `cut` bytes out, `put` in.
pub fn edited(text: &[u8], edits: &[(usize, usize, Vec<u8>)]) -> Vec<u8> {
    let mut out = text.to_vec();
    for (at, cut, put) in edits {
        let at = at % (out.len() + 1);
        let end = (at + cut).min(out.len());
        out.splice(at..end, put.iter().copied());
    }
    out
}

/// Arbitrary bytes, arbitrary JSON, `template` with one value replaced, or `template` with its
/// bytes edited: the four ways a payload arrives wrong.
pub fn damaged(template: Value) -> impl Strategy<Value = Vec<u8>> {
    let text = template.to_string().into_bytes();
    prop_oneof![
        prop::collection::vec(any::<u8>(), 0..1024),
        json().prop_map(|v| v.to_string().into_bytes()),
        (prop::collection::vec(any::<usize>(), 0..4), json()).prop_map(move |(path, with)| {
            let mut v = template.clone();
            replace_at(&mut v, &path, with);
            v.to_string().into_bytes()
        }),
        prop::collection::vec(
            (
                any::<usize>(),
                0usize..4,
                prop::collection::vec(any::<u8>(), 0..4)
            ),
            1..4
        )
        .prop_map(move |edits| edited(&text, &edits)),
    ]
}
