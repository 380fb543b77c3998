//! Headless scenarios: drive a simulated chain straight, then into a left circle, and measure
//! how well the rear follows (the paper's Figures 6 and 7).

use crate::control::controller::{Controller, Strategy};
use crate::control::kinematics::{Twist, WheelPair};
use crate::control::pid::PidTerms;
use crate::metrics::{self, Circle, TracedPath};
use crate::params::Params;
use crate::plant::{self, DriveError, PlantKind};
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
    /// The plant refused a setpoint (a bug: the controller clamps everything).
    #[error(transparent)]
    Drive(#[from] DriveError),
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

/// One control tick of a run, after the plant advanced.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Simulated time, s.
    pub t_s: f64,
    /// True pose `(x, y, theta)` of every module.
    pub poses: Vec<(f64, f64, f64)>,
    /// True body twist of every module.
    pub twists: Vec<Twist>,
    /// Measured joint angles, rad.
    pub joints_rad: Vec<f64>,
    /// Desired joint angles, rad.
    pub desired_rad: Vec<f64>,
    /// PID terms of every joint.
    pub terms: Vec<PidTerms>,
    /// The scenario's request for the front.
    pub request: Twist,
    /// The front command in force after shaping.
    pub cmd: Twist,
    /// Wheel commands of every module, rad/s.
    pub wheel_cmd: Vec<WheelPair>,
    /// Measured wheel speeds of every module, rad/s.
    pub wheel_rad_s: Vec<WheelPair>,
    /// Lateral slip speed of every module, m/s.
    pub lateral_slip_m_s: Vec<f64>,
    /// Rear cross-track error from the front's path, m.
    pub rear_xtrack_m: f64,
    /// Battery energy drawn so far, J, if the plant models motors.
    pub battery_energy_j: Option<f64>,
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
    /// One sample per control tick.
    pub samples: Vec<Sample>,
    /// Its metrics.
    pub metrics: Metrics,
}

/// Runs a scenario; `progress` is called with the fraction done now and then.
pub fn run(scenario: &Scenario, mut progress: impl FnMut(f64)) -> Result<Run, ScenarioError> {
    scenario.validate()?;
    let wall = Instant::now();
    let p = &scenario.params;
    let v = scenario.speed_m_s;
    let mut drive = plant::build_with_step(scenario.plant, p, v, scenario.plant_step_s);
    let mut controller = Controller::new(p, scenario.strategy, Isometry2::identity(), v);
    let dt = p.control_period_s();
    let duration = scenario.duration_s();
    let ticks = (duration / dt).round() as usize;
    let entry = scenario.turn_entry_s();
    let turn = Twist::new(v, v / scenario.radius_m);
    let mut samples = Vec::with_capacity(ticks);
    let mut trace = TracedPath::behind_start(Point2::origin());
    for tick in 0..ticks {
        let t = tick as f64 * dt;
        let request = if t + 1e-9 < entry {
            Twist::new(v, 0.0)
        } else {
            turn
        };
        let out = controller.step(request, drive.reading(), dt);
        drive.step(out.wheels(), dt)?;
        let (Some(truth), reading) = (drive.truth(), drive.reading()) else {
            return Err(ScenarioError::Invalid(
                "the simulated plant has no ground truth".into(),
            ));
        };
        let front = truth.poses[0].translation.vector;
        let rear = truth.poses[truth.poses.len() - 1].translation.vector;
        trace.record(Point2::from(front));
        samples.push(Sample {
            t_s: t + dt,
            poses: truth
                .poses
                .iter()
                .map(|q| (q.translation.x, q.translation.y, q.rotation.angle()))
                .collect(),
            twists: truth.twists.clone(),
            joints_rad: reading.joint_rad.clone(),
            desired_rad: out.joints().iter().map(|j| j.desired_rad).collect(),
            terms: out.joints().iter().map(|j| j.terms).collect(),
            request,
            cmd: out.cmd,
            wheel_cmd: out.wheels().to_vec(),
            wheel_rad_s: reading.wheel_rad_s.clone(),
            lateral_slip_m_s: truth.lateral_slip_m_s.clone(),
            rear_xtrack_m: trace.cross_track_m(Point2::from(rear)).unwrap_or(0.0),
            battery_energy_j: truth.battery_energy_j,
        });
        if tick.is_multiple_of(1000) {
            progress(tick as f64 / ticks as f64);
        }
    }
    progress(1.0);
    let metrics = compute_metrics(scenario, &samples, wall.elapsed().as_secs_f64());
    Ok(Run {
        scenario: scenario.clone(),
        samples,
        metrics,
    })
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { 0.0 } else { sum / n as f64 }
}

fn compute_metrics(s: &Scenario, samples: &[Sample], wall_seconds: f64) -> Metrics {
    let entry = s.turn_entry_s();
    let end = samples.last().map_or(0.0, |x| x.t_s);
    let last_lap_start = (end - s.lap_s()).max(entry);
    let last_lap: Vec<&Sample> = samples.iter().filter(|x| x.t_s >= last_lap_start).collect();
    let after_entry: Vec<&Sample> = samples.iter().filter(|x| x.t_s >= entry).collect();
    let fit = |module: fn(&Sample) -> (f64, f64, f64)| -> Option<Circle> {
        let pts: Vec<Point2<f64>> = last_lap
            .iter()
            .map(|x| {
                let (px, py, _) = module(x);
                Point2::new(px, py)
            })
            .collect();
        metrics::fit_circle(&pts)
    };
    let front = fit(|x| x.poses[0]);
    let rear = fit(|x| x.poses[x.poses.len() - 1]);
    let series: Vec<(f64, f64)> = after_entry
        .iter()
        .map(|x| (x.t_s, x.rear_xtrack_m))
        .collect();
    let settle = metrics::settle_time_s(&series, entry, SETTLED_XTRACK_M);
    let settle_distance = settle.map(|dt| {
        after_entry
            .iter()
            .take_while(|x| x.t_s <= entry + dt)
            .map(|x| x.twists[x.twists.len() - 1].v_m_s.abs() * s.params.control_period_s())
            .sum()
    });
    let rear_slip = |x: &&Sample| x.lateral_slip_m_s[x.lateral_slip_m_s.len() - 1];
    Metrics {
        front_radius_m: front.map(|c| c.radius_m),
        rear_radius_m: rear.map(|c| c.radius_m),
        rear_xtrack_max_m: after_entry
            .iter()
            .map(|x| x.rear_xtrack_m.abs())
            .fold(0.0, f64::max),
        rear_xtrack_final_m: mean(last_lap.iter().map(|x| x.rear_xtrack_m)),
        settle_time_s: settle,
        settle_distance_m: settle_distance,
        joint_max_rad: samples
            .iter()
            .flat_map(|x| x.joints_rad.iter())
            .map(|j| j.abs())
            .fold(0.0, f64::max),
        joint_final_rad: mean(last_lap.iter().map(|x| x.joints_rad[0])),
        joint_error_final_rad: mean(last_lap.iter().map(|x| x.joints_rad[0] - x.desired_rad[0])),
        joint_error_p2p_final_rad: {
            let errors = last_lap.iter().map(|x| x.joints_rad[0] - x.desired_rad[0]);
            let (lo, hi) = errors.fold((f64::MAX, f64::MIN), |(lo, hi), e| (lo.min(e), hi.max(e)));
            if hi >= lo { hi - lo } else { 0.0 }
        },
        commanded_radius_m: s.radius_m,
        front_radius_error_m: front.map(|c| c.radius_m - s.radius_m),
        rear_lateral_slip_rms_m_s: mean(after_entry.iter().map(|x| rear_slip(x).powi(2))).sqrt(),
        lateral_slip_max_m_s: samples
            .iter()
            .flat_map(|x| x.lateral_slip_m_s.iter())
            .map(|v| v.abs())
            .fold(0.0, f64::max),
        battery_energy_j: samples.last().and_then(|x| x.battery_energy_j),
        sim_seconds: end,
        wall_seconds,
    }
}
