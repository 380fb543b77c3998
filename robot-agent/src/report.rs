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

/// Writes `path.svg`: the front centre's path in blue, the last module's in red (middle modules
/// in grey), as in the paper's figures, with a 0.5 m scale bar.
pub fn write_svg(run: &Run, path: &Path) -> io::Result<()> {
    use svg::Document;
    use svg::node::element::{Line, Polyline, Text};
    let modules = run.scenario.params.modules;
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for s in &run.samples {
        for &(x, y, _) in &s.poses {
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
        }
    }
    if run.samples.is_empty() {
        (x0, y0, x1, y1) = (0.0, 0.0, 1.0, 1.0);
    }
    let margin = 0.1;
    let (x0, y0, x1, y1) = (x0 - margin, y0 - margin, x1 + margin, y1 + margin);
    // World y points up, SVG y down: map (x, y) to (x, y1 + y0 - y).
    let flip = |y: f64| y1 + y0 - y;
    let mut doc = Document::new()
        .set("viewBox", (x0, y0, x1 - x0, y1 - y0))
        .set("width", 800)
        .set("height", (800.0 * (y1 - y0) / (x1 - x0)).round());
    for m in (0..modules).rev() {
        let colour = match m {
            0 => "blue",
            m if m + 1 == modules => "red",
            _ => "grey",
        };
        let points: String = run
            .samples
            .iter()
            .step_by(5)
            .map(|s| format!("{:.4},{:.4} ", s.poses[m].0, flip(s.poses[m].1)))
            .collect();
        let dash = if m == 0 { "none" } else { "0.02,0.01" };
        doc = doc.add(
            Polyline::new()
                .set("points", points)
                .set("fill", "none")
                .set("stroke", colour)
                .set("stroke-width", 0.006)
                .set("stroke-dasharray", dash),
        );
    }
    let bar_y = y1 - 0.04;
    doc = doc
        .add(
            Line::new()
                .set("x1", x0 + 0.05)
                .set("y1", bar_y)
                .set("x2", x0 + 0.55)
                .set("y2", bar_y)
                .set("stroke", "black")
                .set("stroke-width", 0.006),
        )
        .add(
            Text::new("0.5 m")
                .set("x", x0 + 0.6)
                .set("y", bar_y + 0.01)
                .set("font-size", 0.04),
        )
        .add(
            Text::new("front (blue), rear (red)")
                .set("x", x0 + 0.05)
                .set("y", y0 + 0.06)
                .set("font-size", 0.04),
        );
    svg::save(path, &doc)
}
