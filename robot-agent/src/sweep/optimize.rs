//! `robot-agent sweep --optimize`: the gains that minimise a stated objective over the sweep's
//! scenarios, found by Nelder-Mead (`argmin`) started at the robot's gains.
//!
//! The objective of one run ([`Objective::of`]) is the rear's largest cross-track error plus
//! penalties, in metres: how far the chain pushed the front off its commanded circle (times
//! [`Objective::front_off_m_per_m`]: else the search finds rear wheels that drag the front
//! into a tighter circle the rear then tracks well), [`Objective::overshoot_m_per_rad`] for
//! each radian the joint swings past its final angle, and [`Objective::no_settle_m`] if the
//! rear never settles within 1 cm of the front's path. Over a sweep it is the worst run's, so
//! the gains found hold on every scenario. Gains outside `0..=gain_max` and runs that fail
//! cost [`Objective::no_settle_m`] times ten, which the simplex walks away from.
//!
//! The model has no encoder noise, no backlash and no delay but the wheels' lag, so on it high
//! gains look better and better: the search stays within `gain_max` ([`GAIN_MAX`] unless told),
//! and its result is a start for tuning on the robot, not a replacement.

use super::SweepRun;
use crate::params::Gains;
use crate::sim::{Metrics, Scenario};
use argmin::core::{CostFunction, Error, Executor, State};
use argmin::solver::neldermead::NelderMead;
use std::sync::atomic::{AtomicU64, Ordering};

/// Largest gain the search tries unless told otherwise (each of Kp, Ki, Kd): ten times the
/// paper's simulation Kp.
pub const GAIN_MAX: f64 = 10.0;

/// What the search minimises.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Objective {
    /// Metres of cost per metre the front's fitted radius is off the commanded one.
    pub front_off_m_per_m: f64,
    /// Metres of cost per radian of joint overshoot past its final angle.
    pub overshoot_m_per_rad: f64,
    /// Metres of cost for a rear that never settles.
    pub no_settle_m: f64,
}

impl Default for Objective {
    fn default() -> Self {
        Self {
            front_off_m_per_m: 1.0,
            overshoot_m_per_rad: 0.1,
            no_settle_m: 1.0,
        }
    }
}

impl Objective {
    /// The cost of one run, m.
    pub fn of(&self, m: &Metrics) -> f64 {
        let overshoot = (m.joint_max_rad - m.joint_final_rad.abs()).max(0.0);
        let unsettled = if m.settle_time_s.is_none() {
            self.no_settle_m
        } else {
            0.0
        };
        // A front whose path is no circle at all counts as pushed off by the whole radius.
        let front_off = m
            .front_radius_error_m
            .map_or(m.commanded_radius_m, f64::abs);
        m.rear_xtrack_max_m
            + self.front_off_m_per_m * front_off
            + self.overshoot_m_per_rad * overshoot
            + unsettled
    }

    /// The cost of a sweep: its worst run's (a refused run costs ten no-settles).
    pub fn of_runs(&self, runs: &[SweepRun]) -> f64 {
        runs.iter()
            .map(|r| match &r.outcome {
                Ok(m) => self.of(m),
                Err(_) => 10.0 * self.no_settle_m,
            })
            .fold(0.0, f64::max)
    }
}

/// The result of a search.
#[derive(Debug, Clone)]
pub struct Optimum {
    /// The best gains found.
    pub gains: Gains,
    /// Their objective, m.
    pub cost: f64,
    /// Their runs.
    pub runs: Vec<SweepRun>,
    /// The gains the search started from.
    pub start: Gains,
    /// The objective of the starting gains, m.
    pub start_cost: f64,
    /// Their runs.
    pub start_runs: Vec<SweepRun>,
    /// Objective evaluations made (each runs every scenario).
    pub evaluations: u64,
}

/// The scenarios with `gains` in place of their own.
fn with_gains(scenarios: &[Scenario], gains: Gains) -> Vec<Scenario> {
    scenarios
        .iter()
        .map(|s| {
            let mut s = s.clone();
            s.params.gains = gains;
            s
        })
        .collect()
}

struct Problem<'a> {
    scenarios: &'a [Scenario],
    objective: Objective,
    gain_max: f64,
    evaluations: &'a AtomicU64,
}

impl CostFunction for Problem<'_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, p: &Vec<f64>) -> Result<f64, Error> {
        let [kp, ki, kd] = p.as_slice() else {
            return Err(Error::msg("three gains expected"));
        };
        self.evaluations.fetch_add(1, Ordering::Relaxed);
        if ![kp, ki, kd]
            .iter()
            .all(|g| (0.0..=self.gain_max).contains(*g))
        {
            return Ok(10.0 * self.objective.no_settle_m);
        }
        let gains = Gains {
            kp: *kp,
            ki: *ki,
            kd: *kd,
        };
        let runs = super::run_all(&with_gains(self.scenarios, gains), || {});
        Ok(self.objective.of_runs(&runs))
    }
}

/// A search that could not run.
#[derive(Debug, thiserror::Error)]
pub enum OptimizeError {
    /// The solver failed.
    #[error("the gain search failed: {0}")]
    Solver(String),
}

/// Searches the gains within `0..=gain_max` minimising `objective` over `scenarios`, from
/// `start`, for at most `iterations` simplex steps; `step` is told after each.
pub fn optimize(
    scenarios: &[Scenario],
    start: Gains,
    objective: Objective,
    (iterations, gain_max): (u64, f64),
    step: Progress,
) -> Result<Optimum, OptimizeError> {
    let solver_error = |e: Error| OptimizeError::Solver(e.to_string());
    // The first simplex: the start and a step up each gain (from a floor, so a zero gain
    // gets explored too).
    let x0 = vec![start.kp, start.ki, start.kd];
    let mut simplex = vec![x0.clone()];
    for i in 0..3 {
        let mut x = x0.clone();
        x[i] = (x[i] * 1.5).max(x[i] + 0.2);
        simplex.push(x);
    }
    let solver = NelderMead::new(simplex)
        .with_sd_tolerance(1e-6)
        .map_err(solver_error)?;
    let evaluations = AtomicU64::new(0);
    let problem = Problem {
        scenarios,
        objective,
        gain_max,
        evaluations: &evaluations,
    };
    let result = Executor::new(problem, solver)
        .configure(|state| state.max_iters(iterations))
        .add_observer(
            ProgressObserver(step),
            argmin::core::observers::ObserverMode::Always,
        )
        .run()
        .map_err(solver_error)?;
    let state = result.state();
    let best = state.get_best_param().cloned().unwrap_or(x0);
    let gains = match best.as_slice() {
        &[kp, ki, kd] => Gains { kp, ki, kd },
        _ => start,
    };
    let evaluations = evaluations.load(Ordering::Relaxed);
    let runs = super::run_all(&with_gains(scenarios, gains), || {});
    let start_runs = super::run_all(&with_gains(scenarios, start), || {});
    Ok(Optimum {
        gains,
        cost: objective.of_runs(&runs),
        runs,
        start,
        start_cost: objective.of_runs(&start_runs),
        start_runs,
        evaluations,
    })
}

/// Told after each simplex step: the step's number and the best cost so far, m.
pub type Progress = std::sync::Arc<dyn Fn(u64, f64) + Send + Sync>;

/// Hands each step to a [`Progress`].
struct ProgressObserver(Progress);

impl<I> argmin::core::observers::Observe<I> for ProgressObserver
where
    I: State<Float = f64>,
{
    fn observe_iter(&mut self, state: &I, _kv: &argmin::core::KV) -> Result<(), Error> {
        (self.0)(state.get_iter(), state.get_best_cost());
        Ok(())
    }
}
