//! `msmr-server log ...` on a session file the simulator wrote: real processes, real files.

use anyhow::{Context, Result, ensure};
use msmr_tests::binary;
use std::process::Command;

/// A 10 s kinematic run at 8 cm/s (0.8 m straight, no turn yet), logged to `run.mcap`.
fn simulated_log(dir: &std::path::Path) -> Result<std::path::PathBuf> {
    let status = Command::new(binary("robot-agent")?)
        .args(["sim", "--plant", "kinematic", "--duration", "10", "--out"])
        .arg(dir)
        .status()?;
    ensure!(status.success(), "sim failed: {status}");
    Ok(dir.join("run.mcap"))
}

fn log(args: &[&str], file: &std::path::Path) -> Result<std::process::Output> {
    Ok(Command::new(binary("msmr-server")?)
        .arg("log")
        .args(args)
        .arg(file)
        .output()?)
}

#[test]
fn summary_export_and_report_of_a_session_file() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let file = simulated_log(dir.path())?;

    let out = log(&["summary"], &file)?;
    ensure!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    ensure!(
        summary["robot"] == "sim" && summary["finished"] == true,
        "{summary}"
    );
    let states = summary["states"].as_u64().context("states")?;
    ensure!((495..=505).contains(&states), "50 Hz for 10 s: {summary}");
    let distance = summary["front_distance_m"].as_f64().context("distance")?;
    ensure!((distance - 0.8).abs() < 0.01, "8 cm/s for 10 s: {summary}");

    let out = log(&["export", "--format", "csv"], &file)?;
    ensure!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = String::from_utf8(out.stdout)?;
    ensure!(
        csv.lines().count() as u64 == states + 1,
        "a header and a row per state"
    );

    let report = dir.path().join("report");
    let out = Command::new(binary("msmr-server")?)
        .args(["log", "report"])
        .arg(&file)
        .arg("--out")
        .arg(&report)
        .output()?;
    ensure!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for name in ["summary.json", "track.csv", "path.svg"] {
        let len = std::fs::metadata(report.join(name))
            .with_context(|| format!("{name} written"))?
            .len();
        ensure!(len > 0, "{name} is empty");
    }

    // Not an MCAP file, and no file: a clear message and a failing exit status.
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file")?;
    for bad in [junk, dir.path().join("missing.mcap")] {
        let out = log(&["info"], &bad)?;
        ensure!(!out.status.success(), "{} accepted", bad.display());
        let message = String::from_utf8_lossy(&out.stderr);
        ensure!(
            message.contains(&*bad.to_string_lossy()),
            "names the file: {message}"
        );
    }
    Ok(())
}
