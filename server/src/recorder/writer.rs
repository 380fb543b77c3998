//! The recorder's writer thread: owns every open session file, decodes and writes what the
//! async side hands it, flushes on its ticks and finishes files when robots leave.

use super::index::{self, RecorderStats, SessionInfo, Sessions};
use proto::foxglove::ModuleShape;
use proto::keys::Topic;
use proto::log::{self, LogError, SessionWriter};
use proto::{DriveCommand, Event, Message, RobotId, RobotState};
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
/// Buffer between the MCAP writer and the file, bytes: fewer, larger writes.
const FILE_BUFFER_BYTES: usize = 64 * 1024;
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
    /// An event the server made (a lease change), received at `log_ns`.
    ServerEvent { event: Event, log_ns: u64 },
    /// Time to flush every open file and publish its size.
    Flush,
    /// Finish every file and stop.
    Shutdown { at_ns: u64 },
}

/// One open session.
struct OpenSession {
    id: String,
    log: SessionWriter<BufWriter<File>>,
    /// The same file, to read its length after a flush.
    file: File,
}

/// The writer thread's state.
pub(super) struct Writer {
    data_dir: PathBuf,
    sessions: Sessions,
    shape: ModuleShape,
    open: BTreeMap<RobotId, OpenSession>,
    /// When each robot's last session closed because it went offline.
    closed_ns: BTreeMap<RobotId, u64>,
    /// Robots whose file failed, and when to try again.
    retry_ns: BTreeMap<RobotId, u64>,
}

impl Writer {
    pub(super) fn new(data_dir: PathBuf, sessions: Sessions) -> Self {
        Self {
            data_dir,
            sessions,
            shape: ModuleShape::default(),
            open: BTreeMap::new(),
            closed_ns: BTreeMap::new(),
            retry_ns: BTreeMap::new(),
        }
    }

    /// Handles records until [`Record::Shutdown`] or until the async side hangs up, then
    /// finishes every file.
    pub(super) fn run(mut self, mut records: mpsc::Receiver<Record>) {
        while let Some(record) = records.blocking_recv() {
            if let Record::Shutdown { at_ns } = record {
                self.close_all(at_ns, "shutdown");
                return;
            }
            self.handle(record);
        }
        self.close_all(robot_agent::runtime::now_ns(), "recorder stopped");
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
            Record::ServerEvent { event, log_ns } => {
                let robot = event.robot.clone();
                if let Some(open) = self.accepting(&robot, log_ns) {
                    let written = open.log.write_event(&event, log_ns, event.stamp_ns);
                    self.after_write(&robot, written, log_ns);
                }
            }
            Record::Flush => self.flush_all(),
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
                    eprintln!("recorder: ignoring {topic} of {robot} ({n} so far): {why}");
                }
                return;
            }
        };
        let Some(open) = self.accepting(robot, log_ns) else {
            return;
        };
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
                eprintln!("recorder: writing the session of {robot} failed, closing it: {e}");
                self.close(robot, at_ns, "write error");
                self.retry_ns.insert(robot.clone(), at_ns + RETRY_AFTER_NS);
            }
            // Validated before writing, so this is a bug in the check, not in the input.
            Err(e) => {
                RecorderStats::count(&self.stats().bad_payloads);
                eprintln!("recorder: message of {robot} not written: {e}");
            }
        }
    }

    fn session_for(&mut self, robot: &RobotId, at_ns: u64) -> Option<&mut OpenSession> {
        if !self.open.contains_key(robot) {
            if self.retry_ns.get(robot).is_some_and(|&t| at_ns < t) {
                return None;
            }
            match self.open_session(robot, at_ns) {
                Ok(open) => {
                    self.retry_ns.remove(robot);
                    self.open.insert(robot.clone(), open);
                }
                Err(e) => {
                    RecorderStats::count(&self.stats().write_errors);
                    eprintln!("recorder: cannot start a session of {robot}: {e}");
                    self.retry_ns.insert(robot.clone(), at_ns + RETRY_AFTER_NS);
                    return None;
                }
            }
        }
        self.open.get_mut(robot)
    }

    fn open_session(&self, robot: &RobotId, start_ns: u64) -> Result<OpenSession, OpenError> {
        let path_of = |id: &str| {
            self.data_dir
                .join(format!("{id}.{}", index::SESSION_EXTENSION))
        };
        let id = index::session_id(robot, start_ns, |id| {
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
        let sizer = file.try_clone().map_err(|source| OpenError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let metadata = BTreeMap::from([
            (log::METADATA_SESSION_ID.to_owned(), id.clone()),
            (log::METADATA_START_NS.to_owned(), start_ns.to_string()),
            ("source".to_owned(), METADATA_SOURCE.to_owned()),
        ]);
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
            id: id.clone(),
            robot: robot.clone(),
            start_ns,
            end_ns: None,
            bytes,
            messages: 0,
            path,
        });
        Ok(OpenSession {
            id,
            log,
            file: sizer,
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
                Ok(()) => self.sessions.update(&id, |s| {
                    s.bytes = bytes;
                    s.messages = messages;
                }),
                Err(e) => self.after_write(&robot, Err(e), robot_agent::runtime::now_ns()),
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
        if let Err(e) = finished {
            RecorderStats::count(&self.stats().write_errors);
            eprintln!(
                "recorder: session {} of {robot} could not be finished: {e}",
                open.id
            );
        }
        let bytes = file_len(&open.file);
        self.sessions.update(&open.id, |s| {
            s.end_ns = Some(at_ns.max(s.start_ns));
            s.bytes = bytes;
            s.messages = messages;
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
        let mut writer = Writer::new(dir.path().to_path_buf(), sessions.clone());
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
        writer.handle(Record::Flush);
        // 3 states, 3 transforms, 1 scene (all within a second), 1 command, 1 event.
        let flushed = only(&sessions);
        assert_eq!(flushed.messages, 9);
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
        assert_eq!(file.messages, 9);
        let end = file.session_end.expect("end record");
        assert_eq!(end[log::METADATA_END_REASON], "offline");
        assert_eq!(file.session[log::METADATA_SESSION_ID], closed.id);
    }

    #[test]
    fn stragglers_after_offline_are_dropped_and_later_messages_open_a_new_session() {
        let dir = tempfile::tempdir().expect("temp dir");
        let sessions = Sessions::default();
        let mut writer = Writer::new(dir.path().to_path_buf(), sessions.clone());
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
        let mut writer = Writer::new(missing.clone(), sessions.clone());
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

    #[test]
    fn a_state_naming_another_robot_than_its_key_is_refused() {
        let other = RobotId::new("r2").expect("id");
        let json = state_json(0, T0_NS);
        assert!(decode(&other, Topic::State, &json).is_err());
        assert!(decode(&robot(), Topic::State, &json).is_ok());
        assert!(decode(&robot(), Topic::Gains, b"{}").is_err());
    }
}
