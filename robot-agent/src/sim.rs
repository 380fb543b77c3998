//! Headless scenarios: drive a simulated chain straight, then into a left circle, and measure
//! how well the rear follows (the paper's Figures 6 and 7).

use crate::control::controller::{Controller, Strategy};
use crate::control::kinematics::{Twist, WheelPair};
use crate::control::pid::PidTerms;
use crate::metrics::{self, TracedPath};
use crate::params::{MAX_MODULES, Params};
use crate::plant::{self, PlantKind};
use crate::runtime::{Clock, FaultReason, Input, LoopCore, LoopEvent, ManualClock, Source};
use nalgebra::{Isometry2, Point2};
use serde::Serialize;
use std::time::Instant;

/// Threshold under which the rear counts as settled on the front's path, m (contract).
pub const SETTLED_XTRACK_M: f64 = 0.01;

/// A scenario: the robot starts in steady straight motion at `speed_m_s` with the front centre
/// at the origin heading +x, drives `straight_m`, then is commanded a left circle of `radius_m`
/// (a step in omega = v / R) until `duration_s`.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Forward speed of the front, m/s.
    pub speed_m_s: f64,
    /// Radius of the commanded circle, m.
    pub radius_m: f64,
    /// Straight run before the turn, m.
    pub straight_m: f64,
    /// Simulated time, s; `None`: turn entry plus 1.5 laps.
    pub duration_s: Option<f64>,
    /// Plant model.
    pub plant: PlantKind,
    /// Law, desired-angle model, shaping.
    pub strategy: Strategy,
    /// Robot parameters (modules, gains and control rate included).
    pub params: Params,
    /// The plant's internal integration step, s; `None`: the plant's default.
    pub plant_step_s: Option<f64>,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            speed_m_s: 0.08,
            radius_m: 1.0,
            straight_m: 1.0,
            duration_s: None,
            plant: PlantKind::Dynamic,
            strategy: Strategy {
                shaping: true,
                ..Strategy::default()
            },
            params: Params::default(),
            plant_step_s: None,
        }
    }
}

/// A scenario that cannot be run.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// A flag is out of range.
    #[error("{0}")]
    Invalid(String),
    /// The parameters are invalid.
    #[error(transparent)]
    Params(#[from] crate::params::ParamsError),
    /// The loop's supervisor stopped the chain (the drive failed or a sensor read something
    /// impossible), as it would have stopped the robot.
    #[error("the control loop stopped the chain at t = {at_s:.3} s: {reason}")]
    Stopped {
        /// Simulated time of the stop, s.
        at_s: f64,
        /// Why (a [`FaultReason`]'s sentence).
        reason: &'static str,
    },
}

impl Scenario {
    /// Time of the turn command, s.
    pub fn turn_entry_s(&self) -> f64 {
        self.straight_m / self.speed_m_s
    }

    /// Duration of one commanded lap, s.
    pub fn lap_s(&self) -> f64 {
        std::f64::consts::TAU * self.radius_m / self.speed_m_s
    }

    /// Simulated duration, s.
    pub fn duration_s(&self) -> f64 {
        self.duration_s
            .unwrap_or(self.turn_entry_s() + 1.5 * self.lap_s())
    }

    /// Checks the scenario against the robot's limits.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        self.params.validate()?;
        let bad = |m: String| Err(ScenarioError::Invalid(m));
        let limits = crate::control::shaping::ShapingLimits::from_params(&self.params);
        if !(self.speed_m_s.is_finite() && self.speed_m_s > 0.0) {
            return bad(format!(
                "--speed must be a positive number of m/s, got {}",
                self.speed_m_s
            ));
        }
        if self.speed_m_s > limits.v_max_m_s {
            return bad(format!(
                "--speed {} m/s is above the robot's top speed of {:.3} m/s",
                self.speed_m_s, limits.v_max_m_s
            ));
        }
        if !(self.straight_m.is_finite() && self.straight_m >= 0.0) {
            return bad(format!(
                "--straight must be >= 0 m, got {}",
                self.straight_m
            ));
        }
        if !(self.radius_m.is_finite() && self.radius_m > 0.0) {
            return bad(format!(
                "--radius must be a positive number of metres, got {}",
                self.radius_m
            ));
        }
        let radius_min = 1.0 / limits.curvature_max_per_m;
        if self.radius_m < radius_min {
            return bad(format!(
                "--radius {} m is inside the turn limit: the joint range allows no circle tighter than {:.3} m",
                self.radius_m, radius_min
            ));
        }
        let omega = self.speed_m_s / self.radius_m;
        if omega > limits.omega_max_rad_s(self.speed_m_s) * (1.0 + 1e-9) {
            return bad(format!(
                "a {} m circle at {} m/s needs the outer wheel beyond {} rad/s: slow down or widen the circle",
                self.radius_m, self.speed_m_s, self.params.limits.wheel_speed_max_rad_s
            ));
        }
        if let Some(d) = self.duration_s
            && !(d.is_finite() && d > 0.0)
        {
            return bad(format!(
                "--duration must be a positive number of seconds, got {d}"
            ));
        }
        if !(self.params.control_hz >= 1.0 && self.params.control_hz <= 10_000.0) {
            return bad(format!(
                "--control-hz must be within 1..=10000, got {}",
                self.params.control_hz
            ));
        }
        Ok(())
    }
}

/// One control tick of a run, after the plant advanced: fixed-size, so recording a tick does
/// not allocate. The accessors give the entries in use.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Simulated time, s.
    pub t_s: f64,
    /// Number of modules in use.
    pub modules: usize,
    /// True pose `(x, y, theta)` of every module.
    pub poses: [(f64, f64, f64); MAX_MODULES],
    /// True body twist of every module.
    pub twists: [Twist; MAX_MODULES],
    /// Measured joint angles, rad.
    pub joints_rad: [f64; MAX_MODULES - 1],
    /// Desired joint angles, rad.
    pub desired_rad: [f64; MAX_MODULES - 1],
    /// PID terms of every joint.
    pub terms: [PidTerms; MAX_MODULES - 1],
    /// The scenario's request for the front.
    pub request: Twist,
    /// The front command in force after shaping.
    pub cmd: Twist,
    /// Wheel commands of every module, rad/s.
    pub wheel_cmd: [WheelPair; MAX_MODULES],
    /// Measured wheel speeds of every module, rad/s.
    pub wheel_rad_s: [WheelPair; MAX_MODULES],
    /// Lateral slip speed of every module, m/s.
    pub lateral_slip_m_s: [f64; MAX_MODULES],
    /// Rear cross-track error from the front's path, m.
    pub rear_xtrack_m: f64,
    /// Battery energy drawn so far, J, if the plant models motors.
    pub battery_energy_j: Option<f64>,
}

impl Sample {
    fn new(modules: usize) -> Self {
        Self {
            t_s: 0.0,
            modules,
            poses: [(0.0, 0.0, 0.0); MAX_MODULES],
            twists: [Twist::default(); MAX_MODULES],
            joints_rad: [0.0; MAX_MODULES - 1],
            desired_rad: [0.0; MAX_MODULES - 1],
            terms: [PidTerms::default(); MAX_MODULES - 1],
            request: Twist::default(),
            cmd: Twist::default(),
            wheel_cmd: [WheelPair::default(); MAX_MODULES],
            wheel_rad_s: [WheelPair::default(); MAX_MODULES],
            lateral_slip_m_s: [0.0; MAX_MODULES],
            rear_xtrack_m: 0.0,
            battery_energy_j: None,
        }
    }

    /// Poses of the modules in use.
    pub fn poses(&self) -> &[(f64, f64, f64)] {
        &self.poses[..self.modules]
    }

    /// Twists of the modules in use.
    pub fn twists(&self) -> &[Twist] {
        &self.twists[..self.modules]
    }

    /// Angles of the joints in use, rad.
    pub fn joints_rad(&self) -> &[f64] {
        &self.joints_rad[..self.modules - 1]
    }

    /// Desired angles of the joints in use, rad.
    pub fn desired_rad(&self) -> &[f64] {
        &self.desired_rad[..self.modules - 1]
    }

    /// PID terms of the joints in use.
    pub fn terms(&self) -> &[PidTerms] {
        &self.terms[..self.modules - 1]
    }

    /// Wheel commands of the modules in use, rad/s.
    pub fn wheel_cmd(&self) -> &[WheelPair] {
        &self.wheel_cmd[..self.modules]
    }

    /// Measured wheel speeds of the modules in use, rad/s.
    pub fn wheel_rad_s(&self) -> &[WheelPair] {
        &self.wheel_rad_s[..self.modules]
    }

    /// The last module's lateral slip speed, m/s.
    pub fn rear_lateral_slip_m_s(&self) -> f64 {
        self.lateral_slip_m_s[self.modules - 1]
    }
}

/// The contract's metrics (and a few more), SI units, angles in radians.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Metrics {
    /// Fitted radius of the front centre's path over the last lap, m.
    pub front_radius_m: Option<f64>,
    /// Fitted radius of the last module's path over the last lap, m.
    pub rear_radius_m: Option<f64>,
    /// Largest |cross-track error| of the last module after the turn entry, m.
    pub rear_xtrack_max_m: f64,
    /// Signed mean cross-track error over the last lap, m.
    pub rear_xtrack_final_m: f64,
    /// Seconds after the turn entry from which |cross-track| < 0.01 m; null if never.
    pub settle_time_s: Option<f64>,
    /// Path length the rear travelled from the turn entry until settled, m.
    pub settle_distance_m: Option<f64>,
    /// Largest |joint angle| of any joint, rad.
    pub joint_max_rad: f64,
    /// Mean joint 0 angle over the last lap, rad.
    pub joint_final_rad: f64,
    /// Mean joint 0 error (angle - desired) over the last lap, rad.
    pub joint_error_final_rad: f64,
    /// Peak-to-peak joint 0 error over the last lap, rad: how much the follower still
    /// oscillates once settled.
    pub joint_error_p2p_final_rad: f64,
    /// Commanded circle radius, m.
    pub commanded_radius_m: f64,
    /// Fitted front radius minus the commanded one, m: how far the chain pushed the front off.
    pub front_radius_error_m: Option<f64>,
    /// RMS lateral slip speed of the last module after the turn entry, m/s.
    pub rear_lateral_slip_rms_m_s: f64,
    /// Largest |lateral slip speed| of any module, m/s.
    pub lateral_slip_max_m_s: f64,
    /// Energy drawn from the battery over the run, J (null for plants without motors).
    pub battery_energy_j: Option<f64>,
    /// Simulated seconds.
    pub sim_seconds: f64,
    /// Wall-clock seconds the run took.
    pub wall_seconds: f64,
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct Run {
    /// What was run.
    pub scenario: Scenario,
    /// Its metrics.
    pub metrics: Metrics,
}

/// Runs a scenario. `on_sample` sees every control tick as it happens (the outputs record from
/// it; nothing is kept here but what the metrics need); `progress` is called with the fraction
/// done now and then.
pub fn run(
    scenario: &Scenario,
    mut on_sample: impl FnMut(&Sample),
    mut progress: impl FnMut(f64),
) -> Result<Run, ScenarioError> {
    scenario.validate()?;
    let wall = Instant::now();
    let p = &scenario.params;
    let v = scenario.speed_m_s;
    let drive = plant::build_with_step(scenario.plant, p, v, scenario.plant_step_s);
    let controller = Controller::new(p, scenario.strategy, Isometry2::identity(), v)?;
    // The robot's own tick (supervisor, shaping, law, drive) on simulated time.
    let mut core = LoopCore::new(p, controller, drive, ManualClock::default());
    let dt = p.control_period_s();
    let dt_ns = (dt * 1e9).round() as u64;
    let ticks = (scenario.duration_s() / dt).round() as usize;
    let entry = scenario.turn_entry_s();
    let turn = Twist::new(v, v / scenario.radius_m);
    let mut trace = TracedPath::behind_start(Point2::origin());
    let mut sample = Sample::new(p.modules);
    let mut metrics = MetricsBuilder::new(scenario, ticks as f64 * dt);
    for tick in 0..ticks {
        let t = tick as f64 * dt;
        let request = if t + 1e-9 < entry {
            Twist::new(v, 0.0)
        } else {
            turn
        };
        // The scenario is an autonomy client commanding every tick, so the watchdog never
        // trips; anything else that stops the loop ends the run.
        let now = core.clock().now();
        let command = Input::Command {
            cmd: request,
            source: Source::Api,
            seq: None,
            sent_ns: None,
            received_ns: now.wall_ns,
            received_monotonic_ns: now.monotonic_ns,
        };
        let mut fault = None;
        core.tick([command], |event| {
            if let LoopEvent::Fault { reason, .. } = event {
                fault.get_or_insert(reason);
            }
        });
        if let Some(reason) = fault {
            return Err(ScenarioError::Stopped {
                at_s: t,
                reason: FaultReason::describe(reason),
            });
        }
        core.clock_mut().advance_ns(dt_ns);
        let (out, drive) = (core.controller().output(), core.drive());
        let (Some(truth), reading) = (drive.truth(), drive.reading()) else {
            return Err(ScenarioError::Invalid(
                "the simulated plant has no ground truth".into(),
            ));
        };
        let n = sample.modules;
        let front = truth.poses[0].translation.vector;
        let rear = truth.poses[n - 1].translation.vector;
        trace.record(Point2::from(front));
        sample.t_s = t + dt;
        for (slot, q) in sample.poses.iter_mut().zip(&truth.poses) {
            *slot = (q.translation.x, q.translation.y, q.rotation.angle());
        }
        sample.twists[..n].copy_from_slice(&truth.twists[..n]);
        sample.joints_rad[..n - 1].copy_from_slice(&reading.joint_rad[..n - 1]);
        for (k, j) in out.joints().iter().enumerate() {
            sample.desired_rad[k] = j.desired_rad;
            sample.terms[k] = j.terms;
        }
        sample.request = request;
        sample.cmd = out.cmd;
        sample.wheel_cmd[..n].copy_from_slice(out.wheels());
        sample.wheel_rad_s[..n].copy_from_slice(&reading.wheel_rad_s[..n]);
        sample.lateral_slip_m_s[..n].copy_from_slice(&truth.lateral_slip_m_s[..n]);
        sample.rear_xtrack_m = trace.cross_track_m(Point2::from(rear)).unwrap_or(0.0);
        sample.battery_energy_j = truth.battery_energy_j;
        metrics.add(&sample);
        on_sample(&sample);
        if tick.is_multiple_of(1000) {
            progress(tick as f64 / ticks as f64);
        }
    }
    progress(1.0);
    Ok(Run {
        scenario: scenario.clone(),
        metrics: metrics.finish(wall.elapsed().as_secs_f64()),
    })
}

/// The metrics, gathered tick by tick: the last lap's window is known before the run starts,
/// so only its two paths are kept (for the circle fits).
struct MetricsBuilder {
    entry_s: f64,
    last_lap_start_s: f64,
    period_s: f64,
    commanded_radius_m: f64,
    front_lap: Vec<Point2<f64>>,
    rear_lap: Vec<Point2<f64>>,
    lap_ticks: usize,
    xtrack_max_m: f64,
    xtrack_lap_sum_m: f64,
    joint_lap_sum_rad: f64,
    error_lap_sum_rad: f64,
    error_lap_range_rad: (f64, f64),
    joint_max_rad: f64,
    slip_square_sum: f64,
    after_entry_ticks: usize,
    slip_max_m_s: f64,
    // Settling: the rear's distance travelled since the entry; the first tick after the last
    // one with |cross-track| at the threshold, with the distance then; and whether the newest
    // tick was over it.
    rear_distance_m: f64,
    ever_exceeded: bool,
    settled_from: Option<(f64, f64)>,
    exceeds_at_end: bool,
    end_s: f64,
    battery_energy_j: Option<f64>,
}

impl MetricsBuilder {
    fn new(s: &Scenario, end_s: f64) -> Self {
        let entry_s = s.turn_entry_s();
        let last_lap_start_s = (end_s - s.lap_s()).max(entry_s);
        let lap_ticks = ((end_s - last_lap_start_s) / s.params.control_period_s()).ceil() as usize;
        Self {
            entry_s,
            last_lap_start_s,
            period_s: s.params.control_period_s(),
            commanded_radius_m: s.radius_m,
            front_lap: Vec::with_capacity(lap_ticks + 2),
            rear_lap: Vec::with_capacity(lap_ticks + 2),
            lap_ticks: 0,
            xtrack_max_m: 0.0,
            xtrack_lap_sum_m: 0.0,
            joint_lap_sum_rad: 0.0,
            error_lap_sum_rad: 0.0,
            error_lap_range_rad: (f64::MAX, f64::MIN),
            joint_max_rad: 0.0,
            slip_square_sum: 0.0,
            after_entry_ticks: 0,
            slip_max_m_s: 0.0,
            rear_distance_m: 0.0,
            ever_exceeded: false,
            settled_from: None,
            exceeds_at_end: false,
            end_s,
            battery_energy_j: None,
        }
    }

    fn add(&mut self, x: &Sample) {
        self.joint_max_rad = x
            .joints_rad()
            .iter()
            .fold(self.joint_max_rad, |m, j| m.max(j.abs()));
        self.slip_max_m_s = x.lateral_slip_m_s[..x.modules]
            .iter()
            .fold(self.slip_max_m_s, |m, v| m.max(v.abs()));
        self.battery_energy_j = x.battery_energy_j;
        if x.t_s >= self.entry_s {
            let rear_twist = x.twists[x.modules - 1];
            self.rear_distance_m += rear_twist.v_m_s.abs() * self.period_s;
            let e = x.rear_xtrack_m.abs();
            self.xtrack_max_m = self.xtrack_max_m.max(e);
            if self.exceeds_at_end {
                self.settled_from = Some((x.t_s, self.rear_distance_m));
            }
            self.exceeds_at_end = e >= SETTLED_XTRACK_M;
            self.ever_exceeded |= self.exceeds_at_end;
            self.slip_square_sum += x.rear_lateral_slip_m_s().powi(2);
            self.after_entry_ticks += 1;
        }
        if x.t_s >= self.last_lap_start_s {
            let (front, rear) = (x.poses[0], x.poses[x.modules - 1]);
            self.front_lap.push(Point2::new(front.0, front.1));
            self.rear_lap.push(Point2::new(rear.0, rear.1));
            self.lap_ticks += 1;
            self.xtrack_lap_sum_m += x.rear_xtrack_m;
            let error = x.joints_rad[0] - x.desired_rad[0];
            self.joint_lap_sum_rad += x.joints_rad[0];
            self.error_lap_sum_rad += error;
            let (lo, hi) = self.error_lap_range_rad;
            self.error_lap_range_rad = (lo.min(error), hi.max(error));
        }
    }

    fn finish(self, wall_seconds: f64) -> Metrics {
        let lap_mean = |sum: f64| {
            if self.lap_ticks == 0 {
                0.0
            } else {
                sum / self.lap_ticks as f64
            }
        };
        let front = metrics::fit_circle(&self.front_lap);
        let rear = metrics::fit_circle(&self.rear_lap);
        // Settled from the tick after the last one over the threshold (the contract's rule):
        // 0 if it never exceeded, never if it still does at the end.
        let (settle, settle_distance) = match (self.ever_exceeded, self.exceeds_at_end) {
            (false, _) => (Some(0.0), Some(0.0)),
            (true, true) => (None, None),
            (true, false) => match self.settled_from {
                Some((t, d)) => (Some(t - self.entry_s), Some(d)),
                None => (None, None),
            },
        };
        let (lo, hi) = self.error_lap_range_rad;
        Metrics {
            front_radius_m: front.map(|c| c.radius_m),
            rear_radius_m: rear.map(|c| c.radius_m),
            rear_xtrack_max_m: self.xtrack_max_m,
            rear_xtrack_final_m: lap_mean(self.xtrack_lap_sum_m),
            settle_time_s: settle,
            settle_distance_m: settle_distance,
            joint_max_rad: self.joint_max_rad,
            joint_final_rad: lap_mean(self.joint_lap_sum_rad),
            joint_error_final_rad: lap_mean(self.error_lap_sum_rad),
            joint_error_p2p_final_rad: if hi >= lo { hi - lo } else { 0.0 },
            commanded_radius_m: self.commanded_radius_m,
            front_radius_error_m: front.map(|c| c.radius_m - self.commanded_radius_m),
            rear_lateral_slip_rms_m_s: if self.after_entry_ticks == 0 {
                0.0
            } else {
                (self.slip_square_sum / self.after_entry_ticks as f64).sqrt()
            },
            lateral_slip_max_m_s: self.slip_max_m_s,
            battery_energy_j: self.battery_energy_j,
            sim_seconds: self.end_s,
            wall_seconds,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The settling metrics of a cross-track series, one sample a second from t = 1 s, with
    /// the turn entry at 0.5 s and the rear at 0.1 m/s.
    fn settling(xtrack_m: &[f64]) -> (Option<f64>, Option<f64>) {
        let s = Scenario {
            straight_m: 0.04,
            params: Params {
                control_hz: 1.0,
                ..Params::default()
            },
            ..Scenario::default()
        };
        let mut b = MetricsBuilder::new(&s, xtrack_m.len() as f64);
        let mut x = Sample::new(2);
        x.twists[1] = Twist::new(0.1, 0.0);
        for (i, &e) in xtrack_m.iter().enumerate() {
            x.t_s = 1.0 + i as f64;
            x.rear_xtrack_m = e;
            b.add(&x);
        }
        let m = b.finish(0.0);
        (m.settle_time_s, m.settle_distance_m)
    }

    #[test]
    fn settled_from_the_tick_after_the_last_one_over_the_threshold() {
        let (t, d) = settling(&[0.02, 0.005, 0.004]);
        assert_eq!(t, Some(1.5));
        assert!((d.expect("settled") - 0.2).abs() < 1e-12, "{d:?}");
        assert_eq!(settling(&[0.001]), (Some(0.0), Some(0.0)));
        assert_eq!(settling(&[0.001, 0.02]), (None, None));
        assert_eq!(settling(&[-0.03, 0.0, -0.01, 0.0]).0, Some(3.5));
    }
}
