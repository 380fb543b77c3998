//! Held commands (`POST /api/robots/{id}/cmd` with `duration_ms`): the server re-sends one
//! command within the robot's watchdog time until its duration is up, then stops the robot, so
//! that an autonomy computer sends one request instead of a 20 Hz stream. The robot's watchdog
//! stays the backstop: if this server dies mid-hold, the robot stops within its watchdog time.
//!
//! A hold ends at once, without its stop, when something newer takes over: another accepted
//! command for the robot (from anyone), a stop, an e-stop, the holder's lease going (released,
//! or taken by an admin), or the server shutting down. One hold per robot: a new one replaces
//! the old.

use proto::RobotId;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// Shortest and longest time between two re-sends: a third of the robot's watchdog time,
/// within these bounds.
const RESEND_MIN: Duration = Duration::from_millis(20);
/// See [`RESEND_MIN`].
const RESEND_MAX: Duration = Duration::from_millis(100);

/// How often to re-send a held command to a robot whose watchdog stops it after
/// `watchdog_ms`: three times per watchdog period, so one lost re-send does not stop it.
pub fn resend_period(watchdog_ms: u64) -> Duration {
    (Duration::from_millis(watchdog_ms) / 3).clamp(RESEND_MIN, RESEND_MAX)
}

/// The holds running now, one per robot; clones share them.
#[derive(Debug, Clone, Default)]
pub struct Holds {
    running: Arc<Mutex<HashMap<RobotId, (u64, CancellationToken)>>>,
    next_id: Arc<AtomicU64>,
    /// Parent of every hold's token: cancelled at shutdown.
    all: CancellationToken,
}

/// One hold's registration: its id and the token that ends it.
#[derive(Debug)]
pub struct Hold {
    /// Unique among this server's holds.
    pub id: u64,
    /// Cancelled when the hold is to end early.
    pub ended: CancellationToken,
}

impl Holds {
    fn map(&self) -> std::sync::MutexGuard<'_, HashMap<RobotId, (u64, CancellationToken)>> {
        // A poisoned lock only means a panic mid-update of plain data; keep going.
        self.running.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Registers a new hold of `robot`, ending the one it replaces.
    pub fn begin(&self, robot: &RobotId) -> Hold {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let ended = self.all.child_token();
        if let Some((_, old)) = self.map().insert(robot.clone(), (id, ended.clone())) {
            old.cancel();
        }
        Hold { id, ended }
    }

    /// Ends `robot`'s hold, if one runs.
    pub fn end(&self, robot: &RobotId) {
        if let Some((_, token)) = self.map().remove(robot) {
            token.cancel();
        }
    }

    /// Forgets hold `id` of `robot` once its task is done (a newer hold is left alone).
    pub fn finished(&self, robot: &RobotId, id: u64) {
        let mut map = self.map();
        if map.get(robot).is_some_and(|(running, _)| *running == id) {
            map.remove(robot);
        }
    }

    /// Whether `robot` has a hold running.
    pub fn is_held(&self, robot: &RobotId) -> bool {
        self.map().contains_key(robot)
    }

    /// Ends every hold (server shutdown).
    pub fn end_all(&self) {
        self.all.cancel();
        self.map().clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_new_hold_replaces_the_old_and_only_its_own_end_forgets_it() {
        let holds = Holds::default();
        let r = RobotId::new("r").expect("id");
        let first = holds.begin(&r);
        let second = holds.begin(&r);
        assert!(first.ended.is_cancelled() && !second.ended.is_cancelled());
        holds.finished(&r, first.id);
        assert!(holds.is_held(&r), "the old hold's end leaves the new one");
        holds.finished(&r, second.id);
        assert!(!holds.is_held(&r));
        let third = holds.begin(&r);
        holds.end(&r);
        assert!(third.ended.is_cancelled() && !holds.is_held(&r));
        let fourth = holds.begin(&r);
        holds.end_all();
        assert!(fourth.ended.is_cancelled());
    }

    #[test]
    fn re_sends_come_three_times_per_watchdog_period_within_bounds() {
        assert_eq!(resend_period(250), Duration::from_nanos(83_333_333));
        assert_eq!(resend_period(30), RESEND_MIN);
        assert_eq!(resend_period(5_000), RESEND_MAX);
    }
}
