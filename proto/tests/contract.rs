//! The golden JSON of `docs/interface.md` decodes into the types and re-encodes to the same
//! value, and payloads that break the contract are refused with the right error.
//!
//! The examples are read from the document itself (its fenced blocks named `json <name>`), so
//! the document and the code cannot drift apart.

use proto::keys::ROBOT_ID_MAX_LEN;
use proto::{
    DriveCommand, EstopRequest, Event, EventKind, Gains, MAX_PAYLOAD_BYTES, Message, Mode,
    ProtoError, RobotId, RobotIdError, RobotInfo, RobotState, Source, parse_json,
};
use serde_json::Value;
use serde_json::error::Category;

mod common;
use common::{EXAMPLES, golden};

type TestResult = Result<(), Box<dyn std::error::Error>>;

// The contract gave the Event only as a pattern:
// {"robot": "crawler-1", "stamp_ns": ..., "kind": "watchdog" | "estop" | "fault" | "mode" | ..., "detail": "..."}
// The document's concrete example is tried with each listed kind in turn.
const EVENT_KINDS: [&str; 4] = ["watchdog", "estop", "fault", "mode"];

/// The document's Event example with its `kind` replaced by `kind`.
fn event_json(kind: &str) -> Result<String, serde_json::Error> {
    let mut value: Value = serde_json::from_str(golden("event"))?;
    value["kind"] = Value::from(kind);
    Ok(value.to_string())
}

#[test]
fn every_golden_block_is_a_json_object() -> TestResult {
    for name in EXAMPLES {
        let value: Value = serde_json::from_str(golden(name))?;
        assert!(value.is_object(), "`json {name}` is not a JSON object");
    }
    Ok(())
}

#[test]
#[should_panic(expected = "no fenced block named `json no-such-example`")]
fn a_missing_golden_block_is_named() {
    golden("no-such-example");
}

/// Decodes `json` as `T`, re-encodes it, and checks that the JSON value is unchanged and that
/// the re-encoded bytes decode to the same message.
fn round_trip<T: Message + PartialEq + std::fmt::Debug>(
    json: &str,
) -> Result<T, Box<dyn std::error::Error>> {
    let expected: Value = serde_json::from_str(json)?;
    let message = T::from_json(json.as_bytes())?;
    assert_eq!(
        serde_json::to_value(&message)?,
        expected,
        "re-encoded {json}"
    );
    let again = T::from_json(&message.to_json()?)?;
    assert_eq!(again, message);
    Ok(message)
}

#[test]
fn drive_command_example_round_trips() -> TestResult {
    let cmd: DriveCommand = round_trip(golden("drive-command"))?;
    assert_eq!(cmd.seq, Some(17));
    assert_eq!(cmd.source, Source::Teleop);
    assert_eq!(cmd.sent_ns, Some(1_765_700_000_000_000_000));
    Ok(())
}

#[test]
fn robot_state_example_round_trips() -> TestResult {
    let state: RobotState = round_trip(golden("robot-state"))?;
    assert_eq!(state.robot.as_str(), "crawler-1");
    assert_eq!(state.mode, Mode::Teleop);
    assert_eq!(state.modules.len(), 2);
    assert_eq!(state.modules[1].x, -0.258);
    assert_eq!(state.joints.len(), 1);
    let last = state.last_cmd.ok_or("last_cmd missing")?;
    assert_eq!(last.applied_ns - last.received_ns, 100_000);
    Ok(())
}

#[test]
fn robot_state_with_null_last_cmd_round_trips() -> TestResult {
    let mut value: Value = serde_json::from_str(golden("robot-state"))?;
    value["last_cmd"] = Value::Null;
    let state: RobotState = round_trip(&value.to_string())?;
    assert_eq!(state.last_cmd, None);
    Ok(())
}

#[test]
fn estop_example_round_trips() -> TestResult {
    let req: EstopRequest = round_trip(golden("estop"))?;
    assert!(req.engage);
    assert_eq!(req.source, "...");
    Ok(())
}

#[test]
fn gains_example_round_trips() -> TestResult {
    let gains: Gains = round_trip(golden("gains"))?;
    assert_eq!(
        gains,
        Gains {
            kp: 0.35,
            ki: 5e-5,
            kd: 0.0
        }
    );
    Ok(())
}

#[test]
fn event_examples_round_trip() -> TestResult {
    for kind in EVENT_KINDS {
        let event: Event = round_trip(&event_json(kind)?)?;
        assert_eq!(event.kind.as_str(), kind);
        assert!(
            !matches!(event.kind, EventKind::Other(_)),
            "{kind} is a known kind"
        );
    }
    Ok(())
}

#[test]
fn event_of_a_newer_kind_round_trips() -> TestResult {
    let event: Event = round_trip(&event_json("battery_low")?)?;
    assert_eq!(event.kind, EventKind::Other("battery_low".to_owned()));
    Ok(())
}

#[test]
fn robot_info_round_trips() -> TestResult {
    let info: RobotInfo = round_trip(golden("robot-info"))?;
    assert_eq!(info.limits.watchdog_ms, 250);
    assert_eq!(info.modules, 2);
    Ok(())
}

#[test]
fn additions_are_omitted_when_absent_and_kept_when_present() -> TestResult {
    let mut state = RobotState::from_json(golden("robot-state").as_bytes())?;
    state.joints[0].terms = Some(proto::PidTerms {
        p: 0.1,
        i: 0.2,
        d: 0.3,
        output: 0.6,
    });
    state.modules[0].wheel_cmd = Some(proto::WheelSpeeds {
        right: 1.6,
        left: 1.5,
    });
    let value = serde_json::to_value(&state)?;
    assert_eq!(value["joints"][0]["terms"]["output"], 0.6);
    assert_eq!(value["modules"][0]["wheel_cmd"]["left"], 1.5);
    assert!(value["modules"][1].get("wheel_cmd").is_none());
    assert_eq!(RobotState::from_json(&state.to_json()?)?, state);
    Ok(())
}

// ---- refusals ----

#[test]
fn invalid_robot_ids_are_refused_with_their_reason() {
    let too_long = "a".repeat(ROBOT_ID_MAX_LEN + 1);
    let cases = [
        ("", RobotIdError::Empty),
        (
            too_long.as_str(),
            RobotIdError::TooLong { len: 65, max: 64 },
        ),
        ("Crawler", RobotIdError::InvalidChar { ch: 'C', index: 0 }),
        ("a/b", RobotIdError::InvalidChar { ch: '/', index: 1 }),
        ("a*", RobotIdError::InvalidChar { ch: '*', index: 1 }),
    ];
    for (id, expected) in cases {
        assert_eq!(RobotId::new(id), Err(expected.clone()), "{id:?}");
        assert_eq!(id.parse::<RobotId>(), Err(expected), "{id:?}");
    }
}

#[test]
fn invalid_robot_id_inside_a_message_is_refused() -> TestResult {
    let json = golden("robot-state").replace("crawler-1", "Crawler");
    let err = RobotState::from_json(json.as_bytes());
    assert!(matches!(err, Err(ProtoError::Json(ref e)) if e.classify() == Category::Data));
    let err = serde_json::from_str::<RobotId>(r#""a/b""#);
    assert!(err.is_err());
    Ok(())
}

fn json_category<T: Message + std::fmt::Debug>(payload: &str) -> Option<Category> {
    match T::from_json(payload.as_bytes()) {
        Err(ProtoError::Json(e)) => Some(e.classify()),
        _ => None,
    }
}

#[test]
fn nan_token_is_a_syntax_error() {
    assert_eq!(
        json_category::<DriveCommand>(r#"{"v": NaN, "omega": 0.0}"#),
        Some(Category::Syntax)
    );
}

#[test]
fn number_beyond_f64_is_refused() {
    // serde_json refuses 1e999 while parsing ("number out of range") rather than yielding
    // infinity; were that ever to change, validation would refuse the infinity as non-finite.
    let result = DriveCommand::from_json(br#"{"v": 1e999, "omega": 0.0}"#);
    assert!(
        matches!(result, Err(ProtoError::Json(ref e)) if e.to_string().contains("out of range")),
        "{result:?}"
    );
    let result = DriveCommand::from_json(br#"{"v": 0.0, "omega": -1e999}"#);
    assert!(matches!(result, Err(ProtoError::Json(_))), "{result:?}");
}

#[test]
fn string_for_v_is_a_data_error() {
    assert_eq!(
        json_category::<DriveCommand>(r#"{"v": "0.1", "omega": 0.0}"#),
        Some(Category::Data)
    );
}

#[test]
fn missing_v_is_a_data_error() {
    assert_eq!(
        json_category::<DriveCommand>(r#"{"omega": 0.0}"#),
        Some(Category::Data)
    );
}

#[test]
fn unknown_source_is_a_data_error() {
    assert_eq!(
        json_category::<DriveCommand>(r#"{"v": 0.0, "omega": 0.0, "source": "robot"}"#),
        Some(Category::Data)
    );
}

#[test]
fn oversized_payload_is_refused_before_parsing() {
    // Valid JSON padded with whitespace past the limit: refused for its size alone.
    let payload = format!(
        "{}{}",
        golden("drive-command"),
        " ".repeat(MAX_PAYLOAD_BYTES)
    );
    let len = payload.len();
    assert!(matches!(
        DriveCommand::from_json(payload.as_bytes()),
        Err(ProtoError::Oversized { len: l, max: MAX_PAYLOAD_BYTES }) if l == len
    ));
    assert!(matches!(
        parse_json::<DriveCommand>(golden("drive-command").as_bytes(), 10),
        Err(ProtoError::Oversized { max: 10, .. })
    ));
}

#[test]
fn malformed_json_is_a_syntax_error() {
    assert_eq!(
        json_category::<DriveCommand>(r#"{"v": 0.1, "omega": "#),
        Some(Category::Eof)
    );
    assert_eq!(
        json_category::<DriveCommand>("not json"),
        Some(Category::Syntax)
    );
}

#[test]
fn unknown_mode_is_a_data_error() {
    let json = golden("robot-state").replace(r#""mode": "teleop""#, r#""mode": "sleeping""#);
    assert_eq!(json_category::<RobotState>(&json), Some(Category::Data));
}

#[test]
fn negative_gain_is_invalid() {
    for (json, field) in [
        (r#"{"kp": -0.1, "ki": 0.0, "kd": 0.0}"#, "kp"),
        (r#"{"kp": 0.1, "ki": 0.0, "kd": -1e-9}"#, "kd"),
    ] {
        assert!(
            matches!(Gains::from_json(json.as_bytes()), Err(ProtoError::Invalid { field: ref f, .. }) if f == field),
            "{json}"
        );
    }
}

#[test]
fn non_finite_numbers_built_in_code_are_refused_on_output() -> TestResult {
    let mut state = RobotState::from_json(golden("robot-state").as_bytes())?;
    state.cmd.omega = f64::NAN;
    assert!(
        matches!(state.to_json(), Err(ProtoError::Invalid { ref field, .. }) if field == "cmd.omega")
    );
    Ok(())
}

#[test]
fn robot_info_with_invalid_values_is_refused() -> TestResult {
    let mut value: Value = serde_json::from_str(golden("robot-info"))?;
    value["gains"]["ki"] = (-1.0).into();
    let err = RobotInfo::from_json(value.to_string().as_bytes());
    assert!(matches!(err, Err(ProtoError::Invalid { ref field, .. }) if field == "gains.ki"));

    let mut value: Value = serde_json::from_str(golden("robot-info"))?;
    value["geometry"]["r_w"] = 0.0.into();
    let err = RobotInfo::from_json(value.to_string().as_bytes());
    assert!(matches!(err, Err(ProtoError::Invalid { ref field, .. }) if field == "geometry.r_w"));

    // A chain of a billion modules (every computation over the chain as long): refused; the
    // most a description may say is taken.
    for (modules, ok) in [
        (1_000_000_000u64, false),
        (257, false),
        (256, true),
        (0, false),
    ] {
        let mut value: Value = serde_json::from_str(golden("robot-info"))?;
        value["modules"] = modules.into();
        let read = RobotInfo::from_json(value.to_string().as_bytes());
        assert_eq!(read.is_ok(), ok, "{modules} modules: {read:?}");
        if !ok {
            assert!(
                matches!(read, Err(ProtoError::Invalid { ref field, .. }) if field == "modules")
            );
        }
    }
    assert_eq!(proto::info::MAX_MODULES, 256);
    Ok(())
}

#[test]
fn a_message_must_be_a_json_object() {
    // serde alone would take a struct from its field values in order.
    for payload in [&b"[0.1, 0.0]"[..], b"  [0.1, 0.0, 7]", b"[]"] {
        assert!(
            matches!(
                parse_json::<DriveCommand>(payload, MAX_PAYLOAD_BYTES),
                Err(ProtoError::NotAnObject)
            ),
            "{}",
            String::from_utf8_lossy(payload)
        );
    }
    for payload in [&b"0.1"[..], b"\"v\"", b"null", b""] {
        assert!(matches!(
            parse_json::<DriveCommand>(payload, MAX_PAYLOAD_BYTES),
            Err(ProtoError::Json(_))
        ));
    }
    assert!(
        parse_json::<DriveCommand>(b" \n{\"v\": 0.1, \"omega\": 0.0}", MAX_PAYLOAD_BYTES).is_ok()
    );
}

#[test]
fn a_message_must_be_utf8_even_where_it_is_ignored() {
    let bad = b"{\"v\": 0.1, \"omega\": 0.0, \"extra\": \"\xff\xfe\"}";
    assert!(matches!(
        parse_json::<DriveCommand>(bad, MAX_PAYLOAD_BYTES),
        Err(ProtoError::NotUtf8 { at: 35 })
    ));
}

#[test]
fn integers_may_be_written_with_no_fraction_as_json_schema_allows() {
    let cmd = DriveCommand::from_json(br#"{"v": 0.1, "omega": 0, "seq": 17.0, "sent_ns": 1.7e1}"#)
        .expect("integral numbers are integers");
    assert_eq!((cmd.seq, cmd.sent_ns), (Some(17), Some(17)));
    let nulls = DriveCommand::from_json(br#"{"v": 0.1, "omega": 0, "seq": null}"#).expect("null");
    assert_eq!(nulls.seq, None);
    for bad in [
        r#""seq": 17.5"#,
        r#""seq": -1"#,
        r#""seq": -1.0"#,
        r#""seq": 1e20"#,
        r#""seq": "17""#,
    ] {
        let json = format!(r#"{{"v": 0.1, "omega": 0, {bad}}}"#);
        assert!(DriveCommand::from_json(json.as_bytes()).is_err(), "{bad}");
    }
}
