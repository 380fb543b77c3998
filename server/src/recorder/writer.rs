//! The recorder's writer thread: owns every open session file, decodes and writes what the
//! async side hands it, flushes on its ticks, finishes files when robots leave, and cuts them
//! where a mission starts or ends or a file reaches its split size or duration.

use super::index::{self, RecorderStats, SessionInfo, Sessions};
use super::mission::{MissionAnswer, MissionChange, MissionError, MissionRequest};
use crate::config::RecorderSettings;
use proto::foxglove::ModuleShape;
use proto::keys::Topic;
use proto::log::{self, LogError, SessionWriter};
use proto::{DriveCommand, Event, EventKind, Message, RobotId, RobotState};
use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::BufWriter;
use std::path::PathBuf;
use tokio::sync::mpsc;

/// Messages of a robot arriving this soon after its session closed (it went offline) are late
/// stragglers, counted and dropped, rather than the start of a new one-message session, ns.
pub const LATE_GRACE_NS: u64 = 2_000_000_000;
/// After a file could not be created or written, how long to wait before trying again for that
/// robot, ns (so a full disk costs one error line per robot every few seconds, not 50 a second).
pub const RETRY_AFTER_NS: u64 = 5_000_000_000;
/// How long the writer thread lets records gather once it has emptied its queue. Far below the
/// flush period (what a download or a crash may miss), and far below the time the queue takes
/// to fill (2048 records: 40 ms at 50,000 a second).
const GATHER: std::time::Duration = std::time::Duration::from_millis(5);
/// Buffer between the MCAP writer and the file, bytes: gathers the small writes between the
/// writer's seeks (each of which empties it). A chunk's compressed data comes in one write
/// anyway (chunks are compressed whole), and the buffer is kept for every open session.
const FILE_BUFFER_BYTES: usize = 8 * 1024;
/// The `source` the recorder puts in each session's metadata.
const METADATA_SOURCE: &str = "msmr-server";

/// What the async side sends the writer thread, in the order it happened.
#[derive(Debug)]
pub(super) enum Record {
    /// The robot's liveliness token appeared.
    Online { robot: RobotId, at_ns: u64 },
    /// The robot's liveliness token went away.
    Offline { robot: RobotId, at_ns: u64 },
    /// A payload from the robot's `state`, `cmd` or `event` key, received at `log_ns`.
    Sample {
        robot: RobotId,
        topic: Topic,
        payload: Vec<u8>,
        log_ns: u64,
    },
    /// A command the server sent the robot itself, at `log_ns` ([`super::Tap`]).
    Command {
        robot: RobotId,
        cmd: DriveCommand,
        log_ns: u64,
    },
    /// An event the server made (a lease change), received at `log_ns`.
    ServerEvent { event: Event, log_ns: u64 },
    /// Time to flush every open file, publish its size, and split the files that are due.
    Flush { at_ns: u64 },
    /// An operator starts or ends a mission.
    Mission(MissionRequest),
    /// Finish every file and stop.
    Shutdown { at_ns: u64 },
}

/// One open session.
struct OpenSession {
    id: String,
    log: SessionWriter<BufWriter<File>>,
    /// The same file, to read its length after a flush.
    file: File,
    start_ns: u64,
    lineage: Lineage,
    /// The latest log time written.
    last_log_ns: u64,
}

impl OpenSession {
    /// The log time to write a message received at `ns` with: never earlier than the one
    /// before it in this file (the contract's order), whichever producer queued it first (the
    /// subscription loop and the relay's tap queue side by side).
    fn log_time(&mut self, ns: u64) -> u64 {
        self.last_log_ns = self.last_log_ns.max(ns);
        self.last_log_ns
    }
}

/// Where a file stands in its chain of parts.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Lineage {
    mission: Option<String>,
    /// From 1.
    part: u32,
    previous: Option<String>,
}

impl Lineage {
    /// The next part after the file `id` of this lineage.
    fn after(&self, id: &str) -> Self {
        Self {
            mission: self.mission.clone(),
            part: self.part.saturating_add(1),
            previous: Some(id.to_owned()),
        }
    }
}

/// A robot's running mission.
#[derive(Debug)]
struct Mission {
    name: String,
    /// The last part opened (0 before the first).
    part: u32,
    /// The last file of the mission.
    last: Option<String>,
}

/// The writer thread's state.
pub(super) struct Writer {
    data_dir: PathBuf,
    sessions: Sessions,
    settings: RecorderSettings,
    missions: BTreeMap<RobotId, Mission>,
    shape: ModuleShape,
    open: BTreeMap<RobotId, OpenSession>,
    /// When each robot's last session closed because it went offline.
    closed_ns: BTreeMap<RobotId, u64>,
    /// Robots whose file failed, and when to try again.
    retry_ns: BTreeMap<RobotId, u64>,
    /// The place in its chain of the next file of a robot whose file was cut while it stayed
    /// online (a split, a write error) and whose next file has not opened yet: outside a
    /// mission the chain would otherwise start again at part 1.
    continues: BTreeMap<RobotId, Lineage>,
}

impl Writer {
    pub(super) fn new(data_dir: PathBuf, sessions: Sessions, settings: RecorderSettings) -> Self {
        Self {
            data_dir,
            sessions,
            settings,
            missions: BTreeMap::new(),
            shape: ModuleShape::default(),
            open: BTreeMap::new(),
            closed_ns: BTreeMap::new(),
            retry_ns: BTreeMap::new(),
            continues: BTreeMap::new(),
        }
    }

    /// Handles records until [`Record::Shutdown`] or until the async side hangs up, then
    /// finishes every file. Records are taken in batches: once the queue is empty the thread
    /// lets the next batch gather for [`GATHER`] before it waits again, so a busy fleet wakes it
    /// (a thread switch) at most about 200 times a second instead of once per message.
    pub(super) fn run(mut self, mut records: mpsc::Receiver<Record>) {
        while let Some(first) = records.blocking_recv() {
            let mut next = Some(first);
            while let Some(record) = next {
                if let Record::Shutdown { at_ns } = record {
                    self.close_all(at_ns, "shutdown");
                    return;
                }
                self.handle(record);
                next = records.try_recv().ok();
            }
            std::thread::sleep(GATHER);
        }
        self.close_all(proto::clock::now_ns(), "recorder stopped");
    }

    fn stats(&self) -> &RecorderStats {
        self.sessions.stats()
    }

    pub(super) fn handle(&mut self, record: Record) {
        match record {
            Record::Online { robot, at_ns } => {
                self.closed_ns.remove(&robot);
                self.session_for(&robot, at_ns);
            }
            Record::Offline { robot, at_ns } => {
                // Back online later, it starts a chain of its own.
                self.continues.remove(&robot);
                if self.open.contains_key(&robot) {
                    self.close(&robot, at_ns, "offline");
                    self.closed_ns.insert(robot, at_ns);
                }
            }
            Record::Sample {
                robot,
                topic,
                payload,
                log_ns,
            } => self.sample(&robot, topic, &payload, log_ns),
            Record::Command { robot, cmd, log_ns } => {
                if let Some(open) = self.accepting(&robot, log_ns) {
                    let log_ns = open.log_time(log_ns);
                    let written = open
                        .log
                        .write_cmd(&cmd, log_ns, cmd.sent_ns.unwrap_or(log_ns));
                    self.after_write(&robot, written, log_ns);
                }
            }
            Record::ServerEvent { event, log_ns } => {
                let robot = event.robot.clone();
                if let Some(open) = self.accepting(&robot, log_ns) {
                    let log_ns = open.log_time(log_ns);
                    let written = open.log.write_event(&event, log_ns, event.stamp_ns);
                    self.after_write(&robot, written, log_ns);
                }
            }
            Record::Flush { at_ns } => {
                self.flush_all();
                self.split_due(at_ns);
            }
            Record::Mission(request) => self.mission(request),
            Record::Shutdown { at_ns } => self.close_all(at_ns, "shutdown"),
        }
    }

    /// The open session of a robot a message just arrived for, opening one unless the robot
    /// has only just left (a straggler) or its file failed a moment ago.
    fn accepting(&mut self, robot: &RobotId, log_ns: u64) -> Option<&mut OpenSession> {
        if !self.open.contains_key(robot)
            && let Some(&closed) = self.closed_ns.get(robot)
        {
            if log_ns.saturating_sub(closed) < LATE_GRACE_NS {
                RecorderStats::count(&self.stats().late);
                return None;
            }
            self.closed_ns.remove(robot);
        }
        self.session_for(robot, log_ns)
    }

    fn sample(&mut self, robot: &RobotId, topic: Topic, payload: &[u8], log_ns: u64) {
        let decoded = decode(robot, topic, payload);
        let message = match decoded {
            Ok(message) => message,
            Err(why) => {
                let n = RecorderStats::count(&self.stats().bad_payloads);
                // The first few, then one in a thousand: a misbehaving client must not flood
                // the log.
                if n <= 5 || n.is_multiple_of(1000) {
                    tracing::warn!(robot = %robot, "recorder: ignoring {topic} of {robot} ({n} so far): {why}");
                }
                return;
            }
        };
        let Some(open) = self.accepting(robot, log_ns) else {
            return;
        };
        let log_ns = open.log_time(log_ns);
        let written = match &message {
            // States are kept exactly as they arrived; commands and events are written in full
            // (so each command shows its source even when the sender left it to the default).
            Decoded::State(state) => {
                open.log
                    .write_state_json(state, payload, log_ns, state.stamp_ns)
            }
            Decoded::Cmd(cmd) => open
                .log
                .write_cmd(cmd, log_ns, cmd.sent_ns.unwrap_or(log_ns)),
            Decoded::Event(event) => open.log.write_event(event, log_ns, event.stamp_ns),
        };
        self.after_write(robot, written, log_ns);
    }

    /// A message that could not be written because of the file closes the session.
    fn after_write(&mut self, robot: &RobotId, written: Result<(), LogError>, at_ns: u64) {
        match written {
            Ok(()) => {}
            Err(LogError::Mcap(e)) => {
                RecorderStats::count(&self.stats().write_errors);
                self.stats()
                    .fail(robot, at_ns, &format!("writing its file failed: {e}"));
                let session = self
                    .open
                    .get(robot)
                    .map(|o| o.id.to_string())
                    .unwrap_or_default();
                tracing::error!(
                    robot = %robot,
                    session = %session,
                    "recorder: writing the session of {robot} failed, closing it: {e}"
                );
                if let Some(open) = self.open.get(robot) {
                    let next = open.lineage.after(&open.id);
                    self.continues.insert(robot.clone(), next);
                }
                self.close(robot, at_ns, "write error");
                self.retry_ns.insert(robot.clone(), at_ns + RETRY_AFTER_NS);
            }
            // Validated before writing, so this is a bug in the check, not in the input.
            Err(e) => {
                RecorderStats::count(&self.stats().bad_payloads);
                tracing::warn!(robot = %robot, "recorder: message of {robot} not written: {e}");
            }
        }
    }

    fn session_for(&mut self, robot: &RobotId, at_ns: u64) -> Option<&mut OpenSession> {
        if !self.open.contains_key(robot) {
            if self.retry_ns.get(robot).is_some_and(|&t| at_ns < t) {
                return None;
            }
            let continued = self.continues.remove(robot);
            let lineage = match self.missions.get(robot) {
                Some(mission) => Lineage {
                    mission: Some(mission.name.clone()),
                    part: mission.part.saturating_add(1),
                    previous: mission.last.clone(),
                },
                None => continued.unwrap_or(Lineage {
                    mission: None,
                    part: 1,
                    previous: None,
                }),
            };
            self.start(robot, at_ns, lineage)?;
        }
        self.open.get_mut(robot)
    }

    /// Opens the robot's next file (none may be open), counting and remembering a failure;
    /// after one, says in the new file what was missed.
    fn start(&mut self, robot: &RobotId, at_ns: u64, lineage: Lineage) -> Option<()> {
        // Tried again after a failure, the file keeps its place in the chain.
        let place = lineage.clone();
        match self.open_session(robot, at_ns, lineage) {
            Ok(mut open) => {
                self.retry_ns.remove(robot);
                if let Some(mission) = self.missions.get_mut(robot)
                    && open.lineage.mission.as_deref() == Some(mission.name.as_str())
                {
                    mission.part = open.lineage.part;
                    mission.last = Some(open.id.clone());
                }
                if let Some(failure) = self.stats().recovered(robot) {
                    let lost_s = at_ns.saturating_sub(failure.since_ns) as f64 / 1e9;
                    let event = Event::new(
                        robot.clone(),
                        at_ns,
                        EventKind::Fault,
                        format!(
                            "recording of {robot} failed for {lost_s:.1} s ({}); what arrived \
                             meanwhile is in no file",
                            failure.error
                        ),
                    );
                    // A failure to write this fails the next message too; nothing more to do.
                    let _ = open.log.write_event(&event, at_ns, at_ns);
                }
                self.open.insert(robot.clone(), open);
                Some(())
            }
            Err(e) => {
                RecorderStats::count(&self.stats().write_errors);
                self.stats().fail(robot, at_ns, &e.to_string());
                tracing::error!(robot = %robot, "recorder: cannot start a session of {robot}: {e}");
                self.retry_ns.insert(robot.clone(), at_ns + RETRY_AFTER_NS);
                self.continues.insert(robot.clone(), place);
                None
            }
        }
    }

    /// Starts or ends a mission and answers the request.
    fn mission(&mut self, request: MissionRequest) {
        let MissionRequest {
            robot,
            change,
            by,
            at_ns,
            reply,
        } = request;
        // A mission's start or end begins a chain of its own.
        self.continues.remove(&robot);
        let answer = match change {
            MissionChange::Start { name } => self.start_mission(&robot, name, &by, at_ns),
            MissionChange::End => self.end_mission(&robot, &by, at_ns),
        };
        // The asker may have given up (its request was cancelled); the cut is made anyway.
        let _ = reply.send(answer);
    }

    fn start_mission(
        &mut self,
        robot: &RobotId,
        name: String,
        by: &str,
        at_ns: u64,
    ) -> Result<MissionAnswer, MissionError> {
        let detail = match self.missions.get(robot) {
            Some(running) => format!(
                "mission '{}' ended: {by} started mission '{name}'",
                running.name
            ),
            None => format!("{by} started mission '{name}'"),
        };
        let closed = self.cut(robot, at_ns, &detail, "mission");
        self.missions.insert(
            robot.clone(),
            Mission {
                name: name.clone(),
                part: 0,
                last: None,
            },
        );
        let session = self.reopen(robot, at_ns, &detail)?;
        Ok(MissionAnswer {
            robot: robot.clone(),
            mission: name,
            session: Some(session),
            closed,
            at_ns,
        })
    }

    fn end_mission(
        &mut self,
        robot: &RobotId,
        by: &str,
        at_ns: u64,
    ) -> Result<MissionAnswer, MissionError> {
        let Some(mission) = self.missions.remove(robot) else {
            return Err(MissionError::NoMission(robot.to_string()));
        };
        let detail = format!("{by} ended mission '{}'", mission.name);
        let closed = self.cut(robot, at_ns, &detail, "mission end");
        // A mission's end begins a chain of its own, even if the cut's write failed (which
        // leaves a continuation of the mission's chain for the next file).
        self.continues.remove(robot);
        // A robot that is offline gets its next file when it is back.
        let session = match closed {
            Some(_) => Some(self.reopen(robot, at_ns, &detail)?),
            None => None,
        };
        Ok(MissionAnswer {
            robot: robot.clone(),
            mission: mission.name,
            session,
            closed,
            at_ns,
        })
    }

    /// Writes a mission event into the robot's open file and finishes it; the file's id.
    fn cut(&mut self, robot: &RobotId, at_ns: u64, detail: &str, reason: &str) -> Option<String> {
        let open = self.open.get_mut(robot)?;
        let at_ns = open.log_time(at_ns);
        let event = Event::new(robot.clone(), at_ns, EventKind::Mission, detail.to_owned());
        let written = open.log.write_event(&event, at_ns, at_ns);
        let id = open.id.clone();
        self.after_write(robot, written, at_ns);
        self.close(robot, at_ns, reason);
        Some(id)
    }

    /// Opens the robot's next file at once (a mission's cut does not wait out a retry), with
    /// the mission event first; its id.
    fn reopen(
        &mut self,
        robot: &RobotId,
        at_ns: u64,
        detail: &str,
    ) -> Result<String, MissionError> {
        self.retry_ns.remove(robot);
        self.closed_ns.remove(robot);
        let unwritable = |writer: &Self| {
            MissionError::Unwritable(
                writer
                    .stats()
                    .failure(robot)
                    .map_or_else(|| "unknown error".to_owned(), |f| f.error),
            )
        };
        let Some(open) = self.session_for(robot, at_ns) else {
            return Err(unwritable(self));
        };
        let at_ns = open.log_time(at_ns);
        let event = Event::new(robot.clone(), at_ns, EventKind::Mission, detail.to_owned());
        let written = open.log.write_event(&event, at_ns, at_ns);
        let id = open.id.clone();
        self.after_write(robot, written, at_ns);
        Ok(id)
    }

    /// Goes on in the next part for every file at its split size or duration.
    fn split_due(&mut self, at_ns: u64) {
        let RecorderSettings {
            split_bytes,
            split_duration_s,
        } = self.settings;
        if split_bytes.is_none() && split_duration_s.is_none() {
            return;
        }
        let due: Vec<(RobotId, &'static str)> = self
            .open
            .iter()
            .filter_map(|(robot, open)| {
                let bytes = file_len(&open.file);
                let age_ns = at_ns.saturating_sub(open.start_ns);
                if split_bytes.is_some_and(|max| bytes >= max) {
                    Some((robot.clone(), "split: size"))
                } else if split_duration_s
                    .is_some_and(|s| age_ns >= s.saturating_mul(1_000_000_000))
                {
                    Some((robot.clone(), "split: duration"))
                } else {
                    None
                }
            })
            .collect();
        for (robot, reason) in due {
            let Some(open) = self.open.get(&robot) else {
                continue;
            };
            let next = open.lineage.after(&open.id);
            self.close(&robot, at_ns, reason);
            self.start(&robot, at_ns, next);
        }
    }

    fn open_session(
        &self,
        robot: &RobotId,
        start_ns: u64,
        lineage: Lineage,
    ) -> Result<OpenSession, OpenError> {
        let path_of = |id: &str| {
            self.data_dir
                .join(format!("{id}.{}", index::SESSION_EXTENSION))
        };
        let id = index::session_id(robot, start_ns, lineage.mission.as_deref(), |id| {
            self.sessions.contains(id) || path_of(id).exists()
        });
        let path = path_of(&id);
        // `create_new`: never overwrite a file, even one that appeared since the check.
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|source| OpenError::Io {
                path: path.display().to_string(),
                source,
            })?;
        // A file whose header cannot be written (a full disk) is no session: it goes again,
        // rather than be left behind and listed, after a restart, as an empty one.
        let begun = self.begin_session(robot, &id, &path, file, start_ns, lineage);
        if begun.is_err() {
            let _ = std::fs::remove_file(&path);
        }
        begun
    }

    /// Writes the header of the session `id` into its new `file` at `path` and lists it.
    fn begin_session(
        &self,
        robot: &RobotId,
        id: &str,
        path: &std::path::Path,
        file: File,
        start_ns: u64,
        lineage: Lineage,
    ) -> Result<OpenSession, OpenError> {
        let sizer = file.try_clone().map_err(|source| OpenError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let mut metadata = BTreeMap::from([
            (log::METADATA_SESSION_ID.to_owned(), id.to_owned()),
            (log::METADATA_START_NS.to_owned(), start_ns.to_string()),
            ("source".to_owned(), METADATA_SOURCE.to_owned()),
            (log::METADATA_PART.to_owned(), lineage.part.to_string()),
        ]);
        if let Some(mission) = &lineage.mission {
            metadata.insert(log::METADATA_MISSION.to_owned(), mission.clone());
        }
        if let Some(previous) = &lineage.previous {
            metadata.insert(log::METADATA_PREVIOUS.to_owned(), previous.clone());
        }
        let mut log = SessionWriter::new(
            BufWriter::with_capacity(FILE_BUFFER_BYTES, file),
            robot,
            &metadata,
        )?;
        log.enable_foxglove(self.shape)?;
        // Readable (header, metadata, channels) from the first moment it is listed.
        log.flush()?;
        let bytes = file_len(&sizer);
        self.sessions.insert(SessionInfo {
            id: id.to_owned(),
            robot: robot.clone(),
            start_ns,
            end_ns: None,
            bytes,
            messages: 0,
            mission: lineage.mission.clone(),
            part: lineage.part,
            previous: lineage.previous.clone(),
            recovering: false,
            path: path.to_path_buf(),
        });
        Ok(OpenSession {
            id: id.to_owned(),
            log,
            file: sizer,
            start_ns,
            lineage,
            last_log_ns: start_ns,
        })
    }

    fn flush_all(&mut self) {
        let robots: Vec<RobotId> = self.open.keys().cloned().collect();
        for robot in robots {
            let Some(open) = self.open.get_mut(&robot) else {
                continue;
            };
            let flushed = open.log.flush();
            let (id, messages, bytes) = (
                open.id.clone(),
                open.log.message_count(),
                file_len(&open.file),
            );
            match flushed {
                // After a flush the file ends exactly at a record boundary: the length is what
                // a download may serve.
                Ok(()) => {
                    self.sessions.update(&id, |s| {
                        s.bytes = bytes;
                        s.messages = messages;
                    });
                }
                Err(e) => self.after_write(&robot, Err(e), proto::clock::now_ns()),
            }
        }
    }

    fn close_all(&mut self, at_ns: u64, reason: &str) {
        let robots: Vec<RobotId> = self.open.keys().cloned().collect();
        for robot in robots {
            self.close(&robot, at_ns, reason);
        }
    }

    /// Finishes the robot's file (end metadata, summary, indexes, fsync) and marks it ended.
    fn close(&mut self, robot: &RobotId, at_ns: u64, reason: &str) {
        let Some(mut open) = self.open.remove(robot) else {
            return;
        };
        let messages = open.log.message_count();
        let end = BTreeMap::from([
            (log::METADATA_END_NS.to_owned(), at_ns.to_string()),
            (log::METADATA_END_REASON.to_owned(), reason.to_owned()),
        ]);
        let finished = open
            .log
            .write_metadata(log::SESSION_END_METADATA_NAME, end)
            .and_then(|()| open.log.finish())
            .and_then(|out| {
                out.into_inner()
                    .map_err(|e| LogError::Mcap(e.into_error().into()))
            })
            .and_then(|file| file.sync_all().map_err(|e| LogError::Mcap(e.into())));
        let finished = match finished {
            Ok(()) => true,
            Err(e) => {
                RecorderStats::count(&self.stats().write_errors);
                tracing::warn!(
                    robot = %robot, "recorder: session {} of {robot} could not be finished: {e}",
                    open.id
                );
                false
            }
        };
        // A file that could not be finished may end inside a record (the chunk whose write
        // failed): it is listed, and served, up to its last complete record (else as of its last
        // flush), with the messages of its last flush; the next start-up recovers it.
        let bytes = if finished {
            Some(file_len(&open.file))
        } else {
            self.sessions.get(&open.id).and_then(|s| {
                let mut file = File::open(&s.path).ok()?;
                log::complete_prefix(&mut file).ok()
            })
        };
        self.sessions.update(&open.id, |s| {
            s.end_ns = Some(at_ns.max(s.start_ns));
            if let Some(bytes) = bytes {
                s.bytes = bytes;
            }
            if finished {
                s.messages = messages;
            }
        });
    }
}

fn file_len(file: &File) -> u64 {
    file.metadata().map_or(0, |m| m.len())
}

/// Why a session file could not be started.
#[derive(Debug, thiserror::Error)]
enum OpenError {
    #[error("cannot create {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Log(#[from] LogError),
}

/// A payload that passed the contract's checks.
enum Decoded {
    State(RobotState),
    Cmd(DriveCommand),
    Event(Event),
}

/// Decodes and validates a payload; a state or event must name the robot its key names.
fn decode(robot: &RobotId, topic: Topic, payload: &[u8]) -> Result<Decoded, String> {
    let named = |found: &RobotId| {
        if found == robot {
            Ok(())
        } else {
            Err(format!("the key names {robot} but the message {found}"))
        }
    };
    match topic {
        Topic::State => {
            let state = RobotState::from_json(payload).map_err(|e| e.to_string())?;
            named(&state.robot)?;
            Ok(Decoded::State(state))
        }
        Topic::Cmd => DriveCommand::from_json(payload)
            .map(Decoded::Cmd)
            .map_err(|e| e.to_string()),
        Topic::Event => {
            let event = Event::from_json(payload).map_err(|e| e.to_string())?;
            named(&event.robot)?;
            Ok(Decoded::Event(event))
        }
        other => Err(format!("{other} is not recorded")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::{CmdInForce, EventKind, Mode, ModuleState};
    use std::sync::atomic::Ordering;

    const T0_NS: u64 = 1_765_700_000_000_000_000;
    const MS: u64 = 1_000_000;

    fn robot() -> RobotId {
        RobotId::new("r1").expect("valid id")
    }

    fn state_json(seq: u64, stamp_ns: u64) -> Vec<u8> {
        RobotState {
            robot: robot(),
            seq,
            stamp_ns,
            mode: Mode::Idle,
            modules: vec![ModuleState::default(), ModuleState::default()],
            joints: vec![proto::JointState::default()],
            cmd: CmdInForce { v: 0.0, omega: 0.0 },
            last_cmd: None,
            estop_input: false,
        }
        .to_json()
        .expect("valid state")
    }

    fn sample(topic: Topic, payload: Vec<u8>, log_ns: u64) -> Record {
        Record::Sample {
            robot: robot(),
            topic,
            payload,
            log_ns,
        }
    }

    fn only(sessions: &Sessions) -> SessionInfo {
        let all = sessions.list();
        assert_eq!(all.len(), 1, "{all:?}");
        all.into_iter().next().expect("one session")
    }

    #[test]
    fn a_robot_online_is_recorded_and_finished_when_it_leaves() {
        let dir = tempfile::tempdir().expect("temp dir");
        let sessions = Sessions::default();
        let mut writer = Writer::new(
            dir.path().to_path_buf(),
            sessions.clone(),
            RecorderSettings::default(),
        );
        writer.handle(Record::Online {
            robot: robot(),
            at_ns: T0_NS,
        });
        let open = only(&sessions);
        assert_eq!(open.id, "r1-20251214T081320Z");
        assert!(open.recording() && open.bytes > 0 && open.messages == 0);
        for seq in 0..3 {
            let t = T0_NS + seq * 20 * MS;
            writer.handle(sample(Topic::State, state_json(seq, t), t + MS));
        }
        writer.handle(sample(
            Topic::State,
            b"{\"robot\": 7}".to_vec(),
            T0_NS + 70 * MS,
        ));
        writer.handle(sample(
            Topic::Cmd,
            br#"{"v": 0.1, "omega": 0.0}"#.to_vec(),
            T0_NS + 80 * MS,
        ));
        writer.handle(Record::ServerEvent {
            event: Event {
                pose: None,
                robot: robot(),
                stamp_ns: T0_NS + 85 * MS,
                kind: EventKind::Lease,
                detail: "op took the lease".into(),
            },
            log_ns: T0_NS + 90 * MS,
        });
        writer.handle(Record::Flush {
            at_ns: T0_NS + 95 * MS,
        });
        // 3 states, 3 transforms, 1 scene (all within a second), 1 command, 1 event and its
        // Foxglove log line.
        let flushed = only(&sessions);
        assert_eq!(flushed.messages, 10);
        assert_eq!(
            flushed.bytes,
            std::fs::metadata(&flushed.path).expect("file").len()
        );
        assert_eq!(sessions.stats().bad_payloads.load(Ordering::Relaxed), 1);

        writer.handle(Record::Offline {
            robot: robot(),
            at_ns: T0_NS + 100 * MS,
        });
        let closed = only(&sessions);
        assert_eq!(closed.end_ns, Some(T0_NS + 100 * MS));
        let file = log::read_session_file(&closed.path).expect("readable");
        assert!(file.finished);
        assert_eq!(file.messages, 10);
        let end = file.session_end.expect("end record");
        assert_eq!(end[log::METADATA_END_REASON], "offline");
        assert_eq!(file.session[log::METADATA_SESSION_ID], closed.id);
    }

    #[test]
    fn log_times_never_go_back_within_a_file_whoever_queued_first() {
        let dir = tempfile::tempdir().expect("temp dir");
        let sessions = Sessions::default();
        let mut writer = Writer::new(
            dir.path().to_path_buf(),
            sessions.clone(),
            RecorderSettings::default(),
        );
        // The relay's tap queued a command stamped after a state the subscription loop stamped
        // first but queued second.
        let cmd = DriveCommand::new(0.1, 0.0, proto::Source::Api);
        writer.handle(Record::Command {
            robot: robot(),
            cmd,
            log_ns: T0_NS + 50 * MS,
        });
        writer.handle(sample(Topic::State, state_json(1, T0_NS), T0_NS + 40 * MS));
        writer.handle(Record::Command {
            robot: robot(),
            cmd,
            log_ns: T0_NS + 60 * MS,
        });
        writer.handle(Record::Shutdown {
            at_ns: T0_NS + 70 * MS,
        });
        let bytes = std::fs::read(only(&sessions).path).expect("file");
        let times: Vec<(String, u64)> = mcap::MessageStream::new(&bytes)
            .expect("mcap")
            .map(|m| m.expect("message"))
            .map(|m| (m.channel.topic.clone(), m.log_time))
            .collect();
        let topics: Vec<&str> = times.iter().map(|(t, _)| t.as_str()).collect();
        assert_eq!(
            topics,
            [
                "/robot/r1/cmd",
                "/robot/r1/state",
                "/robot/r1/tf",
                "/robot/r1/scene",
                "/robot/r1/cmd"
            ]
        );
        let logged: Vec<u64> = times.iter().map(|(_, t)| *t).collect();
        assert_eq!(
            logged,
            [50, 50, 50, 50, 60].map(|ms| T0_NS + ms * MS),
            "the state is raised to the command before it"
        );
    }

    #[test]
    fn stragglers_after_offline_are_dropped_and_later_messages_open_a_new_session() {
        let dir = tempfile::tempdir().expect("temp dir");
        let sessions = Sessions::default();
        let mut writer = Writer::new(
            dir.path().to_path_buf(),
            sessions.clone(),
            RecorderSettings::default(),
        );
        writer.handle(sample(Topic::State, state_json(0, T0_NS), T0_NS));
        assert_eq!(
            sessions.list().len(),
            1,
            "the first message opens a session"
        );
        writer.handle(Record::Offline {
            robot: robot(),
            at_ns: T0_NS + 10 * MS,
        });
        // 1 s after the robot left: within the grace time, a straggler.
        let late = T0_NS + 1_010 * MS;
        writer.handle(sample(Topic::State, state_json(1, late), late));
        assert_eq!(sessions.list().len(), 1);
        assert_eq!(sessions.stats().late.load(Ordering::Relaxed), 1);
        // 3 s after: the robot is back without a liveliness token; a new session.
        let back = T0_NS + 3_010 * MS;
        writer.handle(sample(Topic::State, state_json(2, back), back));
        let all = sessions.list();
        assert_eq!(all.len(), 2);
        assert_eq!(all[1].id, "r1-20251214T081323Z");
        writer.handle(Record::Shutdown { at_ns: back + MS });
        assert!(sessions.list().iter().all(|s| !s.recording()));
    }

    #[test]
    fn a_data_directory_that_cannot_take_files_is_counted_and_retried_later() {
        let dir = tempfile::tempdir().expect("temp dir");
        let sessions = Sessions::default();
        let missing = dir.path().join("not-there");
        let mut writer = Writer::new(
            missing.clone(),
            sessions.clone(),
            RecorderSettings::default(),
        );
        writer.handle(sample(Topic::State, state_json(0, T0_NS), T0_NS));
        writer.handle(sample(Topic::State, state_json(1, T0_NS), T0_NS + 20 * MS));
        // One failed attempt; the second message falls within the retry wait.
        assert_eq!(sessions.stats().write_errors.load(Ordering::Relaxed), 1);
        assert!(sessions.list().is_empty());
        std::fs::create_dir(&missing).expect("create");
        let later = T0_NS + RETRY_AFTER_NS;
        writer.handle(sample(Topic::State, state_json(2, later), later));
        assert_eq!(sessions.list().len(), 1);
    }

    /// Asks the writer for a mission change, as the HTTP side does, and returns its answer.
    fn ask(
        writer: &mut Writer,
        change: MissionChange,
        at_ns: u64,
    ) -> Result<MissionAnswer, MissionError> {
        let (reply, mut answer) = tokio::sync::oneshot::channel();
        writer.handle(Record::Mission(MissionRequest {
            robot: robot(),
            change,
            by: "op".into(),
            at_ns,
            reply,
        }));
        answer.try_recv().expect("answered at once")
    }

    fn events_of(path: &std::path::Path) -> Vec<Event> {
        let bytes = std::fs::read(path).expect("file");
        mcap::MessageStream::new(&bytes)
            .expect("mcap")
            .filter_map(Result::ok)
            .filter(|m| m.channel.topic.ends_with("/event"))
            .map(|m| Event::from_json(&m.data).expect("an event"))
            .collect()
    }

    #[test]
    fn a_mission_cuts_the_recording_into_its_own_linked_files() {
        let dir = tempfile::tempdir().expect("temp dir");
        let sessions = Sessions::default();
        let settings = RecorderSettings::default();
        let mut writer = Writer::new(dir.path().to_path_buf(), sessions.clone(), settings);
        writer.handle(Record::Online {
            robot: robot(),
            at_ns: T0_NS,
        });
        writer.handle(sample(Topic::State, state_json(0, T0_NS), T0_NS + MS));
        assert_eq!(
            ask(&mut writer, MissionChange::End, T0_NS + 2 * MS),
            Err(MissionError::NoMission("r1".into()))
        );
        let start = MissionChange::Start {
            name: "Hull port side".into(),
        };
        let started = ask(&mut writer, start, T0_NS + 1_000 * MS).expect("started");
        assert_eq!(started.closed.as_deref(), Some("r1-20251214T081320Z"));
        let mission_file = started.session.clone().expect("a file");
        assert_eq!(mission_file, "r1-20251214T081321Z-hull-port-side");
        writer.handle(sample(
            Topic::State,
            state_json(1, T0_NS + 1_100 * MS),
            T0_NS + 1_100 * MS,
        ));
        // The robot drops out and comes back: the mission goes on in its second part.
        writer.handle(Record::Offline {
            robot: robot(),
            at_ns: T0_NS + 2_000 * MS,
        });
        writer.handle(Record::Online {
            robot: robot(),
            at_ns: T0_NS + 5_000 * MS,
        });
        let ended = ask(&mut writer, MissionChange::End, T0_NS + 6_000 * MS).expect("ended");
        let second = ended.closed.clone().expect("the second part");
        let after = ended.session.clone().expect("a plain file after");
        writer.handle(Record::Shutdown {
            at_ns: T0_NS + 7_000 * MS,
        });

        let all = sessions.list();
        let ids: Vec<&str> = all.iter().map(|s| s.id.as_str()).collect();
        assert_eq!(
            ids,
            [
                "r1-20251214T081320Z",
                mission_file.as_str(),
                second.as_str(),
                after.as_str()
            ]
        );
        let chain = |i: usize| {
            (
                all[i].mission.as_deref(),
                all[i].part,
                all[i].previous.as_deref(),
            )
        };
        assert_eq!(chain(0), (None, 1, None));
        assert_eq!(chain(1), (Some("Hull port side"), 1, None));
        assert_eq!(
            chain(2),
            (Some("Hull port side"), 2, Some(mission_file.as_str()))
        );
        assert_eq!(chain(3), (None, 1, None));
        // The files say the same, read back from disk.
        let read = log::read_session_file(&all[2].path).expect("readable");
        assert_eq!(read.session[log::METADATA_MISSION], "Hull port side");
        assert_eq!(read.session[log::METADATA_PART], "2");
        assert_eq!(read.session[log::METADATA_PREVIOUS], mission_file);
        let first = log::read_session_file(&all[0].path).expect("readable");
        assert_eq!(
            first.session_end.expect("end")[log::METADATA_END_REASON],
            "mission"
        );
        let events = events_of(&all[1].path);
        assert!(
            events.iter().any(|e| e.kind == EventKind::Mission
                && e.detail == "op started mission 'Hull port side'"),
            "{events:?}"
        );
        let last = events_of(&all[2].path);
        assert_eq!(
            last.last().map(|e| e.detail.as_str()),
            Some("op ended mission 'Hull port side'")
        );
    }

    #[test]
    fn files_are_split_by_duration_into_linked_parts() {
        let dir = tempfile::tempdir().expect("temp dir");
        let sessions = Sessions::default();
        let settings = RecorderSettings {
            split_bytes: None,
            split_duration_s: Some(10),
        };
        let mut writer = Writer::new(dir.path().to_path_buf(), sessions.clone(), settings);
        for s in 0..25u64 {
            let t = T0_NS + s * 1_000 * MS;
            writer.handle(Record::Flush { at_ns: t });
            writer.handle(sample(Topic::State, state_json(s, t), t));
        }
        writer.handle(Record::Shutdown {
            at_ns: T0_NS + 25_000 * MS,
        });
        let all = sessions.list();
        let parts: Vec<(u32, Option<&str>)> = all
            .iter()
            .map(|s| (s.part, s.previous.as_deref()))
            .collect();
        assert_eq!(
            parts,
            [
                (1, None),
                (2, Some(all[0].id.as_str())),
                (3, Some(all[1].id.as_str()))
            ]
        );
        // Each part holds its own ten seconds; no state is lost at a cut.
        let states: Vec<u64> = all
            .iter()
            .map(|s| {
                log::read_session_file(&s.path).expect("readable");
                let bytes = std::fs::read(&s.path).expect("file");
                mcap::MessageStream::new(&bytes)
                    .expect("mcap")
                    .filter_map(Result::ok)
                    .filter(|m| m.channel.topic.ends_with("/state"))
                    .count() as u64
            })
            .collect();
        assert_eq!(states, [10, 10, 5]);
        let end = log::read_session_file(&all[0].path).expect("readable");
        assert_eq!(
            end.session_end.expect("end")[log::METADATA_END_REASON],
            "split: duration"
        );
    }

    #[test]
    fn a_split_whose_next_file_cannot_start_keeps_its_place_in_the_chain() {
        let root = tempfile::tempdir().expect("temp dir");
        let data = root.path().join("data");
        std::fs::create_dir(&data).expect("data dir");
        let sessions = Sessions::default();
        let settings = RecorderSettings {
            split_bytes: None,
            split_duration_s: Some(10),
        };
        let mut writer = Writer::new(data.clone(), sessions.clone(), settings);
        let at = |s: u64| T0_NS + s * 1_000 * MS;
        for s in 0..10u64 {
            writer.handle(Record::Flush { at_ns: at(s) });
            writer.handle(sample(Topic::State, state_json(s, at(s)), at(s)));
        }
        // The directory goes away (a disk unmounted): the split finishes the open file, and
        // its next part cannot be created.
        let aside = root.path().join("aside");
        std::fs::rename(&data, &aside).expect("move aside");
        writer.handle(Record::Flush { at_ns: at(10) });
        writer.handle(sample(Topic::State, state_json(10, at(10)), at(10)));
        std::fs::rename(&aside, &data).expect("move back");
        // After the retry wait, the next part opens, linked to the first.
        let later = at(10) + RETRY_AFTER_NS + MS;
        writer.handle(sample(Topic::State, state_json(20, later), later));
        writer.handle(Record::Shutdown { at_ns: later + MS });
        let all = sessions.list();
        let parts: Vec<(u32, Option<&str>)> = all
            .iter()
            .map(|s| (s.part, s.previous.as_deref()))
            .collect();
        assert_eq!(parts, [(1, None), (2, Some(all[0].id.as_str()))], "{all:?}");
    }

    #[test]
    fn files_are_split_by_size_and_no_state_is_lost_at_a_cut() {
        let dir = tempfile::tempdir().expect("temp dir");
        let sessions = Sessions::default();
        let split = 64 * 1024;
        let settings = RecorderSettings {
            split_bytes: Some(split),
            split_duration_s: None,
        };
        let mut writer = Writer::new(dir.path().to_path_buf(), sessions.clone(), settings);
        let n = 4000u64;
        for seq in 0..n {
            let t = T0_NS + seq * 20 * MS;
            writer.handle(sample(Topic::State, state_json(seq, t), t));
            if seq % 50 == 49 {
                writer.handle(Record::Flush { at_ns: t });
            }
        }
        writer.handle(Record::Shutdown {
            at_ns: T0_NS + n * 20 * MS,
        });
        let all = sessions.list();
        assert!(all.len() >= 3, "{} files", all.len());
        let mut seqs = Vec::new();
        for (i, s) in all.iter().enumerate() {
            assert_eq!(s.part as usize, i + 1);
            assert_eq!(
                s.previous.as_deref(),
                i.checked_sub(1).map(|p| all[p].id.as_str())
            );
            if i + 1 < all.len() {
                assert!(s.bytes >= split, "part {} has {} bytes", s.part, s.bytes);
            }
            let bytes = std::fs::read(&s.path).expect("file");
            seqs.extend(
                mcap::MessageStream::new(&bytes)
                    .expect("mcap")
                    .filter_map(Result::ok)
                    .filter(|m| m.channel.topic.ends_with("/state"))
                    .map(|m| RobotState::from_json(&m.data).expect("a state").seq),
            );
        }
        assert_eq!(seqs, (0..n).collect::<Vec<_>>());
    }

    #[test]
    fn a_failing_recording_is_reported_and_said_in_the_next_file() {
        let dir = tempfile::tempdir().expect("temp dir");
        let sessions = Sessions::default();
        let data = dir.path().join("data");
        std::fs::create_dir(&data).expect("create");
        let mut writer = Writer::new(data.clone(), sessions.clone(), RecorderSettings::default());
        writer.handle(sample(Topic::State, state_json(0, T0_NS), T0_NS));
        // The data directory goes away (a disk unmounted, a directory removed): the next file
        // cannot be created.
        std::fs::remove_dir_all(&data).expect("remove");
        let start = MissionChange::Start { name: "m".into() };
        let refused = ask(&mut writer, start, T0_NS + 1_000 * MS);
        assert!(
            matches!(refused, Err(MissionError::Unwritable(_))),
            "{refused:?}"
        );
        let failure = sessions.stats().failure(&robot()).expect("a failure");
        assert_eq!(failure.since_ns, T0_NS + 1_000 * MS);
        assert!(failure.error.contains("cannot create"), "{}", failure.error);
        // Back: the next message after the retry wait opens a file that says what was missed.
        std::fs::create_dir(&data).expect("create");
        let later = T0_NS + 1_000 * MS + RETRY_AFTER_NS;
        writer.handle(sample(Topic::State, state_json(1, later), later));
        assert!(sessions.stats().failure(&robot()).is_none());
        let reopened = sessions
            .list()
            .into_iter()
            .find(|s| s.recording())
            .expect("recording again");
        assert_eq!(reopened.mission.as_deref(), Some("m"));
        writer.handle(Record::Shutdown { at_ns: later + MS });
        let events = events_of(&reopened.path);
        assert!(
            events.iter().any(|e| e.kind == EventKind::Fault
                && e.detail.starts_with("recording of r1 failed for 5.0 s")),
            "{events:?}"
        );
    }

    #[test]
    fn a_state_naming_another_robot_than_its_key_is_refused() {
        let other = RobotId::new("r2").expect("id");
        let json = state_json(0, T0_NS);
        assert!(decode(&other, Topic::State, &json).is_err());
        assert!(decode(&robot(), Topic::State, &json).is_ok());
        assert!(decode(&robot(), Topic::Gains, b"{}").is_err());
    }
}
