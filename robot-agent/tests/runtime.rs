//! The control loop on its own thread, in real time, with a simulated drive: the hand-offs
//! (channels, their order, a flood), the deadlines and a dead thread. What one tick does is
//! tested on simulated time in `loop_core.rs`.

use proto::clock::monotonic_ns;
use robot_agent::control::controller::Strategy;
use robot_agent::control::kinematics::Twist;
use robot_agent::params::{Gains, Params};
use robot_agent::plant::{self, PlantKind};
use robot_agent::runtime::{self, Input, LoopEvent, LoopHandle, Mode, Snapshot, Source, now_ns};
use std::time::{Duration, Instant};

fn start(control_hz: f64) -> LoopHandle {
    let params = Params {
        control_hz,
        ..Params::default()
    };
    let drive = plant::build(PlantKind::Kinematic, &params, 0.0);
    runtime::spawn(
        &params,
        Strategy {
            shaping: true,
            ..Strategy::default()
        },
        drive,
    )
    .expect("thread starts")
}

/// Polls the newest snapshot until `done` holds or `timeout` passes.
fn wait_for(h: &mut LoopHandle, timeout: Duration, done: impl Fn(&Snapshot) -> bool) -> Snapshot {
    let until = Instant::now() + timeout;
    loop {
        let s = *h.snapshots.read();
        if done(&s) || Instant::now() > until {
            return s;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn command(v: f64, omega: f64, seq: u64) -> Input {
    Input::Command {
        cmd: Twist::new(v, omega),
        source: Source::Teleop,
        seq: Some(seq),
        sent_ns: None,
        received_ns: now_ns(),
        received_monotonic_ns: monotonic_ns(),
    }
}

#[test]
fn an_estop_is_taken_while_commands_flood_the_input_channel() {
    let mut h = start(10.0);
    h.send(command(0.1, 0.0, 0));
    wait_for(&mut h, Duration::from_secs(2), |s| s.mode == Mode::Teleop);
    // Far more commands than the input channel holds, faster than a 10 Hz loop drains it.
    let refused = (1..2_000)
        .filter(|&seq| !h.send(command(0.1, 0.0, seq)))
        .count();
    assert!(refused > 0, "the flood never filled the input channel");
    assert!(h.send(Input::Estop(true)), "the e-stop was refused");
    let s = wait_for(&mut h, Duration::from_secs(2), |s| s.mode == Mode::Estop);
    assert_eq!(s.mode, Mode::Estop);
}

#[test]
fn a_command_handed_over_before_a_release_does_not_resume_the_robot() {
    let mut h = start(100.0);
    h.send(command(0.1, 0.0, 0));
    wait_for(&mut h, Duration::from_secs(2), |s| s.mode == Mode::Teleop);
    h.send(Input::Estop(true));
    wait_for(&mut h, Duration::from_secs(2), |s| s.mode == Mode::Estop);
    // A stream that kept sending: its last command comes just before the release.
    h.send(command(0.1, 0.0, 1));
    h.send(Input::Estop(false));
    let s = wait_for(&mut h, Duration::from_secs(2), |s| s.mode != Mode::Estop);
    assert_eq!(s.mode, Mode::Idle);
    // Still idle several ticks later: nothing resumed.
    let later = s.seq + 5;
    let s = wait_for(&mut h, Duration::from_secs(2), |s| s.seq >= later);
    assert_eq!(s.mode, Mode::Idle);
}

#[test]
fn gains_change_live_and_1khz_runs() {
    let mut h = start(1000.0);
    let gains = Gains {
        kp: 0.35,
        ki: 5e-5,
        kd: 0.0,
    };
    h.send(Input::Gains(gains));
    let s = wait_for(&mut h, Duration::from_secs(2), |s| s.stats.ticks > 500);
    assert!(s.stats.ticks > 500);
    let applied = h
        .events
        .try_iter()
        .any(|e| matches!(e, LoopEvent::Gains { gains: g, .. } if g == gains));
    assert!(applied, "a gains event");
    // Figures, not pass/fail: timing goals live in the benchmark.
    println!(
        "1 kHz: lateness p50 {} us, p99 {} us, max {} us, overruns {}",
        s.stats.lateness_p50_ns / 1000,
        s.stats.lateness_p99_ns / 1000,
        s.stats.lateness_max_ns / 1000,
        s.stats.overruns
    );
}

/// A drive whose firmware "crashes" the process's control thread: it panics on its `n`-th step,
/// once; it records the setpoints of every step after that.
struct PanickingDrive {
    inner: Box<dyn plant::Drive>,
    steps_left: usize,
    after_panic:
        std::sync::Arc<std::sync::Mutex<Vec<Vec<robot_agent::control::kinematics::WheelPair>>>>,
}

impl plant::Drive for PanickingDrive {
    fn modules(&self) -> usize {
        self.inner.modules()
    }

    fn step(
        &mut self,
        setpoints: &[robot_agent::control::kinematics::WheelPair],
        dt_s: f64,
    ) -> Result<(), plant::DriveError> {
        match self.steps_left {
            0 => {
                if let Ok(mut seen) = self.after_panic.lock() {
                    seen.push(setpoints.to_vec());
                }
            }
            1 => {
                self.steps_left = 0;
                panic!("the drive crashed the control thread");
            }
            _ => self.steps_left -= 1,
        }
        self.inner.step(setpoints, dt_s)
    }

    fn reading(&self) -> &plant::Reading {
        self.inner.reading()
    }
}

#[test]
fn a_dead_control_thread_is_seen_by_the_handle_and_zeroes_the_wheels_first() {
    let params = Params::default();
    let after_panic = std::sync::Arc::default();
    let drive = PanickingDrive {
        inner: plant::build(PlantKind::Kinematic, &params, 0.0),
        steps_left: 20,
        after_panic: std::sync::Arc::clone(&after_panic),
    };
    let h = runtime::spawn(&params, Strategy::default(), Box::new(drive)).expect("starts");
    // Driving when the drive crashes.
    h.send(command(0.1, 0.0, 1));
    let until = Instant::now() + Duration::from_secs(5);
    while h.is_running() {
        assert!(Instant::now() < until, "the loop never died");
        std::thread::sleep(Duration::from_millis(5));
    }
    // Inputs to a dead loop are refused, not queued for nobody.
    assert!(!h.send(Input::Estop(true)));
    // The one step after the panic commanded zero on every wheel.
    let seen = after_panic.lock().expect("not poisoned").clone();
    assert_eq!(seen.len(), 1, "one step after the panic: {seen:?}");
    assert!(
        seen[0].iter().all(|w| w.left == 0.0 && w.right == 0.0),
        "the wheels were not zeroed: {seen:?}"
    );
}
