//! Every message has a standalone JSON Schema object listing its fields, under its MCAP name.

use proto::schema::{self, json_schema, json_schema_by_name};
use proto::{DriveCommand, EstopRequest, Event, Gains, Message, RobotInfo, RobotState};
use serde_json::Value;

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// The keys of `schema["properties"]`, checking on the way that the schema is an object.
fn properties(schema: &Value) -> Result<Vec<&str>, Box<dyn std::error::Error>> {
    let object = schema.as_object().ok_or("schema is not a JSON object")?;
    let props = object
        .get("properties")
        .and_then(Value::as_object)
        .ok_or("no properties")?;
    Ok(props.keys().map(String::as_str).collect())
}

fn assert_fields<T: Message>(expected: &[&str]) -> TestResult {
    let schema = json_schema::<T>();
    let props = properties(&schema)?;
    for field in expected {
        assert!(
            props.contains(field),
            "{} lacks {field}: {props:?}",
            T::SCHEMA_NAME
        );
    }
    assert_eq!(schema["type"], "object");
    // Standalone: no references left to resolve.
    assert!(
        !schema.to_string().contains("$ref"),
        "{} has a $ref",
        T::SCHEMA_NAME
    );
    Ok(())
}

#[test]
fn every_message_schema_lists_its_fields() -> TestResult {
    assert_fields::<DriveCommand>(&["v", "omega", "seq", "source", "sent_ns"])?;
    assert_fields::<RobotState>(&[
        "robot", "seq", "stamp_ns", "mode", "modules", "joints", "cmd", "last_cmd",
    ])?;
    assert_fields::<RobotInfo>(&[
        "robot",
        "modules",
        "geometry",
        "gains",
        "limits",
        "control_hz",
        "state_hz",
        "version",
    ])?;
    assert_fields::<Event>(&["robot", "stamp_ns", "kind", "detail"])?;
    assert_fields::<Gains>(&["kp", "ki", "kd"])?;
    assert_fields::<EstopRequest>(&["engage", "source"])?;
    Ok(())
}

#[test]
fn nested_parts_are_described_inline() -> TestResult {
    let schema = json_schema::<RobotState>();
    let module = &schema["properties"]["modules"]["items"];
    assert_eq!(
        properties(module)?,
        ["omega", "theta", "v", "wheel", "wheel_cmd", "x", "y"]
    );
    let wheel = &module["properties"]["wheel"];
    assert!(properties(wheel)?.contains(&"right"));
    // Documented variants become `oneOf` string constants, each with its description.
    let modes: Vec<&str> = schema["properties"]["mode"]["oneOf"]
        .as_array()
        .ok_or("mode is not a oneOf")?
        .iter()
        .filter_map(|variant| variant["const"].as_str())
        .collect();
    assert_eq!(
        modes,
        ["idle", "teleop", "api", "watchdog", "estop", "fault"]
    );
    assert_eq!(
        schema["properties"]["robot"]["pattern"],
        "^[a-z0-9_-]{1,64}$"
    );
    Ok(())
}

#[test]
fn required_fields_follow_the_contract() {
    let cmd = json_schema::<DriveCommand>();
    assert_eq!(cmd["required"], serde_json::json!(["v", "omega"]));
    let estop = json_schema::<EstopRequest>();
    assert_eq!(estop["required"], serde_json::json!(["engage"]));
}

#[test]
fn units_from_doc_comments_reach_the_schema() -> TestResult {
    let schema = json_schema::<DriveCommand>();
    let description = schema["properties"]["v"]["description"]
        .as_str()
        .ok_or("no description")?;
    assert!(description.contains("m/s"), "{description}");
    Ok(())
}

#[test]
fn schema_names_are_the_contract_names() {
    assert_eq!(RobotState::SCHEMA_NAME, "msmr.RobotState");
    assert_eq!(DriveCommand::SCHEMA_NAME, "msmr.DriveCommand");
    assert_eq!(Event::SCHEMA_NAME, "msmr.Event");
    assert_eq!(RobotInfo::SCHEMA_NAME, "msmr.RobotInfo");
    assert_eq!(Gains::SCHEMA_NAME, "msmr.Gains");
    assert_eq!(EstopRequest::SCHEMA_NAME, "msmr.EstopRequest");
}

#[test]
fn every_name_has_its_schema() {
    for name in schema::NAMES {
        let schema = json_schema_by_name(name);
        assert!(schema.as_ref().is_some_and(Value::is_object), "{name}");
    }
    assert_eq!(
        json_schema_by_name(schema::ROBOT_STATE),
        Some(json_schema::<RobotState>())
    );
    assert_eq!(json_schema_by_name("msmr.Nope"), None);
}
