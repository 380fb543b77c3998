//! The recorder's intake: the writer thread's queue and the log clock, made before anything
//! runs, and the [`Tap`] through which the server's relay records the commands it sends.
//!
//! The server's own commands do not come back to the recorder through Zenoh: its `cmd`
//! subscriber hears other processes only ([`zenoh::sample::Locality::Remote`]), and the relay
//! hands each command it has put straight to the writer thread's queue. Delivered through
//! Zenoh, each one went through a subscriber in the same session and woke the recorder's task
//! on another worker thread: about a seventh of the server's CPU time per HTTP command
//! (`cargo bench -p msmr-tests --bench http_api`).

use super::index::Sessions;
use super::writer::Record;
use proto::{DriveCommand, RobotId};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use tokio::sync::mpsc;

/// Records the writer thread may be behind by: about 40 s of one robot's 50 Hz state, or 4 s
/// of ten robots with their commands and Foxglove messages.
pub const QUEUE_CAPACITY: usize = 2048;

/// Log times in the order messages arrive, shared by everyone who stamps them: the system
/// clock, but never earlier than the last stamp given, so a file's log times stay ordered even
/// if the clock steps back.
#[derive(Debug, Clone, Default)]
pub(super) struct LogClock(Arc<AtomicU64>);

impl LogClock {
    /// The stamp for a message arriving at `now_ns`.
    pub(super) fn stamp(&self, now_ns: u64) -> u64 {
        self.0.fetch_max(now_ns, Ordering::Relaxed).max(now_ns)
    }
}

/// The writer thread's queue and the log clock (see the module docs); [`super::run`] takes it.
#[derive(Debug)]
pub struct Intake {
    pub(super) queue: mpsc::Sender<Record>,
    pub(super) records: mpsc::Receiver<Record>,
    pub(super) clock: LogClock,
}

impl Default for Intake {
    fn default() -> Self {
        let (queue, records) = mpsc::channel(QUEUE_CAPACITY);
        Self {
            queue,
            records,
            clock: LogClock::default(),
        }
    }
}

impl Intake {
    /// A tap into this intake; `sessions` counts what it drops.
    pub fn tap(&self, sessions: &Sessions) -> Tap {
        Tap {
            queue: self.queue.clone(),
            clock: self.clock.clone(),
            sessions: sessions.clone(),
        }
    }
}

/// Records the commands the server itself sends (see the module docs). Never blocks: when the
/// writer thread is behind, the command is dropped and counted, like any other message.
#[derive(Debug, Clone)]
pub struct Tap {
    queue: mpsc::Sender<Record>,
    clock: LogClock,
    sessions: Sessions,
}

impl Tap {
    /// Records `cmd`, just put on `robot`'s `cmd` key.
    pub fn command(&self, robot: &RobotId, cmd: &DriveCommand) {
        let record = Record::Command {
            robot: robot.clone(),
            cmd: *cmd,
            log_ns: self.clock.stamp(proto::clock::now_ns()),
        };
        match self.queue.try_send(record) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(_)) => self.sessions.stats().writer_behind(),
            // The recorder has finished (shutdown) or never started: nothing records anymore.
            Err(mpsc::error::TrySendError::Closed(_)) => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_times_never_go_back() {
        let clock = LogClock::default();
        let shared = clock.clone();
        assert_eq!(clock.stamp(100), 100);
        // The system clock stepped back 50 ns: the stamp stays at 100, for every holder.
        assert_eq!(shared.stamp(50), 100);
        assert_eq!(clock.stamp(120), 120);
        assert_eq!(shared.stamp(110), 120);
    }

    #[test]
    fn a_full_queue_drops_and_counts_a_command() {
        let intake = Intake::default();
        let sessions = Sessions::default();
        let tap = intake.tap(&sessions);
        let robot = RobotId::new("r1").expect("id");
        let cmd = DriveCommand {
            v: 0.1,
            omega: 0.0,
            seq: None,
            source: proto::Source::Api,
            sent_ns: None,
        };
        for _ in 0..QUEUE_CAPACITY + 3 {
            tap.command(&robot, &cmd);
        }
        assert_eq!(sessions.stats().dropped.load(Ordering::Relaxed), 3);
        let mut records = intake.records;
        let Ok(Record::Command {
            robot: r, cmd: c, ..
        }) = records.try_recv()
        else {
            panic!("the first command is queued");
        };
        assert_eq!((r, c), (robot, cmd));
    }
}
