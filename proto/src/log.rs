//! The MCAP session layout (topics, encodings, schemas, metadata) and [`SessionWriter`].
//!
//! One file per session of one robot. Messages are JSON (`"json"` encoding) with the
//! [`crate::schema`] output as their `"jsonschema"` schema; chunks are zstd-compressed and the
//! summary and indexes are written by [`SessionWriter::finish`]. `log_time` is when the writer's
//! process received the message, `publish_time` the sender's stamp, both ns since the Unix epoch.
//!
//! With [`SessionWriter::enable_foxglove`], each state also goes out as Foxglove's
//! `foxglove.FrameTransforms` on `/robot/{id}/tf` and, about once a second, as a
//! `foxglove.SceneUpdate` on `/robot/{id}/scene` (see [`crate::foxglove`]).
//!
//! Readers are independent of this crate: any MCAP library can read the file.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;
use std::sync::Arc;

use mcap::records::{MessageHeader, Metadata, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, SummaryReadEvent, SummaryReader};
use mcap::{Compression, WriteOptions, Writer};

use crate::foxglove::{self, ModuleShape, SceneBuilder};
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
/// Name of the metadata record a recorder writes just before finishing a session: how and when
/// it ended.
pub const SESSION_END_METADATA_NAME: &str = "msmr.session_end";
/// Metadata key holding the robot id.
pub const METADATA_ROBOT: &str = "robot";
/// Metadata key holding the version of this crate (the workspace version) that wrote the file.
pub const METADATA_PROTO_VERSION: &str = "proto_version";
/// Metadata key (of `msmr.session`) holding a recorder's session id.
pub const METADATA_SESSION_ID: &str = "session_id";
/// Metadata key (of `msmr.session`) holding when a recorder opened the session, ns since the
/// Unix epoch.
pub const METADATA_START_NS: &str = "start_ns";
/// Metadata key (of `msmr.session`) holding the name of the mission the session belongs to, if
/// an operator started one (`POST /api/robots/{id}/mission`).
pub const METADATA_MISSION: &str = "mission";
/// Metadata key (of `msmr.session`) holding the file's place in its chain (`1` for the first):
/// a session split by size or duration, or cut by the robot going offline during a mission,
/// goes on in a new file with the next number.
pub const METADATA_PART: &str = "part";
/// Metadata key (of `msmr.session`) holding the session id of the file this one continues
/// (absent for the first of a chain).
pub const METADATA_PREVIOUS: &str = "previous";
/// Metadata key (of `msmr.session_end`) holding when the session ended, ns since the Unix epoch.
pub const METADATA_END_NS: &str = "end_ns";
/// Metadata key (of `msmr.session_end`) holding why it ended, e.g. `offline` or `shutdown`.
pub const METADATA_END_REASON: &str = "reason";
/// Target uncompressed chunk size, bytes (256 KiB: about 8 s of 50 Hz state). Smaller chunks
/// lose less when a recording is cut off; larger ones compress a little better.
pub const CHUNK_SIZE_BYTES: u64 = 256 * 1024;

/// Largest record a session file is read with, bytes, compressed or not: a damaged length
/// field (a torn write, a bad disk) must give a read error, not an allocation of its size
/// that aborts the server. Our chunks are [`CHUNK_SIZE_BYTES`] and one message more.
pub const RECORD_LIMIT_BYTES: usize = 64 << 20;
/// zstd level of the chunks. Level 1's hash tables are 48 KiB, level 3's (zstd's default)
/// 768 KiB, which a server keeps touched for every robot it records: 1.17 MiB per robot online
/// at level 3, 0.45 MiB at level 1. On states the files come out no larger (117 B per
/// 2-module state against 118), and the writer is faster (`docs/benchmarks.md`).
pub const ZSTD_LEVEL: u32 = 1;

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

/// `/robot/{id}/tf`: every module's pose as a transform from `world`, schema
/// `foxglove.FrameTransforms`.
pub fn tf_topic(robot: &RobotId) -> String {
    format!("/robot/{robot}/tf")
}

/// `/robot/{id}/scene`: the modules drawn as boxes and the paths, schema `foxglove.SceneUpdate`.
pub fn scene_topic(robot: &RobotId) -> String {
    format!("/robot/{robot}/scene")
}

/// `/robot/{id}/log`: every event again as a `foxglove.Log` line, for Foxglove's Log panel.
pub fn log_topic(robot: &RobotId) -> String {
    format!("/robot/{robot}/log")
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
    /// A Foxglove message could not be serialised; nothing was written for it.
    #[error("foxglove message not written: {0}")]
    Foxglove(serde_json::Error),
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
    /// Messages written so far, on every channel.
    messages: u64,
    /// The Foxglove channels and what derives their messages, once enabled.
    foxglove: Option<FoxgloveChannels>,
}

/// The Foxglove channels of a session and the builder that feeds them.
struct FoxgloveChannels {
    tf: ChannelId,
    scene: ChannelId,
    log: ChannelId,
    builder: SceneBuilder,
    /// The Foxglove messages' own buffer: a state's JSON may still be in `buf`.
    buf: Vec<u8>,
}

/// The metadata record Foxglove reads a file's device from.
pub const FOXGLOVE_METADATA_NAME: &str = "foxglove";
/// Its key for the device's name (the robot id).
pub const FOXGLOVE_DEVICE_NAME: &str = "deviceName";

impl<W: Write + Seek> SessionWriter<W> {
    /// Starts a session of `robot` on `writer`: header, the `msmr.session` metadata record
    /// (`metadata` plus `robot` and `proto_version`, which take precedence), a `foxglove`
    /// record naming the device (`deviceName`: the robot id), and the three channels with their
    /// schemas.
    pub fn new(
        writer: W,
        robot: &RobotId,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Self, LogError> {
        let options = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_level(ZSTD_LEVEL)
            .chunk_size(Some(CHUNK_SIZE_BYTES))
            .library(format!(
                "msmr-proto/{}; {}",
                env!("CARGO_PKG_VERSION"),
                mcap::LIBRARY_IDENTIFIER
            ))
            // The writer runs on its own thread already; zstd worker threads would only compete
            // with the control loop on a small robot computer.
            .compression_threads(0)
            // Each chunk compressed when it closes: no per-record calls into zstd, and no
            // compression context (a megabyte allocated) kept for each open session.
            .compress_whole_chunks(true);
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
        // Foxglove names the device from this record, with no configuration.
        mcap.write_metadata(&Metadata {
            name: FOXGLOVE_METADATA_NAME.to_owned(),
            metadata: BTreeMap::from([(FOXGLOVE_DEVICE_NAME.to_owned(), robot.to_string())]),
        })?;

        let mut session = Self {
            mcap,
            robot: robot.clone(),
            state: ChannelId(0),
            cmd: ChannelId(0),
            event: ChannelId(0),
            sequences: BTreeMap::new(),
            buf: Vec::with_capacity(4096),
            messages: 0,
            foxglove: None,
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

    /// Messages written so far, on every channel (Foxglove ones included).
    pub fn message_count(&self) -> u64 {
        self.messages
    }

    /// Adds the Foxglove channels (`/robot/{id}/tf`, `/robot/{id}/scene`, `/robot/{id}/log`);
    /// from now on every state written also becomes a `foxglove.FrameTransforms` and, once per
    /// [`foxglove::SCENE_PERIOD_NS`] of log time, a `foxglove.SceneUpdate` drawing each module
    /// as `shape`; every event also becomes a `foxglove.Log` line. Calling it again changes
    /// nothing.
    pub fn enable_foxglove(&mut self, shape: ModuleShape) -> Result<(), LogError> {
        if self.foxglove.is_some() {
            return Ok(());
        }
        let tf = self.add_channel(
            &tf_topic(&self.robot),
            foxglove::FRAME_TRANSFORMS,
            foxglove::frame_transforms_schema(),
        )?;
        let scene = self.add_channel(
            &scene_topic(&self.robot),
            foxglove::SCENE_UPDATE,
            foxglove::scene_update_schema(),
        )?;
        let log = self.add_channel(
            &log_topic(&self.robot),
            foxglove::LOG,
            foxglove::log_schema(),
        )?;
        self.foxglove = Some(FoxgloveChannels {
            tf,
            scene,
            log,
            builder: SceneBuilder::new(self.robot.clone(), shape),
            buf: Vec::with_capacity(4096),
        });
        Ok(())
    }

    /// Writes a metadata record (e.g. [`SESSION_END_METADATA_NAME`]).
    pub fn write_metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), LogError> {
        Ok(self.mcap.write_metadata(&Metadata {
            name: name.to_owned(),
            metadata: entries,
        })?)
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
        self.write_buf(self.state, sequence, log_time_ns, publish_time_ns)?;
        self.write_foxglove(state, log_time_ns)
    }

    /// Writes a `RobotState` as the JSON it arrived in (`json`, which the caller decoded and
    /// validated into `state`), so that the file holds each state exactly as received, fields
    /// this version does not know included. Sequence and Foxglove messages as
    /// [`Self::write_state`].
    pub fn write_state_json(
        &mut self,
        state: &RobotState,
        json: &[u8],
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), LogError> {
        self.check_robot(&state.robot)?;
        let header = MessageHeader {
            channel_id: self.state.0,
            // Truncation is intended, as in `write_state`.
            sequence: state.seq as u32,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        self.mcap.write_to_known_channel(&header, json)?;
        self.messages += 1;
        self.write_foxglove(state, log_time_ns)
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
        self.write_buf(self.event, sequence, log_time_ns, publish_time_ns)?;
        let Some(mut fox) = self.foxglove.take() else {
            return Ok(());
        };
        fox.buf.clear();
        let written = serde_json::to_writer(&mut fox.buf, &foxglove::Log::of_event(event))
            .map_err(LogError::Foxglove)
            .and_then(|()| self.write_raw(fox.log, &fox.buf, log_time_ns, publish_time_ns));
        self.foxglove = Some(fox);
        written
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
        self.mcap.write_to_known_channel(&header, json)?;
        self.messages += 1;
        Ok(())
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

    /// The Foxglove messages derived from `state`, if enabled.
    fn write_foxglove(&mut self, state: &RobotState, log_time_ns: u64) -> Result<(), LogError> {
        // Taken out for the call so that the builder and the MCAP writer can both be borrowed.
        let Some(mut fox) = self.foxglove.take() else {
            return Ok(());
        };
        let written = self.write_foxglove_with(&mut fox, state, log_time_ns);
        self.foxglove = Some(fox);
        written
    }

    /// Their publish time is the state's stamp, like their own `timestamp`s.
    fn write_foxglove_with(
        &mut self,
        fox: &mut FoxgloveChannels,
        state: &RobotState,
        log_time_ns: u64,
    ) -> Result<(), LogError> {
        fox.buf.clear();
        serde_json::to_writer(&mut fox.buf, &fox.builder.frame_transforms(state))
            .map_err(LogError::Foxglove)?;
        self.write_raw(fox.tf, &fox.buf, log_time_ns, state.stamp_ns)?;
        if let Some(scene) = fox.builder.observe(state, log_time_ns) {
            fox.buf.clear();
            serde_json::to_writer(&mut fox.buf, &scene).map_err(LogError::Foxglove)?;
            self.write_raw(fox.scene, &fox.buf, log_time_ns, state.stamp_ns)?;
        }
        Ok(())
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
        self.mcap.write_to_known_channel(&header, &self.buf)?;
        self.messages += 1;
        Ok(())
    }
}

/// What [`read_session_file`] found in a session file.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct SessionFileInfo {
    /// Whether the file has its summary (it was finished); if not, everything else comes from
    /// reading the file through up to its first damaged or missing record.
    pub finished: bool,
    /// Messages on every channel.
    pub messages: u64,
    /// Log time of the earliest and the latest message, ns, or `None` without messages.
    pub log_time_range_ns: Option<(u64, u64)>,
    /// The entries of the `msmr.session` record (empty without one).
    pub session: BTreeMap<String, String>,
    /// The entries of the `msmr.session_end` record, if the recorder wrote one.
    pub session_end: Option<BTreeMap<String, String>>,
}

/// Why a session file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be opened or read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not an MCAP file, or one damaged before its first message.
    #[error("{path} is not a readable MCAP file: {source}")]
    Mcap {
        /// The file.
        path: String,
        /// Why.
        source: mcap::McapError,
    },
}

/// Reads what a session index needs from an MCAP file without loading it: for a finished file
/// only its summary and its metadata records; an unfinished one (a recorder that crashed) is
/// read through, counting messages up to where it breaks off.
pub fn read_session_file(path: &Path) -> Result<SessionFileInfo, ReadError> {
    let shown = || path.display().to_string();
    let io = |source| ReadError::Io {
        path: shown(),
        source,
    };
    let mut file = File::open(path).map_err(io)?;
    if let Some(info) = read_finished(&mut file, path)? {
        return Ok(info);
    }
    file.seek(SeekFrom::Start(0)).map_err(io)?;
    read_through(&mut file).map_err(|source| ReadError::Mcap {
        path: shown(),
        source,
    })
}

/// What [`read_session_file`] says of a finished file, from its summary; `None`, without
/// reading it through, for a file that has none (still recording, or cut off).
pub fn read_finished_session_file(path: &Path) -> Result<Option<SessionFileInfo>, ReadError> {
    let mut file = File::open(path).map_err(|source| ReadError::Io {
        path: path.display().to_string(),
        source,
    })?;
    read_finished(&mut file, path)
}

fn read_finished(file: &mut File, path: &Path) -> Result<Option<SessionFileInfo>, ReadError> {
    let shown = || path.display().to_string();
    // A file without a footer (never finished) makes the summary reader fail.
    if let Ok(Some(summary)) = read_summary(file) {
        let mut info = SessionFileInfo {
            finished: true,
            ..SessionFileInfo::default()
        };
        if let Some(stats) = &summary.stats {
            info.messages = stats.message_count;
            info.log_time_range_ns = (stats.message_count > 0)
                .then_some((stats.message_start_time, stats.message_end_time));
        }
        for index in &summary.metadata_indexes {
            if index.name != SESSION_METADATA_NAME && index.name != SESSION_END_METADATA_NAME {
                continue;
            }
            let metadata =
                read_metadata_at(file, index.offset, index.length).map_err(|source| {
                    ReadError::Mcap {
                        path: shown(),
                        source,
                    }
                })?;
            info.keep_metadata(metadata);
        }
        return Ok(Some(info));
    }
    Ok(None)
}

impl SessionFileInfo {
    fn keep_metadata(&mut self, metadata: Metadata) {
        if metadata.name == SESSION_METADATA_NAME {
            self.session = metadata.metadata;
        } else if metadata.name == SESSION_END_METADATA_NAME {
            self.session_end = Some(metadata.metadata);
        }
    }

    fn count_message(&mut self, log_time_ns: u64) {
        self.messages += 1;
        self.log_time_range_ns = Some(match self.log_time_range_ns {
            None => (log_time_ns, log_time_ns),
            Some((first, last)) => (first.min(log_time_ns), last.max(log_time_ns)),
        });
    }
}

fn read_summary(file: &mut File) -> mcap::McapResult<Option<mcap::Summary>> {
    let size = file.seek(SeekFrom::End(0))?;
    let mut reader = SummaryReader::new_with_options(
        mcap::sans_io::SummaryReaderOptions::default()
            .with_file_size(size)
            .with_record_length_limit(RECORD_LIMIT_BYTES),
    );
    while let Some(event) = reader.next_event() {
        match event? {
            SummaryReadEvent::ReadRequest(n) => {
                let read = file.read(reader.insert(n))?;
                reader.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let at = file.seek(to)?;
                reader.notify_seeked(at);
            }
        }
    }
    Ok(reader.finish())
}

/// The metadata record at `offset`, `length` bytes long including its opcode and length prefix.
fn read_metadata_at(file: &mut File, offset: u64, length: u64) -> mcap::McapResult<Metadata> {
    /// Opcode (1 byte) and record length (8 bytes) before the body.
    const PREFIX_BYTES: u64 = 9;
    let body_len = length
        .checked_sub(PREFIX_BYTES)
        .and_then(|n| usize::try_from(n).ok())
        .ok_or(mcap::McapError::BadIndex)?;
    // A metadata record of a session is a few hundred bytes; anything huge is a broken index.
    if body_len > crate::MAX_PAYLOAD_BYTES {
        return Err(mcap::McapError::BadIndex);
    }
    file.seek(SeekFrom::Start(offset))?;
    let mut record = vec![0u8; body_len + PREFIX_BYTES as usize];
    file.read_exact(&mut record)?;
    match mcap::parse_record(record[0], &record[PREFIX_BYTES as usize..])? {
        Record::Metadata(metadata) => Ok(metadata),
        _ => Err(mcap::McapError::BadIndex),
    }
}

/// Counts messages and keeps the metadata of a file read from the start, stopping quietly at
/// the first record that is cut off or damaged (the tail of an interrupted recording).
fn read_through(file: &mut File) -> mcap::McapResult<SessionFileInfo> {
    let mut info = SessionFileInfo::default();
    visit_records(file, |record| match record {
        FileRecord::Message { log_time_ns, .. } => info.count_message(log_time_ns),
        FileRecord::Metadata(metadata) => info.keep_metadata(metadata),
    })?;
    Ok(info)
}

/// A record met by [`visit_records`].
#[derive(Debug)]
pub enum FileRecord<'a> {
    /// A message, with its channel's topic and schema name resolved.
    Message {
        /// The channel's topic, e.g. `/robot/sim-1/state`.
        topic: &'a str,
        /// The channel's schema name, e.g. `msmr.RobotState` (empty without a schema).
        schema_name: &'a str,
        /// When the writer received it, ns since the Unix epoch.
        log_time_ns: u64,
        /// The sender's stamp, ns since the Unix epoch.
        publish_time_ns: u64,
        /// The encoded message (JSON in a session file).
        data: &'a [u8],
    },
    /// A metadata record.
    Metadata(Metadata),
}

/// How far [`visit_records`] got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReadEnd {
    /// The file ended cleanly (after its footer, or at a record boundary of a recording).
    Complete,
    /// The file broke off inside a record, or a record was damaged; everything before it was
    /// visited.
    CutOff,
    /// The visitor needed no more ([`Visit::Done`]); the rest was not read.
    Stopped,
}

/// Reads a session file (or any MCAP stream) from the start, finished or not, calling `visit`
/// for each message and metadata record in file order, in constant memory (one chunk at a
/// time). Stops quietly at a cut-off or damaged record, or when `visit` answers
/// [`Visit::Done`] (a visitor that answers nothing reads on); a stream with no readable record
/// at all is an error.
pub fn visit_records<V: Into<Visit>>(
    input: &mut impl Read,
    mut visit: impl FnMut(FileRecord<'_>) -> V,
) -> mcap::McapResult<ReadEnd> {
    // End magic not expected: a recording's download ends at a record boundary without one,
    // and a finished file stops being read at its footer.
    let mut reader = LinearReader::new_with_options(
        mcap::sans_io::LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_record_length_limit(RECORD_LIMIT_BYTES),
    );
    let (mut schemas, mut channels) = (BTreeMap::new(), BTreeMap::new());
    read_events(&mut reader, input, &mut schemas, &mut channels, &mut visit)
}

/// The loop of [`visit_records`] and [`visit_records_from`]: feeds `reader` from `input` and
/// visits each message (named through `schemas` and `channels`, which it fills) and metadata
/// record.
fn read_events<V: Into<Visit>>(
    reader: &mut LinearReader,
    input: &mut impl Read,
    schemas: &mut BTreeMap<u16, String>,
    channels: &mut BTreeMap<u16, (String, u16)>,
    visit: &mut impl FnMut(FileRecord<'_>) -> V,
) -> mcap::McapResult<ReadEnd> {
    let mut records = 0u64;
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(event) => event,
            Err(e) if records == 0 => return Err(e),
            Err(_) => return Ok(ReadEnd::CutOff),
        };
        let (opcode, data) = match event {
            LinearReadEvent::ReadRequest(n) => {
                let read = input.read(reader.insert(n))?;
                reader.notify_read(read);
                continue;
            }
            LinearReadEvent::Record { data, opcode } => (opcode, data),
        };
        records += 1;
        let Ok(record) = mcap::parse_record(opcode, data) else {
            return Ok(ReadEnd::CutOff);
        };
        let visited = match record {
            Record::Schema { header, .. } => {
                schemas.insert(header.id, header.name);
                Visit::More
            }
            Record::Channel(channel) => {
                channels.insert(channel.id, (channel.topic, channel.schema_id));
                Visit::More
            }
            Record::Message { header, data } => {
                let (topic, schema_id) = channels
                    .get(&header.channel_id)
                    .map_or(("", 0), |(t, s)| (t.as_str(), *s));
                let schema_name = schemas.get(&schema_id).map_or("", String::as_str);
                visit(FileRecord::Message {
                    topic,
                    schema_name,
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    data: data.as_ref(),
                })
                .into()
            }
            Record::Metadata(metadata) => visit(FileRecord::Metadata(metadata)).into(),
            _ => Visit::More,
        };
        if visited == Visit::Done {
            return Ok(ReadEnd::Stopped);
        }
    }
    Ok(ReadEnd::Complete)
}

/// Where a read of a file still being recorded stopped, to go on from there later: the byte
/// after the last record read, and the schemas and channels met so far (later records name
/// them by id only). Points of one file share their schemas and channels while those are the
/// same, so many can be kept (a recording's read points, to read its track on from).
#[derive(Debug, Clone, Default)]
pub struct ReadPoint {
    offset: u64,
    schemas: Arc<BTreeMap<u16, String>>,
    channels: Arc<BTreeMap<u16, (String, u16)>>,
}

impl ReadPoint {
    /// Bytes read so far.
    pub fn offset(&self) -> u64 {
        self.offset
    }
}

/// [`visit_records`] from `point` on, up to byte `end`, which must be a record boundary (where
/// a recording's last flush left the file): what a file still being recorded added since the
/// last read, so that reading it again costs what it grew, not what it holds. On
/// [`ReadEnd::Complete`] the point moves to `end`; on a cut-off it stays, and the records
/// visited before the cut must not be counted twice (start again from a clean point); when the
/// visitor stopped it, it stays too.
pub fn visit_records_from<V: Into<Visit>>(
    input: &mut (impl Read + Seek),
    point: &mut ReadPoint,
    end: u64,
    mut visit: impl FnMut(FileRecord<'_>) -> V,
) -> mcap::McapResult<ReadEnd> {
    if end <= point.offset {
        return Ok(ReadEnd::Complete);
    }
    input.seek(SeekFrom::Start(point.offset))?;
    let mut input = input.take(end - point.offset);
    let mut reader = LinearReader::new_with_options(
        mcap::sans_io::LinearReaderOptions::default()
            .with_skip_start_magic(point.offset > 0)
            .with_skip_end_magic(true)
            .with_record_length_limit(RECORD_LIMIT_BYTES),
    );
    let mut schemas = (*point.schemas).clone();
    let mut channels = (*point.channels).clone();
    let read = read_events(
        &mut reader,
        &mut input,
        &mut schemas,
        &mut channels,
        &mut visit,
    )?;
    if read == ReadEnd::Complete {
        point.offset = end;
        if schemas != *point.schemas {
            point.schemas = Arc::new(schemas);
        }
        if channels != *point.channels {
            point.channels = Arc::new(channels);
        }
    }
    Ok(read)
}

/// Which messages [`visit_indexed`] reads: topics, a log-time window (both ends inclusive) and
/// an order; only the chunks that can hold them are read and decompressed.
#[derive(Debug, Clone, Default)]
pub struct IndexedQuery {
    /// Topics to read (all when empty).
    pub topics: Vec<String>,
    /// Earliest log time, ns.
    pub from_ns: Option<u64>,
    /// Latest log time, ns.
    pub to_ns: Option<u64>,
    /// Newest first instead of oldest first.
    pub newest_first: bool,
}

/// Whether a read ([`visit_records`], [`visit_indexed`]) should go on after a record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Visit {
    /// Read the next message.
    More,
    /// Stop reading (nothing more is needed).
    Done,
}

/// A visitor that answers nothing reads on.
impl From<()> for Visit {
    fn from((): ()) -> Self {
        Visit::More
    }
}

/// Reads the messages of a finished file that `query` asks for, through its summary and chunk
/// indexes: a window of an hour-long session reads only the chunks that overlap it, and a
/// "newest before" question only the last chunk that has the topic. `Ok(false)` if the file
/// has no summary (still recording, or cut off) or no chunk index (not chunked): read it
/// through with [`visit_records`].
pub fn visit_indexed(
    file: &mut File,
    query: &IndexedQuery,
    mut visit: impl FnMut(FileRecord<'_>) -> Visit,
) -> mcap::McapResult<bool> {
    use mcap::sans_io::indexed_reader::{
        IndexedReadEvent, IndexedReader, IndexedReaderOptions, ReadOrder,
    };
    let Some(summary) = read_summary(file)? else {
        return Ok(false);
    };
    // A summary without chunk indexes (an unchunked file of another tool) cannot locate
    // messages: read it through.
    if summary.chunk_indexes.is_empty() {
        return Ok(false);
    }
    let mut options = IndexedReaderOptions::new()
        .with_order(if query.newest_first {
            ReadOrder::ReverseLogTime
        } else {
            ReadOrder::LogTime
        })
        .with_record_length_limit(RECORD_LIMIT_BYTES);
    if !query.topics.is_empty() {
        options = options.include_topics(query.topics.iter().cloned());
    }
    if let Some(from) = query.from_ns {
        options = options.starting_at(from);
    }
    if let Some(to) = query.to_ns {
        options = options.ending_at(to);
    }
    let mut reader = IndexedReader::new_with_options(&summary, options)?;
    let mut chunk = Vec::new();
    while let Some(event) = reader.next_event() {
        match event? {
            IndexedReadEvent::ReadChunkRequest { offset, length } => {
                file.seek(SeekFrom::Start(offset))?;
                chunk.resize(length, 0);
                file.read_exact(&mut chunk)?;
                reader.insert_chunk_record_data(offset, &chunk)?;
            }
            IndexedReadEvent::Message { header, data } => {
                let channel = summary.channels.get(&header.channel_id);
                let topic = channel.map_or("", |c| c.topic.as_str());
                let schema_name = channel
                    .and_then(|c| c.schema.as_ref())
                    .map_or("", |s| s.name.as_str());
                let next = visit(FileRecord::Message {
                    topic,
                    schema_name,
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    data,
                });
                if next == Visit::Done {
                    break;
                }
            }
        }
    }
    Ok(true)
}

/// The metadata record a recovered file carries: when and from what it was recovered.
pub const RECOVERED_METADATA_NAME: &str = "msmr.recovered";

/// What [`recover`] kept of a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recovery {
    /// Messages copied (every complete one).
    pub messages: u64,
    /// Log time of the last of them, ns.
    pub last_log_time_ns: Option<u64>,
    /// Whether the input broke off in a damaged record.
    pub cut_off: bool,
    /// Whether the original had a session-end record already.
    pub had_end: bool,
}

/// Rewrites an unfinished MCAP file (a recording cut off by a crash: no summary, perhaps a
/// chunk half written) from `input` into a finished one on `output`. Give it the file's
/// [`complete_prefix`] only (a chunk cut off holds a placeholder length no reader should
/// trust). It copies every complete schema,
/// channel (with their ids), message and metadata record, compressed and chunked as a session
/// log, then `extra` as a [`RECOVERED_METADATA_NAME`] record (with the counts) and, if the
/// original had none, a [`SESSION_END_METADATA_NAME`] record (`reason`: `crash (recovered)`),
/// then the summary and indexes.
pub fn recover<W: Write + Seek>(
    input: &mut impl Read,
    output: W,
    extra: &BTreeMap<String, String>,
) -> Result<Recovery, LogError> {
    let options = WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .compression_level(ZSTD_LEVEL)
        .chunk_size(Some(CHUNK_SIZE_BYTES))
        .compression_threads(0)
        .compress_whole_chunks(true);
    let mut writer = options.create(output)?;
    let mut reader = LinearReader::new_with_options(
        mcap::sans_io::LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_record_length_limit(RECORD_LIMIT_BYTES),
    );
    let mut out = Recovery {
        messages: 0,
        last_log_time_ns: None,
        cut_off: false,
        had_end: false,
    };
    while let Some(event) = reader.next_event() {
        let Ok(event) = event else {
            out.cut_off = true;
            break;
        };
        let (opcode, data) = match event {
            LinearReadEvent::ReadRequest(n) => {
                let read = input
                    .read(reader.insert(n))
                    .map_err(mcap::McapError::from)?;
                reader.notify_read(read);
                continue;
            }
            LinearReadEvent::Record { opcode, data } => (opcode, data),
        };
        let Ok(record) = mcap::parse_record(opcode, data) else {
            out.cut_off = true;
            break;
        };
        match record {
            Record::Schema { header, data } => {
                writer.add_schema_with_id(header.id, &header.name, &header.encoding, &data)?;
            }
            Record::Channel(c) => {
                writer.add_channel_with_id(
                    c.id,
                    c.schema_id,
                    &c.topic,
                    &c.message_encoding,
                    &c.metadata,
                )?;
            }
            Record::Message { header, data } => {
                writer.write_to_known_channel(&header, &data)?;
                out.messages += 1;
                out.last_log_time_ns = Some(header.log_time);
            }
            Record::Metadata(m) => {
                out.had_end |= m.name == SESSION_END_METADATA_NAME;
                writer.write_metadata(&m)?;
            }
            _ => {}
        }
    }
    let mut note = extra.clone();
    note.insert("messages".to_owned(), out.messages.to_string());
    note.insert("cut_off".to_owned(), out.cut_off.to_string());
    writer.write_metadata(&Metadata {
        name: RECOVERED_METADATA_NAME.to_owned(),
        metadata: note,
    })?;
    if !out.had_end {
        let mut end = BTreeMap::from([(
            METADATA_END_REASON.to_owned(),
            "crash (recovered)".to_owned(),
        )]);
        if let Some(t) = out.last_log_time_ns {
            end.insert(METADATA_END_NS.to_owned(), t.to_string());
        }
        writer.write_metadata(&Metadata {
            name: SESSION_END_METADATA_NAME.to_owned(),
            metadata: end,
        })?;
    }
    writer.finish()?;
    Ok(out)
}

/// The length of the longest prefix of an MCAP file that ends at a top-level record boundary
/// (and the end magic, after a footer): what a reader can take of a file cut off by a crash,
/// whose last chunk was being written and whose length field still holds its placeholder
/// (`0xFFFF...`). A file that is not MCAP at all gives 0.
pub fn complete_prefix(input: &mut (impl Read + Seek)) -> std::io::Result<u64> {
    const HEADER: u64 = 9; // opcode (1) and length (8)
    const FOOTER_OPCODE: u8 = 0x02;
    let len = input.seek(SeekFrom::End(0))?;
    input.seek(SeekFrom::Start(0))?;
    let mut magic = [0u8; 8];
    if len < 8 || input.read_exact(&mut magic).is_err() || magic[..] != *mcap::MAGIC {
        return Ok(0);
    }
    let mut end = 8u64;
    loop {
        let mut head = [0u8; HEADER as usize];
        if end + HEADER > len {
            return Ok(end);
        }
        input.seek(SeekFrom::Start(end))?;
        input.read_exact(&mut head)?;
        let body = u64::from_le_bytes([
            head[1], head[2], head[3], head[4], head[5], head[6], head[7], head[8],
        ]);
        let Some(next) = end.checked_add(HEADER).and_then(|n| n.checked_add(body)) else {
            return Ok(end);
        };
        if next > len {
            return Ok(end);
        }
        end = next;
        if head[0] == FOOTER_OPCODE {
            // The end magic follows the footer in a finished file.
            return Ok((end + 8).min(len));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_crashed_recording_is_recovered_into_a_finished_file_with_every_complete_message() {
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("cut.mcap");
        let robot = RobotId::new("r").expect("id");
        let mut writer = SessionWriter::new(
            std::io::BufWriter::new(File::create(&path).expect("file")),
            &robot,
            &BTreeMap::new(),
        )
        .expect("writer");
        for seq in 1..=40 {
            writer
                .write_state(&state(&robot, seq), 1_000 + seq, 1_000 + seq)
                .expect("state");
        }
        writer.flush().expect("flush");
        drop(writer);
        // What a crash leaves: the flushed records, then a chunk with its placeholder length.
        let mut bytes = std::fs::read(&path).expect("read");
        bytes.push(0x06);
        bytes.extend_from_slice(&u64::MAX.to_le_bytes());
        bytes.extend_from_slice(&[7; 64]);
        let mut out = std::io::Cursor::new(Vec::new());
        let extra = BTreeMap::from([("from".to_owned(), "cut.mcap".to_owned())]);
        let prefix = complete_prefix(&mut std::io::Cursor::new(&bytes)).expect("prefix");
        assert!(prefix < bytes.len() as u64);
        let mut input = std::io::Cursor::new(&bytes).take(prefix);
        let recovery = recover(&mut input, &mut out, &extra).expect("recovered");
        assert!(!recovery.had_end);
        let fixed = dir.path().join("fixed.mcap");
        std::fs::write(&fixed, out.into_inner()).expect("write");
        let info = read_session_file(&fixed).expect("readable");
        assert!(info.finished, "a summary and indexes: {info:?}");
        assert_eq!(info.messages, recovery.messages);
        assert!(recovery.messages >= 40, "{}", recovery.messages);
        assert_eq!(
            info.session.get(METADATA_ROBOT).map(String::as_str),
            Some("r")
        );
        let end = info.session_end.expect("an end record");
        assert_eq!(
            end.get(METADATA_END_REASON).map(String::as_str),
            Some("crash (recovered)")
        );
    }

    #[test]
    fn a_file_cut_inside_a_record_is_taken_up_to_the_record_before() {
        let mut bytes = Vec::new();
        {
            let mut writer = mcap::Writer::new(std::io::Cursor::new(&mut bytes)).expect("writer");
            writer.finish().expect("finish");
        }
        let whole = bytes.len() as u64;
        let prefix = |b: &[u8]| complete_prefix(&mut std::io::Cursor::new(b)).expect("read");
        assert_eq!(prefix(&bytes), whole, "a finished file is whole");
        // What a crash leaves: records, then a chunk header with its placeholder length.
        // The header record: magic, opcode, length, body.
        let header_len = u64::from_le_bytes(bytes[9..17].try_into().expect("8 bytes"));
        let header_end = usize::try_from(8 + 9 + header_len).expect("small");
        let cut = prefix(&bytes[..header_end + 5]);
        assert_eq!(cut, header_end as u64, "a record cut short is left out");
        let mut crashed = bytes[..header_end].to_vec();
        crashed.push(0x06);
        crashed.extend_from_slice(&u64::MAX.to_le_bytes());
        crashed.extend_from_slice(&[1, 2, 3]);
        assert_eq!(prefix(&crashed), cut);
        assert!(cut > 8, "the header record is complete");
        assert_eq!(prefix(b"not an mcap file"), 0);
    }
    use crate::state::ModuleState;
    use crate::{CmdInForce, Mode};
    use std::io::BufWriter;

    type TestResult = Result<(), Box<dyn std::error::Error>>;

    fn state(robot: &RobotId, seq: u64) -> RobotState {
        let x = seq as f64 * 0.002;
        RobotState {
            robot: robot.clone(),
            seq,
            stamp_ns: 1_000 + seq * 20_000_000,
            mode: Mode::Teleop,
            modules: vec![
                ModuleState {
                    x,
                    ..ModuleState::default()
                },
                ModuleState {
                    x: x - 0.258,
                    ..ModuleState::default()
                },
            ],
            joints: vec![crate::JointState::default()],
            cmd: CmdInForce { v: 0.1, omega: 0.0 },
            last_cmd: None,
            estop_input: false,
        }
    }

    /// Writes `n` states 20 ms apart with Foxglove channels on, flushed but not finished.
    fn recording(
        file: &tempfile::NamedTempFile,
        n: u64,
    ) -> Result<SessionWriter<BufWriter<File>>, Box<dyn std::error::Error>> {
        let robot = RobotId::new("r1")?;
        let metadata = BTreeMap::from([(METADATA_SESSION_ID.to_owned(), "r1-x".to_owned())]);
        let mut writer = SessionWriter::new(BufWriter::new(file.reopen()?), &robot, &metadata)?;
        writer.enable_foxglove(ModuleShape::default())?;
        writer.enable_foxglove(ModuleShape::default())?;
        for seq in 0..n {
            let s = state(&robot, seq);
            let json = s.to_json()?;
            writer.write_state_json(&s, &json, s.stamp_ns + 5, s.stamp_ns)?;
        }
        writer.flush()?;
        Ok(writer)
    }

    #[test]
    fn each_state_adds_a_transform_and_a_scene_comes_each_second() -> TestResult {
        let file = tempfile::NamedTempFile::new()?;
        // 101 states over 2 s of log time: scenes at 0 s, 1 s and 2 s.
        let writer = recording(&file, 101)?;
        assert_eq!(writer.message_count(), 101 + 101 + 3);
        writer.finish()?;
        let bytes = std::fs::read(file.path())?;
        let mut counts = BTreeMap::<String, u64>::new();
        for message in mcap::MessageStream::new(&bytes)? {
            let message = message?;
            *counts.entry(message.channel.topic.clone()).or_default() += 1;
            let schema = message.channel.schema.as_ref().ok_or("no schema")?;
            if message.channel.topic == "/robot/r1/tf" {
                assert_eq!(schema.name, "foxglove.FrameTransforms");
                let tf: serde_json::Value = serde_json::from_slice(&message.data)?;
                assert_eq!(tf["transforms"].as_array().map(Vec::len), Some(2));
            }
            if message.channel.topic == "/robot/r1/scene" {
                assert_eq!(schema.name, "foxglove.SceneUpdate");
            }
        }
        assert_eq!(counts.get("/robot/r1/state"), Some(&101));
        assert_eq!(counts.get("/robot/r1/tf"), Some(&101));
        assert_eq!(counts.get("/robot/r1/scene"), Some(&3));
        Ok(())
    }

    #[test]
    fn each_chunk_is_compressed_whole_into_one_frame_that_states_its_size() -> TestResult {
        // The vendored `mcap` crate's whole-chunk compression (vendor/README.md), with the zstd
        // this workspace ships: no compression context kept per open session.
        let file = tempfile::NamedTempFile::new()?;
        let mut writer = recording(&file, 60)?;
        for seq in 60..120 {
            let s = state(&RobotId::new("r1")?, seq);
            writer.write_state(&s, s.stamp_ns, s.stamp_ns)?;
            if seq % 20 == 0 {
                writer.flush()?;
            }
        }
        writer.finish()?;
        let bytes = std::fs::read(file.path())?;
        let summary = mcap::Summary::read(&bytes)?.ok_or("no summary")?;
        assert!(
            summary.chunk_indexes.len() >= 4,
            "{}",
            summary.chunk_indexes.len()
        );
        for index in &summary.chunk_indexes {
            assert_eq!(index.compression, "zstd");
            let start = usize::try_from(index.compressed_data_offset()?)?;
            let data = &bytes[start..start + usize::try_from(index.compressed_size)?];
            assert_eq!(
                zstd::zstd_safe::find_frame_compressed_size(data),
                Ok(data.len())
            );
            assert_eq!(
                zstd::zstd_safe::get_frame_content_size(data).map_err(|e| format!("{e:?}"))?,
                Some(index.uncompressed_size)
            );
            let records = zstd::bulk::decompress(data, usize::try_from(index.uncompressed_size)?)?;
            assert_eq!(records.len() as u64, index.uncompressed_size);
        }
        let messages = mcap::MessageStream::new_with_options(
            &bytes,
            mcap::read::Options::ValidateChunkCrcs.into(),
        )?
        .filter(|m| {
            m.as_ref()
                .map_or(true, |m| m.channel.topic == "/robot/r1/state")
        })
        .collect::<Result<Vec<_>, _>>()?;
        assert_eq!(messages.len(), 120);
        Ok(())
    }

    #[test]
    fn an_unfinished_file_is_read_through_and_a_finished_one_by_its_summary() -> TestResult {
        let file = tempfile::NamedTempFile::new()?;
        let mut writer = recording(&file, 10)?;
        let unfinished = read_session_file(file.path())?;
        assert!(!unfinished.finished);
        // 10 states, 10 transforms, 1 scene (all within the first second).
        assert_eq!(unfinished.messages, 21);
        assert_eq!(unfinished.session[METADATA_SESSION_ID], "r1-x");
        assert_eq!(unfinished.session[METADATA_ROBOT], "r1");
        assert_eq!(
            unfinished.log_time_range_ns,
            Some((1_005, 1_005 + 9 * 20_000_000))
        );
        assert_eq!(unfinished.session_end, None);

        writer.write_metadata(
            SESSION_END_METADATA_NAME,
            BTreeMap::from([(METADATA_END_REASON.to_owned(), "shutdown".to_owned())]),
        )?;
        writer.finish()?;
        let finished = read_session_file(file.path())?;
        assert!(finished.finished);
        assert_eq!(finished.messages, 21);
        assert_eq!(finished.log_time_range_ns, unfinished.log_time_range_ns);
        assert_eq!(finished.session, unfinished.session);
        let end = finished.session_end.ok_or("no session_end")?;
        assert_eq!(end[METADATA_END_REASON], "shutdown");
        Ok(())
    }

    #[test]
    fn a_visitor_that_needs_no_more_stops_the_read_and_its_point() -> TestResult {
        let file = tempfile::NamedTempFile::new()?;
        let writer = recording(&file, 10)?;
        let end = std::fs::metadata(file.path())?.len();
        // The third message read is the last one visited.
        let visits = |stop_at: usize| {
            let mut seen = 0;
            move |r: FileRecord<'_>| {
                if matches!(r, FileRecord::Message { .. }) {
                    seen += 1;
                }
                if seen == stop_at {
                    Visit::Done
                } else {
                    Visit::More
                }
            }
        };
        let mut visited = 0;
        let mut counted = visits(3);
        let read = visit_records(&mut File::open(file.path())?, |r| {
            visited += usize::from(matches!(r, FileRecord::Message { .. }));
            counted(r)
        })?;
        assert_eq!((read, visited), (ReadEnd::Stopped, 3));
        // From a point: stopped, the point stays where it was (nothing counted as read).
        let mut point = ReadPoint::default();
        let read = visit_records_from(&mut File::open(file.path())?, &mut point, end, visits(3))?;
        assert_eq!((read, point.offset()), (ReadEnd::Stopped, 0));
        // A visitor that answers nothing reads everything.
        let mut all = 0;
        let read = visit_records(&mut File::open(file.path())?, |r| {
            all += usize::from(matches!(r, FileRecord::Message { .. }));
        })?;
        assert_eq!((read, all), (ReadEnd::Complete, 21));
        std::mem::forget(writer);
        Ok(())
    }

    #[test]
    fn a_damaged_length_field_ends_the_read_instead_of_allocating_its_size() -> TestResult {
        let file = tempfile::NamedTempFile::new()?;
        let writer = recording(&file, 10)?;
        // An unfinished recording whose next record claims a terabyte: a metadata record
        // (opcode 0x0C), then a chunk (0x06) whose sizes are torn.
        let mut bytes = std::fs::read(file.path())?;
        // Dropping would finish the file: keep it as a recording leaves it.
        std::mem::forget(writer);
        let cut = complete_prefix(&mut std::io::Cursor::new(&bytes))?;
        bytes.truncate(usize::try_from(cut)?);
        let good = bytes.len();
        for opcode in [0x0C_u8, 0x06] {
            bytes.truncate(good);
            bytes.push(opcode);
            bytes.extend_from_slice(&(1u64 << 40).to_le_bytes());
            bytes.extend_from_slice(&[0xFF; 64]);
            std::fs::write(file.path(), &bytes)?;
            let info = read_session_file(file.path())?;
            assert!(!info.finished);
            assert_eq!(info.messages, 21, "opcode {opcode:#x}");
            let recovered = recover(
                &mut std::io::Cursor::new(&bytes),
                std::io::Cursor::new(Vec::new()),
                &BTreeMap::new(),
            )?;
            assert_eq!(recovered.messages, 21, "opcode {opcode:#x}");
            assert!(recovered.cut_off);
        }
        Ok(())
    }

    #[test]
    fn a_finished_file_without_chunks_is_read_through_not_by_its_index() -> TestResult {
        // Another tool's unchunked file: a summary, but no chunk index to find messages by.
        let file = tempfile::NamedTempFile::new()?;
        let mut mcap = WriteOptions::new()
            .use_chunks(false)
            .create(std::io::BufWriter::new(File::create(file.path())?))?;
        let channel = mcap.add_channel(0, "/robot/r1/event", MESSAGE_ENCODING, &BTreeMap::new())?;
        let header = MessageHeader {
            channel_id: channel,
            sequence: 0,
            log_time: 5,
            publish_time: 5,
        };
        mcap.write_to_known_channel(&header, b"{}")?;
        mcap.finish()?;
        drop(mcap);
        let query = IndexedQuery {
            from_ns: Some(0),
            to_ns: Some(10),
            ..IndexedQuery::default()
        };
        let mut seen = 0;
        let indexed = visit_indexed(&mut File::open(file.path())?, &query, |_| {
            seen += 1;
            Visit::More
        })?;
        assert!(!indexed, "indexed, {seen} messages seen");
        let mut read = 0;
        visit_records(&mut File::open(file.path())?, |r| {
            read += u32::from(matches!(r, FileRecord::Message { .. }))
        })?;
        assert_eq!(read, 1);
        Ok(())
    }

    #[test]
    fn a_file_that_is_not_mcap_is_an_error() -> TestResult {
        let file = tempfile::NamedTempFile::new()?;
        std::fs::write(file.path(), b"definitely not an mcap file, just text")?;
        assert!(matches!(
            read_session_file(file.path()),
            Err(ReadError::Mcap { .. })
        ));
        assert!(matches!(
            read_session_file(Path::new("/nonexistent/x.mcap")),
            Err(ReadError::Io { .. })
        ));
        Ok(())
    }
}
