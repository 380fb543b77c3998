//! Command latency, end to end across processes: a Zenoh put from this process to a real
//! `robot-agent run` process, to its `received_ns` and its `applied_ns`, beside the raw Zenoh
//! floor (a bare publisher here and a bare subscriber in a child process) measured in the same
//! run at the same rate. Goal: the agent's receive p99 within 1.2 times the raw floor's.
//!
//! Run: `cargo bench -p msmr-tests --bench command_latency` (5,000 commands at 50 Hz, 100 s;
//! `LATENCY_COMMANDS=1000` shortens it). Both processes stamp with the same system clock.

use msmr_tests::bench::{Floor, Summary, env_count, floor_echo, load_average, now_ns};
use msmr_tests::{ChildGuard, binary, free_port, zenoh_client_config};
use proto::{Message, RobotState};
use std::collections::HashMap;
use std::time::{Duration, Instant};

#[tokio::main(flavor = "multi_thread")]
async fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == Floor::ECHO_FLAG) {
        return floor_echo(args.get(i + 1).map_or("", String::as_str)).await;
    }
    if !args.iter().any(|a| a == "--bench") {
        return Ok(()); // `cargo test --benches` only checks that it builds
    }
    let commands = env_count("LATENCY_COMMANDS", 5_000);
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _agent = ChildGuard::spawn(
        &binary("robot-agent")?,
        &[
            "run",
            "--id",
            "bench",
            "--sim",
            "kinematic",
            "--listen",
            &endpoint,
            "--no-multicast",
            "--state-hz",
            "200",
        ],
    )?;
    let session = zenoh::open(zenoh_client_config(&endpoint)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let floor = Floor::start().await?;
    let states = session
        .declare_subscriber("msmr/robot/bench/state")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let cmd_pub = session
        .declare_publisher("msmr/robot/bench/cmd")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    // Let discovery settle: wait for the first state.
    tokio::time::timeout(Duration::from_secs(20), states.recv_async())
        .await?
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    let mut sent: HashMap<u64, u64> = HashMap::new();
    let mut received: HashMap<u64, (u64, u64)> = HashMap::new();
    let period = Duration::from_millis(20);
    let mut next = Instant::now();
    for seq in 0..commands {
        let t = now_ns();
        let cmd = format!(
            r#"{{"v": 0.05, "omega": 0.0, "seq": {seq}, "source": "api", "sent_ns": {t}}}"#
        );
        cmd_pub.put(cmd).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        floor.put().await?;
        sent.insert(seq, t);
        next += period;
        // Drain states until the next send time.
        loop {
            let left = next.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            if let Ok(Ok(sample)) = tokio::time::timeout(left, states.recv_async()).await
                && let Ok(state) = RobotState::from_json(&sample.payload().to_bytes())
                && let Some(c) = state.last_cmd
                && let Some(s) = c.seq
            {
                received.insert(s, (c.received_ns, c.applied_ns));
            }
        }
    }
    let floor = floor.finish().await?;
    let mut recv = Vec::new();
    let mut applied = Vec::new();
    for (seq, (r, a)) in &received {
        if let Some(t) = sent.get(seq) {
            recv.push(r.saturating_sub(*t));
            applied.push(a.saturating_sub(*t));
        }
    }
    println!(
        "{commands} commands at 50 Hz, agent control loop at 100 Hz (load average {})",
        load_average()
    );
    let floor = Summary::of(floor);
    let recv = Summary::of(recv);
    println!("{}", floor.row("raw zenoh floor (one-way)"));
    println!("{}", recv.row("agent received_ns"));
    println!("{}", Summary::of(applied).row("agent applied_ns"));
    println!(
        "receive p99 / floor p99 = {:.2} (goal <= 1.2)",
        recv.p99_us / floor.p99_us
    );
    Ok(())
}
