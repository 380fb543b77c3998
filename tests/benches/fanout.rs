//! Telemetry fan-out: 100 viewers on one robot's telemetry WebSocket of a real `msmr-server`
//! process, the robot a real `robot-agent run` process publishing its state at 50 Hz, plus one
//! deliberately slow viewer that reads nothing until the end.
//!
//! Measured over a window after every viewer has its first frame: frames per second per viewer
//! and in total; frames lost, from `GET /api/stats` and at the clients; how long after a
//! direct Zenoh subscriber of the robot's state (in this process) each viewer got each state
//! (the server's added delay), and the state's age on arrival (its `stamp_ns`, which includes
//! the agent's wait for its next state tick); the server's CPU time and memory from `/proc`.
//! A client's losses are the states the direct subscriber saw that the viewer did not, between
//! the viewer's first and last frame of the window (the agent's `seq` counts control ticks, not
//! states, so gaps in `seq` alone are not losses).
//!
//! The slow viewer: a 4 KiB receive buffer and a 1448-byte segment size (an Ethernet path's; on
//! loopback's 64 KiB segments the server's kernel would buffer some 1.4 MB, a minute of
//! states, before the server noticed anything).
//!
//! Goal: no frame lost by a viewer that keeps up, server RSS under 100 MB; the slow viewer
//! loses frames and nobody else notices.
//!
//! Run: `cargo build --release --bins && cargo bench -p msmr-tests --bench fanout`
//! (60 s window; `MSMR_BENCH_SECONDS=10` shortens it, `MSMR_BENCH_VIEWERS` changes the count).

use anyhow::{Context, Result, anyhow, ensure};
use futures_util::StreamExt;
use msmr_tests::bench::{ProcUsage, ServerProc, Summary, VIEWER, env_count, load_average, now_ns};
use msmr_tests::{free_port, spawn_sim_agent, zenoh_client_config};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::time::Instant;
use tokio_tungstenite::tungstenite::Message;

const ROBOT: &str = "bench";
const STATE_HZ: u32 = 50;
/// The slow viewer's socket receive buffer, bytes (the kernel doubles it).
const SLOW_RCVBUF: usize = 4096;
/// The slow viewer's TCP segment size, bytes: an Ethernet path's.
const SLOW_MSS: u32 = 1448;
/// How long the slow viewer reads at the end, to show what it lost.
const SLOW_DRAIN: Duration = Duration::from_secs(3);

/// `(seq, receive time)` of every state one receiver got, in order.
type Arrivals = Vec<(u64, u64)>;

/// The direct subscriber's arrivals by `seq`: (order, receive time, the state's `stamp_ns`).
type Reference = HashMap<u64, (usize, u64, u64)>;

/// Reads one viewer's socket until it closes; returns every state's `seq` and receive time.
/// `frames` counts them as they come.
async fn view<S>(
    mut socket: tokio_tungstenite::WebSocketStream<S>,
    frames: Arc<AtomicU64>,
) -> Arrivals
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    let mut got = Vec::new();
    while let Some(Ok(frame)) = socket.next().await {
        let Message::Text(text) = frame else { continue };
        let received = now_ns();
        let Some(seq) = serde_json::from_str::<serde_json::Value>(&text)
            .ok()
            .and_then(|s| s["seq"].as_u64())
        else {
            continue;
        };
        got.push((seq, received));
        frames.fetch_add(1, Ordering::Relaxed);
    }
    got
}

/// One viewer's figures inside `[from, to]` (ns), against the direct subscriber's arrivals.
struct ViewerWindow {
    frames: u64,
    /// States the direct subscriber got between this viewer's first and last frame of the
    /// window that this viewer did not get.
    lost: u64,
    /// Receive time minus the direct subscriber's, per frame, ns (0 if earlier).
    delays: Vec<u64>,
    /// Receive time minus the state's `stamp_ns`, per frame, ns.
    ages: Vec<u64>,
}

fn window(got: &Arrivals, reference: &Reference, from: u64, to: u64) -> ViewerWindow {
    let inside: Vec<&(u64, u64)> = got
        .iter()
        .filter(|(_, t)| (from..=to).contains(t))
        .collect();
    let index = |seq: &u64| reference.get(seq).map(|&(i, _, _)| i);
    let span = match (
        inside.first().and_then(|(s, _)| index(s)),
        inside.last().and_then(|(s, _)| index(s)),
    ) {
        (Some(a), Some(b)) if b >= a => (b - a + 1) as u64,
        _ => 0,
    };
    let matched = inside.iter().filter(|(s, _)| index(s).is_some()).count() as u64;
    ViewerWindow {
        frames: inside.len() as u64,
        lost: span.saturating_sub(matched),
        delays: inside
            .iter()
            .filter_map(|(s, t)| reference.get(s).map(|&(_, r, _)| t.saturating_sub(r)))
            .collect(),
        ages: inside
            .iter()
            .filter_map(|(s, t)| reference.get(s).map(|&(_, _, st)| t.saturating_sub(st)))
            .collect(),
    }
}

/// The slow viewer's socket: small receive buffer, Ethernet segment size.
async fn slow_socket(addr: std::net::SocketAddr) -> Result<tokio::net::TcpStream> {
    let socket = socket2::Socket::new(
        socket2::Domain::IPV4,
        socket2::Type::STREAM,
        Some(socket2::Protocol::TCP),
    )?;
    socket.set_recv_buffer_size(SLOW_RCVBUF)?;
    socket.set_tcp_mss(SLOW_MSS)?;
    socket.connect(&addr.into())?;
    let stream: std::net::TcpStream = socket.into();
    stream.set_nonblocking(true)?;
    Ok(tokio::net::TcpStream::from_std(stream)?)
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> Result<()> {
    if !std::env::args().any(|a| a == "--bench") {
        return Ok(()); // `cargo test --benches` only checks that it builds
    }
    let seconds = env_count("MSMR_BENCH_SECONDS", 60);
    let viewers = usize::try_from(env_count("MSMR_BENCH_VIEWERS", 100))?;
    println!("load average at start: {}", load_average());
    let mut server = ServerProc::spawn(0).await?;
    // The agent also listens, for the reference: a server in peer mode does not pass one
    // peer's samples on to another, so the reference connects to the agent itself.
    let agent_endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
    let hz = STATE_HZ.to_string();
    let _agent = spawn_sim_agent(
        ROBOT,
        &[
            "--connect",
            &server.zenoh,
            "--listen",
            &agent_endpoint,
            "--state-hz",
            &hz,
        ],
    )?;
    server.wait_online(&[ROBOT.to_string()]).await?;
    let path = format!("/api/robots/{ROBOT}/telemetry");
    let url = server.ws_url(&path, VIEWER);

    // The reference: the robot's states straight from Zenoh.
    let direct: Arc<Mutex<Vec<(u64, u64, u64)>>> = Arc::default();
    let session = zenoh::open(zenoh_client_config(&agent_endpoint)?)
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let sink = direct.clone();
    let _direct_sub = session
        .declare_subscriber(format!("msmr/robot/{ROBOT}/state"))
        .callback(move |sample| {
            let received = now_ns();
            let state = serde_json::from_slice::<serde_json::Value>(&sample.payload().to_bytes());
            if let Ok(state) = state
                && let (Some(seq), Some(stamp)) =
                    (state["seq"].as_u64(), state["stamp_ns"].as_u64())
            {
                sink.lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .push((seq, received, stamp));
            }
        })
        .await
        .map_err(|e| anyhow!("{e}"))?;

    let mut counts = Vec::new();
    let mut tasks = Vec::new();
    for _ in 0..viewers {
        let (socket, _) = tokio_tungstenite::connect_async(&url)
            .await
            .context("viewer socket")?;
        let frames = Arc::new(AtomicU64::new(0));
        counts.push(frames.clone());
        tasks.push(tokio::spawn(view(socket, frames)));
    }
    // The slow viewer: connected like the others, then never read until the end.
    let (slow, _) = tokio_tungstenite::client_async(url.as_str(), slow_socket(server.addr).await?)
        .await
        .context("slow viewer socket")?;

    // Every viewer has a frame, and things have settled.
    let until = Instant::now() + Duration::from_secs(20);
    while counts.iter().any(|c| c.load(Ordering::Relaxed) == 0) {
        anyhow::ensure!(Instant::now() < until, "some viewers never got a frame");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    tokio::time::sleep(Duration::from_secs(2)).await;

    let stats0 = server.telemetry_stats().await?;
    let server0 = ProcUsage::sample(server.pid())?;
    let me0 = ProcUsage::sample(std::process::id())?;
    let (from, started) = (now_ns(), Instant::now());
    tokio::time::sleep(Duration::from_secs(seconds)).await;
    let (to, elapsed) = (now_ns(), started.elapsed().as_secs_f64());
    let server1 = ProcUsage::sample(server.pid())?;
    let me1 = ProcUsage::sample(std::process::id())?;
    let stats1 = server.telemetry_stats().await?;

    // The slow viewer reads now: what reaches it shows what it lost.
    let slow_task = tokio::spawn(view(slow, Arc::default()));
    tokio::time::sleep(SLOW_DRAIN).await;
    let stats2 = server.telemetry_stats().await?;
    let load = load_average();

    let status = server.stop()?;
    let mut all = Vec::new();
    for t in tasks {
        all.push(t.await.map_err(|e| anyhow!("viewer task: {e}"))?);
    }
    let slow_got = slow_task
        .await
        .map_err(|e| anyhow!("slow viewer task: {e}"))?;
    let direct = std::mem::take(&mut *direct.lock().unwrap_or_else(|e| e.into_inner()));
    let reference: Reference = direct
        .iter()
        .enumerate()
        .map(|(i, &(seq, t, stamp))| (seq, (i, t, stamp)))
        .collect();
    let direct_in_window = direct
        .iter()
        .filter(|(_, t, _)| (from..=to).contains(t))
        .count();
    // Losses and delays are measured against the reference: without it they would read 0.
    ensure!(
        direct_in_window > 0,
        "the direct subscriber got no state in the window: nothing to measure the viewers against"
    );

    let windows: Vec<ViewerWindow> = all
        .iter()
        .map(|g| window(g, &reference, from, to))
        .collect();
    let mut rates: Vec<f64> = windows.iter().map(|w| w.frames as f64 / elapsed).collect();
    rates.sort_by(f64::total_cmp);
    let frames: u64 = windows.iter().map(|w| w.frames).sum();
    let lost: u64 = windows.iter().map(|w| w.lost).sum();
    let delays: Vec<u64> = windows
        .iter()
        .flat_map(|w| w.delays.iter().copied())
        .collect();
    let ages: Vec<u64> = windows
        .iter()
        .flat_map(|w| w.ages.iter().copied())
        .collect();
    let slow = window(&slow_got, &reference, 0, u64::MAX);
    let d = stats1.since(&stats0);

    println!(
        "{viewers} viewers + 1 slow on one robot at {STATE_HZ} Hz; {elapsed:.1} s window; \
         load average at the end {load}"
    );
    println!(
        "states: {direct_in_window} at the direct subscriber, {} published by the server ({:.1}/s)",
        d.published,
        d.published as f64 / elapsed
    );
    println!(
        "per viewer: min {:.2} / median {:.2} / max {:.2} frames/s; total {:.0} frames/s",
        rates.first().copied().unwrap_or(f64::NAN),
        rates.get(rates.len() / 2).copied().unwrap_or(f64::NAN),
        rates.last().copied().unwrap_or(f64::NAN),
        frames as f64 / elapsed
    );
    println!(
        "lost by the {viewers} keeping-up viewers: {lost} (clients); server in the window: \
         delivered {}, dropped {}",
        d.delivered, d.dropped
    );
    println!(
        "{}",
        Summary::of(delays).row("viewer receive - direct zenoh receive")
    );
    println!(
        "{}",
        Summary::of(ages).row("viewer receive - state stamp_ns")
    );
    println!(
        "server: CPU {:.1}% of a core; VmRSS {:.1} MiB, VmHWM {:.1} MiB (goal < 100 MB)",
        100.0 * (server1.cpu_s - server0.cpu_s) / elapsed,
        server1.rss_kib as f64 / 1024.0,
        server1.hwm_kib as f64 / 1024.0
    );
    println!(
        "this process ({viewers} clients, JSON parsing): CPU {:.1}% of a core",
        100.0 * (me1.cpu_s - me0.cpu_s) / elapsed
    );
    println!(
        "slow viewer: server's dropped count {} at the window's end, {} after it read for \
         {:.0} s; it got {} frames, {} states missing between its first and last",
        stats1.dropped,
        stats2.dropped,
        SLOW_DRAIN.as_secs_f64(),
        slow.frames,
        slow.lost
    );
    if !status.success() {
        println!("note: msmr-server exited with {status}");
    }
    Ok(())
}
