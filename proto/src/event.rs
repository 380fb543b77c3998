//! Things that happen to a robot, put on `{prefix}/robot/{id}/event`: [`Event`].

use std::borrow::Cow;
use std::convert::Infallible;
use std::fmt;
use std::str::FromStr;

use schemars::JsonSchema;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::keys::RobotId;
use crate::message::{ProtoError, impl_message};

/// What kind of thing happened. Serialised as a lowercase string.
///
/// Kinds this version does not know are kept as [`EventKind::Other`], so that events from a
/// newer agent still decode (and re-encode unchanged) in an older reader.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum EventKind {
    /// `"watchdog"`: no command within the watchdog time; the robot stopped.
    Watchdog,
    /// `"estop"`: an emergency stop engaged or released.
    Estop,
    /// `"fault"`: a driver, sensor or limit fault.
    Fault,
    /// `"mode"`: the mode changed.
    Mode,
    /// `"lease"`: the control lease changed holder or lapsed.
    Lease,
    /// `"bad_input"`: a payload was refused (malformed, oversized, invalid).
    BadInput,
    /// `"gains"`: new gains were applied.
    Gains,
    /// `"shutdown"`: the agent is stopping.
    Shutdown,
    /// Any other kind, kept verbatim.
    Other(String),
}

impl EventKind {
    /// The kinds this version knows, in a fixed order.
    pub const KNOWN: [EventKind; 8] = [
        EventKind::Watchdog,
        EventKind::Estop,
        EventKind::Fault,
        EventKind::Mode,
        EventKind::Lease,
        EventKind::BadInput,
        EventKind::Gains,
        EventKind::Shutdown,
    ];

    /// The wire name, e.g. `"bad_input"`.
    pub fn as_str(&self) -> &str {
        match self {
            EventKind::Watchdog => "watchdog",
            EventKind::Estop => "estop",
            EventKind::Fault => "fault",
            EventKind::Mode => "mode",
            EventKind::Lease => "lease",
            EventKind::BadInput => "bad_input",
            EventKind::Gains => "gains",
            EventKind::Shutdown => "shutdown",
            EventKind::Other(kind) => kind,
        }
    }

    /// The known kind called `name`, or `Other(name)`.
    pub fn from_name(name: &str) -> Self {
        EventKind::KNOWN
            .into_iter()
            .find(|kind| kind.as_str() == name)
            .unwrap_or_else(|| EventKind::Other(name.to_owned()))
    }
}

impl fmt::Display for EventKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for EventKind {
    type Err = Infallible;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(Self::from_name(s))
    }
}

impl Serialize for EventKind {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for EventKind {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_str(EventKindVisitor)
    }
}

/// Maps known names without allocating; only `Other` copies the string.
struct EventKindVisitor;

impl serde::de::Visitor<'_> for EventKindVisitor {
    type Value = EventKind;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an event kind string")
    }

    fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<EventKind, E> {
        Ok(EventKind::from_name(v))
    }
}

impl JsonSchema for EventKind {
    fn schema_name() -> Cow<'static, str> {
        Cow::Borrowed("EventKind")
    }

    fn inline_schema() -> bool {
        true
    }

    fn json_schema(_generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        let kinds = EventKind::KNOWN;
        let known: Vec<&str> = kinds.iter().map(EventKind::as_str).collect();
        schemars::json_schema!({
            "description": "What happened. Readers must accept kinds they do not know.",
            "type": "string",
            "examples": known,
        })
    }
}

/// Something that happened to a robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Event {
    /// Which robot.
    pub robot: RobotId,
    /// When it happened, ns since the Unix epoch (stamping process's clock).
    pub stamp_ns: u64,
    /// What kind of thing happened.
    pub kind: EventKind,
    /// Free text a person can read, e.g. `"no command for 250 ms"`.
    pub detail: String,
}

impl Event {
    /// Nothing to check beyond the types; present for symmetry with the other messages.
    pub fn validate(&self) -> Result<(), ProtoError> {
        Ok(())
    }
}

impl_message!(Event, "msmr.Event");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_kinds_round_trip_through_their_names() {
        for kind in EventKind::KNOWN {
            assert_eq!(EventKind::from_name(kind.as_str()), kind);
        }
    }

    #[test]
    fn unknown_kind_is_kept_verbatim() -> Result<(), serde_json::Error> {
        let kind: EventKind = serde_json::from_str(r#""battery_low""#)?;
        assert_eq!(kind, EventKind::Other("battery_low".to_owned()));
        assert_eq!(serde_json::to_string(&kind)?, r#""battery_low""#);
        Ok(())
    }
}
