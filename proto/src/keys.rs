//! Zenoh key expressions of the contract (`{prefix}/robot/{id}/{topic}`) and robot ids.
//!
//! Keys are plain `String`s so that this crate does not depend on zenoh; every key built here is
//! a valid zenoh key expression because both the prefix and the robot id are validated when
//! they are constructed.

use std::borrow::Cow;
use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The longest robot id the contract allows, in characters (bytes: ids are ASCII).
pub const ROBOT_ID_MAX_LEN: usize = 64;

/// The key prefix used when none is configured.
pub const DEFAULT_PREFIX: &str = "msmr";

/// Longest instance id an agent attaches to its states, bytes. Each state sample may carry, as
/// its Zenoh attachment, an id of the publishing agent process (random at each start): a
/// server that hears two instance ids for one robot id knows that two agents claim it, instead
/// of mixing their states into one robot. Longer attachments are ignored.
pub const INSTANCE_ID_MAX_BYTES: usize = 32;

/// A random id of this process, 8 bytes: what an agent attaches to its states, and a server to
/// its e-stop puts (so that it tells them from everyone else's). Without randomness from the
/// system, the start time and process id, which differ between two processes just as well.
pub fn instance_id() -> [u8; 8] {
    let mut id = [0u8; 8];
    if getrandom::fill(&mut id).is_err() {
        let mixed = crate::clock::now_ns() ^ (u64::from(std::process::id()) << 40);
        id = mixed.to_le_bytes();
    }
    id
}

/// Why a string is not a robot id.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RobotIdError {
    /// The id is the empty string.
    #[error("robot id is empty")]
    Empty,
    /// The id has more than [`ROBOT_ID_MAX_LEN`] characters.
    #[error("robot id is {len} characters long, more than {max}")]
    TooLong {
        /// Length of the refused id, bytes.
        len: usize,
        /// The limit, [`ROBOT_ID_MAX_LEN`].
        max: usize,
    },
    /// The id holds a character outside `[a-z0-9_-]`.
    #[error("robot id has {ch:?} at byte {index}; only a-z, 0-9, '_' and '-' are allowed")]
    InvalidChar {
        /// The first refused character.
        ch: char,
        /// Its byte offset in the id.
        index: usize,
    },
}

/// A robot's id: 1 to 64 characters of `[a-z0-9_-]`, so that it is one safe chunk of a key
/// expression, an MCAP topic and a URL path segment.
///
/// Validated on construction and on deserialisation; clones are cheap (shared storage).
#[derive(Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct RobotId(Arc<str>);

impl RobotId {
    /// Validates `id` and wraps it.
    pub fn new(id: &str) -> Result<Self, RobotIdError> {
        Self::check(id)?;
        Ok(Self(Arc::from(id)))
    }

    /// The id as a string slice.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    fn check(id: &str) -> Result<(), RobotIdError> {
        if id.is_empty() {
            return Err(RobotIdError::Empty);
        }
        if let Some((index, ch)) = id.char_indices().find(|&(_, ch)| {
            !(ch.is_ascii_lowercase() || ch.is_ascii_digit() || ch == '_' || ch == '-')
        }) {
            return Err(RobotIdError::InvalidChar { ch, index });
        }
        // Checked after the characters so that the length in bytes is the length in characters.
        if id.len() > ROBOT_ID_MAX_LEN {
            return Err(RobotIdError::TooLong {
                len: id.len(),
                max: ROBOT_ID_MAX_LEN,
            });
        }
        Ok(())
    }
}

impl FromStr for RobotId {
    type Err = RobotIdError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s)
    }
}

impl TryFrom<String> for RobotId {
    type Error = RobotIdError;

    fn try_from(s: String) -> Result<Self, Self::Error> {
        Self::check(&s)?;
        Ok(Self(Arc::from(s)))
    }
}

impl AsRef<str> for RobotId {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for RobotId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl fmt::Debug for RobotId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(&*self.0, f)
    }
}

impl Serialize for RobotId {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(&self.0)
    }
}

impl<'de> Deserialize<'de> for RobotId {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_str(RobotIdVisitor)
    }
}

/// Validates the borrowed or transient string, so that only the final `Arc` allocates.
struct RobotIdVisitor;

impl serde::de::Visitor<'_> for RobotIdVisitor {
    type Value = RobotId;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a robot id (1-64 characters of [a-z0-9_-])")
    }

    fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<RobotId, E> {
        RobotId::new(v).map_err(E::custom)
    }
}

impl schemars::JsonSchema for RobotId {
    fn schema_name() -> Cow<'static, str> {
        Cow::Borrowed("RobotId")
    }

    fn inline_schema() -> bool {
        true
    }

    fn json_schema(_generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "description": "Robot id: 1-64 characters of [a-z0-9_-].",
            "type": "string",
            "minLength": 1,
            "maxLength": ROBOT_ID_MAX_LEN,
            "pattern": "^[a-z0-9_-]{1,64}$",
        })
    }
}

/// The seven kinds of key under `{prefix}/robot/{id}/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    /// `state`: the agent puts a `RobotState` at the state rate.
    State,
    /// `cmd`: anyone puts a `DriveCommand`.
    Cmd,
    /// `alive`: the agent's liveliness token, no payload.
    Alive,
    /// `info`: the agent's queryable answering with `RobotInfo`.
    Info,
    /// `event`: the agent puts an `Event` when something happens.
    Event,
    /// `estop`: anyone puts an `EstopRequest`.
    Estop,
    /// `gains`: anyone puts `Gains` for live tuning.
    Gains,
}

impl Topic {
    /// Every topic, in the contract's order.
    pub const ALL: [Topic; 7] = [
        Topic::State,
        Topic::Cmd,
        Topic::Alive,
        Topic::Info,
        Topic::Event,
        Topic::Estop,
        Topic::Gains,
    ];

    /// The last chunk of the key, e.g. `"state"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            Topic::State => "state",
            Topic::Cmd => "cmd",
            Topic::Alive => "alive",
            Topic::Info => "info",
            Topic::Event => "event",
            Topic::Estop => "estop",
            Topic::Gains => "gains",
        }
    }
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Topic {
    type Err = KeyError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Topic::ALL
            .into_iter()
            .find(|topic| topic.as_str() == s)
            .ok_or_else(|| KeyError::UnknownTopic {
                topic: s.to_owned(),
            })
    }
}

/// Why a prefix or key is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// The configured prefix is not a plain (wildcard-free) key expression.
    #[error("invalid key prefix {prefix:?}: {reason}")]
    InvalidPrefix {
        /// The refused prefix.
        prefix: String,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// The key does not have the shape `{prefix}/robot/{id}/{topic}`.
    #[error("key {key:?} is not of the form {prefix}/robot/{{id}}/{{topic}}")]
    Malformed {
        /// The refused key.
        key: String,
        /// The prefix it was parsed against.
        prefix: String,
    },
    /// The last chunk is not one of the contract's topics.
    #[error("unknown topic {topic:?}")]
    UnknownTopic {
        /// The refused chunk.
        topic: String,
    },
    /// The id chunk is not a valid robot id.
    #[error(transparent)]
    RobotId(#[from] RobotIdError),
}

/// The key space of one deployment: every key is `{prefix}/robot/{id}/{topic}`.
///
/// ```
/// use proto::keys::{KeySpace, Topic};
/// use proto::RobotId;
///
/// let keys = KeySpace::default();
/// let robot: RobotId = "crawler-1".parse()?;
/// assert_eq!(keys.state(&robot), "msmr/robot/crawler-1/state");
/// assert_eq!(keys.all_alive(), "msmr/robot/*/alive");
/// assert_eq!(keys.parse("msmr/robot/crawler-1/cmd")?, (robot, Topic::Cmd));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct KeySpace {
    prefix: String,
}

impl Default for KeySpace {
    fn default() -> Self {
        Self {
            prefix: DEFAULT_PREFIX.to_owned(),
        }
    }
}

impl KeySpace {
    /// A key space under `prefix`: one or more non-empty `/`-separated chunks with no wildcard
    /// (`*`) and none of zenoh's reserved characters (`$`, `?`, `#`).
    pub fn new(prefix: &str) -> Result<Self, KeyError> {
        let invalid = |reason| KeyError::InvalidPrefix {
            prefix: prefix.to_owned(),
            reason,
        };
        if prefix.is_empty() {
            return Err(invalid("it is empty"));
        }
        if prefix.split('/').any(str::is_empty) {
            return Err(invalid(
                "it has an empty chunk (leading, trailing or double '/')",
            ));
        }
        if prefix.contains(['*', '$', '?', '#']) {
            return Err(invalid(
                "it contains a wildcard or reserved character ('*', '$', '?', '#')",
            ));
        }
        Ok(Self {
            prefix: prefix.to_owned(),
        })
    }

    /// The prefix, e.g. `"msmr"`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The key of `topic` for `robot`: `{prefix}/robot/{id}/{topic}`.
    pub fn key(&self, robot: &RobotId, topic: Topic) -> String {
        format!("{}/robot/{}/{}", self.prefix, robot, topic.as_str())
    }

    /// The wildcard key matching `topic` of every robot: `{prefix}/robot/*/{topic}`.
    pub fn all(&self, topic: Topic) -> String {
        format!("{}/robot/*/{}", self.prefix, topic.as_str())
    }

    /// The wildcard key matching every topic of `robot`: `{prefix}/robot/{id}/*`.
    pub fn robot_all(&self, robot: &RobotId) -> String {
        format!("{}/robot/{}/*", self.prefix, robot)
    }

    /// `{prefix}/robot/{id}/state`, where the agent puts `RobotState`.
    pub fn state(&self, robot: &RobotId) -> String {
        self.key(robot, Topic::State)
    }

    /// `{prefix}/robot/{id}/cmd`, where clients put `DriveCommand`.
    pub fn cmd(&self, robot: &RobotId) -> String {
        self.key(robot, Topic::Cmd)
    }

    /// `{prefix}/robot/{id}/alive`, the agent's liveliness token.
    pub fn alive(&self, robot: &RobotId) -> String {
        self.key(robot, Topic::Alive)
    }

    /// `{prefix}/robot/{id}/info`, the agent's `RobotInfo` queryable.
    pub fn info(&self, robot: &RobotId) -> String {
        self.key(robot, Topic::Info)
    }

    /// `{prefix}/robot/{id}/event`, where the agent puts `Event`.
    pub fn event(&self, robot: &RobotId) -> String {
        self.key(robot, Topic::Event)
    }

    /// `{prefix}/robot/{id}/estop`, where clients put `EstopRequest`.
    pub fn estop(&self, robot: &RobotId) -> String {
        self.key(robot, Topic::Estop)
    }

    /// `{prefix}/robot/{id}/gains`, where clients put `Gains`.
    pub fn gains(&self, robot: &RobotId) -> String {
        self.key(robot, Topic::Gains)
    }

    /// `{prefix}/robot/*/state`: every robot's state.
    pub fn all_state(&self) -> String {
        self.all(Topic::State)
    }

    /// `{prefix}/robot/*/alive`: every robot's liveliness token.
    pub fn all_alive(&self) -> String {
        self.all(Topic::Alive)
    }

    /// `{prefix}/robot/*/event`: every robot's events.
    pub fn all_event(&self) -> String {
        self.all(Topic::Event)
    }

    /// `{prefix}/robot/*/estop`: every robot's e-stop requests, whoever puts them.
    pub fn all_estop(&self) -> String {
        self.all(Topic::Estop)
    }

    /// Splits a concrete key `{prefix}/robot/{id}/{topic}` into its robot id and topic.
    pub fn parse(&self, key: &str) -> Result<(RobotId, Topic), KeyError> {
        let malformed = || KeyError::Malformed {
            key: key.to_owned(),
            prefix: self.prefix.clone(),
        };
        let rest = key
            .strip_prefix(self.prefix.as_str())
            .and_then(|rest| rest.strip_prefix("/robot/"))
            .ok_or_else(malformed)?;
        let (id, topic) = rest.split_once('/').ok_or_else(malformed)?;
        if topic.contains('/') {
            return Err(malformed());
        }
        let topic = topic.parse()?;
        Ok((RobotId::new(id)?, topic))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn length_is_checked_at_the_limit() {
        assert!(RobotId::new(&"a".repeat(ROBOT_ID_MAX_LEN)).is_ok());
        assert_eq!(
            RobotId::new(&"a".repeat(ROBOT_ID_MAX_LEN + 1)),
            Err(RobotIdError::TooLong { len: 65, max: 64 })
        );
    }

    #[test]
    fn non_ascii_is_refused_as_a_character_not_a_length() {
        assert_eq!(
            RobotId::new("é"),
            Err(RobotIdError::InvalidChar { ch: 'é', index: 0 })
        );
    }

    #[test]
    fn multi_chunk_prefix_builds_and_parses() -> Result<(), KeyError> {
        let keys = KeySpace::new("site-a/msmr")?;
        let robot = RobotId::new("r1")?;
        assert_eq!(keys.gains(&robot), "site-a/msmr/robot/r1/gains");
        assert_eq!(
            keys.parse("site-a/msmr/robot/r1/gains")?,
            (robot, Topic::Gains)
        );
        Ok(())
    }

    #[test]
    fn prefix_must_match_whole_chunks() {
        let keys = KeySpace::default();
        assert!(matches!(
            keys.parse("msmrx/robot/r1/state"),
            Err(KeyError::Malformed { .. })
        ));
        assert!(matches!(
            keys.parse("msmr/robot/r1/state/x"),
            Err(KeyError::Malformed { .. })
        ));
        assert!(matches!(
            keys.parse("msmr/robot/r1"),
            Err(KeyError::Malformed { .. })
        ));
    }
}
