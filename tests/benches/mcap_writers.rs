//! The session writer against the official Python `mcap` writer, in the same run, on the same
//! messages: `MSMR_MCAP_MESSAGES` (default 100,000) 2-module `RobotState`s, JSON, one topic,
//! zstd chunks of 256 KiB, into a file on the temporary disk. The Rust side is what the
//! server's recorder does per state once decoded (`SessionWriter::write_state_json`, verbatim;
//! Foxglove off, as the Python side writes no Foxglove messages); the Python side is
//! `scripts/mcap_python_writer.py` (its own clock, around its write loop only, after reading
//! the messages). The two take turns for `MSMR_MCAP_ROUNDS` rounds (default 5), so that both
//! meet the machine in the same state; the figures are the medians, with their ranges. The last
//! round's files are read back by the Python reader, which must find every message. Goal: the
//! Rust writer at least 5x faster.
//!
//! Run: `cargo bench -p msmr-tests --bench mcap_writers` (needs `pip install -r
//! tests/requirements.txt`).

use anyhow::{Context, Result, ensure};
use msmr_tests::bench::{env_count, median_range};
use msmr_tests::fuzz::golden;
use msmr_tests::workspace_root;
use proto::log::SessionWriter;
use proto::{Message, RobotId, RobotState};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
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
fn python_count(file: &Path) -> Result<u64> {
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

/// The session writer writing `messages` into `file`, as the recorder does per state; its time.
fn rust_write(messages: &[(RobotState, Vec<u8>)], file: &Path) -> Result<f64> {
    let started = Instant::now();
    let out = std::io::BufWriter::new(std::fs::File::create(file)?);
    let mut writer = SessionWriter::new(out, &RobotId::new("bench-1")?, &BTreeMap::new())?;
    for (state, json) in messages {
        writer.write_state_json(state, json, state.stamp_ns, state.stamp_ns)?;
    }
    writer.finish()?.flush()?;
    Ok(started.elapsed().as_secs_f64())
}

/// The Python writer writing the messages of `input` into `file`; the time it measured around
/// its write loop.
fn python_write(input: &Path, schema: &Path, file: &Path) -> Result<f64> {
    let out = Command::new("python3")
        .arg(workspace_root().join("scripts/mcap_python_writer.py"))
        .args([input, file, schema])
        .output()
        .context("python3")?;
    ensure!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let said = String::from_utf8(out.stdout)?;
    Ok(said
        .split_whitespace()
        .find_map(|w| w.strip_prefix("python_mcap_seconds="))
        .context("the script's time")?
        .parse()?)
}

fn main() -> Result<()> {
    if !std::env::args().any(|a| a == "--bench") {
        return Ok(()); // `cargo test --benches` only checks that it builds
    }
    let n = env_count("MSMR_MCAP_MESSAGES", 100_000);
    let rounds = env_count("MSMR_MCAP_ROUNDS", 5).max(1) as usize;
    let dir = tempfile::tempdir()?;
    let messages = states(n)?;

    // Python reads the same messages from a file before its clock starts.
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

    // The two writers take turns, so that both see the machine in the same state.
    let rust_file = dir.path().join("rust.mcap");
    let python_file = dir.path().join("python.mcap");
    let (mut rust_s, mut python_s, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for round in 1..=rounds {
        let rust = rust_write(&messages, &rust_file)?;
        let python = python_write(&input, &schema, &python_file)?;
        println!(
            "round {round} of {rounds}: session writer {:.2} us/state, Python {:.2} us/state: \
             {:.1}x",
            rust * 1e6 / n as f64,
            python * 1e6 / n as f64,
            python / rust
        );
        rust_s.push(rust);
        python_s.push(python);
        ratios.push(python / rust);
    }

    for file in [&rust_file, &python_file] {
        let count = python_count(file)?;
        ensure!(count == n, "{}: {count} of {n} messages", file.display());
    }
    let size = |f: &Path| std::fs::metadata(f).map(|m| m.len()).unwrap_or(0);
    let us = |s: f64| s * 1e6 / n as f64;
    let (rust, rust_lo, rust_hi) = median_range(&mut rust_s);
    let (python, python_lo, python_hi) = median_range(&mut python_s);
    let (ratio, ratio_lo, ratio_hi) = median_range(&mut ratios);
    println!(
        "{n} states ({} B of JSON each), median of {rounds} rounds: session writer {:.2} us/state \
         ({:.2}-{:.2}; {} B), Python mcap {:.2} us/state ({:.2}-{:.2}; {} B): {ratio:.1}x \
         ({ratio_lo:.1}-{ratio_hi:.1}x)",
        messages[0].1.len(),
        us(rust),
        us(rust_lo),
        us(rust_hi),
        size(&rust_file),
        us(python),
        us(python_lo),
        us(python_hi),
        size(&python_file),
    );
    Ok(())
}
