//! The simulator's output files: `metrics.json` once the run is done, and `track.csv` and
//! `path.svg` recorded tick by tick as it goes (`run.mcap`: [`crate::sim_log`]).

use crate::figure::{Inset, PathFigure, Trace};
use crate::sim::{Run, Sample, Scenario};
use std::fmt::Write as _;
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

/// `track.csv`, written as the run goes: one row every `every` control ticks with time, every
/// module's pose, every joint's angle and target, the commands, and the rear's cross-track
/// error and lateral slip.
pub struct TrackCsv {
    out: csv::Writer<File>,
    every: usize,
    tick: usize,
    field: String,
}

/// Bytes the CSV writer gathers before it writes to the file.
const CSV_BUFFER_BYTES: usize = 1 << 20;

impl TrackCsv {
    /// Creates the file with its header for a chain of `modules`, keeping one tick in `every`.
    pub fn create(path: &Path, modules: usize, every: usize) -> io::Result<Self> {
        let file = File::create(path)?;
        let mut out = csv::WriterBuilder::new()
            .buffer_capacity(CSV_BUFFER_BYTES)
            .from_writer(file);
        let mut header = vec!["t_s".to_string()];
        for i in 0..modules {
            header.extend([
                format!("x{i}_m"),
                format!("y{i}_m"),
                format!("theta{i}_rad"),
            ]);
        }
        for j in 0..modules - 1 {
            header.extend([format!("joint{j}_rad"), format!("desired{j}_rad")]);
        }
        header.extend(
            [
                "request_v_m_s",
                "request_omega_rad_s",
                "cmd_v_m_s",
                "cmd_omega_rad_s",
            ]
            .map(String::from),
        );
        for i in 0..modules {
            header.extend([
                format!("wheel{i}_right_cmd_rad_s"),
                format!("wheel{i}_left_cmd_rad_s"),
            ]);
        }
        header.extend(["rear_xtrack_m", "rear_lateral_slip_m_s"].map(String::from));
        out.write_record(&header).map_err(io::Error::other)?;
        Ok(Self {
            out,
            every: every.max(1),
            tick: 0,
            field: String::with_capacity(32),
        })
    }

    /// Writes one field with `decimals` decimals, formatted without allocating.
    fn number(&mut self, value: f64, decimals: usize) -> io::Result<()> {
        self.field.clear();
        let _ = write!(self.field, "{value:.decimals$}");
        self.out
            .write_field(self.field.as_bytes())
            .map_err(io::Error::other)
    }

    /// Records a tick (every `every`-th one becomes a row, the first included).
    pub fn record(&mut self, x: &Sample) -> io::Result<()> {
        let keep = self.tick.is_multiple_of(self.every);
        self.tick += 1;
        if !keep {
            return Ok(());
        }
        self.number(x.t_s, 4)?;
        for &(px, py, th) in x.poses() {
            for v in [px, py, th] {
                self.number(v, 6)?;
            }
        }
        for (&a, &d) in x.joints_rad().iter().zip(x.desired_rad()) {
            self.number(a, 6)?;
            self.number(d, 6)?;
        }
        for v in [
            x.request.v_m_s,
            x.request.omega_rad_s,
            x.cmd.v_m_s,
            x.cmd.omega_rad_s,
        ] {
            self.number(v, 6)?;
        }
        for wc in x.wheel_cmd() {
            self.number(wc.right, 5)?;
            self.number(wc.left, 5)?;
        }
        self.number(x.rear_xtrack_m, 6)?;
        self.number(x.rear_lateral_slip_m_s(), 6)?;
        self.out
            .write_record(None::<&[u8]>)
            .map_err(io::Error::other)
    }

    /// Flushes the last rows.
    pub fn finish(mut self) -> io::Result<()> {
        self.out.flush()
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
