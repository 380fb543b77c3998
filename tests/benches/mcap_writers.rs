//! The session writer against the official Python `mcap` writer, in the same run, on the same
//! messages: `MSMR_MCAP_MESSAGES` (default 100,000) 2-module `RobotState`s, JSON, one topic,
//! zstd chunks of 256 KiB, into a file on the temporary disk. The Rust side is what the
//! server's recorder does per state once decoded (`SessionWriter::write_state_json`, verbatim;
//! Foxglove off, as the Python side writes no Foxglove messages); the Python side is
//! `scripts/mcap_python_writer.py` (its own clock, around its write loop only, after reading
//! the messages). Both files are read back by the Python reader, which must find every message.
//! Goal: the Rust writer at least 5x faster.
//!
//! Run: `cargo bench -p msmr-tests --bench mcap_writers` (needs `pip install -r
//! tests/requirements.txt`).

use anyhow::{Context, Result, ensure};
use msmr_tests::fuzz::golden;
use msmr_tests::workspace_root;
use proto::log::SessionWriter;
use proto::{Message, RobotId, RobotState};
use std::collections::BTreeMap;
use std::io::Write;
use std::process::Command;
use std::time::Instant;

/// `n` states of the contract's example, moving: their own `seq`, stamps 20 ms apart, a front
/// module on a 1 m circle.
fn states(n: u64) -> Result<Vec<(RobotState, Vec<u8>)>> {
    let mut state = RobotState::from_json(golden("robot-state").as_bytes())?;
    state.robot = RobotId::new("bench-1")?;
    (0..n)
        .map(|i| {
            state.seq = i + 1;
            state.stamp_ns = 1_765_700_000_000_000_000 + i * 20_000_000;
            let angle = 0.0016 * i as f64;
            state.modules[0].x = angle.sin();
            state.modules[0].y = 1.0 - angle.cos();
            state.modules[0].theta = angle;
            let json = state.to_json()?;
            Ok((state.clone(), json))
        })
        .collect()
}

/// Messages on the state topic, as the Python reader counts them.
fn python_count(file: &std::path::Path) -> Result<u64> {
    let script = "import sys\nfrom mcap.reader import make_reader\n\
                  r = make_reader(open(sys.argv[1], 'rb'))\n\
                  print(sum(1 for _ in r.iter_messages(topics=['/robot/bench-1/state'])))";
    let out = Command::new("python3")
        .args(["-c", script])
        .arg(file)
        .output()?;
    ensure!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(String::from_utf8(out.stdout)?.trim().parse()?)
}

fn main() -> Result<()> {
    if !std::env::args().any(|a| a == "--bench") {
        return Ok(()); // `cargo test --benches` only checks that it builds
    }
    let n: u64 = std::env::var("MSMR_MCAP_MESSAGES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    let dir = tempfile::tempdir()?;
    let messages = states(n)?;

    // Rust: the session writer into a buffered file.
    let rust_file = dir.path().join("rust.mcap");
    let started = Instant::now();
    let out = std::io::BufWriter::new(std::fs::File::create(&rust_file)?);
    let mut writer = SessionWriter::new(out, &RobotId::new("bench-1")?, &BTreeMap::new())?;
    for (state, json) in &messages {
        writer.write_state_json(state, json, state.stamp_ns, state.stamp_ns)?;
    }
    writer.finish()?.flush()?;
    let rust_s = started.elapsed().as_secs_f64();

    // Python: the same messages, from a file it reads before its clock starts.
    let input = dir.path().join("messages.jsonl");
    let mut lines = std::io::BufWriter::new(std::fs::File::create(&input)?);
    for (_, json) in &messages {
        lines.write_all(json)?;
        lines.write_all(b"\n")?;
    }
    lines.flush()?;
    let schema = dir.path().join("schema.json");
    std::fs::write(
        &schema,
        serde_json::to_vec(&proto::schema::json_schema::<RobotState>())?,
    )?;
    let python_file = dir.path().join("python.mcap");
    let out = Command::new("python3")
        .arg(workspace_root().join("scripts/mcap_python_writer.py"))
        .args([&input, &python_file, &schema])
        .output()
        .context("python3")?;
    ensure!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let said = String::from_utf8(out.stdout)?;
    let python_s: f64 = said
        .split_whitespace()
        .find_map(|w| w.strip_prefix("python_mcap_seconds="))
        .context("the script's time")?
        .parse()?;

    for file in [&rust_file, &python_file] {
        let count = python_count(file)?;
        ensure!(count == n, "{}: {count} of {n} messages", file.display());
    }
    let size = |f: &std::path::Path| std::fs::metadata(f).map(|m| m.len()).unwrap_or(0);
    println!(
        "{n} states ({} B of JSON each): session writer {:.3} s ({:.2} us/state, {} B), Python \
         mcap {:.3} s ({:.2} us/state, {} B): {:.1}x",
        messages[0].1.len(),
        rust_s,
        rust_s * 1e6 / n as f64,
        size(&rust_file),
        python_s,
        python_s * 1e6 / n as f64,
        size(&python_file),
        python_s / rust_s
    );
    Ok(())
}
