//! The safety supervisor: which mode the robot is in and what the control law may do.
//!
//! A pure state machine with time passed in. Priorities, highest first:
//! 1. **e-stop**: latched by any engage, cleared only by an explicit release; zero wheels.
//! 2. **fault**: a sensor or the drive is implausible or silent; zero wheels while it lasts,
//!    and afterwards the robot waits for a fresh command.
//! 3. **watchdog**: no command for `watchdog_ns`; zero wheels until the next valid command.
//!    Once the robot has stood still for [`SETTLE_NS`] after the stop, it is back to **idle**
//!    (the stop stays an event), so a robot left alone does not read "watchdog" for hours.
//! 4. **teleop** / **api**: the newest command's source drives the robot.
//! 5. **idle**: nothing commanded yet.

use crate::control::kinematics::Twist;

pub use proto::Source;
/// The robot's mode: the contract's `RobotState.mode`, used as is.
pub use proto::state::Mode;

/// How long a robot stopped by its watchdog stays in `watchdog` at least, standing still,
/// before it reads `idle` again, ns (long enough for every viewer to see why it stopped).
pub const SETTLE_NS: u64 = 1_000_000_000;

/// Something the supervisor noticed, for the `event` key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Notice {
    /// The mode changed.
    ModeChanged {
        /// Before.
        from: Mode,
        /// After.
        to: Mode,
    },
}

/// What the control loop must do this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Run the law on this request for the front module.
    Drive(Twist),
    /// Command zero wheel speed.
    Halt,
}

/// The supervisor's state.
#[derive(Debug, Clone, PartialEq)]
pub struct Supervisor {
    watchdog_ns: u64,
    mode: Mode,
    estop: bool,
    fault: bool,
    /// The newest valid command and when it arrived.
    command: Option<(Twist, Source, u64)>,
    /// When the watchdog last stopped the robot.
    watchdog_since: Option<u64>,
}

impl Supervisor {
    /// A supervisor that stops the robot after `watchdog_ns` without commands.
    pub fn new(watchdog_ns: u64) -> Self {
        Self {
            watchdog_ns,
            mode: Mode::Idle,
            estop: false,
            fault: false,
            command: None,
            watchdog_since: None,
        }
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// A validated command arrived at `now_ns` (monotonic time, as for [`Supervisor::tick`]).
    pub fn command(&mut self, cmd: Twist, source: Source, now_ns: u64) {
        self.command = Some((cmd, source, now_ns));
    }

    /// An e-stop engage (`true`) or release (`false`).
    pub fn estop(&mut self, engage: bool) {
        self.estop = engage;
        if !engage {
            // Leaving e-stop never resumes an old command: wait for a fresh one.
            self.command = None;
        }
    }

    /// The robot stands still at `now_ns` (every wheel at rest): after a watchdog stop of at
    /// least [`SETTLE_NS`], the stale command is forgotten and the next tick reads `idle`.
    pub fn standing_still(&mut self, now_ns: u64) {
        if self.mode == Mode::Watchdog
            && self
                .watchdog_since
                .is_some_and(|since| now_ns.saturating_sub(since) >= SETTLE_NS)
        {
            self.command = None;
        }
    }

    /// Whether an e-stop is latched.
    pub fn estop_engaged(&self) -> bool {
        self.estop
    }

    /// Decides this tick's action at `now_ns` (a monotonic clock's ns: the system clock steps,
    /// and a step back would hold the watchdog off), given whether a fault is present; returns the
    /// action and a notice when the mode changed.
    pub fn tick(&mut self, now_ns: u64, fault_present: bool) -> (Action, Option<Notice>) {
        if fault_present {
            self.fault = true;
        } else if self.fault {
            self.fault = false;
            self.command = None;
        }
        let (mode, action) = if self.estop {
            (Mode::Estop, Action::Halt)
        } else if self.fault {
            (Mode::Fault, Action::Halt)
        } else {
            match self.command {
                None => (Mode::Idle, Action::Halt),
                Some((_, _, at)) if now_ns.saturating_sub(at) > self.watchdog_ns => {
                    (Mode::Watchdog, Action::Halt)
                }
                Some((cmd, Source::Teleop, _)) => (Mode::Teleop, Action::Drive(cmd)),
                Some((cmd, Source::Api, _)) => (Mode::Api, Action::Drive(cmd)),
            }
        };
        let notice = (mode != self.mode).then_some(Notice::ModeChanged {
            from: self.mode,
            to: mode,
        });
        if mode == Mode::Watchdog && self.mode != Mode::Watchdog {
            self.watchdog_since = Some(now_ns);
        }
        self.mode = mode;
        (action, notice)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const GO: Twist = Twist::new(0.1, 0.0);

    #[test]
    fn idle_until_commanded_then_driven() {
        let mut s = Supervisor::new(250 * MS);
        assert_eq!(s.tick(0, false).0, Action::Halt);
        assert_eq!(s.mode(), Mode::Idle);
        s.command(GO, Source::Teleop, 10 * MS);
        let (action, notice) = s.tick(10 * MS, false);
        assert_eq!(action, Action::Drive(GO));
        assert_eq!(
            notice,
            Some(Notice::ModeChanged {
                from: Mode::Idle,
                to: Mode::Teleop
            })
        );
    }

    #[test]
    fn watchdog_trips_after_silence_and_the_next_command_resumes() {
        let mut s = Supervisor::new(250 * MS);
        s.command(GO, Source::Api, 0);
        assert_eq!(s.tick(250 * MS, false).0, Action::Drive(GO));
        let (action, notice) = s.tick(251 * MS, false);
        assert_eq!(action, Action::Halt);
        assert_eq!(
            notice,
            Some(Notice::ModeChanged {
                from: Mode::Api,
                to: Mode::Watchdog
            })
        );
        assert_eq!(s.tick(400 * MS, false), (Action::Halt, None));
        s.command(GO, Source::Api, 500 * MS);
        assert_eq!(s.tick(500 * MS, false).0, Action::Drive(GO));
    }

    #[test]
    fn a_robot_stopped_by_its_watchdog_reads_idle_once_it_has_stood_still() {
        let mut s = Supervisor::new(250 * MS);
        s.command(GO, Source::Api, 0);
        s.tick(251 * MS, false);
        assert_eq!(s.mode(), Mode::Watchdog);
        // Still moving, or not long enough: watchdog it stays.
        s.standing_still(251 * MS + SETTLE_NS - 1);
        assert_eq!(s.tick(300 * MS, false).1, None);
        assert_eq!(s.mode(), Mode::Watchdog);
        s.standing_still(251 * MS + SETTLE_NS);
        let (action, notice) = s.tick(251 * MS + SETTLE_NS, false);
        assert_eq!(action, Action::Halt);
        assert_eq!(
            notice,
            Some(Notice::ModeChanged {
                from: Mode::Watchdog,
                to: Mode::Idle
            })
        );
        // Standing still outside a watchdog stop changes nothing.
        s.command(GO, Source::Api, 2_000 * MS);
        s.standing_still(2_000 * MS + 2 * SETTLE_NS);
        assert_eq!(s.tick(2_000 * MS, false).0, Action::Drive(GO));
    }

    #[test]
    fn estop_wins_and_latches_until_released() {
        let mut s = Supervisor::new(250 * MS);
        s.command(GO, Source::Teleop, 0);
        s.estop(true);
        for t in 0..10 {
            s.command(GO, Source::Teleop, t * MS);
            assert_eq!(s.tick(t * MS, false).0, Action::Halt);
            assert_eq!(s.mode(), Mode::Estop);
        }
        s.estop(false);
        // Released: the old command does not resume by itself.
        assert_eq!(s.tick(11 * MS, false).0, Action::Halt);
        assert_eq!(s.mode(), Mode::Idle);
        s.command(GO, Source::Teleop, 12 * MS);
        assert_eq!(s.tick(12 * MS, false).0, Action::Drive(GO));
    }

    #[test]
    fn fault_stops_and_waits_for_a_fresh_command() {
        let mut s = Supervisor::new(250 * MS);
        s.command(GO, Source::Api, 0);
        assert_eq!(s.tick(MS, true).0, Action::Halt);
        assert_eq!(s.mode(), Mode::Fault);
        assert_eq!(s.tick(2 * MS, false).0, Action::Halt);
        assert_eq!(s.mode(), Mode::Idle);
        s.command(GO, Source::Api, 3 * MS);
        assert_eq!(s.tick(3 * MS, false).0, Action::Drive(GO));
    }

    #[test]
    fn estop_beats_fault() {
        let mut s = Supervisor::new(250 * MS);
        s.estop(true);
        s.tick(0, true);
        assert_eq!(s.mode(), Mode::Estop);
    }
}
