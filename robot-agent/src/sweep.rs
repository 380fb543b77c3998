//! `robot-agent sweep`: many scenarios at once, to tune the follower on the model.
//!
//! A [`SweepSpec`] names values for each parameter (speeds, radii, plants, laws, gains, module
//! counts). [`SweepSpec::scenarios`] expands them into the full grid, or into `random` scenarios
//! drawn from each parameter's range, reproducibly from a seed. [`run_all`] runs the scenarios
//! on every core (`rayon`), each exactly as `robot-agent sim` with `--outputs metrics` would;
//! [`write_csv`] writes one row per run with every metric. [`optimize`] searches the gains.

pub mod optimize;

use crate::control::controller::Strategy;
use crate::control::desired::DesiredModel;
use crate::control::follower::{AntiWindup, Law};
use crate::figure::heatmap::HeatMap;
use crate::params::{Gains, Params};
use crate::plant::PlantKind;
use crate::sim::{self, Metrics, Scenario, ScenarioError};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::Deserialize;
use std::io;
use std::path::Path;

/// What a sweep varies; every list must hold at least one value. Loaded from TOML (every
/// field optional) or built from flags.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SweepSpec {
    /// Forward speeds of the front, m/s.
    pub speeds: Vec<f64>,
    /// Radii of the commanded circle, m.
    pub radii: Vec<f64>,
    /// Plants.
    pub plants: Vec<PlantKind>,
    /// Follower laws.
    pub laws: Vec<Law>,
    /// Proportional gains.
    pub kp: Vec<f64>,
    /// Integral gains.
    pub ki: Vec<f64>,
    /// Derivative gains.
    pub kd: Vec<f64>,
    /// Module counts.
    pub modules: Vec<usize>,
    /// 0: the full grid; otherwise this many scenarios drawn at random, each number uniform
    /// between its list's smallest and largest value, each choice uniform over its list.
    pub random: usize,
    /// Seed of the random draw.
    pub seed: u64,
    /// Straight run before the turn, m.
    pub straight_m: f64,
    /// Simulated seconds of each run; absent: turn entry plus 1.5 laps.
    pub duration_s: Option<f64>,
    /// Desired-angle model.
    pub desired: DesiredModel,
    /// Anti-windup; absent: each law's own.
    pub anti_windup: Option<AntiWindup>,
    /// Command shaping.
    pub shaping: bool,
}

impl Default for SweepSpec {
    fn default() -> Self {
        let s = Scenario::default();
        let g = s.params.gains;
        Self {
            speeds: vec![s.speed_m_s],
            radii: vec![s.radius_m],
            plants: vec![s.plant],
            laws: vec![s.strategy.law],
            kp: vec![g.kp],
            ki: vec![g.ki],
            kd: vec![g.kd],
            modules: vec![s.params.modules],
            random: 0,
            seed: 1,
            straight_m: s.straight_m,
            duration_s: None,
            desired: s.strategy.desired,
            anti_windup: None,
            shaping: s.strategy.shaping,
        }
    }
}

/// A sweep that cannot run.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// A list is empty.
    #[error("the sweep needs at least one value for {0}")]
    Empty(&'static str),
    /// The grid is too large to be meant.
    #[error(
        "the sweep has {0} scenarios, more than {MAX_SCENARIOS}: narrow a list or use `random`"
    )]
    TooLarge(usize),
    /// The TOML file is unreadable or invalid.
    #[error("cannot use sweep file {path}: {reason}")]
    File {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// A file could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: io::Error,
    },
}

/// Most scenarios one sweep may hold.
pub const MAX_SCENARIOS: usize = 100_000;

impl SweepSpec {
    /// Reads a sweep file (TOML).
    pub fn load(path: &Path) -> Result<Self, SweepError> {
        let file = |reason: String| SweepError::File {
            path: path.display().to_string(),
            reason,
        };
        let text = std::fs::read_to_string(path).map_err(|e| file(e.to_string()))?;
        toml::from_str(&text).map_err(|e| file(e.to_string()))
    }

    fn check(&self) -> Result<(), SweepError> {
        let lists = [
            ("speeds", self.speeds.len()),
            ("radii", self.radii.len()),
            ("plants", self.plants.len()),
            ("laws", self.laws.len()),
            ("kp", self.kp.len()),
            ("ki", self.ki.len()),
            ("kd", self.kd.len()),
            ("modules", self.modules.len()),
        ];
        if let Some((name, _)) = lists.iter().find(|(_, n)| *n == 0) {
            return Err(SweepError::Empty(name));
        }
        let count = if self.random > 0 {
            self.random
        } else {
            lists.iter().map(|(_, n)| n).product()
        };
        if count > MAX_SCENARIOS {
            return Err(SweepError::TooLarge(count));
        }
        Ok(())
    }

    /// The scenarios of the sweep on the robot `base` (gains and modules replaced), in a
    /// fixed order: the grid varies the last parameter fastest (speeds, radii, plants, laws,
    /// kp, ki, kd, modules).
    pub fn scenarios(&self, base: &Params) -> Result<Vec<Scenario>, SweepError> {
        self.check()?;
        let mut out = Vec::new();
        if self.random > 0 {
            let mut rng = rand::rngs::StdRng::seed_from_u64(self.seed);
            for _ in 0..self.random {
                let mut number = |values: &[f64]| {
                    let (lo, hi) = values
                        .iter()
                        .fold((f64::MAX, f64::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
                    if hi > lo {
                        rng.random_range(lo..=hi)
                    } else {
                        lo
                    }
                };
                let (speed, radius) = (number(&self.speeds), number(&self.radii));
                let gains = Gains {
                    kp: number(&self.kp),
                    ki: number(&self.ki),
                    kd: number(&self.kd),
                };
                let plant = self.plants[rng.random_range(0..self.plants.len())];
                let law = self.laws[rng.random_range(0..self.laws.len())];
                let modules = self.modules[rng.random_range(0..self.modules.len())];
                out.push(self.scenario(base, speed, radius, plant, law, gains, modules));
            }
            return Ok(out);
        }
        for &speed in &self.speeds {
            for &radius in &self.radii {
                for &plant in &self.plants {
                    for &law in &self.laws {
                        for &kp in &self.kp {
                            for &ki in &self.ki {
                                for &kd in &self.kd {
                                    for &modules in &self.modules {
                                        let gains = Gains { kp, ki, kd };
                                        out.push(self.scenario(
                                            base, speed, radius, plant, law, gains, modules,
                                        ));
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        Ok(out)
    }

    #[allow(clippy::too_many_arguments)] // one per swept parameter
    fn scenario(
        &self,
        base: &Params,
        speed_m_s: f64,
        radius_m: f64,
        plant: PlantKind,
        law: Law,
        gains: Gains,
        modules: usize,
    ) -> Scenario {
        Scenario {
            speed_m_s,
            radius_m,
            straight_m: self.straight_m,
            duration_s: self.duration_s,
            plant,
            strategy: Strategy {
                law,
                desired: self.desired,
                shaping: self.shaping,
                anti_windup: self.anti_windup,
            },
            params: Params {
                gains,
                modules,
                ..base.clone()
            },
            plant_step_s: None,
        }
    }
}

/// One run of a sweep: its scenario and its metrics, or why it could not run.
#[derive(Debug, Clone)]
pub struct SweepRun {
    /// What was run.
    pub scenario: Scenario,
    /// Its metrics, or the reason the scenario was refused.
    pub outcome: Result<Metrics, String>,
}

/// Runs every scenario on the current `rayon` pool, calling `done` after each; the result is
/// in the scenarios' order.
pub fn run_all(scenarios: &[Scenario], done: impl Fn() + Sync) -> Vec<SweepRun> {
    scenarios
        .par_iter()
        .map(|s| {
            let outcome = sim::run(s, |_| {}, |_| {})
                .map(|r| r.metrics)
                .map_err(|e: ScenarioError| e.to_string());
            done();
            SweepRun {
                scenario: s.clone(),
                outcome,
            }
        })
        .collect()
}

/// The scenario columns of `sweep.csv`, before the metrics.
pub const SCENARIO_COLUMNS: [&str; 11] = [
    "run",
    "plant",
    "law",
    "anti_windup",
    "speed_m_s",
    "radius_m",
    "modules",
    "kp",
    "ki",
    "kd",
    "error",
];

/// The metric columns of `sweep.csv`: every field of [`Metrics`], in its order.
pub const METRIC_COLUMNS: [&str; 18] = [
    "front_radius_m",
    "rear_radius_m",
    "rear_xtrack_max_m",
    "rear_xtrack_final_m",
    "settle_time_s",
    "settle_distance_m",
    "joint_max_rad",
    "joint_final_rad",
    "joint_error_final_rad",
    "joint_error_p2p_final_rad",
    "commanded_radius_m",
    "front_radius_error_m",
    "rear_lateral_slip_rms_m_s",
    "lateral_slip_max_m_s",
    "battery_energy_j",
    "sim_seconds",
    "wall_seconds",
    "objective",
];

/// A metric by its `metrics.json` name (`objective` included); `None` for an unknown name or a
/// null value.
pub fn metric(m: &Metrics, name: &str) -> Option<f64> {
    if name == "objective" {
        return Some(optimize::Objective::default().of(m));
    }
    serde_json::to_value(m).ok()?.get(name)?.as_f64()
}

/// A scenario parameter by its column name (numeric ones only).
pub fn parameter(s: &Scenario, name: &str) -> Option<f64> {
    Some(match name {
        "speed_m_s" | "speed" => s.speed_m_s,
        "radius_m" | "radius" => s.radius_m,
        "modules" => s.params.modules as f64,
        "kp" => s.params.gains.kp,
        "ki" => s.params.gains.ki,
        "kd" => s.params.gains.kd,
        _ => return None,
    })
}

/// Writes `sweep.csv`: one row per run, the scenario then every metric (empty when null or
/// when the run was refused, with the reason under `error`).
pub fn write_csv(path: &Path, runs: &[SweepRun]) -> Result<(), SweepError> {
    let io_err = |source: io::Error| SweepError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut w = csv::Writer::from_path(path).map_err(|e| io_err(io::Error::other(e)))?;
    let header = SCENARIO_COLUMNS.iter().chain(METRIC_COLUMNS.iter());
    w.write_record(header)
        .map_err(|e| io_err(io::Error::other(e)))?;
    for (i, run) in runs.iter().enumerate() {
        let s = &run.scenario;
        let g = s.params.gains;
        let mut row = vec![
            i.to_string(),
            format!("{:?}", s.plant).to_lowercase(),
            format!("{:?}", s.strategy.law).to_lowercase(),
            format!("{:?}", s.strategy.follower().anti_windup).to_lowercase(),
            s.speed_m_s.to_string(),
            s.radius_m.to_string(),
            s.params.modules.to_string(),
            g.kp.to_string(),
            g.ki.to_string(),
            g.kd.to_string(),
            run.outcome.as_ref().err().cloned().unwrap_or_default(),
        ];
        for name in METRIC_COLUMNS {
            let value = run.outcome.as_ref().ok().and_then(|m| metric(m, name));
            row.push(value.map(|v| v.to_string()).unwrap_or_default());
        }
        w.write_record(&row)
            .map_err(|e| io_err(io::Error::other(e)))?;
    }
    w.flush().map_err(io_err)
}

/// The heat map of `metric` over the parameters `x` and `y` (column names of `sweep.csv`):
/// one cell per pair of values, holding the worst (largest) value over every other parameter.
pub fn heatmap(runs: &[SweepRun], metric_name: &str, x: &str, y: &str) -> Result<HeatMap, String> {
    if !METRIC_COLUMNS.contains(&metric_name) {
        return Err(format!(
            "unknown metric `{metric_name}`: one of {}",
            METRIC_COLUMNS.join(", ")
        ));
    }
    let values = |name: &str| -> Result<Vec<f64>, String> {
        let mut v: Vec<f64> = runs
            .iter()
            .map(|r| parameter(&r.scenario, name))
            .collect::<Option<_>>()
            .ok_or_else(|| {
                format!(
                    "unknown parameter `{name}`: one of speed_m_s, radius_m, modules, kp, ki, kd"
                )
            })?;
        v.sort_by(f64::total_cmp);
        v.dedup();
        Ok(v)
    };
    let (xs, ys) = (values(x)?, values(y)?);
    let mut cells = vec![None; xs.len() * ys.len()];
    for run in runs {
        let (Some(px), Some(py)) = (parameter(&run.scenario, x), parameter(&run.scenario, y))
        else {
            continue;
        };
        let (Some(col), Some(row)) = (
            xs.iter().position(|&v| v == px),
            ys.iter().position(|&v| v == py),
        ) else {
            continue;
        };
        if let Some(v) = run
            .outcome
            .as_ref()
            .ok()
            .and_then(|m| metric(m, metric_name))
        {
            let cell: &mut Option<f64> = &mut cells[row * xs.len() + col];
            *cell = Some(cell.map_or(v, |c: f64| c.max(v)));
        }
    }
    Ok(HeatMap {
        title: format!("{metric_name} over {x} and {y} (worst over the other parameters)"),
        x_label: x.into(),
        y_label: y.into(),
        value_label: metric_name.into(),
        xs,
        ys,
        cells,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_metric_columns_are_every_metric() {
        let m = sim::run(
            &Scenario {
                plant: PlantKind::Kinematic,
                duration_s: Some(15.0),
                ..Scenario::default()
            },
            |_| {},
            |_| {},
        )
        .expect("runs")
        .metrics;
        let value = serde_json::to_value(&m).expect("serialises");
        let mut fields: Vec<&str> = value
            .as_object()
            .expect("object")
            .keys()
            .map(String::as_str)
            .collect();
        let mut columns: Vec<&str> = METRIC_COLUMNS[..METRIC_COLUMNS.len() - 1].to_vec();
        fields.sort_unstable();
        columns.sort_unstable();
        assert_eq!(fields, columns);
    }

    #[test]
    fn the_grid_holds_every_combination_and_the_draw_is_reproducible() {
        let spec = SweepSpec {
            speeds: vec![0.05, 0.1],
            radii: vec![1.0, 2.0, 3.0],
            kp: vec![0.5, 1.0],
            ..SweepSpec::default()
        };
        let grid = spec.scenarios(&Params::default()).expect("valid");
        assert_eq!(grid.len(), 12);
        assert_eq!(
            (grid[0].speed_m_s, grid[0].radius_m, grid[0].params.gains.kp),
            (0.05, 1.0, 0.5)
        );
        assert_eq!(grid[1].params.gains.kp, 1.0);
        assert_eq!(grid[11].speed_m_s, 0.1);
        let random = SweepSpec {
            random: 20,
            ..spec.clone()
        };
        let a = random.scenarios(&Params::default()).expect("valid");
        assert_eq!(a, random.scenarios(&Params::default()).expect("valid"));
        assert_eq!(a.len(), 20);
        assert!(
            a.iter()
                .all(|s| (0.05..=0.1).contains(&s.speed_m_s) && (1.0..=3.0).contains(&s.radius_m))
        );
        let other = SweepSpec { seed: 2, ..random };
        assert_ne!(a, other.scenarios(&Params::default()).expect("valid"));
    }

    #[test]
    fn empty_or_huge_sweeps_are_refused() {
        let empty = SweepSpec {
            radii: vec![],
            ..SweepSpec::default()
        };
        assert!(matches!(
            empty.scenarios(&Params::default()),
            Err(SweepError::Empty("radii"))
        ));
        let huge = SweepSpec {
            kp: vec![1.0; 1000],
            ki: vec![1.0; 1000],
            ..SweepSpec::default()
        };
        assert!(matches!(
            huge.scenarios(&Params::default()),
            Err(SweepError::TooLarge(1_000_000))
        ));
        assert!(toml::from_str::<SweepSpec>("speedz = [0.1]").is_err());
    }
}
