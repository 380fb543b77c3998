//! `robot-agent sim` as a newcomer runs it: a real process writing real files, read back by
//! independent readers (the official Python MCAP reader, a CSV parse, an XML look at the SVG).

use anyhow::{Context, Result, ensure};
use msmr_tests::{binary, workspace_root};
use serde_json::Value;
use std::process::Command;

fn sim(args: &[&str]) -> Result<std::process::Output> {
    Ok(Command::new(binary("robot-agent")?)
        .arg("sim")
        .args(args)
        .output()?)
}

#[test]
fn sim_writes_every_output_file() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let out = dir.path().to_str().context("utf-8 temp path")?;
    let run = sim(&[
        "--plant",
        "kinematic",
        "--law",
        "path",
        "--speed",
        "0.2",
        "--out",
        out,
    ])?;
    ensure!(
        run.status.success(),
        "sim failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );

    // metrics.json has every key of the contract.
    let metrics: Value = serde_json::from_slice(&std::fs::read(dir.path().join("metrics.json"))?)?;
    for key in [
        "front_radius_m",
        "rear_radius_m",
        "rear_xtrack_max_m",
        "rear_xtrack_final_m",
        "settle_time_s",
        "joint_max_rad",
        "joint_final_rad",
        "sim_seconds",
        "wall_seconds",
    ] {
        ensure!(
            metrics.get(key).is_some(),
            "metrics.json lacks {key}: {metrics}"
        );
    }
    let front = metrics["front_radius_m"].as_f64().context("front radius")?;
    ensure!((front - 1.0).abs() < 0.01, "front radius {front}");
    // Default duration: turn entry (1 m at 0.2 m/s = 5 s) plus 1.5 laps (1.5 * 2 pi / 0.2 s).
    let sim_s = metrics["sim_seconds"].as_f64().context("sim seconds")?;
    ensure!(
        (sim_s - (5.0 + 1.5 * std::f64::consts::TAU / 0.2)).abs() < 0.02,
        "{sim_s}"
    );

    // track.csv: a header with time, both modules' poses, the joint and the commands.
    let track = std::fs::read_to_string(dir.path().join("track.csv"))?;
    let mut lines = track.lines();
    let header: Vec<&str> = lines.next().context("header")?.split(',').collect();
    for col in [
        "t_s",
        "x0_m",
        "y0_m",
        "theta0_rad",
        "x1_m",
        "y1_m",
        "theta1_rad",
        "joint0_rad",
        "cmd_v_m_s",
        "cmd_omega_rad_s",
    ] {
        ensure!(header.contains(&col), "track.csv lacks {col}");
    }
    let rows = lines
        .filter(|l| l.split(',').count() == header.len())
        .count();
    ensure!(
        (rows as f64 - sim_s * 100.0).abs() <= 1.0,
        "{rows} rows for {sim_s} s at 100 Hz"
    );

    // path.svg: front blue, rear red.
    let svg = std::fs::read_to_string(dir.path().join("path.svg"))?;
    ensure!(
        svg.starts_with("<svg")
            && svg.contains("stroke=\"blue\"")
            && svg.contains("stroke=\"red\"")
    );

    // run.mcap passes an independent structure check, and reads in the official Python reader.
    msmr_tests::mcap_doctor(&dir.path().join("run.mcap"))?;
    let summary = Command::new("python3")
        .arg(workspace_root().join("tests/python/mcap_summary.py"))
        .arg(dir.path().join("run.mcap"))
        .output()?;
    ensure!(
        summary.status.success(),
        "python mcap reader: {}",
        String::from_utf8_lossy(&summary.stderr)
    );
    let s: Value = serde_json::from_slice(&summary.stdout)?;
    for (topic, schema) in [
        ("/robot/sim/state", "msmr.RobotState"),
        ("/robot/sim/cmd", "msmr.DriveCommand"),
        ("/robot/sim/event", "msmr.Event"),
        // As in a session log, for Foxglove.
        ("/robot/sim/tf", "foxglove.FrameTransforms"),
        ("/robot/sim/scene", "foxglove.SceneUpdate"),
        ("/robot/sim/log", "foxglove.Log"),
    ] {
        let ch = &s["channels"][topic];
        ensure!(
            ch["message_encoding"] == "json" && ch["schema_encoding"] == "jsonschema",
            "{topic}: {ch}"
        );
        ensure!(ch["schema_name"] == schema, "{topic}: {ch}");
    }
    ensure!(
        s["chunked"] == true && s["log_times_ordered"] == true,
        "{s}"
    );
    // States at 50 Hz over the whole run, two commands (straight, then the turn).
    let states = s["counts"]["/robot/sim/state"]
        .as_f64()
        .context("state count")?;
    ensure!((states - sim_s * 50.0).abs() <= 1.0, "{states} states");
    ensure!(s["counts"]["/robot/sim/cmd"] == 2, "{s}");
    // The last state decodes into the contract's type and is on the circle.
    let last: proto::RobotState = serde_json::from_value(s["last_state"].clone())?;
    ensure!(last.modules.len() == 2 && last.joints.len() == 1);
    ensure!(
        last.seq as f64 == states,
        "states count from 1: the last of {states} is {}",
        last.seq
    );
    // The turn starts after 1 m along +x, so the circle's centre is (1, 1); the shaped turn-rate
    // ramp (0.2 s at 1 rad/s^2) shifts it by a few millimetres.
    let r = ((last.modules[0].x - 1.0).powi(2) + (last.modules[0].y - 1.0).powi(2)).sqrt();
    ensure!(
        (r - 1.0).abs() < 0.02,
        "front is {r} m from the circle's centre"
    );
    Ok(())
}

#[test]
fn bad_flags_get_a_clear_error_and_write_nothing() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("out");
    let out_s = out.to_str().context("utf-8")?;
    for (args, expect) in [
        (vec!["--speed", "-0.1"], "--speed must be a positive"),
        (vec!["--radius", "0.2"], "inside the turn limit"),
        (vec!["--plant", "rigid"], "unknown plant"),
        (vec!["--gains", "1,2"], "KP,KI,KD"),
        (vec!["--law", "magic"], "unknown law"),
        (vec!["--speed", "0.5"], "top speed"),
    ] {
        let mut all = args.clone();
        all.extend(["--out", out_s]);
        let run = sim(&all)?;
        let stderr = String::from_utf8_lossy(&run.stderr);
        ensure!(!run.status.success(), "{args:?} was accepted");
        ensure!(stderr.contains(expect), "{args:?}: {stderr}");
        ensure!(!out.join("metrics.json").exists(), "{args:?} wrote output");
    }
    Ok(())
}

/// A metric as written: `sweep.csv`'s cell and `metrics.json`'s value, both `None` for null.
fn number(cell: &str) -> Option<f64> {
    cell.parse().ok()
}

#[test]
fn a_sweep_row_is_what_sim_gives_for_the_same_scenario() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let out = dir.path().join("sweep");
    let sweep = Command::new(binary("robot-agent")?)
        .args([
            "sweep",
            "--plants",
            "kinematic",
            "--speeds",
            "0.08,0.15",
            "--radii",
            "1.0,1.5",
            "--kp",
            "0.6,1",
            "--duration",
            "25",
            "--threads",
            "2",
            "--heatmap-x",
            "kp",
            "--out",
        ])
        .arg(&out)
        .output()?;
    ensure!(
        sweep.status.success(),
        "sweep failed: {}",
        String::from_utf8_lossy(&sweep.stderr)
    );
    let mut csv = csv::Reader::from_path(out.join("sweep.csv"))?;
    let header: Vec<String> = csv.headers()?.iter().map(String::from).collect();
    let rows: Vec<csv::StringRecord> = csv.records().collect::<Result<_, _>>()?;
    ensure!(rows.len() == 8, "{} rows for a 2 x 2 x 2 grid", rows.len());
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .context(name.to_string())
    };
    let heatmap = std::fs::read_to_string(out.join("heatmap.svg"))?;
    ensure!(heatmap.starts_with("<svg") && heatmap.contains(">\nkp\n</text>"));
    // Every row, run alone through `sim`: every metric the same, bit for bit.
    for row in &rows {
        let get = |name: &str| -> Result<String> { Ok(row[col(name)?].to_string()) };
        let one = dir.path().join(format!("run-{}", get("run")?));
        let sim = Command::new(binary("robot-agent")?)
            .args([
                "sim",
                "--plant",
                "kinematic",
                "--duration",
                "25",
                "--outputs",
                "metrics",
            ])
            .args(["--speed", &get("speed_m_s")?, "--radius", &get("radius_m")?])
            .args([
                "--gains",
                &format!("{},{},{}", get("kp")?, get("ki")?, get("kd")?),
            ])
            .arg("--out")
            .arg(&one)
            .output()?;
        ensure!(
            sim.status.success(),
            "sim failed: {}",
            String::from_utf8_lossy(&sim.stderr)
        );
        let metrics: Value = serde_json::from_slice(&std::fs::read(one.join("metrics.json"))?)?;
        ensure!(get("error")?.is_empty(), "{row:?}");
        let mut compared = 0;
        for (name, value) in metrics.as_object().context("metrics")? {
            if name == "scenario" || name == "wall_seconds" {
                continue;
            }
            let cell = get(name)?;
            ensure!(
                number(&cell) == value.as_f64(),
                "{name}: sweep {cell}, sim {value} ({row:?})"
            );
            compared += 1;
        }
        ensure!(compared >= 15, "only {compared} metrics compared");
    }
    Ok(())
}
