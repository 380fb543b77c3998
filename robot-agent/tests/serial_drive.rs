//! [`SerialDrive`] against the in-process MCU [`Emulator`] over a real pseudo-terminal.
//!
//! Every wait is on a condition with a deadline; the only sleeps are the 10 ms control period
//! between steps, as the control loop would pace them. The tests take turns ([`exclusive`]):
//! each runs an emulator at 1 kHz and measures real-time behaviour, which a dozen of them
//! fighting over two cores would distort.

#[cfg(debug_assertions)]
use assert_no_alloc::{AllocDisabler, assert_no_alloc};
use robot_agent::control::kinematics::WheelPair;
use robot_agent::driver::emulator::{Emulator, EmulatorConfig};
use robot_agent::driver::protocol::StatusFlags;
use robot_agent::driver::serial::{SerialConfig, SerialDrive, SerialError};
use robot_agent::params::Params;
use robot_agent::plant::{Drive, DriveError};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

/// The agent's control period.
const PERIOD: Duration = Duration::from_millis(10);

// Allocation is refused inside `assert_no_alloc` (in builds with debug assertions only).
#[cfg(debug_assertions)]
#[global_allocator]
static ALLOCATOR: AllocDisabler = AllocDisabler;

/// Held by each test while it runs, so that they run one at a time under `cargo test` (under
/// nextest, `.config/nextest.toml` puts this file's tests in a group of one thread).
fn exclusive() -> MutexGuard<'static, ()> {
    static TURN: Mutex<()> = Mutex::new(());
    // A test that failed while holding it leaves it poisoned; the next one may still run.
    TURN.lock().unwrap_or_else(PoisonError::into_inner)
}

fn params(modules: usize) -> Params {
    Params {
        modules,
        ..Params::default()
    }
}

fn emulator(modules: usize) -> Emulator {
    Emulator::start(EmulatorConfig {
        params: params(modules),
        ..EmulatorConfig::default()
    })
    .expect("a pseudo-terminal and the emulator thread")
}

fn open(emulator: &Emulator, modules: usize) -> SerialDrive {
    SerialDrive::open(
        emulator.device_path(),
        &params(modules),
        SerialConfig::default(),
    )
    .expect("the emulator answers the Hello")
}

fn pairs(modules: usize, right: f64, left: f64) -> Vec<WheelPair> {
    vec![WheelPair { right, left }; modules]
}

/// This test's turn, a fresh emulator of 2 modules and a drive on it that was asked for
/// `(right, left)` rad/s for `warm_up`, every step succeeding (bound in this order, they are
/// dropped drive first, the turn last).
fn rig(
    (right, left): (f64, f64),
    warm_up: Duration,
) -> (
    MutexGuard<'static, ()>,
    Emulator,
    SerialDrive,
    Vec<WheelPair>,
) {
    let turn = exclusive();
    let mcu = emulator(2);
    let mut drive = open(&mcu, 2);
    let wanted = pairs(2, right, left);
    step_ok_for(&mut drive, &wanted, warm_up);
    (turn, mcu, drive, wanted)
}

/// Steps at the control period until `done` holds of a step's result and the drive; panics
/// with `what` after `timeout`. Returns the time it took.
fn step_until(
    drive: &mut SerialDrive,
    setpoints: &[WheelPair],
    timeout: Duration,
    what: &str,
    mut done: impl FnMut(&Result<(), DriveError>, &SerialDrive) -> bool,
) -> Duration {
    let start = Instant::now();
    loop {
        let result = drive.step(setpoints, PERIOD.as_secs_f64());
        if done(&result, drive) {
            return start.elapsed();
        }
        assert!(
            start.elapsed() < timeout,
            "{what}: not within {timeout:?}; last step {result:?}, stats {:?}",
            drive.stats()
        );
        std::thread::sleep(PERIOD);
    }
}

/// Steps for `duration`, asserting that every step succeeds; returns when the last step
/// handed its setpoints over.
fn step_ok_for(drive: &mut SerialDrive, setpoints: &[WheelPair], duration: Duration) -> Instant {
    let start = Instant::now();
    let mut last_step = start;
    while start.elapsed() < duration {
        last_step = Instant::now();
        if let Err(e) = drive.step(setpoints, PERIOD.as_secs_f64()) {
            panic!(
                "step failed after {:?}: {e}; stats {:?}",
                start.elapsed(),
                drive.stats()
            );
        }
        std::thread::sleep(PERIOD);
    }
    last_step
}

#[test]
fn hello_succeeds_and_telemetry_flows() {
    let _turn = exclusive();
    let mcu = emulator(3);
    let started = Instant::now();
    let mut drive = open(&mcu, 3);
    let opened_in = started.elapsed();
    let hello = drive.hello();
    assert_eq!((hello.protocol_version, hello.modules), (1, 3));
    assert_eq!(drive.modules(), 3);
    assert!(drive.truth().is_none(), "poses come from odometry");
    let zero = pairs(3, 0.0, 0.0);
    step_until(
        &mut drive,
        &zero,
        Duration::from_secs(2),
        "telemetry",
        |r, d| r.is_ok() && d.stats().telemetry_frames >= 20,
    );
    let stats = drive.stats();
    assert_eq!(stats.frames_corrupt, 0, "{stats:?}");
    assert_eq!(stats.telemetry_lost, 0, "{stats:?}");
    assert!(stats.telemetry_age < Duration::from_millis(50), "{stats:?}");
    assert!(stats.setpoints_sent > 0, "{stats:?}");
    let reading = drive.reading();
    assert_eq!((reading.wheel_rad_s.len(), reading.joint_rad.len()), (3, 2));
    eprintln!("open (Hello exchange) took {opened_in:?}");
}

#[test]
fn setpoints_reach_the_plant_and_encoder_speeds_come_back() {
    let _turn = exclusive();
    let mcu = emulator(2);
    let mut drive = open(&mcu, 2);
    let wanted = [
        WheelPair {
            right: 2.0,
            left: 1.5,
        },
        WheelPair {
            right: -1.0,
            left: 0.5,
        },
    ];
    // The kinematic plant's wheels follow through a 30 ms lag: within 1 mrad/s (the wire's
    // resolution, plus a margin) well inside a second.
    let took = step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(3),
        "encoder speeds at the setpoints",
        |r, d| {
            r.is_ok()
                && d.reading()
                    .wheel_rad_s
                    .iter()
                    .zip(&wanted)
                    .all(|(got, want)| {
                        (got.right - want.right).abs() < 2e-3 && (got.left - want.left).abs() < 2e-3
                    })
        },
    );
    let status = mcu.status();
    assert_eq!(status.applied_rad_s, wanted.to_vec());
    assert!(!status.watchdog_tripped);
    assert!(status.setpoints_applied > 0);
    // The MCU echoes the seq of what it applied.
    let stats = drive.stats();
    assert!(stats.last_setpoints_seq > 0, "{stats:?}");
    assert!(stats.status.is_empty(), "{stats:?}");
    eprintln!("wheels at the setpoints after {took:?}");
}

#[test]
fn corrupt_frames_are_counted_and_dropped() {
    let (_turn, mcu, mut drive, wanted) = rig((1.0, 1.0), Duration::from_millis(200));
    let before = drive.stats();
    mcu.corrupt_every(5);
    // One second of every fifth telemetry frame corrupt: the drive never fails, since four
    // good frames in five arrive (a gap of 10 ms against the 100 ms timeout).
    step_ok_for(&mut drive, &wanted, Duration::from_secs(1));
    let after = drive.stats();
    let corrupt = after.frames_corrupt - before.frames_corrupt;
    let good = after.telemetry_frames - before.telemetry_frames;
    let share = corrupt as f64 / (corrupt + good) as f64;
    assert!(
        corrupt >= 20,
        "{corrupt} corrupt frames in 1 s at 200 Hz: {after:?}"
    );
    assert!(
        (0.15..=0.25).contains(&share),
        "corrupt share {share} (expected 1/5): {after:?}"
    );
    assert!(after.bytes_dropped > before.bytes_dropped, "{after:?}");
    // Every corrupted frame shows as a gap in the telemetry sequence (give or take the one whose
    // gap the next good frame has not closed yet).
    let lost = after.telemetry_lost - before.telemetry_lost;
    assert!(
        lost.abs_diff(corrupt) <= 1,
        "{lost} lost, {corrupt} corrupt: {after:?}"
    );
    let injected = mcu.status().telemetry_corrupted;
    assert!(injected >= corrupt, "{injected} injected, {corrupt} seen");
    // And the readings are still the real ones.
    let r = drive.reading();
    assert!(
        (r.wheel_rad_s[0].right - 1.0).abs() < 2e-3,
        "{:?}",
        r.wheel_rad_s
    );
}

#[test]
fn a_cut_link_fails_the_step_within_the_timeout() {
    let (_turn, mcu, mut drive, wanted) = rig((0.5, 0.5), Duration::from_millis(300));
    let timeout = drive.config().telemetry_timeout;
    mcu.set_silent(true);
    let cut = Instant::now();
    let mut error = None;
    step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(2),
        "a link error after the cut",
        |r, _| match r {
            Err(DriveError::Link(why)) => {
                error = Some(why.clone());
                true
            }
            Err(e) => panic!("unexpected error {e}"),
            Ok(()) => false,
        },
    );
    let after = cut.elapsed();
    // The last frame before the cut was at most one telemetry period (5 ms) old; the step
    // that notices is at most one control period (10 ms) late, plus scheduling slack.
    assert!(
        after >= timeout - Duration::from_millis(10),
        "failed after {after:?}, before the {timeout:?} timeout"
    );
    assert!(
        after <= timeout + Duration::from_millis(60),
        "failed {after:?} after the cut (timeout {timeout:?})"
    );
    let why = error.unwrap_or_default();
    assert!(why.contains("no valid telemetry"), "{why}");
    eprintln!("cut link detected after {after:?}: {why}");

    // Restored, the link heals by itself: the MCU's watchdog clears with our next setpoints.
    mcu.set_silent(false);
    let healed = step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(2),
        "recovery after the link is restored",
        |r, _| r.is_ok(),
    );
    eprintln!("link healed {healed:?} after it was restored");
}

#[test]
fn a_module_count_mismatch_at_hello_is_a_typed_error() {
    let _turn = exclusive();
    let mcu = emulator(3);
    let result = SerialDrive::open(mcu.device_path(), &params(2), SerialConfig::default());
    assert!(
        matches!(
            result,
            Err(SerialError::ModuleMismatch {
                mcu: 3,
                configured: 2
            })
        ),
        "{result:?}"
    );
}

#[test]
fn a_control_rate_too_slow_for_the_mcu_watchdog_is_refused() {
    let _turn = exclusive();
    let mcu = emulator(2);
    let slow = Params {
        control_hz: 10.0,
        ..params(2)
    };
    let Err(refused) = SerialDrive::open(mcu.device_path(), &slow, SerialConfig::default()) else {
        panic!("10 Hz is refused");
    };
    assert!(
        matches!(refused, SerialError::ControlRateTooLow { hz } if hz == 10.0),
        "{refused}"
    );
    assert!(refused.to_string().contains("20 Hz"), "{refused}");
    // At the slowest rate it takes, it opens.
    let ok = Params {
        control_hz: robot_agent::driver::serial::MIN_CONTROL_HZ,
        ..params(2)
    };
    SerialDrive::open(mcu.device_path(), &ok, SerialConfig::default()).expect("20 Hz opens");
}

#[test]
fn a_second_drive_on_the_same_port_is_refused() {
    let _turn = exclusive();
    let mcu = emulator(2);
    let drive = open(&mcu, 2);
    let second = SerialDrive::open(mcu.device_path(), &params(2), SerialConfig::default());
    assert!(
        matches!(&second, Err(SerialError::Busy { path }) if path == mcu.device_path()),
        "{second:?}"
    );
    // The lock goes with the first drive; the terminal can then be opened again.
    drop(drive);
    let mut again = open(&mcu, 2);
    step_until(
        &mut again,
        &pairs(2, 0.0, 0.0),
        Duration::from_secs(1),
        "telemetry on the reopened port",
        |r, d| r.is_ok() && d.stats().telemetry_frames > 0,
    );
}

#[test]
fn a_version_mismatch_at_hello_is_a_typed_error() {
    let _turn = exclusive();
    let mcu = Emulator::start(EmulatorConfig {
        protocol_version: 2,
        ..EmulatorConfig::default()
    })
    .expect("emulator");
    let result = SerialDrive::open(mcu.device_path(), &params(2), SerialConfig::default());
    assert!(
        matches!(
            result,
            Err(SerialError::VersionMismatch { mcu: 2, host: 1 })
        ),
        "{result:?}"
    );
}

#[test]
fn a_silent_mcu_at_open_is_a_typed_error() {
    let _turn = exclusive();
    let mcu = emulator(2);
    mcu.set_silent(true);
    let config = SerialConfig {
        hello_timeout: Duration::from_millis(300),
        ..SerialConfig::default()
    };
    let start = Instant::now();
    let result = SerialDrive::open(mcu.device_path(), &params(2), config);
    assert!(
        matches!(result, Err(SerialError::NoHello { waited_ms: 300, .. })),
        "{result:?}"
    );
    assert!(start.elapsed() < Duration::from_secs(1));
}

#[test]
fn fault_flags_fail_the_step_until_they_clear() {
    let (_turn, mcu, mut drive, wanted) = rig((0.5, 0.5), Duration::from_millis(200));
    mcu.set_status(StatusFlags::MOTOR_FAULT);
    let took = step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(1),
        "a fault from MOTOR_FAULT",
        |r, _| matches!(r, Err(DriveError::Link(why)) if why.contains("MOTOR_FAULT")),
    );
    assert!(took < Duration::from_millis(100), "{took:?}");
    // A faulted MCU gets zeros, whatever the caller asks for.
    let applied = mcu.status().setpoints_applied;
    let zero = pairs(2, 0.0, 0.0);
    step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(1),
        "zeros applied while faulted",
        |r, _| {
            let now = mcu.status();
            assert!(r.is_err(), "a step succeeded while the MCU reports a fault");
            now.setpoints_applied > applied && now.applied_rad_s == zero
        },
    );
    // A reserved bit alone is no fault.
    mcu.set_status(StatusFlags::from_bits_retain(1 << 12));
    step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(1),
        "the fault to clear",
        |r, _| r.is_ok(),
    );
    step_ok_for(&mut drive, &wanted, Duration::from_millis(100));
}

#[test]
fn the_robots_estop_input_is_in_the_reading_and_fails_the_step_while_asserted() {
    let (_turn, mcu, mut drive, wanted) = rig((0.5, 0.5), Duration::from_millis(200));
    assert!(!drive.reading().estop_input);
    mcu.set_status(StatusFlags::ESTOP_INPUT);
    step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(1),
        "the e-stop input in the reading",
        |r, d| r.is_err() && d.reading().estop_input,
    );
    mcu.set_status(StatusFlags::empty());
    step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(1),
        "the e-stop input clear",
        |r, d| r.is_ok() && !d.reading().estop_input,
    );
}

#[test]
fn setpoints_that_cannot_go_out_fail_the_step_and_zeros_go_instead() {
    let (_turn, mcu, mut drive, wanted) = rig((0.5, 0.5), Duration::from_millis(200));
    // Past the wire's range (32.767 rad/s), and not finite: the MCU must not keep 0.5 rad/s.
    let zero = pairs(2, 0.0, 0.0);
    for bad in [pairs(2, 40.0, 0.5), pairs(2, f64::NAN, 0.5)] {
        step_ok_for(&mut drive, &wanted, Duration::from_millis(100));
        let applied = mcu.status().setpoints_applied;
        step_until(
            &mut drive,
            &bad,
            Duration::from_secs(1),
            "zeros applied for setpoints that cannot go out",
            |r, _| {
                assert!(r.is_err(), "a step of {bad:?} succeeded");
                let now = mcu.status();
                now.setpoints_applied > applied && now.applied_rad_s == zero
            },
        );
    }
}

#[test]
fn a_stuck_mcu_control_loop_fails_the_step_until_its_heartbeat_moves_again() {
    let (_turn, mcu, mut drive, wanted) = rig((0.5, -0.5), Duration::from_millis(200));
    // Telemetry keeps coming, but the control loop behind it no longer ticks.
    mcu.set_stuck(true);
    let telemetry = drive.stats().telemetry_frames;
    let took = step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(1),
        "a fault from the frozen heartbeat",
        |r, _| matches!(r, Err(DriveError::Link(why)) if why.contains("stuck")),
    );
    assert!(took < Duration::from_millis(300), "{took:?}");
    assert!(
        drive.stats().telemetry_frames > telemetry,
        "telemetry stopped: this is a silent MCU, not a stuck one"
    );
    mcu.set_stuck(false);
    step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(1),
        "the heartbeat to move again",
        |r, _| r.is_ok(),
    );
    step_ok_for(&mut drive, &wanted, Duration::from_millis(100));
}

#[test]
fn the_mcu_watchdog_trips_when_the_host_stalls() {
    let _turn = exclusive();
    let mcu = emulator(2);
    let mut drive = open(&mcu, 2);
    let wanted = pairs(2, 1.0, 1.0);
    // The host stops stepping: 100 ms after the last setpoints arrived the MCU stops the
    // wheels and says so (seen here at its next telemetry frame, 5 ms later at most).
    let stalled = step_ok_for(&mut drive, &wanted, Duration::from_millis(300));
    while !mcu.status().watchdog_tripped {
        assert!(stalled.elapsed() < Duration::from_secs(1), "no watchdog");
        std::thread::sleep(Duration::from_millis(1));
    }
    let tripped_after = stalled.elapsed();
    assert!(
        tripped_after >= Duration::from_millis(100),
        "{tripped_after:?}"
    );
    assert_eq!(mcu.status().applied_rad_s, pairs(2, 0.0, 0.0));
    // Let a telemetry frame with the flag reach the host, then step: the step fails.
    let start = Instant::now();
    while !drive.stats().status.contains(StatusFlags::WATCHDOG_TRIPPED) {
        assert!(start.elapsed() < Duration::from_secs(1), "flag not seen");
        std::thread::sleep(Duration::from_millis(1));
    }
    let result = drive.step(&wanted, PERIOD.as_secs_f64());
    assert!(
        matches!(&result, Err(DriveError::Link(why)) if why.contains("WATCHDOG_TRIPPED")),
        "{result:?}"
    );
    // Stepping again re-arms the MCU and the drive recovers.
    step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(1),
        "recovery from the watchdog",
        |r, _| r.is_ok(),
    );
    eprintln!("MCU watchdog tripped {tripped_after:?} after the host stalled");
}

/// Steps `ticks` times at the control period, each step checked not to allocate and to fail.
#[cfg(debug_assertions)]
fn faulted_ticks_do_not_allocate(drive: &mut SerialDrive, setpoints: &[WheelPair], ticks: usize) {
    for _ in 0..ticks {
        let result = assert_no_alloc(|| drive.step(setpoints, PERIOD.as_secs_f64()));
        assert!(result.is_err(), "the fault went away");
        std::thread::sleep(PERIOD);
    }
}

#[cfg(debug_assertions)]
#[test]
fn the_ticks_of_a_lasting_fault_allocate_nothing() {
    let (_turn, mcu, mut drive, wanted) = rig((0.5, 0.5), Duration::from_millis(200));
    // Each fault is put in words once, when it begins (this step may allocate)...
    mcu.set_status(StatusFlags::MOTOR_FAULT);
    step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(1),
        "MOTOR_FAULT",
        |r, _| r.is_err(),
    );
    // ...and not again while it lasts.
    faulted_ticks_do_not_allocate(&mut drive, &wanted, 20);
    mcu.set_status(StatusFlags::empty());
    step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(1),
        "the fault to clear",
        |r, _| r.is_ok(),
    );
    mcu.set_silent(true);
    step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(2),
        "the silence",
        |r, _| matches!(r, Err(DriveError::Link(why)) if why.contains("no valid telemetry")),
    );
    faulted_ticks_do_not_allocate(&mut drive, &wanted, 20);
    assert_eq!(mcu.stop(), None);
    step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(1),
        "the port's failure",
        |r, _| matches!(r, Err(DriveError::Link(why)) if !why.contains("no valid telemetry")),
    );
    faulted_ticks_do_not_allocate(&mut drive, &wanted, 20);
}

#[test]
fn a_closed_emulator_fails_the_port() {
    let (_turn, mcu, mut drive, wanted) = rig((0.0, 0.0), Duration::from_millis(100));
    let stopped = Instant::now();
    assert_eq!(mcu.stop(), None);
    let took = step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(1),
        "a port failure after the emulator closed",
        |r, _| matches!(r, Err(DriveError::Link(_))),
    );
    let result = drive.step(&wanted, PERIOD.as_secs_f64());
    eprintln!(
        "hang-up detected after {took:?} ({:?} since close): {result:?}",
        stopped.elapsed()
    );
    assert!(matches!(result, Err(DriveError::Link(_))), "stays failed");
}

#[test]
fn bad_setpoints_are_refused_before_the_port() {
    let _turn = exclusive();
    let mcu = emulator(2);
    let mut drive = open(&mcu, 2);
    let nan = [
        WheelPair {
            right: f64::NAN,
            left: 0.0,
        },
        WheelPair::default(),
    ];
    assert!(matches!(
        drive.step(&nan, 0.01),
        Err(DriveError::NonFinite { module: 0 })
    ));
    assert!(matches!(
        drive.step(&pairs(3, 0.0, 0.0), 0.01),
        Err(DriveError::SetpointCount {
            expected: 2,
            got: 3
        })
    ));
    // Beyond the wire's +/-32.767 rad/s: refused by the codec, never clamped.
    assert!(matches!(
        drive.step(&pairs(2, 40.0, 0.0), 0.01),
        Err(DriveError::Step(_))
    ));
    assert_eq!(drive.stats().setpoints_sent, 0);
    assert_eq!(mcu.status().setpoints_applied, 0);
}

#[test]
fn an_mcu_restart_fails_the_step_once_and_the_drive_recovers() {
    let (_turn, mcu, mut drive, wanted) = rig((1.0, -1.0), Duration::from_millis(200));
    assert_eq!(mcu.status().applied_rad_s, wanted);
    let hellos = mcu.status().hellos_sent;

    // The MCU reboots: it forgets the setpoints and says Hello again, and the host must know,
    // since the wheels stopped without its say.
    mcu.reboot();
    step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(1),
        "a fault from the restart",
        |r, _| matches!(r, Err(DriveError::Link(why)) if why.contains("restarted")),
    );
    assert_eq!(drive.stats().mcu_restarts, 1);
    // The emulator publishes its status after the Hello is on the wire, so the host may have
    // read the Hello first.
    let restarted = Instant::now();
    while mcu.status().hellos_sent == hellos {
        assert!(
            restarted.elapsed() < Duration::from_secs(1),
            "no status after the Hello"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(mcu.status().hellos_sent, hellos + 1);

    // The next setpoints re-arm the restarted MCU: the drive is healthy again, with no second
    // fault for the same restart, and the wheels turn as commanded.
    step_until(
        &mut drive,
        &wanted,
        Duration::from_secs(1),
        "recovery from the restart",
        |r, _| r.is_ok(),
    );
    step_ok_for(&mut drive, &wanted, Duration::from_millis(200));
    assert_eq!(drive.stats().mcu_restarts, 1);
    assert_eq!(mcu.status().applied_rad_s, wanted);
    assert!(!mcu.status().watchdog_tripped);
}
