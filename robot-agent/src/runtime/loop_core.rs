//! One control tick, the same on the robot and in the simulator: inputs to the supervisor, the
//! supervisor's decision, the law (or a halt), the drive's step, the snapshot. Time comes from
//! an injected [`Clock`]; inputs come in as an iterator and events go out through a callback,
//! so nothing here knows about threads, channels or deadlines (those are [`super::spawn`]'s).
//! A tick does not allocate, lock or block.

use super::clock::{Clock, Now};
use super::supervisor::{self, Mode, Supervisor};
use super::{AppliedCmd, EstopInputChange, FaultReason, Input, JointSnapshot, LoopEvent, Snapshot};
use crate::control::controller::Controller;
use crate::control::kinematics::{Twist, WheelPair, twist_from_wheels};
use crate::params::{MAX_MODULES, Params};
use crate::plant::Drive;

/// Joint readings beyond the range by more than this are implausible, rad.
const JOINT_PLAUSIBILITY_MARGIN_RAD: f64 = 0.1;

/// Wheel speed below which a wheel is at rest, rad/s (an encoder's noise floor).
const AT_REST_RAD_S: f64 = 1e-3;

/// A tick later than this many control periods after the previous one integrates the time
/// that really passed; an earlier one, the nominal period (the loop's absolute deadlines make
/// up for a little lateness by the next tick, but not for ticks missed altogether).
const LATE_TICK_PERIODS: f64 = 1.5;
/// The most time one tick integrates, in control periods: a longer stall is a fault of the
/// machine, and the motor controller's watchdog (100 ms, 10 periods at 100 Hz) has stopped the
/// wheels by then.
const MAX_TICK_PERIODS: f64 = 5.0;

/// The loop's state: supervisor, controller and drive, stepped one tick at a time.
pub struct LoopCore<C: Clock> {
    params: Params,
    controller: Controller,
    supervisor: Supervisor,
    drive: Box<dyn Drive>,
    clock: C,
    pending: Option<AppliedCmd>,
    last_cmd: Option<AppliedCmd>,
    snapshot: Snapshot,
    zero: [WheelPair; MAX_MODULES],
    sensor_fault: Option<FaultReason>,
    drive_failed: bool,
    /// Whether the robot's own e-stop input was asserted in the reading of the previous tick.
    estop_input: bool,
    /// The previous tick's time on the loop's monotonic clock.
    last_tick_ns: Option<u64>,
}

impl<C: Clock> LoopCore<C> {
    /// A loop over `drive` with `controller` (built for `params`), reading time from `clock`.
    pub fn new(params: &Params, controller: Controller, drive: Box<dyn Drive>, clock: C) -> Self {
        let watchdog_ns = params.limits.watchdog_ms.saturating_mul(1_000_000);
        Self {
            params: params.clone(),
            controller,
            supervisor: Supervisor::new(watchdog_ns),
            drive,
            clock,
            pending: None,
            last_cmd: None,
            snapshot: Snapshot {
                modules: params.modules,
                ..Snapshot::default()
            },
            zero: [WheelPair::default(); MAX_MODULES],
            sensor_fault: None,
            drive_failed: false,
            estop_input: false,
            last_tick_ns: None,
        }
    }

    /// The time this tick integrates (odometry, PID, slew limits): the control period, or for
    /// a late tick the time since the previous one (at most [`MAX_TICK_PERIODS`]).
    fn tick_dt(&mut self, monotonic_ns: u64) -> f64 {
        let period = self.params.control_period_s();
        let elapsed = self
            .last_tick_ns
            .map(|prev| monotonic_ns.saturating_sub(prev) as f64 * 1e-9);
        self.last_tick_ns = Some(monotonic_ns);
        match elapsed {
            Some(e) if e > LATE_TICK_PERIODS * period => e.min(MAX_TICK_PERIODS * period),
            _ => period,
        }
    }

    /// The newest snapshot (filled by the last tick).
    pub fn snapshot(&self) -> &Snapshot {
        &self.snapshot
    }

    /// The snapshot, for the runner's timing statistics.
    pub fn snapshot_mut(&mut self) -> &mut Snapshot {
        &mut self.snapshot
    }

    /// The controller (its output is the last tick's).
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// The drive.
    pub fn drive(&self) -> &dyn Drive {
        self.drive.as_ref()
    }

    /// The clock.
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// The clock, to advance a simulated one.
    pub fn clock_mut(&mut self) -> &mut C {
        &mut self.clock
    }

    /// Whether the drive refused the last tick's step.
    pub fn drive_failed(&self) -> bool {
        self.drive_failed
    }

    /// Commands zero wheel speed once (the last thing a loop does before it ends); `false` if
    /// the drive refused.
    pub fn stop_wheels(&mut self) -> bool {
        let n = self.params.modules;
        self.drive
            .step(&self.zero[..n], self.params.control_period_s())
            .is_ok()
    }

    /// Runs one tick: `inputs` in the order they were handed over, then the supervisor, the law
    /// or a halt, and the drive; `emit` hears every event.
    pub fn tick(
        &mut self,
        inputs: impl IntoIterator<Item = Input>,
        mut emit: impl FnMut(LoopEvent),
    ) {
        let Now {
            monotonic_ns,
            wall_ns: now,
        } = self.clock.now();
        let estopped_before = self.supervisor.estop_engaged();
        for input in inputs {
            match input {
                Input::Command {
                    cmd,
                    source,
                    seq,
                    sent_ns,
                    received_ns,
                    received_monotonic_ns,
                } => {
                    self.supervisor.command(cmd, source, received_monotonic_ns);
                    self.pending = Some(AppliedCmd {
                        seq,
                        source,
                        sent_ns,
                        received_ns,
                        applied_ns: 0,
                    });
                }
                Input::Estop(engage) => self.supervisor.estop(engage),
                Input::Gains(gains) => {
                    self.controller.set_gains(gains);
                    emit(LoopEvent::Gains {
                        gains,
                        stamp_ns: now,
                    });
                }
            }
        }
        self.apply_estop_input(estopped_before, now, &mut emit);
        let sensor_fault = self.check_sensors();
        if let Some(reason) = sensor_fault
            && self.sensor_fault != Some(reason)
        {
            emit(LoopEvent::Fault {
                reason,
                stamp_ns: now,
            });
        }
        self.sensor_fault = sensor_fault;
        // A drive that failed last tick stays a fault until it steps cleanly again.
        let fault_present = sensor_fault.is_some() || self.drive_failed;
        if self
            .drive
            .reading()
            .wheel_rad_s
            .iter()
            .all(|w| w.right.abs() < AT_REST_RAD_S && w.left.abs() < AT_REST_RAD_S)
        {
            self.supervisor.standing_still(monotonic_ns);
        }
        let (action, notice) = self.supervisor.tick(monotonic_ns, fault_present);
        if let Some(supervisor::Notice::ModeChanged { from, to }) = notice {
            emit(LoopEvent::Mode {
                from,
                to,
                stamp_ns: now,
            });
        }
        let dt = self.tick_dt(monotonic_ns);
        let n = self.params.modules;
        let wheels: [WheelPair; MAX_MODULES] = match action {
            supervisor::Action::Drive(cmd) => {
                if let Some(mut p) = self.pending.take() {
                    p.applied_ns = now;
                    self.last_cmd = Some(p);
                }
                self.controller.step(cmd, self.drive.reading(), dt).wheels
            }
            supervisor::Action::Halt => {
                self.controller.halt();
                // An implausible reading would poison the odometry for good: skip it.
                if sensor_fault.is_none() {
                    self.controller.observe(self.drive.reading(), dt);
                }
                self.zero
            }
        };
        // The drive keeps the nominal period: a live plant catches up with the clock by itself
        // and the motor controller keeps its own time.
        let failed = self
            .drive
            .step(&wheels[..n], self.params.control_period_s())
            .is_err();
        if failed && !self.drive_failed {
            emit(LoopEvent::Fault {
                reason: FaultReason::Drive,
                stamp_ns: now,
            });
        }
        self.drive_failed = failed;
        // Speeds the drive refused never went out: a refusing drive stops the wheels (see
        // `Drive::step`), and the state says so rather than report what was not sent.
        let sent = if failed { self.zero } else { wheels };
        self.fill_snapshot(now, &sent);
    }

    /// The robot's own e-stop input latches an e-stop while it is asserted, as an engage on the
    /// `estop` key does: it outlasts the input, and a release while the input is asserted (the
    /// inputs of this tick, after `estopped_before`) is undone.
    fn apply_estop_input(
        &mut self,
        estopped_before: bool,
        now: u64,
        emit: &mut impl FnMut(LoopEvent),
    ) {
        let asserted = self.drive.reading().estop_input;
        let change = match (self.estop_input, asserted) {
            (false, true) => Some(EstopInputChange::Asserted),
            (true, false) => Some(EstopInputChange::Cleared),
            (true, true) if estopped_before && !self.supervisor.estop_engaged() => {
                Some(EstopInputChange::ReleaseRefused)
            }
            _ => None,
        };
        if asserted {
            self.supervisor.estop(true);
        }
        self.estop_input = asserted;
        if let Some(change) = change {
            emit(LoopEvent::EstopInput {
                change,
                stamp_ns: now,
            });
        }
    }

    /// A fault in the newest reading, if any.
    fn check_sensors(&self) -> Option<FaultReason> {
        let r = self.drive.reading();
        let limit = self.params.limits.joint_max_rad + JOINT_PLAUSIBILITY_MARGIN_RAD;
        if r.joint_rad
            .iter()
            .any(|j| !j.is_finite() || j.abs() > limit)
        {
            return Some(FaultReason::JointImplausible);
        }
        let wheels_ok = r
            .wheel_rad_s
            .iter()
            .all(|w| w.right.is_finite() && w.left.is_finite());
        if !wheels_ok || r.yaw_rate_rad_s.iter().any(|w| !w.is_finite()) {
            return Some(FaultReason::SensorNotFinite);
        }
        None
    }

    fn fill_snapshot(&mut self, now: u64, wheels: &[WheelPair; MAX_MODULES]) {
        let out = self.controller.output();
        let n = self.params.modules;
        let s = &mut self.snapshot;
        s.seq += 1;
        // Strictly increasing, as the contract says, even when the wall clock steps back.
        s.stamp_ns = now.max(s.stamp_ns.saturating_add(1));
        s.mode = self.supervisor.mode();
        s.modules = n;
        s.cmd = if matches!(s.mode, Mode::Teleop | Mode::Api) {
            out.cmd
        } else {
            Twist::default()
        };
        s.last_cmd = self.last_cmd;
        s.estop_input = self.estop_input;
        s.wheel_cmd_rad_s = *wheels;
        let reading = self.drive.reading();
        for k in 0..n {
            s.wheel_rad_s[k] = reading.wheel_rad_s.get(k).copied().unwrap_or_default();
        }
        match self.drive.truth() {
            Some(truth) => {
                for k in 0..n.min(truth.poses.len()) {
                    s.poses[k] = truth.poses[k];
                    s.twists[k] = truth.twists[k];
                }
            }
            None => {
                let g = &self.params.geometry;
                for k in 0..n {
                    s.poses[k] = out.poses[k];
                    let v = twist_from_wheels(s.wheel_rad_s[k], g).v_m_s;
                    s.twists[k] =
                        Twist::new(v, reading.yaw_rate_rad_s.get(k).copied().unwrap_or(0.0));
                }
            }
        }
        for j in 0..n - 1 {
            let f = &out.joints[j];
            s.joints[j] = JointSnapshot {
                angle_rad: reading.joint_rad.get(j).copied().unwrap_or(0.0),
                desired_rad: f.desired_rad,
                terms: f.terms,
            };
        }
    }
}
