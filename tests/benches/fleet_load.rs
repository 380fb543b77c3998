//! A fleet's load on one server: `MSMR_LOAD_ROBOTS` robots (default 100) on the wire at 50 Hz
//! (a child process of fake robots, see `support/fleet.rs`), `MSMR_LOAD_VIEWERS` telemetry
//! viewers (default 20, one per robot from `fleet-1`), recording on, for `MSMR_LOAD_SECONDS`
//! (default 60; the full run is 600). Reports the server's CPU and memory (and memory
//! per robot online, against the same server before the fleet came), the viewers' frame rate,
//! and every loss: states the fan-out dropped for slow viewers, states the recorder dropped.
//! Goals: no message dropped; server memory under 100 MB with 100 robots.
//!
//! Run: `cargo build --release --bins && cargo bench -p msmr-tests --bench fleet_load`.

#[path = "support/fleet.rs"]
mod fleet;

use anyhow::{Context, Result, ensure};
use futures_util::StreamExt;
use msmr_tests::ChildGuard;
use msmr_tests::bench::{ProcUsage, ServerProc, VIEWER, env_count, load_average};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

const FLEET_FLAG: &str = "--fleet";

fn mib(kib: u64) -> f64 {
    kib as f64 / 1024.0
}

async fn recorder_dropped(server: &ServerProc) -> Result<(u64, u64)> {
    let (status, stats) = server.get("/api/stats", VIEWER).await?;
    ensure!(status == 200, "GET /api/stats: {status}");
    let r = &stats["recorder"];
    Ok((
        r["dropped"].as_u64().unwrap_or_default(),
        r["recording"].as_u64().unwrap_or_default(),
    ))
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == FLEET_FLAG) {
        let endpoint = args.get(i + 1).context("fleet endpoint")?;
        let n = args.get(i + 2).context("fleet size")?.parse()?;
        return fleet::run(endpoint, n).await;
    }
    if !args.iter().any(|a| a == "--bench") {
        return Ok(()); // `cargo test --benches` only checks that it builds
    }
    let robots = env_count("MSMR_LOAD_ROBOTS", 100) as usize;
    let viewers = (env_count("MSMR_LOAD_VIEWERS", 20) as usize).min(robots);
    let seconds = env_count("MSMR_LOAD_SECONDS", 60);

    let server = ServerProc::spawn(0).await?;
    // The server alone, settled.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let alone = ProcUsage::sample(server.pid())?;

    let _fleet = ChildGuard(
        Command::new(std::env::current_exe()?)
            .args([FLEET_FLAG, &server.zenoh, &robots.to_string()])
            .stdin(Stdio::null())
            .spawn()
            .context("the fake fleet")?,
    );
    let ids: Vec<String> = (1..=robots).map(|i| format!("fleet-{i}")).collect();
    server.wait_online(&ids).await?;

    let frames: Arc<Vec<AtomicU64>> = Arc::new((0..viewers).map(|_| AtomicU64::new(0)).collect());
    let mut sockets = tokio::task::JoinSet::new();
    for (k, id) in ids.iter().take(viewers).enumerate() {
        let url = server.ws_url(&format!("/api/robots/{id}/telemetry"), VIEWER);
        let (mut socket, _) = tokio_tungstenite::connect_async(url.as_str())
            .await
            .with_context(|| format!("viewer of {id}"))?;
        let frames = frames.clone();
        sockets.spawn(async move {
            while let Some(Ok(frame)) = socket.next().await {
                if frame.is_text() {
                    frames[k].fetch_add(1, Ordering::Relaxed);
                }
            }
        });
    }

    // Warm-up, then the measured window.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let (start, t0) = (ProcUsage::sample(server.pid())?, Instant::now());
    let stats0 = server.telemetry_stats().await?;
    let (rec_dropped0, _) = recorder_dropped(&server).await?;
    let frames0: Vec<u64> = frames.iter().map(|f| f.load(Ordering::Relaxed)).collect();
    let mut peak_rss = start.rss_kib;
    let until = t0 + Duration::from_secs(seconds);
    while Instant::now() < until {
        tokio::time::sleep(Duration::from_secs(1)).await;
        peak_rss = peak_rss.max(ProcUsage::sample(server.pid())?.rss_kib);
    }
    let elapsed = t0.elapsed().as_secs_f64();
    let end = ProcUsage::sample(server.pid())?;
    let stats = server.telemetry_stats().await?.since(&stats0);
    let (rec_dropped1, recording) = recorder_dropped(&server).await?;
    let mut rates: Vec<f64> = frames
        .iter()
        .zip(&frames0)
        .map(|(f, f0)| (f.load(Ordering::Relaxed) - f0) as f64 / elapsed)
        .collect();
    rates.sort_by(f64::total_cmp);
    let per_robot_kib = end.rss_kib.saturating_sub(alone.rss_kib) as f64 / robots as f64;

    println!(
        "{robots} robots at 50 Hz on the wire, {viewers} viewers, recording ({recording} \
         sessions), {seconds} s; load average {}",
        load_average()
    );
    println!(
        "server CPU {:.1}% of a core; VmRSS {:.1} MiB (alone {:.1}), peak {:.1}, VmHWM {:.1} MiB; \
         {:.0} KiB per robot online",
        100.0 * (end.cpu_s - start.cpu_s) / elapsed,
        mib(end.rss_kib),
        mib(alone.rss_kib),
        mib(peak_rss),
        mib(end.hwm_kib),
        per_robot_kib
    );
    println!(
        "viewer frames/s: min {:.1}, median {:.1}, max {:.1} (robots publish 50); fan-out \
         dropped {} of {} offered; recorder dropped {}",
        rates[0],
        rates[rates.len() / 2],
        rates[rates.len() - 1],
        stats.dropped,
        stats.published,
        rec_dropped1 - rec_dropped0
    );
    sockets.abort_all();
    Ok(())
}
