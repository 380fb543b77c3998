//! MSMR's shared formats: every message, key expression, JSON Schema and the MCAP session
//! layout of `docs/interface.md`, defined once for the robot agent, the server and the
//! log tools. No I/O except writing session files.
//!
//! Map:
//! - [`keys`]: robot ids ([`RobotId`]) and the Zenoh key space ([`keys::KeySpace`]):
//!   `{prefix}/robot/{id}/{state,cmd,alive,info,event,estop,gains}`, built and parsed.
//! - [`message`]: the [`Message`] trait, bounded decoding ([`parse_json`],
//!   [`MAX_PAYLOAD_BYTES`]) and the one error type [`ProtoError`].
//! - [`command`]: what clients send: [`DriveCommand`], [`EstopRequest`], [`Gains`].
//! - [`state`]: what the robot reports: [`RobotState`] and its modules and joints.
//! - [`info`]: what the robot says about itself: [`RobotInfo`].
//! - [`event`]: what happens: [`Event`], [`EventKind`].
//! - [`schema`]: JSON Schemas of every message and their MCAP names (`msmr.RobotState`, ...).
//! - [`log`]: the MCAP session layout, [`log::SessionWriter`] and [`log::read_session_file`].
//! - [`foxglove`]: Foxglove's well-known messages, derived from each state for the session log.
//!
//! Units are SI (m, s, rad, rad/s); timestamps are `u64` ns since the Unix epoch.
//!
//! ```
//! use proto::{DriveCommand, Message, ProtoError, Source};
//!
//! let cmd = DriveCommand::from_json(br#"{"v": 0.08, "omega": 0.16, "source": "teleop"}"#)?;
//! assert_eq!(cmd.source, Source::Teleop);
//! assert!(matches!(
//!     DriveCommand::from_json(br#"{"v": "fast", "omega": 0.0}"#),
//!     Err(ProtoError::Json(_))
//! ));
//! # Ok::<(), ProtoError>(())
//! ```

pub mod clock;
pub mod command;
pub mod event;
pub mod foxglove;
pub mod info;
pub mod keys;
pub mod log;
pub mod logging;
pub mod message;
pub mod path;
pub mod schema;
pub mod state;
pub mod track;

pub use command::{CmdRequest, DriveCommand, EstopRequest, Gains, PreviewRequest, Source};
pub use event::{Event, EventKind, EventPose, MarkRequest, MissionStart};
pub use info::{Geometry, Limits, RobotInfo};
pub use keys::{RobotId, RobotIdError};
pub use message::{MAX_PAYLOAD_BYTES, Message, ProtoError, parse_json};
pub use state::{
    CmdInForce, JointState, LastCmd, Mode, ModuleState, PidTerms, RobotState, WheelSpeeds,
};
