//! The MCAP session layout (topics, encodings, schemas, metadata) and [`SessionWriter`].
//!
//! One file per session of one robot. Messages are JSON (`"json"` encoding) with the
//! [`crate::schema`] output as their `"jsonschema"` schema; chunks are zstd-compressed and the
//! summary and indexes are written by [`SessionWriter::finish`]. `log_time` is when the writer's
//! process received the message, `publish_time` the sender's stamp, both ns since the Unix epoch.
//!
//! Readers are independent of this crate: any MCAP library can read the file.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};

use crate::keys::RobotId;
use crate::message::{Message, ProtoError};
use crate::schema;
use crate::{DriveCommand, Event, RobotState};

/// Message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";
/// Schema encoding of every schema.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// Name of the metadata record describing the session.
pub const SESSION_METADATA_NAME: &str = "msmr.session";
/// Metadata key holding the robot id.
pub const METADATA_ROBOT: &str = "robot";
/// Metadata key holding the version of this crate (the workspace version) that wrote the file.
pub const METADATA_PROTO_VERSION: &str = "proto_version";
/// Target uncompressed chunk size, bytes (256 KiB: about 8 s of 50 Hz state). Smaller chunks
/// lose less when a recording is cut off; larger ones compress a little better.
pub const CHUNK_SIZE_BYTES: u64 = 256 * 1024;

/// `/robot/{id}/state`: every `RobotState`, schema `msmr.RobotState`.
pub fn state_topic(robot: &RobotId) -> String {
    format!("/robot/{robot}/state")
}

/// `/robot/{id}/cmd`: every command relayed, schema `msmr.DriveCommand`.
pub fn cmd_topic(robot: &RobotId) -> String {
    format!("/robot/{robot}/cmd")
}

/// `/robot/{id}/event`: events and lease changes, schema `msmr.Event`.
pub fn event_topic(robot: &RobotId) -> String {
    format!("/robot/{robot}/event")
}

/// Why a session could not be written.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The MCAP writer or the underlying I/O failed.
    #[error("MCAP write failed: {0}")]
    Mcap(#[from] mcap::McapError),
    /// The message breaks the contract or could not be serialised; nothing was written.
    #[error("message not written: {0}")]
    Message(#[from] ProtoError),
    /// The message belongs to another robot than the session's; nothing was written.
    #[error("message of robot {found} in the session of robot {expected}")]
    WrongRobot {
        /// The session's robot.
        expected: RobotId,
        /// The message's robot.
        found: RobotId,
    },
    /// [`SessionWriter::write_raw`] was given a channel this writer did not add.
    #[error("unknown channel {0:?}")]
    UnknownChannel(ChannelId),
}

/// A channel of a session file, as returned by [`SessionWriter::add_channel`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ChannelId(u16);

/// Writes one robot's session to an MCAP file.
///
/// The state, cmd and event channels and their schemas are written at construction, so every
/// session file has them even if a topic stays silent. Call [`Self::finish`]: dropping the
/// writer also finishes the file but loses any error.
pub struct SessionWriter<W: Write + Seek> {
    mcap: Writer<W>,
    robot: RobotId,
    state: ChannelId,
    cmd: ChannelId,
    event: ChannelId,
    /// Next MCAP sequence number of every channel the recorder numbers itself.
    sequences: BTreeMap<ChannelId, u32>,
    /// Reused for every message so that writing does not allocate once it has grown.
    buf: Vec<u8>,
}

impl<W: Write + Seek> SessionWriter<W> {
    /// Starts a session of `robot` on `writer`: header, the `msmr.session` metadata record
    /// (`metadata` plus `robot` and `proto_version`, which take precedence), and the three
    /// channels with their schemas.
    pub fn new(
        writer: W,
        robot: &RobotId,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Self, LogError> {
        let options = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .chunk_size(Some(CHUNK_SIZE_BYTES))
            .library(format!(
                "msmr-proto/{}; {}",
                env!("CARGO_PKG_VERSION"),
                mcap::LIBRARY_IDENTIFIER
            ))
            // The writer runs on its own thread already; zstd worker threads would only compete
            // with the control loop on a small robot computer.
            .compression_threads(0);
        let mut mcap = options.create(writer)?;

        let mut entries = metadata.clone();
        entries.insert(METADATA_ROBOT.to_owned(), robot.to_string());
        entries.insert(
            METADATA_PROTO_VERSION.to_owned(),
            env!("CARGO_PKG_VERSION").to_owned(),
        );
        mcap.write_metadata(&Metadata {
            name: SESSION_METADATA_NAME.to_owned(),
            metadata: entries,
        })?;

        let mut session = Self {
            mcap,
            robot: robot.clone(),
            state: ChannelId(0),
            cmd: ChannelId(0),
            event: ChannelId(0),
            sequences: BTreeMap::new(),
            buf: Vec::with_capacity(4096),
        };
        session.state = session.add_message_channel::<RobotState>(&state_topic(robot))?;
        session.cmd = session.add_message_channel::<DriveCommand>(&cmd_topic(robot))?;
        session.event = session.add_message_channel::<Event>(&event_topic(robot))?;
        Ok(session)
    }

    /// The session's robot.
    pub fn robot(&self) -> &RobotId {
        &self.robot
    }

    /// The `/robot/{id}/state` channel.
    pub fn state_channel(&self) -> ChannelId {
        self.state
    }

    /// The `/robot/{id}/cmd` channel.
    pub fn cmd_channel(&self) -> ChannelId {
        self.cmd
    }

    /// The `/robot/{id}/event` channel.
    pub fn event_channel(&self) -> ChannelId {
        self.event
    }

    /// Adds a further JSON channel on `topic` whose schema is the JSON Schema `schema` named
    /// `schema_name` (for example Foxglove's `foxglove.FrameTransforms`). Adding the same
    /// channel twice returns the same id.
    pub fn add_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: &[u8],
    ) -> Result<ChannelId, LogError> {
        let schema_id = self.mcap.add_schema(schema_name, SCHEMA_ENCODING, schema)?;
        let channel = ChannelId(self.mcap.add_channel(
            schema_id,
            topic,
            MESSAGE_ENCODING,
            &BTreeMap::new(),
        )?);
        self.sequences.entry(channel).or_insert(0);
        Ok(channel)
    }

    /// Writes a `RobotState` (validated first) on the state channel. Its MCAP sequence is the
    /// state's own `seq` (low 32 bits), so gaps in the file show states lost on the way.
    pub fn write_state(
        &mut self,
        state: &RobotState,
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), LogError> {
        self.check_robot(&state.robot)?;
        state.to_json_into(&mut self.buf)?;
        // Truncation is intended: MCAP sequences are 32-bit and only used to spot gaps.
        let sequence = state.seq as u32;
        self.write_buf(self.state, sequence, log_time_ns, publish_time_ns)
    }

    /// Writes a `DriveCommand` (validated first) on the cmd channel.
    pub fn write_cmd(
        &mut self,
        cmd: &DriveCommand,
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), LogError> {
        cmd.to_json_into(&mut self.buf)?;
        let sequence = self.next_sequence(self.cmd)?;
        self.write_buf(self.cmd, sequence, log_time_ns, publish_time_ns)
    }

    /// Writes an `Event` (validated first) on the event channel.
    pub fn write_event(
        &mut self,
        event: &Event,
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), LogError> {
        self.check_robot(&event.robot)?;
        event.to_json_into(&mut self.buf)?;
        let sequence = self.next_sequence(self.event)?;
        self.write_buf(self.event, sequence, log_time_ns, publish_time_ns)
    }

    /// Writes JSON bytes as they are on `channel` (no parsing, no validation: the caller
    /// vouches that they match the channel's schema), e.g. a payload relayed verbatim.
    pub fn write_raw(
        &mut self,
        channel: ChannelId,
        json: &[u8],
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), LogError> {
        let sequence = self.next_sequence(channel)?;
        let header = MessageHeader {
            channel_id: channel.0,
            sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        Ok(self.mcap.write_to_known_channel(&header, json)?)
    }

    /// Closes the current chunk and flushes the underlying writer, so that a reader of the
    /// unfinished file sees every message written so far.
    pub fn flush(&mut self) -> Result<(), LogError> {
        Ok(self.mcap.flush()?)
    }

    /// Writes the last chunk, the summary and the indexes, and returns the underlying writer
    /// (for example to `sync_all` a file).
    pub fn finish(mut self) -> Result<W, LogError> {
        self.mcap.finish()?;
        Ok(self.mcap.into_inner())
    }

    fn add_message_channel<T: Message>(&mut self, topic: &str) -> Result<ChannelId, LogError> {
        let schema = serde_json::to_vec(&schema::json_schema::<T>()).map_err(ProtoError::Json)?;
        self.add_channel(topic, T::SCHEMA_NAME, &schema)
    }

    fn check_robot(&self, robot: &RobotId) -> Result<(), LogError> {
        if *robot == self.robot {
            Ok(())
        } else {
            Err(LogError::WrongRobot {
                expected: self.robot.clone(),
                found: robot.clone(),
            })
        }
    }

    fn next_sequence(&mut self, channel: ChannelId) -> Result<u32, LogError> {
        let next = self
            .sequences
            .get_mut(&channel)
            .ok_or(LogError::UnknownChannel(channel))?;
        let sequence = *next;
        *next = next.wrapping_add(1);
        Ok(sequence)
    }

    fn write_buf(
        &mut self,
        channel: ChannelId,
        sequence: u32,
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), LogError> {
        let header = MessageHeader {
            channel_id: channel.0,
            sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        Ok(self.mcap.write_to_known_channel(&header, &self.buf)?)
    }
}
