//! Command latency, end to end across processes: a Zenoh put from this process to a real
//! `robot-agent run` process, to its `received_ns` and its `applied_ns`, beside the raw Zenoh
//! floor (a bare publisher here and a bare subscriber in a child process) measured in the same
//! run at the same rate. Goal: the agent's receive p99 within 1.2 times the raw floor's.
//!
//! Run: `cargo bench -p msmr-tests --bench command_latency` (5,000 commands at 50 Hz, 100 s;
//! `LATENCY_COMMANDS=1000` shortens it). Both processes stamp with the same system clock.

use msmr_tests::{ChildGuard, binary, free_port, zenoh_client_config};
use proto::{Message, RobotState};
use std::collections::HashMap;
use std::io::BufRead;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn percentile(sorted: &[u64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i] as f64 / 1e3
}

fn report(name: &str, mut v: Vec<u64>) -> f64 {
    v.sort_unstable();
    let p99 = percentile(&v, 0.99);
    println!(
        "{name:<28} n={:<6} p50 {:>7.1} us  p99 {:>7.1} us  max {:>8.1} us",
        v.len(),
        percentile(&v, 0.5),
        p99,
        v.last().map_or(f64::NAN, |m| *m as f64 / 1e3)
    );
    p99
}

/// The floor's subscriber: prints one latency (ns) per line until stdin closes.
async fn echo(endpoint: String) -> anyhow::Result<()> {
    let session = zenoh::open(zenoh_client_config(&endpoint)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sub = session
        .declare_subscriber("bench/raw")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    println!("ready");
    while let Ok(sample) = sub.recv_async().await {
        let received = now_ns();
        let bytes = sample.payload().to_bytes();
        let Some(sent) = std::str::from_utf8(&bytes)
            .ok()
            .and_then(|s| s.parse::<u64>().ok())
        else {
            continue;
        };
        if sent == 0 {
            break;
        }
        println!("{}", received.saturating_sub(sent));
    }
    Ok(())
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--echo") {
        return echo(args.get(i + 1).cloned().unwrap_or_default()).await;
    }
    if !args.iter().any(|a| a == "--bench") {
        return Ok(()); // `cargo test --benches` only checks that it builds
    }
    let commands: u64 = std::env::var("LATENCY_COMMANDS")
        .ok()
        .and_then(|c| c.parse().ok())
        .unwrap_or(5_000);
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let floor_port = free_port()?;
    let floor_endpoint = format!("tcp/127.0.0.1:{floor_port}");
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
    // This process listens for the floor's subscriber and connects to the agent.
    let mut config = zenoh_client_config(&endpoint)?;
    config
        .insert_json5("listen/endpoints", &format!("[\"{floor_endpoint}\"]"))
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut echo_child = Command::new(std::env::current_exe()?)
        .args(["--echo", &floor_endpoint])
        .stdout(Stdio::piped())
        .spawn()?;
    let stdout = echo_child
        .stdout
        .take()
        .ok_or_else(|| anyhow::anyhow!("no stdout"))?;
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
        {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    anyhow::ensure!(
        rx.recv_timeout(Duration::from_secs(20))? == "ready",
        "echo did not start"
    );
    let states = session
        .declare_subscriber("msmr/robot/bench/state")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let cmd_pub = session
        .declare_publisher("msmr/robot/bench/cmd")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let raw_pub = session
        .declare_publisher("bench/raw")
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
        raw_pub
            .put(now_ns().to_string())
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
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
    raw_pub.put("0").await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let _ = echo_child.wait();
    let floor: Vec<u64> = rx.try_iter().filter_map(|l| l.parse().ok()).collect();
    let mut recv = Vec::new();
    let mut applied = Vec::new();
    for (seq, (r, a)) in &received {
        if let Some(t) = sent.get(seq) {
            recv.push(r.saturating_sub(*t));
            applied.push(a.saturating_sub(*t));
        }
    }
    println!("{commands} commands at 50 Hz, agent control loop at 100 Hz");
    let floor_p99 = report("raw zenoh floor (one-way)", floor);
    let recv_p99 = report("agent received_ns", recv);
    report("agent applied_ns", applied);
    println!(
        "receive p99 / floor p99 = {:.2} (goal <= 1.2)",
        recv_p99 / floor_p99
    );
    Ok(())
}
