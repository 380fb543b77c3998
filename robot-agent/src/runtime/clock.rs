//! Where the control loop takes its time from: the system's clocks on the robot, a clock that
//! moves only when told to in the simulator and in tests. The tick reads nothing else, so the
//! same tick runs in real time and as fast as the machine allows.

use proto::clock::{monotonic_ns, now_ns};

/// One reading of a clock.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Now {
    /// Monotonic ns (the watchdog's time; [`proto::clock::monotonic_ns`] on the robot).
    pub monotonic_ns: u64,
    /// ns since the Unix epoch (the stamps of states and events).
    pub wall_ns: u64,
}

/// A source of time for the loop.
pub trait Clock: Send {
    /// The time now.
    fn now(&self) -> Now;
}

/// The system's clocks: what a robot runs on.
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now(&self) -> Now {
        Now {
            monotonic_ns: monotonic_ns(),
            wall_ns: now_ns(),
        }
    }
}

/// A clock that stands until it is advanced: simulated time.
#[derive(Debug, Clone, Copy, Default)]
pub struct ManualClock {
    now: Now,
}

impl ManualClock {
    /// A clock reading `start`.
    pub fn starting_at(start: Now) -> Self {
        Self { now: start }
    }

    /// Moves both readings on by `ns`.
    pub fn advance_ns(&mut self, ns: u64) {
        self.now.monotonic_ns = self.now.monotonic_ns.saturating_add(ns);
        self.now.wall_ns = self.now.wall_ns.saturating_add(ns);
    }

    /// Steps the wall clock alone back by `ns`, as NTP may step a system clock.
    pub fn step_wall_back_ns(&mut self, ns: u64) {
        self.now.wall_ns = self.now.wall_ns.saturating_sub(ns);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Now {
        self.now
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manual_clock_moves_only_when_advanced() {
        let mut c = ManualClock::starting_at(Now {
            monotonic_ns: 5,
            wall_ns: 1_000,
        });
        assert_eq!(c.now(), c.now());
        c.advance_ns(10);
        assert_eq!(
            c.now(),
            Now {
                monotonic_ns: 15,
                wall_ns: 1_010
            }
        );
    }

    #[test]
    fn the_system_clock_reads_both_clocks() {
        let a = SystemClock.now();
        let b = SystemClock.now();
        assert!(b.monotonic_ns >= a.monotonic_ns);
        assert!(a.wall_ns > 1_735_689_600_000_000_000);
    }
}
