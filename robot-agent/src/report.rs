//! The simulator's output files: `metrics.json`, `track.csv`, `path.svg` (and `run.mcap`, see
//! [`crate::sim_log`]).

use crate::sim::Run;
use std::fs;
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

/// Writes `track.csv`: one row per control tick with time, every module's pose, every joint's
/// angle and target, the commands, and the rear's cross-track error.
pub fn write_track(run: &Run, path: &Path) -> io::Result<()> {
    let modules = run.scenario.params.modules;
    let mut w = csv::Writer::from_path(path).map_err(io::Error::other)?;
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
    w.write_record(&header).map_err(io::Error::other)?;
    let mut row: Vec<String> = Vec::with_capacity(header.len());
    for x in &run.samples {
        row.clear();
        row.push(format!("{:.4}", x.t_s));
        for &(px, py, th) in &x.poses {
            row.extend([format!("{px:.6}"), format!("{py:.6}"), format!("{th:.6}")]);
        }
        for (a, d) in x.joints_rad.iter().zip(&x.desired_rad) {
            row.extend([format!("{a:.6}"), format!("{d:.6}")]);
        }
        for v in [
            x.request.v_m_s,
            x.request.omega_rad_s,
            x.cmd.v_m_s,
            x.cmd.omega_rad_s,
        ] {
            row.push(format!("{v:.6}"));
        }
        for wc in &x.wheel_cmd {
            row.extend([format!("{:.5}", wc.right), format!("{:.5}", wc.left)]);
        }
        row.push(format!("{:.6}", x.rear_xtrack_m));
        row.push(format!(
            "{:.6}",
            x.lateral_slip_m_s.last().copied().unwrap_or(0.0)
        ));
        w.write_record(&row).map_err(io::Error::other)?;
    }
    w.flush()
}

/// Writes `path.svg` ([`crate::figure`]): the front centre's path in blue under the others,
/// middle modules in grey, the last module's in red on top (dashed), as in the paper's
/// figures, on axes in metres, with an inset of the turn entry where the transient is.
pub fn write_svg(run: &Run, path: &Path) -> io::Result<()> {
    use crate::figure::{Inset, PathFigure, Trace};
    let modules = run.scenario.params.modules;
    let path_of = |m: usize| -> Vec<(f64, f64)> {
        run.samples
            .iter()
            .filter_map(|s| s.poses.get(m).map(|p| (p.0, p.1)))
            .collect()
    };
    let mut traces = vec![Trace {
        label: "front".into(),
        colour: "blue",
        points: path_of(0),
        dashed: false,
    }];
    for m in 1..modules.saturating_sub(1) {
        traces.push(Trace {
            label: format!("module {}", m + 1),
            colour: "grey",
            points: path_of(m),
            dashed: true,
        });
    }
    if modules > 1 {
        traces.push(Trace {
            label: "rear".into(),
            colour: "red",
            points: path_of(modules - 1),
            dashed: true,
        });
    }
    // Where the front was as the turn began: the rear's transient follows just after it.
    let entry_s = run.scenario.turn_entry_s();
    let inset = run
        .samples
        .iter()
        .find(|s| s.t_s >= entry_s)
        .and_then(|s| s.poses.first())
        .map(|p| Inset {
            centre: (p.0, p.1),
            half_side_m: 0.06,
            caption: "turn entry".into(),
        });
    let s = &run.scenario;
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
