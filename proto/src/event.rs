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
    /// `"mark"`: an operator marked a place ("weld crack here"), at the front module's pose.
    Mark,
    /// `"mission"`: an operator started or ended a mission (a named stretch of recording).
    Mission,
    /// Any other kind, kept verbatim.
    Other(String),
}

impl EventKind {
    /// The kinds this version knows, in a fixed order.
    pub const KNOWN: [EventKind; 10] = [
        EventKind::Watchdog,
        EventKind::Estop,
        EventKind::Fault,
        EventKind::Mode,
        EventKind::Lease,
        EventKind::BadInput,
        EventKind::Gains,
        EventKind::Shutdown,
        EventKind::Mark,
        EventKind::Mission,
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
            EventKind::Mark => "mark",
            EventKind::Mission => "mission",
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

/// Where something happened: a module's pose in the world frame (m, m, rad).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EventPose {
    /// x of the module's centre, m.
    pub x: f64,
    /// y of the module's centre, m.
    pub y: f64,
    /// Its heading, rad.
    pub theta: f64,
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
    /// Where it happened, when that matters: a mark's front-module pose. Left out otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<EventPose>,
}

impl Event {
    /// An event with no pose.
    pub fn new(robot: RobotId, stamp_ns: u64, kind: EventKind, detail: impl Into<String>) -> Self {
        Self {
            robot,
            stamp_ns,
            kind,
            detail: detail.into(),
            pose: None,
        }
    }

    /// A pose, if given, must be finite.
    pub fn validate(&self) -> Result<(), ProtoError> {
        if let Some(p) = &self.pose
            && !(p.x.is_finite() && p.y.is_finite() && p.theta.is_finite())
        {
            return Err(ProtoError::Invalid {
                field: "pose".to_owned(),
                reason: "must be finite",
            });
        }
        Ok(())
    }
}

/// JSON Schema pattern of one line of text: no control characters (Unicode's `Cc`, which
/// `char::is_control` refuses).
const NO_CONTROL_CHARACTERS: &str = "^[^\\u0000-\\u001f\\u007f-\\u009f]*$";
/// [`NO_CONTROL_CHARACTERS`], and something besides white space.
const SOME_TEXT: &str = "^[^\\u0000-\\u001f\\u007f-\\u009f]*\
                         [^\\s\\u0000-\\u001f\\u007f-\\u009f]\
                         [^\\u0000-\\u001f\\u007f-\\u009f]*$";

/// The body of `POST /api/robots/{id}/mark`: a place an operator wants to find again.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MarkRequest {
    /// What is there ("weld crack here"), at most [`MarkRequest::NOTE_MAX_CHARS`] characters;
    /// empty for a bare mark.
    #[serde(default)]
    #[schemars(length(max = 500), extend("pattern" = NO_CONTROL_CHARACTERS))]
    pub note: String,
}

impl MarkRequest {
    /// The longest note, characters.
    pub const NOTE_MAX_CHARS: usize = 500;

    /// The note within its length, without control characters.
    pub fn validate(&self) -> Result<(), ProtoError> {
        if self.note.chars().count() > Self::NOTE_MAX_CHARS {
            return Err(ProtoError::Invalid {
                field: "note".to_owned(),
                reason: "at most 500 characters",
            });
        }
        if self.note.chars().any(char::is_control) {
            return Err(ProtoError::Invalid {
                field: "note".to_owned(),
                reason: "no control characters (one line of text)",
            });
        }
        Ok(())
    }
}

impl_message!(MarkRequest, "msmr.MarkRequest");

/// The body of `POST /api/robots/{id}/mission`: the name of the mission to start (its session
/// files carry it, and their ids its letters and digits).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MissionStart {
    /// One line, 1 to [`MissionStart::NAME_MAX_CHARS`] characters once trimmed, e.g.
    /// `"Hull port side, frames 30-40"`.
    #[schemars(length(min = 1, max = 80), extend("pattern" = SOME_TEXT))]
    pub name: String,
}

impl MissionStart {
    /// The longest name, characters.
    pub const NAME_MAX_CHARS: usize = 80;

    /// The name without the spaces around it.
    pub fn trimmed(&self) -> &str {
        self.name.trim()
    }

    /// A name that is not blank, within its length, without control characters.
    pub fn validate(&self) -> Result<(), ProtoError> {
        let invalid = |reason| {
            Err(ProtoError::Invalid {
                field: "name".to_owned(),
                reason,
            })
        };
        let name = self.trimmed();
        if name.is_empty() {
            return invalid("a mission needs a name");
        }
        if name.chars().count() > Self::NAME_MAX_CHARS {
            return invalid("at most 80 characters");
        }
        if name.chars().any(char::is_control) {
            return invalid("no control characters (one line of text)");
        }
        Ok(())
    }
}

impl_message!(MissionStart, "msmr.MissionStart");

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
    fn mission_names_are_one_trimmed_line_within_their_length() {
        let named = |name: &str| MissionStart { name: name.into() };
        assert!(named("  Hull port side  ").validate().is_ok());
        assert_eq!(named("  Hull port side  ").trimmed(), "Hull port side");
        assert!(named("   ").validate().is_err());
        assert!(named("two\nlines").validate().is_err());
        assert!(named(&"x".repeat(81)).validate().is_err());
        assert!(named(&"é".repeat(80)).validate().is_ok());
    }

    #[test]
    fn unknown_kind_is_kept_verbatim() -> Result<(), serde_json::Error> {
        let kind: EventKind = serde_json::from_str(r#""battery_low""#)?;
        assert_eq!(kind, EventKind::Other("battery_low".to_owned()));
        assert_eq!(serde_json::to_string(&kind)?, r#""battery_low""#);
        Ok(())
    }
}
