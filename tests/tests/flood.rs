//! The command flood that once locked `msmr-server` up (e-stop, other clients and SIGTERM
//! included): 10,000 teleop frames a second on one socket, against a real server process, with
//! its robot in-process (the demo, where the server's and the agent's tasks share one runtime)
//! and as a separate `robot-agent` process. In the middle of the flood an admin e-stops the
//! robot: the answer comes (within 5 s to pass; the times are printed) and the robot latches;
//! another client is answered throughout; afterwards SIGTERM ends the server. Each case runs twice.
//!
//! `MSMR_FLOOD_SECONDS` sets the flood's length (default 4 s).

use anyhow::{Context, Result, ensure};
use futures_util::{SinkExt, StreamExt};
use msmr_tests::bench::{ADMIN, OPERATOR, ServerProc, VIEWER, env_count, spawn_agent};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

/// Frames a second the flood sends.
const FLOOD_RATE: u64 = 10_000;
/// The flood sends in bursts this often.
const BURST_PERIOD: Duration = Duration::from_millis(10);
/// The longest a bystander or the e-stop may wait during the flood for this test to pass: far
/// above what they take (printed; the flood benchmark measures them), since the bug this
/// catches was a lock-up, and a busy 2-core machine must not fail it.
const PROMPT: Duration = Duration::from_secs(5);
/// How long SIGTERM may take to end the server.
const EXIT_PATIENCE: Duration = Duration::from_secs(15);

#[tokio::test(flavor = "multi_thread")]
async fn a_flood_on_a_teleop_socket_leaves_the_demo_server_responsive() -> Result<()> {
    for run in 1..=2 {
        let server = ServerProc::spawn(1).await?;
        flood(server, "sim-1")
            .await
            .with_context(|| format!("run {run}"))?;
    }
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn a_flood_leaves_the_server_responsive_with_a_separate_agent() -> Result<()> {
    for run in 1..=2 {
        let server = ServerProc::spawn(0).await?;
        let _agent = spawn_agent("crawler-1", &server.zenoh, 50)?;
        flood(server, "crawler-1")
            .await
            .with_context(|| format!("run {run}"))?;
    }
    Ok(())
}

async fn flood(mut server: ServerProc, robot: &str) -> Result<()> {
    server.wait_online(&[robot.to_owned()]).await?;
    let seconds = env_count("MSMR_FLOOD_SECONDS", 4);
    let (socket, _) = tokio_tungstenite::connect_async(
        server.ws_url(&format!("/api/robots/{robot}/teleop"), OPERATOR),
    )
    .await
    .context("teleop socket")?;
    let (mut tx, mut rx) = socket.split();
    // Whatever the server answers is read, so that its side of the socket never backs up.
    let answers = Arc::new(AtomicU64::new(0));
    let counted = answers.clone();
    let reader = tokio::spawn(async move {
        while let Some(Ok(_)) = rx.next().await {
            counted.fetch_add(1, Ordering::Relaxed);
        }
    });
    let sent = Arc::new(AtomicU64::new(0));
    let sending = sent.clone();
    let flooder = tokio::spawn(async move {
        let per_burst = FLOOD_RATE * BURST_PERIOD.as_millis() as u64 / 1000;
        let mut tick = tokio::time::interval(BURST_PERIOD);
        let until = Instant::now() + Duration::from_secs(seconds);
        let mut seq = 0u64;
        while Instant::now() < until {
            tick.tick().await;
            for _ in 0..per_burst {
                seq += 1;
                let frame = format!(r#"{{"v": 0.08, "omega": 0.1, "seq": {seq}}}"#);
                if tx.feed(Message::text(frame)).await.is_err() {
                    return tx;
                }
            }
            if tx.flush().await.is_err() {
                return tx;
            }
            sending.store(seq, Ordering::Relaxed);
        }
        tx
    });

    // A bystander is answered while the flood runs.
    let started = Instant::now();
    let half = Duration::from_secs(seconds) / 2;
    let mut longest = Duration::ZERO;
    while started.elapsed() < half {
        let asked = Instant::now();
        let (status, body) = server.get("/api/robots", VIEWER).await?;
        ensure!(status == 200, "bystander: {status} {body}");
        longest = longest.max(asked.elapsed());
        ensure!(
            asked.elapsed() < PROMPT,
            "a bystander waited {:?} during the flood",
            asked.elapsed()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    println!("the bystander's longest wait during the flood: {longest:?}");
    ensure!(
        sent.load(Ordering::Relaxed) > FLOOD_RATE / 10,
        "the flood did not get going: {} frames sent",
        sent.load(Ordering::Relaxed)
    );

    // The e-stop in the middle of it: answered at once, then latched on the robot.
    let asked = Instant::now();
    let (status, body) = server
        .post(
            &format!("/api/robots/{robot}/estop"),
            ADMIN,
            &serde_json::json!({}),
        )
        .await?;
    let took = asked.elapsed();
    ensure!(status == 200, "e-stop during the flood: {status} {body}");
    println!("the e-stop during the flood was answered in {took:?}");
    ensure!(took < PROMPT, "the e-stop took {took:?} to be answered");
    let until = Instant::now() + msmr_tests::bench::PATIENCE;
    loop {
        let (_, state) = server
            .get(&format!("/api/robots/{robot}/state"), VIEWER)
            .await?;
        if state["mode"] == "estop" {
            ensure!(state["cmd"]["v"] == 0.0, "{state}");
            break;
        }
        ensure!(Instant::now() < until, "the robot never latched: {state}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }

    let _tx = flooder.await?;
    let frames = sent.load(Ordering::Relaxed);
    let (status, robots) = server.get("/api/robots", VIEWER).await?;
    ensure!(status == 200, "after the flood: {status} {robots}");
    let listed = robots
        .as_array()
        .and_then(|l| l.iter().find(|r| r["id"] == robot))
        .context("robot listed")?;
    ensure!(
        listed["mode"] == "estop" && listed["estop"]["latched"] == true,
        "still latched after the flood: {listed}"
    );
    println!(
        "{robot}: {frames} frames in {seconds} s, e-stop answered in {:.1} ms, {} frames back",
        took.as_secs_f64() * 1e3,
        answers.load(Ordering::Relaxed)
    );

    // SIGTERM is honoured afterwards.
    let pid = server.pid().to_string();
    std::process::Command::new("kill")
        .args(["-TERM", &pid])
        .status()?;
    let until = Instant::now() + EXIT_PATIENCE;
    loop {
        if let Some(status) = server.process.0.try_wait()? {
            ensure!(status.success(), "msmr-server exited with {status}");
            break;
        }
        ensure!(
            Instant::now() < until,
            "msmr-server ignored SIGTERM after the flood"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    reader.abort();
    Ok(())
}
