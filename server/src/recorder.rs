//! Session logs: one MCAP file per robot per stretch online, recorded from Zenoh and the
//! server's own events, indexed for `GET /api/sessions`.
//!
//! [`run`] is the async side: it follows liveliness and the `state`, `cmd` and `event` keys of
//! every robot, stamps each message with its receive time (the MCAP `log_time`) and hands it to
//! the writer thread ([`writer`]) over a bounded queue. The commands the server sends itself
//! come through the relay's [`Tap`] straight to that queue instead ([`tap`]). Writing,
//! compression and `fsync` never run on the Tokio runtime; when the thread falls behind,
//! messages are dropped and counted (never queued without bound), while the rarer liveliness,
//! flush and shutdown records wait for room so that no session is left open. [`index`] holds
//! the shared [`Sessions`] index, rebuilt from the data directory at start-up; files a crash
//! left unfinished are rewritten by [`recovery`] while recording goes on.
//!
//! A session opens when the robot's liveliness token appears (or its first message arrives)
//! and is finished (end metadata, summary, indexes) when the token goes away and at shutdown.
//! Files are flushed every [`FLUSH_PERIOD`], so a download of a file being recorded has every
//! message up to the last flush, and a server killed at any moment loses at most that much.
//! Files are also cut where an operator starts or ends a [`mission`], and where a file reaches
//! the split size or duration of [`RecorderSettings`].

pub mod index;
pub mod mission;
mod recovery;
pub mod tap;
mod writer;

pub use index::{RecorderStats, RecordingFailure, SessionInfo, Sessions, is_session_id};
pub use mission::{MissionAnswer, MissionChange, MissionError, MissionInbox, Missions};
pub use tap::{Intake, QUEUE_CAPACITY, Tap};
pub use writer::{LATE_GRACE_NS, RETRY_AFTER_NS};

use crate::config::RecorderSettings;
use bus::inbox::drop_oldest;
use proto::keys::{KeySpace, Topic};
use proto::{Event, MAX_PAYLOAD_BYTES, RobotId};
use recovery::Recovery;
use std::path::PathBuf;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc};
use tokio_util::sync::CancellationToken;
use writer::{Record, Writer};
use zenoh::Session;
use zenoh::sample::{Locality, Sample, SampleKind};

/// How often open files are flushed (and their listed size updated): the most a server killed
/// at a random moment loses, besides what was still queued for the writer.
pub const FLUSH_PERIOD: Duration = Duration::from_millis(500);
/// Messages of one kind the recorder may fall behind Zenoh by before it loses the oldest.
const DATA_INBOX: usize = 8192;

/// Why the recorder stopped.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// Zenoh refused a subscription.
    #[error("recorder: zenoh: {0}")]
    Zenoh(String),
    /// The data directory cannot be created, listed or written.
    #[error(
        "recorder: cannot record session logs in {path}: {source}. Check that the directory \
         is writable and has free space, or choose another with --data-dir"
    )]
    DataDir {
        /// The directory.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Another process records into the data directory.
    #[error(
        "recorder: another msmr-server records into {path} (it holds {path}/{LOCK_FILE}): two \
         servers on one data directory would each take the other's open files for crashed \
         ones. Stop it, or give this one its own --data-dir"
    )]
    Busy {
        /// The directory.
        path: String,
    },
    /// The writer thread could not start or panicked.
    #[error("recorder: writer thread: {0}")]
    Thread(String),
}

/// Records every robot's sessions into `data_dir` until `shutdown` fires, then finishes every
/// open file before returning. `server_events` carries events the server makes itself (lease
/// changes); each goes to the event topic of the robot it names. `sessions` is filled with the
/// files already in `data_dir` before anything new is recorded. `missions` brings the
/// operators' mission requests. `intake` is the writer thread's queue, whose [`Tap`]s record
/// the server's own commands.
#[allow(clippy::too_many_arguments)] // each is one of the recorder's inputs, named at the call
pub async fn run(
    session: Session,
    keys: KeySpace,
    data_dir: PathBuf,
    settings: RecorderSettings,
    mut server_events: broadcast::Receiver<Event>,
    mut missions: MissionInbox,
    sessions: Sessions,
    intake: Intake,
    shutdown: CancellationToken,
) -> Result<(), RecorderError> {
    let Intake {
        queue,
        records,
        clock,
    } = intake;
    // Subscribed while the data directory is indexed (recovering crashed files can take
    // seconds): what comes meanwhile waits in the writer's queue, which the writer takes up
    // once the index is complete (what does not fit is dropped and counted), rather than
    // being missed. No file is opened before the index is complete.
    let following_queue = queue.clone();
    let writer = start_writer(data_dir, settings, sessions.clone(), queue, records);
    let following = follow(
        &session,
        &keys,
        &following_queue,
        clock,
        Inputs {
            server_events: &mut server_events,
            missions: &mut missions.0,
        },
        &sessions,
        &shutdown,
    );
    tokio::pin!(writer, following);
    let (thread, recorded) = tokio::select! {
        started = &mut writer => (started?, following.await),
        // Shut down (or Zenoh gone) before the index was complete: the writer still starts,
        // to finish what it has.
        recorded = &mut following => (writer.await?, recorded),
    };
    let queue = thread.queue.clone();
    // Whatever ended the loop, the files are finished: shutdown first, then the thread's end.
    let stop = Record::Shutdown {
        at_ns: proto::clock::now_ns(),
    };
    // A closed queue means the thread is gone already; joining it tells why.
    let _unsent = queue.send(stop).await;
    drop(queue);
    let joined = thread.join().await;
    recorded.and(joined)
}

/// The writer thread and its queue.
struct WriterThread {
    queue: mpsc::Sender<Record>,
    handle: std::thread::JoinHandle<()>,
}

impl WriterThread {
    async fn join(self) -> Result<(), RecorderError> {
        let Self { queue, handle } = self;
        drop(queue);
        tokio::task::spawn_blocking(move || handle.join())
            .await
            .map_err(|e| RecorderError::Thread(e.to_string()))?
            .map_err(|_panic| RecorderError::Thread("panicked".into()))
    }
}

/// Creates the data directory, indexes what is in it, and starts the writer thread; returns
/// once the index is complete, so no new session can take an existing file's id.
async fn start_writer(
    data_dir: PathBuf,
    settings: RecorderSettings,
    sessions: Sessions,
    queue: mpsc::Sender<Record>,
    records: mpsc::Receiver<Record>,
) -> Result<WriterThread, RecorderError> {
    let (ready_tx, ready) = tokio::sync::oneshot::channel();
    let handle = std::thread::Builder::new()
        .name("msmr-recorder".into())
        .spawn(move || {
            let dir_error = |source| RecorderError::DataDir {
                path: data_dir.display().to_string(),
                source,
            };
            let started = std::fs::create_dir_all(&data_dir)
                .map_err(dir_error)
                .and_then(|()| lock_dir(&data_dir))
                .and_then(|lock| {
                    probe_writable(&data_dir)
                        .and_then(|()| index::scan_dir(&data_dir, &sessions))
                        .map(|report| (lock, report))
                        .map_err(dir_error)
                });
            // The directory stays this process's until the writer is done with it.
            let (_lock, indexed, unfinished) = match started {
                Ok((lock, report)) => {
                    for (path, why) in &report.skipped {
                        tracing::warn!("recorder: not indexing {}: {why}", path.display());
                    }
                    (Some(lock), Ok(()), report.unfinished)
                }
                Err(e) => {
                    tracing::error!("{e}");
                    (None, Err(e), Vec::new())
                }
            };
            let ok = indexed.is_ok();
            sessions.mark_indexed();
            // The receiver only goes away if `run` was dropped mid-start; nothing to tell then.
            let _unheard = ready_tx.send(indexed);
            if ok {
                // Crashed files are rewritten while the writer records what robots send.
                let recovery = Recovery::start(unfinished, sessions.clone());
                Writer::new(data_dir, sessions, settings).run(records);
                recovery.stop();
            }
        })
        .map_err(|e| RecorderError::Thread(e.to_string()))?;
    let thread = WriterThread { queue, handle };
    match ready.await {
        Ok(Ok(())) => Ok(thread),
        Ok(Err(e)) => {
            thread.join().await?;
            Err(e)
        }
        Err(_) => Err(thread
            .join()
            .await
            .err()
            .unwrap_or_else(|| RecorderError::Thread("stopped before indexing".into()))),
    }
}

/// The file in the data directory that the recording server holds locked.
pub const LOCK_FILE: &str = ".msmr.lock";
/// How long a lock held by another process is waited for: a server restarted at once may start
/// before the one it replaces has quite gone.
const LOCK_PATIENCE: std::time::Duration = std::time::Duration::from_secs(5);

/// Takes the data directory for this process (an exclusive lock on [`LOCK_FILE`], which the
/// system lets go when the process ends, however it ends): a second server recording into it
/// would take the first one's open files for crashed ones and "recover" them from under it.
fn lock_dir(dir: &std::path::Path) -> Result<std::fs::File, RecorderError> {
    let shown = || dir.display().to_string();
    let failed = |source| RecorderError::DataDir {
        path: shown(),
        source,
    };
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(dir.join(LOCK_FILE))
        .map_err(failed)?;
    let until = std::time::Instant::now() + LOCK_PATIENCE;
    loop {
        match file.try_lock() {
            Ok(()) => return Ok(file),
            Err(std::fs::TryLockError::WouldBlock) if std::time::Instant::now() < until => {
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(RecorderError::Busy { path: shown() });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(failed(e)),
        }
    }
}

/// Creates, writes, syncs and removes a file in `dir`: a directory that cannot take a session
/// file fails here, at start-up, rather than at the first robot.
fn probe_writable(dir: &std::path::Path) -> std::io::Result<()> {
    use std::io::Write;
    let probe = dir.join(".msmr-write-probe");
    let written = std::fs::File::create(&probe).and_then(|mut f| {
        f.write_all(b"msmr")?;
        f.sync_all()
    });
    let removed = std::fs::remove_file(&probe);
    written.and(removed)
}

/// What the recorder hears besides Zenoh.
struct Inputs<'a> {
    /// Events the server makes itself.
    server_events: &'a mut broadcast::Receiver<Event>,
    /// Operators' mission requests.
    missions: &'a mut mpsc::Receiver<mission::MissionRequest>,
}

/// The subscription loop; returns when `shutdown` fires, Zenoh closes, or the thread is gone.
async fn follow(
    session: &Session,
    keys: &KeySpace,
    queue: &mpsc::Sender<Record>,
    clock: tap::LogClock,
    inputs: Inputs<'_>,
    sessions: &Sessions,
    shutdown: &CancellationToken,
) -> Result<(), RecorderError> {
    let Inputs {
        server_events,
        missions,
    } = inputs;
    let zerr = |e: zenoh::Error| RecorderError::Zenoh(e.to_string());
    // Data subscribers first, then liveliness with history: a robot already online is seen
    // as a put at once, and none of its messages after that is missed.
    // Drop-oldest inboxes: a recorder that falls behind loses (and counts) messages; it never
    // blocks whoever publishes them (see `bus::inbox`). Commands from other processes only:
    // the server's own reach the writer through the relay's tap.
    let mut states = session
        .declare_subscriber(keys.all(Topic::State))
        .with(drop_oldest(DATA_INBOX))
        .await
        .map_err(zerr)?;
    let mut cmds = session
        .declare_subscriber(keys.all(Topic::Cmd))
        .allowed_origin(Locality::Remote)
        .with(drop_oldest(DATA_INBOX))
        .await
        .map_err(zerr)?;
    let mut events = session
        .declare_subscriber(keys.all(Topic::Event))
        .with(drop_oldest(DATA_INBOX))
        .await
        .map_err(zerr)?;
    let mut alive = session
        .liveliness()
        .declare_subscriber(keys.all_alive())
        .history(true)
        .with(drop_oldest(DATA_INBOX))
        .await
        .map_err(zerr)?;
    let lost = [
        states.dropped_counter(),
        cmds.dropped_counter(),
        events.dropped_counter(),
        alive.dropped_counter(),
    ];
    let mut flush = tokio::time::interval(FLUSH_PERIOD);
    flush.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut server_events_open = true;
    let mut missions_open = true;
    let stats = sessions.stats();
    loop {
        let record = tokio::select! {
            () = shutdown.cancelled() => {
                // The server's last events (the leases released at shutdown) were sent before
                // the shutdown: record what is queued.
                while let Ok(event) = server_events.try_recv() {
                    let log_ns = clock.stamp(proto::clock::now_ns());
                    if !hand_over(queue, Record::ServerEvent { event, log_ns }, stats).await {
                        break;
                    }
                }
                return Ok(());
            }
            _ = flush.tick() => {
                let lost_now: u64 = lost.iter().map(|c| c.swap(0, std::sync::atomic::Ordering::Relaxed)).sum();
                if lost_now > 0 {
                    stats.dropped.fetch_add(lost_now, std::sync::atomic::Ordering::Relaxed);
                    tracing::warn!("recorder: fell behind Zenoh; {lost_now} messages not recorded");
                }
                Some(Record::Flush { at_ns: proto::clock::now_ns() })
            }
            sample = alive.recv() => {
                let Some(sample) = sample else { return Ok(()) };
                liveliness(keys, &sample, clock.stamp(proto::clock::now_ns()))
            }
            sample = states.recv() => {
                let Some(sample) = sample else { return Ok(()) };
                data(keys, &sample, clock.stamp(proto::clock::now_ns()), stats)
            }
            sample = cmds.recv() => {
                let Some(sample) = sample else { return Ok(()) };
                data(keys, &sample, clock.stamp(proto::clock::now_ns()), stats)
            }
            sample = events.recv() => {
                let Some(sample) = sample else { return Ok(()) };
                data(keys, &sample, clock.stamp(proto::clock::now_ns()), stats)
            }
            request = missions.recv(), if missions_open => match request {
                Some(request) => Some(Record::Mission(request)),
                None => {
                    missions_open = false;
                    None
                }
            },
            event = server_events.recv(), if server_events_open => match event {
                Ok(event) => Some(Record::ServerEvent {
                    event,
                    log_ns: clock.stamp(proto::clock::now_ns()),
                }),
                Err(broadcast::error::RecvError::Lagged(missed)) => {
                    stats.dropped.fetch_add(missed, std::sync::atomic::Ordering::Relaxed);
                    tracing::warn!("recorder: fell behind the server's events, {missed} not recorded");
                    None
                }
                Err(broadcast::error::RecvError::Closed) => {
                    server_events_open = false;
                    None
                }
            },
        };
        let Some(record) = record else { continue };
        if !hand_over(queue, record, stats).await {
            return Ok(());
        }
    }
}

/// Queues a record; data is dropped (and counted) when the queue is full, the rest waits for
/// room. Returns false once the writer thread is gone.
async fn hand_over(queue: &mpsc::Sender<Record>, record: Record, stats: &RecorderStats) -> bool {
    let droppable = matches!(record, Record::Sample { .. } | Record::ServerEvent { .. });
    if !droppable {
        return queue.send(record).await.is_ok();
    }
    match queue.try_send(record) {
        Ok(()) => true,
        Err(mpsc::error::TrySendError::Full(_)) => {
            stats.writer_behind();
            true
        }
        Err(mpsc::error::TrySendError::Closed(_)) => false,
    }
}

fn liveliness(keys: &KeySpace, sample: &Sample, at_ns: u64) -> Option<Record> {
    match keys.parse(sample.key_expr().as_str()) {
        Ok((robot, Topic::Alive)) => Some(match sample.kind() {
            SampleKind::Put => Record::Online { robot, at_ns },
            SampleKind::Delete => Record::Offline { robot, at_ns },
        }),
        _ => {
            tracing::debug!("recorder: ignoring liveliness on {}", sample.key_expr());
            None
        }
    }
}

fn data(keys: &KeySpace, sample: &Sample, log_ns: u64, stats: &RecorderStats) -> Option<Record> {
    let parsed: Option<(RobotId, Topic)> = keys.parse(sample.key_expr().as_str()).ok();
    let payload = sample.payload();
    let Some((robot, topic)) = parsed.filter(|_| payload.len() <= MAX_PAYLOAD_BYTES) else {
        // Not worth a line each: an oversized or misaddressed payload is a client's bug.
        RecorderStats::count(&stats.bad_payloads);
        return None;
    };
    Some(Record::Sample {
        robot,
        topic,
        payload: payload.to_bytes().into_owned(),
        log_ns,
    })
}
