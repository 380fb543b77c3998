//! One control tick on simulated time: the supervisor's rules as the loop applies them to a
//! drive (watchdog, e-stop, faults), tick by tick and to the nanosecond, faster than real time
//! and without sleeping.

use robot_agent::control::controller::{Controller, Strategy};
use robot_agent::control::kinematics::{Twist, WheelPair};
use robot_agent::params::Params;
use robot_agent::plant::{self, Drive, DriveError, PlantKind, Reading};
use robot_agent::runtime::supervisor::SETTLE_NS;
use robot_agent::runtime::{
    Clock, EstopInputChange, FaultReason, Input, LoopCore, LoopEvent, ManualClock, Mode, Now,
    Source,
};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A loop over the kinematic plant at rest, on a clock that starts at a plausible date.
struct Bench {
    core: LoopCore<ManualClock>,
    events: Vec<LoopEvent>,
    period_ns: u64,
}

impl Bench {
    fn new(drive: Box<dyn Drive>) -> Self {
        let params = Params::default();
        let strategy = Strategy {
            shaping: true,
            ..Strategy::default()
        };
        let controller =
            Controller::new(&params, strategy, nalgebra::Isometry2::identity(), 0.0).expect("ok");
        let clock = ManualClock::starting_at(Now {
            monotonic_ns: 1_000,
            wall_ns: 1_765_000_000_000_000_000,
        });
        Self {
            core: LoopCore::new(&params, controller, drive, clock),
            events: Vec::new(),
            period_ns: (params.control_period_s() * 1e9).round() as u64,
        }
    }

    fn kinematic() -> Self {
        Self::new(plant::build(PlantKind::Kinematic, &Params::default(), 0.0))
    }

    /// A command received now.
    fn command(&self, v: f64, seq: u64) -> Input {
        let now = self.core.clock().now();
        Input::Command {
            cmd: Twist::new(v, 0.0),
            source: Source::Teleop,
            seq: Some(seq),
            sent_ns: None,
            received_ns: now.wall_ns,
            received_monotonic_ns: now.monotonic_ns,
        }
    }

    /// One tick with `inputs`, then one period on.
    fn tick(&mut self, inputs: impl IntoIterator<Item = Input>) {
        let events = &mut self.events;
        self.core.tick(inputs, |e| events.push(e));
        self.core.clock_mut().advance_ns(self.period_ns);
    }

    fn mode(&self) -> Mode {
        self.core.snapshot().mode
    }

    fn wheels_zero(&self) -> bool {
        let s = self.core.snapshot();
        s.wheel_cmd_rad_s[..s.modules]
            .iter()
            .all(|w| w.right == 0.0 && w.left == 0.0)
    }

    /// When the loop entered `mode` (its event's stamp), if it did.
    fn entered(&self, mode: Mode) -> Option<u64> {
        self.events.iter().rev().find_map(|e| match *e {
            LoopEvent::Mode { to, stamp_ns, .. } if to == mode => Some(stamp_ns),
            _ => None,
        })
    }
}

#[test]
fn silence_stops_the_wheels_on_the_first_tick_past_the_watchdog() {
    let mut b = Bench::kinematic();
    b.tick([]);
    assert_eq!(b.mode(), Mode::Idle);
    assert!(b.wheels_zero());
    // A command every other tick for half a second: the robot drives.
    let mut last_received = 0;
    for seq in 0..50u64 {
        if seq % 2 == 0 {
            last_received = b.core.clock().now().wall_ns;
            let cmd = b.command(0.1, seq);
            b.tick([cmd]);
        } else {
            b.tick([]);
        }
    }
    let s = *b.core.snapshot();
    assert_eq!(s.mode, Mode::Teleop);
    assert!(s.twists[0].v_m_s > 0.05, "{:?}", s.twists[0]);
    let last = s.last_cmd.expect("a command was applied");
    assert_eq!(last.seq, Some(48));
    assert_eq!(
        last.applied_ns, last.received_ns,
        "used on the tick it came"
    );
    // Silence: driving up to the watchdog time, stopped on the first tick past it.
    let watchdog_ns = Params::default().limits.watchdog_ms * 1_000_000;
    while b.mode() == Mode::Teleop {
        assert!(!b.wheels_zero());
        b.tick([]);
        assert!(b.core.clock().now().wall_ns - last_received < watchdog_ns + 3 * b.period_ns);
    }
    assert_eq!(b.mode(), Mode::Watchdog);
    assert!(b.wheels_zero());
    let tripped = b.entered(Mode::Watchdog).expect("a watchdog event");
    let after = tripped - last_received;
    assert!(
        after > watchdog_ns && after <= watchdog_ns + b.period_ns,
        "tripped {after} ns after the last command"
    );
    // Left alone and standing still, it reads idle after the settle time, not before.
    while b.mode() == Mode::Watchdog {
        b.tick([]);
    }
    assert_eq!(b.mode(), Mode::Idle);
    let idle = b.entered(Mode::Idle).expect("an idle event");
    assert!(idle - tripped >= SETTLE_NS, "{} ns", idle - tripped);
    assert!(idle - tripped <= SETTLE_NS + 2 * b.period_ns);
    // A fresh command drives again.
    let cmd = b.command(0.1, 99);
    b.tick([cmd]);
    assert_eq!(b.mode(), Mode::Teleop);
}

#[test]
fn an_estop_wins_over_every_command_until_released_and_commanded_again() {
    let mut b = Bench::kinematic();
    let cmd = b.command(0.1, 0);
    b.tick([cmd]);
    assert_eq!(b.mode(), Mode::Teleop);
    // The e-stop comes between two commands of the same tick: the later one does not win.
    let (before, after) = (b.command(0.1, 1), b.command(0.1, 2));
    b.tick([before, Input::Estop(true), after]);
    assert_eq!(b.mode(), Mode::Estop);
    assert!(b.wheels_zero());
    // Commands keep streaming for two seconds: nothing moves.
    for seq in 3..203 {
        let cmd = b.command(0.1, seq);
        b.tick([cmd]);
        assert_eq!(b.mode(), Mode::Estop);
        assert!(b.wheels_zero());
    }
    // A command handed over before the release does not resume the robot.
    let stale = b.command(0.1, 300);
    b.tick([stale, Input::Estop(false)]);
    for _ in 0..20 {
        assert_eq!(
            b.mode(),
            Mode::Idle,
            "release does not resume an old command"
        );
        assert!(b.wheels_zero());
        b.tick([]);
    }
    let fresh = b.command(0.1, 301);
    b.tick([fresh]);
    assert_eq!(b.mode(), Mode::Teleop);
    assert!(!b.wheels_zero());
}

/// The kinematic plant behind switches: its steps fail, or its first joint reads `joint`.
struct FaultyDrive {
    inner: Box<dyn Drive>,
    reading: Reading,
    fail: Arc<AtomicBool>,
    bad_joint: Arc<AtomicBool>,
    button: Arc<AtomicBool>,
}

impl Drive for FaultyDrive {
    fn modules(&self) -> usize {
        self.inner.modules()
    }

    fn step(&mut self, setpoints: &[WheelPair], dt_s: f64) -> Result<(), DriveError> {
        // The robot's e-stop button is in the reading even when the step fails (the hardware
        // driver's telemetry reports it while the MCU's fault flag fails the step).
        self.reading.estop_input = self.button.load(Ordering::Relaxed);
        if self.fail.load(Ordering::Relaxed) {
            return Err(DriveError::Link("the link is down".into()));
        }
        self.inner.step(setpoints, dt_s)?;
        self.reading.clone_from(self.inner.reading());
        self.reading.estop_input = self.button.load(Ordering::Relaxed);
        if self.bad_joint.load(Ordering::Relaxed) {
            self.reading.joint_rad[0] = f64::NAN;
        }
        Ok(())
    }

    fn reading(&self) -> &Reading {
        &self.reading
    }
}

/// The switches of a [`FaultyDrive`].
#[derive(Default)]
struct Switches {
    /// Its steps fail.
    fail: Arc<AtomicBool>,
    /// Its first joint reads NaN.
    bad_joint: Arc<AtomicBool>,
    /// The robot's own e-stop button is pressed.
    button: Arc<AtomicBool>,
}

fn faulty() -> (Bench, Switches) {
    let switches = Switches::default();
    let inner = plant::build(PlantKind::Kinematic, &Params::default(), 0.0);
    let reading = inner.reading().clone();
    let drive = FaultyDrive {
        inner,
        reading,
        fail: switches.fail.clone(),
        bad_joint: switches.bad_joint.clone(),
        button: switches.button.clone(),
    };
    (Bench::new(Box::new(drive)), switches)
}

fn faults(b: &Bench) -> Vec<FaultReason> {
    b.events
        .iter()
        .filter_map(|e| match *e {
            LoopEvent::Fault { reason, .. } => Some(reason),
            _ => None,
        })
        .collect()
}

#[test]
fn a_failing_drive_halts_the_chain_until_it_steps_again_and_a_fresh_command_comes() {
    let (mut b, Switches { fail, .. }) = faulty();
    for seq in 0..10 {
        let cmd = b.command(0.1, seq);
        b.tick([cmd]);
    }
    assert_eq!(b.mode(), Mode::Teleop);
    assert!(!b.wheels_zero());
    fail.store(true, Ordering::Relaxed);
    // The tick whose step fails, still driving: its wheel commands never went out, and the
    // state reports the zeros a refusing drive stops with.
    let cmd = b.command(0.1, 10);
    b.tick([cmd]);
    assert_eq!(b.mode(), Mode::Teleop);
    assert!(b.wheels_zero());
    for seq in 11..30 {
        let cmd = b.command(0.1, seq);
        b.tick([cmd]);
    }
    assert_eq!(b.mode(), Mode::Fault);
    assert!(b.wheels_zero());
    assert!(b.core.drive_failed());
    assert_eq!(
        faults(&b),
        [FaultReason::Drive],
        "one event, not one per tick"
    );
    // The link is back: the robot waits for a command sent after the fault.
    fail.store(false, Ordering::Relaxed);
    b.tick([]);
    b.tick([]);
    assert_eq!(b.mode(), Mode::Idle);
    assert!(b.wheels_zero());
    let cmd = b.command(0.1, 30);
    b.tick([cmd]);
    assert_eq!(b.mode(), Mode::Teleop);
}

#[test]
fn an_impossible_joint_reading_halts_the_chain() {
    let (mut b, Switches { bad_joint, .. }) = faulty();
    let cmd = b.command(0.1, 0);
    b.tick([cmd]);
    assert_eq!(b.mode(), Mode::Teleop);
    bad_joint.store(true, Ordering::Relaxed);
    for seq in 1..5 {
        let cmd = b.command(0.1, seq);
        b.tick([cmd]);
    }
    assert_eq!(b.mode(), Mode::Fault);
    assert!(b.wheels_zero());
    assert_eq!(faults(&b), [FaultReason::JointImplausible]);
}

/// The e-stop events of the robot's own input, in order.
fn estop_inputs(b: &Bench) -> Vec<EstopInputChange> {
    b.events
        .iter()
        .filter_map(|e| match *e {
            LoopEvent::EstopInput { change, .. } => Some(change),
            _ => None,
        })
        .collect()
}

#[test]
fn the_robots_own_estop_button_latches_an_estop_that_only_a_release_ends() {
    let (mut b, switches) = faulty();
    let press = |pressed: bool| {
        // As the MCU reports it: the input in the telemetry, and a fault flag that fails the
        // step while it lasts.
        switches.button.store(pressed, Ordering::Relaxed);
        switches.fail.store(pressed, Ordering::Relaxed);
    };
    let mut seq = 0;
    let mut drive = |b: &mut Bench, ticks: usize, release: bool| {
        for k in 0..ticks {
            seq += 1;
            let cmd = b.command(0.1, seq);
            if release && k == 0 {
                b.tick([Input::Estop(false), cmd]);
            } else {
                b.tick([cmd]);
            }
        }
    };
    drive(&mut b, 10, false);
    assert_eq!(b.mode(), Mode::Teleop);
    press(true);
    drive(&mut b, 3, false);
    assert_eq!(b.mode(), Mode::Estop);
    assert!(b.wheels_zero());
    assert!(
        b.core.snapshot().estop_input,
        "the state says the button is pressed"
    );
    // The button is twisted out while commands keep coming: the e-stop holds.
    press(false);
    drive(&mut b, 100, false);
    assert!(!b.core.snapshot().estop_input);
    assert_eq!(b.mode(), Mode::Estop, "the e-stop outlasts the button");
    assert!(b.wheels_zero());
    // A release while the button is pressed again is undone.
    press(true);
    drive(&mut b, 3, false);
    drive(&mut b, 20, true);
    assert_eq!(
        b.mode(),
        Mode::Estop,
        "no release while the button is pressed"
    );
    assert!(b.wheels_zero());
    assert!(
        !b.events.iter().any(|e| matches!(
            e,
            LoopEvent::Mode {
                from: Mode::Estop,
                ..
            }
        )),
        "never out of the e-stop, not for one tick: {:?}",
        b.events
    );
    // Button out, then a release, then a fresh command: it drives again.
    press(false);
    drive(&mut b, 3, false);
    assert_eq!(b.mode(), Mode::Estop);
    drive(&mut b, 1, true);
    assert_eq!(b.mode(), Mode::Teleop, "the release and a fresh command");
    assert_eq!(
        estop_inputs(&b),
        [
            EstopInputChange::Asserted,
            EstopInputChange::Cleared,
            EstopInputChange::Asserted,
            EstopInputChange::ReleaseRefused,
            EstopInputChange::Cleared,
        ]
    );
}

#[test]
fn state_stamps_increase_strictly_when_the_wall_clock_steps_back() {
    let mut b = Bench::kinematic();
    b.tick([]);
    let before = b.core.snapshot().stamp_ns;
    b.core.clock_mut().step_wall_back_ns(5_000_000_000);
    let mut last = before;
    for _ in 0..10 {
        b.tick([]);
        let stamp = b.core.snapshot().stamp_ns;
        assert!(stamp > last, "{stamp} after {last}");
        last = stamp;
    }
}

#[test]
fn ten_minutes_of_driving_run_on_simulated_time() {
    // 60,000 ticks at 100 Hz, as fast as the machine runs them (the time is printed).
    let mut b = Bench::kinematic();
    let started = std::time::Instant::now();
    for seq in 0..60_000u64 {
        let cmd = b.command(0.1, seq);
        b.tick([cmd]);
    }
    assert_eq!(b.mode(), Mode::Teleop);
    let x = b.core.snapshot().poses[0].translation.x;
    assert!((x - 60.0).abs() < 0.5, "10 min at 0.1 m/s went {x} m");
    println!("600 s simulated in {:?}", started.elapsed());
}

/// A drive like the hardware: no ground truth (the loop's poses are its odometry), and the
/// robot moves for the time that really passed, whatever period the loop assumes.
struct RealTimeDrive {
    inner: Box<dyn Drive>,
    passed_ns: Arc<std::sync::atomic::AtomicU64>,
}

impl Drive for RealTimeDrive {
    fn modules(&self) -> usize {
        self.inner.modules()
    }

    fn step(&mut self, setpoints: &[WheelPair], _dt_s: f64) -> Result<(), DriveError> {
        let passed = self.passed_ns.load(Ordering::Relaxed) as f64 * 1e-9;
        self.inner.step(setpoints, passed)
    }

    fn reading(&self) -> &Reading {
        self.inner.reading()
    }
}

#[test]
fn late_ticks_integrate_the_time_that_passed_so_the_odometry_keeps_up() {
    let params = Params::default();
    let passed_ns = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let truth = plant::build(PlantKind::Kinematic, &params, 0.0);
    let mut b = Bench::new(Box::new(RealTimeDrive {
        inner: truth,
        passed_ns: passed_ns.clone(),
    }));
    let period = b.period_ns;
    passed_ns.store(period, Ordering::Relaxed);
    // Up to speed, on time.
    for seq in 0..100 {
        let cmd = b.command(0.1, seq);
        b.tick([cmd]);
    }
    let x_before = b.core.snapshot().poses[0].translation.x;
    // A busy machine: every tick comes three periods after the last (ticks missed).
    passed_ns.store(3 * period, Ordering::Relaxed);
    let ticks = 30;
    for seq in 100..100 + ticks {
        b.core.clock_mut().advance_ns(2 * period);
        let cmd = b.command(0.1, seq);
        b.tick([cmd]);
    }
    let odometry = b.core.snapshot().poses[0].translation.x - x_before;
    // The robot's real advance: its speed over the time that passed.
    let real = 0.1 * (ticks * 3 * period) as f64 * 1e-9;
    assert!(
        (odometry - real).abs() < 0.05 * real,
        "odometry {odometry:.4} m against {real:.4} m driven"
    );
}
