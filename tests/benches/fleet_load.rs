//! A fleet's load on one server: `MSMR_LOAD_ROBOTS` robots (default 100): one real
//! `robot-agent run` process (`bench`, state at 200 Hz so that nearly every command shows in a
//! state's `last_cmd`) and the rest on the wire at 50 Hz (a child process of fake robots, see
//! `support/fleet.rs`); `MSMR_LOAD_VIEWERS` telemetry viewers (default 20, one per robot from
//! `fleet-1`); recording on; and, all through the measured window, an operator driving `bench`
//! over its teleop socket at 50 Hz (`support/teleop.rs`), beside the raw Zenoh one-way floor at
//! the same rate. For `MSMR_LOAD_SECONDS` (default 60; the full run is 600). Reports the
//! relay latency (teleop frame sent to the agent's `received_ns`) against the floor, the
//! server's CPU and memory (and memory per robot online, against the same server before the
//! fleet came), the viewers' frame rate, and every loss: states the fan-out dropped for slow
//! viewers, states the recorder dropped, commands refused.
//! Goals: no message dropped; server memory under 100 MB with 100 robots.
//!
//! Run: `cargo build --release --bins && cargo bench -p msmr-tests --bench fleet_load`.

#[path = "support/fleet.rs"]
mod fleet;
#[path = "support/teleop.rs"]
mod teleop;

use anyhow::{Context, Result, ensure};
use futures_util::StreamExt;
use msmr_tests::ChildGuard;
use msmr_tests::bench::{
    Floor, ProcUsage, ServerProc, Summary, VIEWER, env_count, floor_echo, load_average, spawn_agent,
};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use tokio::time::Instant;

const FLEET_FLAG: &str = "--fleet";
/// The driven robot.
const DRIVEN: &str = "bench";
/// Its state rate.
const DRIVEN_STATE_HZ: u32 = 200;
/// One command every 20 ms.
const COMMAND_PERIOD: Duration = Duration::from_millis(20);
/// Where warm-up commands' `seq` starts, far from the measured ones.
const WARMUP_SEQ: u64 = 1 << 40;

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
    if let Some(i) = args.iter().position(|a| a == Floor::ECHO_FLAG) {
        return floor_echo(args.get(i + 1).map_or("", String::as_str)).await;
    }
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
            .args([FLEET_FLAG, &server.zenoh, &(robots - 1).to_string()])
            .stdin(Stdio::null())
            .spawn()
            .context("the fake fleet")?,
    );
    let _agent = spawn_agent(DRIVEN, &server.zenoh, DRIVEN_STATE_HZ)?;
    let mut ids: Vec<String> = (1..robots).map(|i| format!("fleet-{i}")).collect();
    ids.push(DRIVEN.to_string());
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

    // The operator of `bench`, and the floor beside it.
    let floor = Floor::start().await?;
    let (mut telemetry, mut teleop) = teleop::connect(&server, DRIVEN).await?;
    let commands = seconds * 1000 / COMMAND_PERIOD.as_millis() as u64;
    let mut run = teleop::Run::new(usize::try_from(commands)?);

    // Warm-up (driving already), then the measured window.
    let mut next = Instant::now();
    let warm_until = next + Duration::from_secs(3);
    let mut seq = WARMUP_SEQ;
    while next < warm_until {
        teleop::send(&mut teleop, seq).await?;
        seq += 1;
        next += COMMAND_PERIOD;
        run.listen_until(next, &mut telemetry, &mut teleop).await?;
    }
    run.errors = 0;
    let (start, t0) = (ProcUsage::sample(server.pid())?, Instant::now());
    let stats0 = server.telemetry_stats().await?;
    let (rec_dropped0, _) = recorder_dropped(&server).await?;
    let frames0: Vec<u64> = frames.iter().map(|f| f.load(Ordering::Relaxed)).collect();
    let mut peak_rss = start.rss_kib;
    let mut sampled = Instant::now();
    for seq in 0..commands {
        let t = teleop::send(&mut teleop, seq).await?;
        floor.put().await?;
        run.sent_at(seq, t);
        next += COMMAND_PERIOD;
        run.listen_until(next, &mut telemetry, &mut teleop).await?;
        if sampled.elapsed() >= Duration::from_secs(1) {
            sampled = Instant::now();
            peak_rss = peak_rss.max(ProcUsage::sample(server.pid())?.rss_kib);
        }
    }
    let elapsed = t0.elapsed().as_secs_f64();
    // The last commands' states.
    run.listen_until(
        Instant::now() + Duration::from_millis(300),
        &mut telemetry,
        &mut teleop,
    )
    .await?;
    let floor = Summary::of(floor.finish().await?);
    let relay = Summary::of(run.latencies());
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
        "{robots} robots ({} on the wire at 50 Hz, `{DRIVEN}` an agent driven at 50 Hz), \
         {viewers} viewers, recording ({recording} sessions), {seconds} s; load average {}",
        robots - 1,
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
    println!("{}", floor.row("raw zenoh floor"));
    println!("{}", relay.row("teleop ws -> received_ns"));
    println!(
        "relay p99 {:.2}x the floor's; {} of {commands} commands seen in last_cmd, {} refused",
        relay.p99_us / floor.p99_us,
        relay.n,
        run.errors
    );
    sockets.abort_all();
    Ok(())
}
