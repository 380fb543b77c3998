//! JSON Schemas (draft 2020-12, generated from the types) of every message, and their names.
//!
//! Subschemas are inlined (no `$ref`), so each schema stands alone: an MCAP reader, Foxglove or a
//! client in another language can use it without resolving references. Doc comments, with their
//! units, become `description`s.

use schemars::generate::SchemaSettings;

use crate::message::Message;
use crate::{DriveCommand, EstopRequest, Event, Gains, RobotInfo, RobotState};

/// Schema name of [`RobotState`].
pub const ROBOT_STATE: &str = RobotState::SCHEMA_NAME;
/// Schema name of [`DriveCommand`].
pub const DRIVE_COMMAND: &str = DriveCommand::SCHEMA_NAME;
/// Schema name of [`Event`].
pub const EVENT: &str = Event::SCHEMA_NAME;
/// Schema name of [`RobotInfo`].
pub const ROBOT_INFO: &str = RobotInfo::SCHEMA_NAME;
/// Schema name of [`Gains`].
pub const GAINS: &str = Gains::SCHEMA_NAME;
/// Schema name of [`EstopRequest`].
pub const ESTOP_REQUEST: &str = EstopRequest::SCHEMA_NAME;

/// Every message's schema name.
pub const NAMES: [&str; 6] = [
    ROBOT_STATE,
    DRIVE_COMMAND,
    EVENT,
    ROBOT_INFO,
    GAINS,
    ESTOP_REQUEST,
];

/// The JSON Schema of message `T`, as a JSON object.
///
/// ```
/// let schema = proto::schema::json_schema::<proto::DriveCommand>();
/// assert_eq!(schema["required"], serde_json::json!(["v", "omega"]));
/// ```
pub fn json_schema<T: Message>() -> serde_json::Value {
    SchemaSettings::draft2020_12()
        .with(|settings| settings.inline_subschemas = true)
        .into_generator()
        .into_root_schema_for::<T>()
        .to_value()
}

/// The JSON Schema of the message whose schema name is `name` (one of [`NAMES`]).
pub fn json_schema_by_name(name: &str) -> Option<serde_json::Value> {
    Some(match name {
        ROBOT_STATE => json_schema::<RobotState>(),
        DRIVE_COMMAND => json_schema::<DriveCommand>(),
        EVENT => json_schema::<Event>(),
        ROBOT_INFO => json_schema::<RobotInfo>(),
        GAINS => json_schema::<Gains>(),
        ESTOP_REQUEST => json_schema::<EstopRequest>(),
        _ => return None,
    })
}
