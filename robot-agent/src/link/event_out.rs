//! The agent's outbox for events ([`EventOut`]): every event the link reports (e-stops,
//! watchdog stops, bad input, mode and gains changes, shutdown) goes out on the robot's `event`
//! key from a thread of its own, in order, and waits out network congestion instead of being
//! dropped.
//!
//! Why a thread: a congested link (a stalled or slow subscriber, the server's process stopped)
//! fills Zenoh's transmission queue. A put with the default congestion control, `Drop`, is then
//! lost after a millisecond, and the session log would miss, say, an e-stop. A put with `Block`
//! waits for room, which must never happen on the link's task: it is the task that takes
//! commands and e-stops. So the link hands encoded events to this outbox without waiting, and
//! the outbox's thread does the blocking puts. Zenoh bounds each wait: a link that stays full
//! for its `wait_before_close` (5 s by default) is closed, and Zenoh reconnects it.
//!
//! Events also go at data-high priority, one step above states: in Zenoh each priority has its
//! own queue, so a flood of states cannot fill the events' queue.

use super::LinkError;
use proto::{Event, Message};
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};
use std::time::Duration;
use zenoh::Session;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

/// Events encoded and waiting for the outbox's thread. Far more than a congested link gathers
/// in Zenoh's wait before it closes the link; only a flood of bad input could fill it.
pub const EVENT_QUEUE: usize = 256;
/// How long [`EventOut::close`] waits for the queued events to go out.
pub const CLOSE_PATIENCE: Duration = Duration::from_secs(1);
/// The priority of events: above states (`Data`), below commands and e-stops.
pub const EVENT_PRIORITY: Priority = Priority::DataHigh;

/// The outbox: a bounded queue to a thread that puts each event, in order.
pub struct EventOut {
    queue: SyncSender<Vec<u8>>,
    done: tokio::sync::oneshot::Receiver<()>,
    dropped: u64,
}

impl EventOut {
    /// Declares the publisher on `key` and starts the outbox's thread.
    pub async fn declare(session: &Session, key: String) -> Result<Self, LinkError> {
        let publisher = session
            .declare_publisher(key)
            .priority(EVENT_PRIORITY)
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(super::zerr)?;
        let (queue, events) = sync_channel::<Vec<u8>>(EVENT_QUEUE);
        let (finished, done) = tokio::sync::oneshot::channel();
        // The thread ends when the queue's sender is dropped (by `close` or with the outbox).
        // It is not joined: a put held by a stalled link must not hold up the agent's exit.
        std::thread::Builder::new()
            .name("event-out".into())
            .spawn(move || {
                for bytes in events {
                    if let Err(err) = publisher.put(bytes).wait() {
                        tracing::warn!("cannot publish event: {err}");
                    }
                }
                drop(publisher);
                let _ = finished.send(());
            })
            .map_err(|e| LinkError::Zenoh(format!("cannot start the event thread: {e}")))?;
        Ok(Self {
            queue,
            done,
            dropped: 0,
        })
    }

    /// Queues `event` without waiting. Returns `false` if it was dropped: the queue was full
    /// (counted, see [`EventOut::dropped`]) or the thread has ended.
    pub fn send(&mut self, event: &Event) -> bool {
        let bytes = match event.to_json() {
            Ok(bytes) => bytes,
            Err(err) => {
                tracing::error!("cannot encode event: {err}");
                return false;
            }
        };
        match self.queue.try_send(bytes) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                self.dropped += 1;
                // Once per power of two, so that a flood does not flood the log too.
                if self.dropped.is_power_of_two() {
                    tracing::warn!(
                        dropped = self.dropped,
                        "event queue full: {} events dropped so far",
                        self.dropped
                    );
                }
                false
            }
            Err(TrySendError::Disconnected(_)) => {
                tracing::error!("the event thread has ended; event not published");
                false
            }
        }
    }

    /// Events dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Closes the queue and waits, at most [`CLOSE_PATIENCE`], for what it holds to go out.
    /// Returns whether everything went out in time.
    pub async fn close(self) -> bool {
        let Self { queue, done, .. } = self;
        drop(queue);
        tokio::time::timeout(CLOSE_PATIENCE, done)
            .await
            .is_ok_and(|finished| finished.is_ok())
    }
}
