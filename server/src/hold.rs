//! Held commands (`POST /api/robots/{id}/cmd` with `duration_ms`): the server re-sends one
//! command within the robot's watchdog time until its duration is up, then stops the robot, so
//! that an autonomy computer sends one request instead of a 20 Hz stream. The robot's watchdog
//! stays the backstop: if this server dies mid-hold, the robot stops within its watchdog time.
//!
//! A hold ends at once, without its stop, when something newer takes over: another accepted
//! command for the robot (from anyone), a stop, an e-stop, the holder's lease taken (by an
//! admin, or a teleop socket), or the server shutting down (which stops the robot itself). A
//! lease given up or lapsed ends it with its stop: nobody drives the robot then (see
//! [`crate::command::Commander`]). One hold per robot: a new one replaces the old. A hold that would begin after something newer took over (a stop relayed while the
//! held command was on its way) does not begin at all: every command that takes over counts in
//! [`Holds::take_over`], and [`Holds::begin`] takes the count its command saw.

use proto::RobotId;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// Shortest and longest time between two re-sends: a third of the robot's watchdog time,
/// within these bounds (the shortest keeps three re-sends per watchdog time down to a 15 ms
/// watchdog; a robot set shorter than that stops now and then between two).
const RESEND_MIN: Duration = Duration::from_millis(5);
/// See [`RESEND_MIN`].
const RESEND_MAX: Duration = Duration::from_millis(100);

/// How often to re-send a held command to a robot whose watchdog stops it after
/// `watchdog_ms`, under leases that last `lease` after each command: three times per watchdog
/// period (and per lease time), so one lost re-send does not stop it.
pub fn resend_period(watchdog_ms: u64, lease: Duration) -> Duration {
    (Duration::from_millis(watchdog_ms) / 3)
        .min(lease / 3)
        .clamp(RESEND_MIN, RESEND_MAX)
}

/// The holds running now, one per robot; clones share them.
#[derive(Debug, Clone, Default)]
pub struct Holds {
    running: Arc<Mutex<Running>>,
    next_id: Arc<AtomicU64>,
    /// Parent of every hold's token: cancelled at shutdown.
    all: CancellationToken,
}

/// Under one lock: each robot's hold, and how many times something took over its driving.
#[derive(Debug, Default)]
struct Running {
    holds: HashMap<RobotId, (u64, CancellationToken)>,
    takeovers: HashMap<RobotId, u64>,
}

/// What [`Holds::take_over`] counted: a hold may begin only if nothing took over since.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Takeover(u64);

/// One hold's registration: its id and the token that ends it.
#[derive(Debug)]
pub struct Hold {
    /// Unique among this server's holds.
    pub id: u64,
    /// Cancelled when the hold is to end early.
    pub ended: CancellationToken,
}

impl Holds {
    fn lock(&self) -> std::sync::MutexGuard<'_, Running> {
        // A poisoned lock only means a panic mid-update of plain data; keep going.
        self.running.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Something newer takes over `robot`'s driving (an accepted command, a stop, an e-stop),
    /// before it is relayed: ends the hold that runs, and counts it.
    pub fn take_over(&self, robot: &RobotId) -> Takeover {
        let mut running = self.lock();
        if let Some((_, token)) = running.holds.remove(robot) {
            token.cancel();
        }
        let count = running.takeovers.entry(robot.clone()).or_default();
        *count += 1;
        Takeover(*count)
    }

    /// Registers a new hold of `robot` for the command whose takeover was `after`, ending the
    /// one it replaces; `None` (no hold) if something took over since: a newer command or a
    /// stop was relayed while this one was on its way, and it stands.
    pub fn begin(&self, robot: &RobotId, after: Takeover) -> Option<Hold> {
        let mut running = self.lock();
        if running.takeovers.get(robot) != Some(&after.0) {
            return None;
        }
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let ended = self.all.child_token();
        if let Some((_, old)) = running.holds.insert(robot.clone(), (id, ended.clone())) {
            old.cancel();
        }
        Some(Hold { id, ended })
    }

    /// Ends `robot`'s hold, if one runs (and no hold decided before this may begin after it).
    pub fn end(&self, robot: &RobotId) {
        self.take_over(robot);
    }

    /// Forgets hold `id` of `robot` once its task is done (a newer hold is left alone).
    pub fn finished(&self, robot: &RobotId, id: u64) {
        let mut running = self.lock();
        if running
            .holds
            .get(robot)
            .is_some_and(|(current, _)| *current == id)
        {
            running.holds.remove(robot);
        }
    }

    /// Whether `robot` has a hold running.
    pub fn is_held(&self, robot: &RobotId) -> bool {
        self.lock().holds.contains_key(robot)
    }

    /// Ends every hold (server shutdown).
    pub fn end_all(&self) {
        self.all.cancel();
        self.lock().holds.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hold(holds: &Holds, r: &RobotId) -> Hold {
        let ticket = holds.take_over(r);
        holds.begin(r, ticket).expect("nothing took over")
    }

    #[test]
    fn a_new_hold_replaces_the_old_and_only_its_own_end_forgets_it() {
        let holds = Holds::default();
        let r = RobotId::new("r").expect("id");
        let first = hold(&holds, &r);
        let second = hold(&holds, &r);
        assert!(first.ended.is_cancelled() && !second.ended.is_cancelled());
        holds.finished(&r, first.id);
        assert!(holds.is_held(&r), "the old hold's end leaves the new one");
        holds.finished(&r, second.id);
        assert!(!holds.is_held(&r));
        let third = hold(&holds, &r);
        holds.end(&r);
        assert!(third.ended.is_cancelled() && !holds.is_held(&r));
        let fourth = hold(&holds, &r);
        holds.end_all();
        assert!(fourth.ended.is_cancelled());
    }

    #[test]
    fn a_hold_whose_command_was_overtaken_on_its_way_never_begins() {
        let holds = Holds::default();
        let (r, other) = (
            RobotId::new("r").expect("id"),
            RobotId::new("o").expect("id"),
        );
        // The held command is relayed; a stop takes over before its hold registers.
        let held = holds.take_over(&r);
        holds.take_over(&other);
        holds.end(&r);
        assert!(holds.begin(&r, held).is_none());
        assert!(!holds.is_held(&r));
        // Another robot's commands change nothing here.
        let held = holds.take_over(&r);
        holds.take_over(&other);
        assert!(holds.begin(&r, held).is_some());
    }

    #[test]
    fn re_sends_come_three_times_per_watchdog_period_within_bounds() {
        let lease = Duration::from_secs(2);
        assert_eq!(resend_period(250, lease), Duration::from_nanos(83_333_333));
        assert_eq!(resend_period(30, lease), Duration::from_millis(10));
        assert_eq!(resend_period(9, lease), RESEND_MIN);
        assert_eq!(resend_period(5_000, lease), RESEND_MAX);
        // A lease shorter than the watchdog time: three re-sends per lease time, so that the
        // hold keeps it.
        assert_eq!(
            resend_period(250, Duration::from_millis(60)),
            Duration::from_millis(20)
        );
    }
}
