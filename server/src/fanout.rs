//! Telemetry fan-out: each robot's states, as the JSON text that arrived, to every viewer.
//!
//! One [`tokio::sync::broadcast`] channel per robot is the set of per-viewer queues: each
//! viewer has [`VIEWER_QUEUE`] frames of room, the relay never waits for a viewer, and a viewer
//! that falls behind loses its oldest frames and is told how many ([`Viewer::next`]), which the
//! hub counts. A frame is reference-counted, so a hundred viewers share one copy of the text.

use axum::extract::ws::Utf8Bytes;
use proto::RobotId;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, RwLock};
use tokio::sync::broadcast;

/// Frames a viewer may fall behind before it loses the oldest: 8 states, 160 ms at 50 Hz.
pub const VIEWER_QUEUE: usize = 8;

/// One state as JSON text, shared by every viewer.
pub type Frame = Utf8Bytes;

/// Counters of the whole hub, since start-up.
#[derive(Debug, Default)]
struct Counters {
    published: AtomicU64,
    delivered: AtomicU64,
    dropped: AtomicU64,
}

/// What the hub has done, for `GET /api/stats` and the benchmarks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, utoipa::ToSchema)]
pub struct FanoutStats {
    /// Viewers connected now.
    pub viewers: usize,
    /// States offered to viewers.
    pub published: u64,
    /// Frames handed to viewers' sockets.
    pub delivered: u64,
    /// Frames slow viewers lost (oldest first).
    pub dropped: u64,
}

/// The telemetry hub; clones share it.
#[derive(Debug, Clone, Default)]
pub struct Fanout {
    robots: Arc<RwLock<HashMap<RobotId, broadcast::Sender<Frame>>>>,
    counters: Arc<Counters>,
}

impl Fanout {
    /// Offers one state to the robot's viewers; never waits.
    pub fn publish(&self, robot: &RobotId, frame: Frame) {
        let robots = self.robots.read().unwrap_or_else(|e| e.into_inner());
        if let Some(tx) = robots.get(robot) {
            // An error only means no viewer is connected now.
            if tx.send(frame).is_ok() {
                self.counters.published.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// A new viewer of `robot`, starting with the next state. The queues of robots nobody
    /// watches any more are dropped when another robot's is made (states for a robot without
    /// one go nowhere, as they would to a queue without viewers).
    pub fn watch(&self, robot: &RobotId) -> Viewer {
        let mut robots = self.robots.write().unwrap_or_else(|e| e.into_inner());
        if !robots.contains_key(robot) {
            robots.retain(|_, tx| tx.receiver_count() > 0);
        }
        let rx = robots
            .entry(robot.clone())
            .or_insert_with(|| broadcast::channel(VIEWER_QUEUE).0)
            .subscribe();
        Viewer {
            rx,
            counters: self.counters.clone(),
        }
    }

    /// The counters, and the viewers connected now.
    pub fn stats(&self) -> FanoutStats {
        let viewers = self
            .robots
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .values()
            .map(broadcast::Sender::receiver_count)
            .sum();
        FanoutStats {
            viewers,
            published: self.counters.published.load(Ordering::Relaxed),
            delivered: self.counters.delivered.load(Ordering::Relaxed),
            dropped: self.counters.dropped.load(Ordering::Relaxed),
        }
    }
}

/// One viewer's queue.
#[derive(Debug)]
pub struct Viewer {
    rx: broadcast::Receiver<Frame>,
    counters: Arc<Counters>,
}

impl Viewer {
    /// The next frame, skipping (and counting) the ones this viewer was too slow for; `None`
    /// when the hub is gone.
    pub async fn next(&mut self) -> Option<Frame> {
        loop {
            match self.rx.recv().await {
                Ok(frame) => {
                    self.counters.delivered.fetch_add(1, Ordering::Relaxed);
                    return Some(frame);
                }
                Err(broadcast::error::RecvError::Lagged(lost)) => {
                    self.counters.dropped.fetch_add(lost, Ordering::Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    }

    /// Gives up on a viewer that stopped taking frames: every frame it has not received
    /// (queued, or already lost without its knowing) counts as dropped now, not never.
    pub fn abandon(self) {
        let unreceived = u64::try_from(self.rx.len()).unwrap_or(u64::MAX);
        self.counters
            .dropped
            .fetch_add(unreceived, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot() -> RobotId {
        RobotId::new("r").expect("id")
    }

    #[tokio::test]
    async fn an_abandoned_viewer_counts_everything_it_never_received() {
        let hub = Fanout::default();
        let stuck = hub.watch(&robot());
        for i in 0..20 {
            hub.publish(&robot(), Frame::from(format!("{i}")));
        }
        assert_eq!(
            hub.stats().dropped,
            0,
            "a stuck viewer's losses are not known yet"
        );
        stuck.abandon();
        let stats = hub.stats();
        assert_eq!((stats.dropped, stats.viewers), (20, 0));
    }

    #[tokio::test]
    async fn a_slow_viewer_loses_its_oldest_frames_and_the_others_lose_nothing() {
        let hub = Fanout::default();
        let mut slow = hub.watch(&robot());
        let mut fast = hub.watch(&robot());
        assert_eq!(hub.stats().viewers, 2);
        let total = VIEWER_QUEUE as u64 + 5;
        for i in 0..total {
            hub.publish(&robot(), Frame::from(format!("{i}")));
            assert_eq!(fast.next().await.as_deref(), Some(format!("{i}").as_str()));
        }
        // The slow viewer gets the newest VIEWER_QUEUE frames, the first one being 5.
        assert_eq!(slow.next().await.as_deref(), Some("5"));
        let stats = hub.stats();
        assert_eq!(stats.published, total);
        assert_eq!(stats.dropped, 5);
        assert_eq!(stats.delivered, total + 1);
        drop(slow);
        assert_eq!(hub.stats().viewers, 1);
    }

    #[tokio::test]
    async fn the_queues_of_robots_nobody_watches_any_more_go() {
        let hub = Fanout::default();
        let mut kept = hub.watch(&robot());
        for k in 0..1000 {
            drop(hub.watch(&RobotId::new(&format!("gone-{k}")).expect("id")));
        }
        let queues = || hub.robots.read().expect("robots").len();
        // The one watched, and the last one asked for.
        assert_eq!(queues(), 2);
        hub.publish(&robot(), Frame::from("still"));
        assert_eq!(kept.next().await.as_deref(), Some("still"));
        drop(kept);
        drop(hub.watch(&RobotId::new("next").expect("id")));
        assert_eq!(queues(), 1);
    }

    #[tokio::test]
    async fn states_of_a_robot_nobody_watches_go_nowhere() {
        let hub = Fanout::default();
        hub.publish(&robot(), Frame::from("x"));
        assert_eq!(hub.stats().published, 0);
        let mut viewer = hub.watch(&RobotId::new("other").expect("id"));
        hub.publish(&robot(), Frame::from("y"));
        hub.publish(&RobotId::new("other").expect("id"), Frame::from("z"));
        assert_eq!(viewer.next().await.as_deref(), Some("z"));
    }
}
