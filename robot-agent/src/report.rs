//! The simulator's output files: `metrics.json` once the run is done, and `track.csv` and
//! `path.svg` recorded tick by tick as it goes (`run.mcap`: [`crate::sim_log`]).

use crate::figure::{Inset, PathFigure, Trace};
use crate::sim::{Run, Sample, Scenario};
use std::fs::{self, File};
use std::io;
use std::path::Path;

/// Writes `metrics.json`: the metrics at the top level, the scenario under `"scenario"`.
pub fn write_metrics(run: &Run, path: &Path) -> io::Result<()> {
    let s = &run.scenario;
    let mut value = serde_json::to_value(&run.metrics).map_err(io::Error::other)?;
    if let Some(obj) = value.as_object_mut() {
        obj.insert(
            "scenario".into(),
            serde_json::json!({
                "speed_m_s": s.speed_m_s,
                "radius_m": s.radius_m,
                "straight_m": s.straight_m,
                "duration_s": s.duration_s(),
                "turn_entry_s": s.turn_entry_s(),
                "plant": s.plant,
                "law": s.strategy.law,
                "desired": s.strategy.desired,
                "anti_windup": s.strategy.follower().anti_windup,
                "shaping": s.strategy.shaping,
                "modules": s.params.modules,
                "control_hz": s.params.control_hz,
                "gains": {"kp": s.params.gains.kp, "ki": s.params.gains.ki, "kd": s.params.gains.kd},
            }),
        );
    }
    let text = serde_json::to_string_pretty(&value).map_err(io::Error::other)?;
    fs::write(path, text + "\n")
}

/// `track.csv` ([`proto::track`], the layout `msmr-server log report` writes too), written
/// as the run goes: one row every `every` control ticks, each the state the run's `run.mcap`
/// would hold for that tick, with the simulator's own columns after the standard ones: the
/// scenario's request (`request_v_m_s`, `request_omega_rad_s`), the rear's cross-track error
/// (`rear_xtrack_m`) and lateral slip speed (`rear_lateral_slip_m_s`).
pub struct TrackCsv {
    out: proto::track::TrackCsv<File>,
    robot: proto::RobotId,
    start_ns: u64,
    every: usize,
    tick: usize,
}

/// The simulator's columns after the standard ones.
const SIM_COLUMNS: [&str; 4] = [
    "request_v_m_s",
    "request_omega_rad_s",
    "rear_xtrack_m",
    "rear_lateral_slip_m_s",
];

impl TrackCsv {
    /// Creates the file, keeping one tick in `every`; times count from simulated time 0.
    pub fn create(path: &Path, every: usize) -> io::Result<Self> {
        let robot = proto::RobotId::new(crate::sim_log::SIM_ROBOT_ID).map_err(io::Error::other)?;
        // Stamps are simulated nanoseconds; any origin works, since times count from it.
        let start_ns = 0;
        Ok(Self {
            out: proto::track::TrackCsv::new(File::create(path)?, Some(start_ns), &SIM_COLUMNS),
            robot,
            start_ns,
            every: every.max(1),
            tick: 0,
        })
    }

    /// Records a tick (every `every`-th one becomes a row, the first included).
    pub fn record(&mut self, x: &Sample) -> io::Result<()> {
        let keep = self.tick.is_multiple_of(self.every);
        let seq = self.tick as u64;
        self.tick += 1;
        if !keep {
            return Ok(());
        }
        let stamp = self.start_ns + (x.t_s * 1e9).round() as u64;
        let state = crate::sim_log::robot_state(&self.robot, seq, stamp, x, None);
        let extra = [
            Some(x.request.v_m_s),
            Some(x.request.omega_rad_s),
            Some(x.rear_xtrack_m),
            Some(x.rear_lateral_slip_m_s()),
        ];
        self.out.row(&state, &extra).map(|_| ())
    }

    /// Flushes the last rows.
    pub fn finish(self) -> io::Result<()> {
        self.out.finish().map(|_| ())
    }
}

/// Spacing below which a module's path point is not kept for the figure, m: a fifth of a
/// millimetre, finer than a pixel of the magnified inset.
const FIGURE_SPACING_M: f64 = 0.0002;

/// `path.svg` ([`crate::figure`]), gathered as the run goes: the front centre's path in blue
/// under the others, middle modules in grey, the last module's in red on top (dashed), as in
/// the paper's figures, on axes in metres, with an inset of the turn entry where the
/// transient is.
pub struct PathSvg {
    scenario: Scenario,
    paths: Vec<Vec<(f64, f64)>>,
    entry: Option<(f64, f64)>,
}

impl PathSvg {
    /// An empty figure of `scenario`.
    pub fn new(scenario: &Scenario) -> Self {
        Self {
            scenario: scenario.clone(),
            paths: vec![Vec::new(); scenario.params.modules],
            entry: None,
        }
    }

    /// Adds a tick's module positions (those that moved far enough).
    pub fn record(&mut self, x: &Sample) {
        for (path, &(px, py, _)) in self.paths.iter_mut().zip(x.poses()) {
            proto::path::push_if_moved(path, (px, py), |&p| p, FIGURE_SPACING_M);
        }
        // Where the front was as the turn began: the rear's transient follows just after it.
        if self.entry.is_none() && x.t_s >= self.scenario.turn_entry_s() {
            self.entry = Some((x.poses[0].0, x.poses[0].1));
        }
    }

    /// Draws the figure into `path`.
    pub fn save(self, path: &Path) -> io::Result<()> {
        let s = &self.scenario;
        let modules = self.paths.len();
        let mut paths = self.paths.into_iter();
        let mut traces = vec![Trace {
            label: "front".into(),
            colour: "blue",
            points: paths.next().unwrap_or_default(),
            dashed: false,
        }];
        for (m, points) in paths.enumerate() {
            let rear = m + 2 == modules;
            traces.push(Trace {
                label: if rear {
                    "rear".into()
                } else {
                    format!("module {}", m + 2)
                },
                colour: if rear { "red" } else { "grey" },
                points,
                dashed: true,
            });
        }
        let inset = self.entry.map(|centre| Inset {
            centre,
            half_side_m: 0.06,
            caption: "turn entry".into(),
        });
        let figure = PathFigure {
            title: format!(
                "{} plant, {} law{}, gains {}/{}/{}, {:.2} m/s on a {:.1} m circle",
                format!("{:?}", s.plant).to_lowercase(),
                format!("{:?}", s.strategy.law).to_lowercase(),
                match s.strategy.anti_windup {
                    // Said only when it is not the law's own.
                    Some(a) if a != s.strategy.law.default_anti_windup() => {
                        format!(" + {a:?} anti-windup").to_lowercase()
                    }
                    _ => String::new(),
                },
                s.params.gains.kp,
                s.params.gains.ki,
                s.params.gains.kd,
                s.speed_m_s,
                s.radius_m
            ),
            traces,
            inset,
        };
        svg::save(path, &figure.to_svg())
    }
}
