//! How fast a robot stops when its server dies mid-drive: a real `robot-agent` (kinematic
//! plant) and a real `msmr-server` on loopback; an operator drives at 0.1 m/s over the teleop
//! socket; the server is killed with SIGKILL; the robot's own watchdog must stop it.
//! Repeated `MSMR_BENCH_REPS` times (default 50), each with a fresh server process.
//!
//! The stop time is measured on the robot's clock: from the last command the agent received
//! (`last_cmd.received_ns` of its newest state before the stop) to its `watchdog` event (the
//! control tick that zeroed the wheels). The goal is the watchdog time plus one control period
//! (250 + 10 ms) every time. Each repetition also checks that the robot's next state has every
//! wheel command at zero.
//!
//! `cargo build --release --workspace --bins && cargo bench -p msmr-tests --bench kill_stop`
//! (a bench runs the release binaries beside it).

use anyhow::{Context, Result, bail, ensure};
use futures_util::SinkExt;
use msmr_tests::{ChildGuard, binary, free_port, spawn_sim_agent, zenoh_client_config};
use serde_json::{Value, json};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

const ROBOT: &str = "kill-1";
const OPERATOR: &str = "kill-operator-token";
const PATIENCE: Duration = Duration::from_secs(30);
/// The agent's watchdog and control period (its defaults), ms.
const WATCHDOG_MS: f64 = 250.0;
const PERIOD_MS: f64 = 10.0;

/// What the benchmark hears from the robot on Zenoh.
#[derive(Default)]
struct Heard {
    /// `last_cmd.received_ns` of the newest state that had a command.
    last_received_ns: Option<u64>,
    /// Stamps of `watchdog` events.
    watchdogs: Vec<u64>,
    /// The newest state.
    state: Option<Value>,
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i]
}

async fn one_kill(
    agent_ep: &str,
    heard: &Arc<Mutex<Heard>>,
    data: &std::path::Path,
) -> Result<f64> {
    let port = free_port()?;
    let mut server = ChildGuard(
        Command::new(binary("msmr-server")?)
            .args(["--bind", &format!("127.0.0.1:{port}"), "--sim-robots", "0"])
            .args(["--no-multicast", "--connect", agent_ep])
            .arg("--data-dir")
            .arg(data)
            .env("MSMR_OPERATOR_TOKEN", OPERATOR)
            .env("RUST_LOG", "error")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()?,
    );
    // The teleop socket opens once the server knows the robot.
    let url = format!("ws://127.0.0.1:{port}/api/robots/{ROBOT}/teleop?token={OPERATOR}");
    let until = Instant::now() + PATIENCE;
    let mut socket = loop {
        match tokio_tungstenite::connect_async(url.as_str()).await {
            Ok((socket, _)) => break socket,
            Err(e) => {
                ensure!(Instant::now() < until, "teleop never opened: {e}");
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
    };
    // Drive at 20 Hz until the robot reports teleop and a command applied.
    let mut seq = 0u64;
    let drive_until = Instant::now() + PATIENCE;
    loop {
        seq += 1;
        let frame = json!({"v": 0.1, "omega": 0.0, "seq": seq});
        socket.send(Message::text(frame.to_string())).await?;
        tokio::time::sleep(Duration::from_millis(50)).await;
        let moving = heard
            .lock()
            .map_err(|_| anyhow::anyhow!("poisoned"))?
            .state
            .as_ref()
            .is_some_and(|s| s["mode"] == "teleop" && s["last_cmd"]["seq"].as_u64() == Some(seq));
        if moving && seq > 10 {
            break;
        }
        ensure!(Instant::now() < drive_until, "the robot never drove");
    }
    let watchdogs_before = heard
        .lock()
        .map_err(|_| anyhow::anyhow!("poisoned"))?
        .watchdogs
        .len();
    server.0.kill().context("SIGKILL")?;
    server.0.wait()?;
    let until = Instant::now() + PATIENCE;
    loop {
        {
            let h = heard.lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
            if let Some(&stopped_ns) = h.watchdogs.get(watchdogs_before) {
                let received = h.last_received_ns.context("no command was heard")?;
                let state = h.state.as_ref().context("no state")?;
                if state["stamp_ns"].as_u64() > Some(stopped_ns) {
                    let zero = state["modules"].as_array().is_some_and(|ms| {
                        ms.iter().all(|m| {
                            m["wheel_cmd"]["right"] == 0.0 && m["wheel_cmd"]["left"] == 0.0
                        })
                    });
                    ensure!(zero, "wheels still commanded after the watchdog: {state}");
                    return Ok(stopped_ns.saturating_sub(received) as f64 / 1e6);
                }
            }
        }
        if Instant::now() > until {
            bail!("the robot never stopped by its watchdog after the server died");
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

#[tokio::main]
async fn main() -> Result<()> {
    let reps: usize = std::env::var("MSMR_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(50);
    let agent_ep = format!("tcp/127.0.0.1:{}", free_port()?);
    let _agent = spawn_sim_agent(ROBOT, &["--listen", &agent_ep])?;
    let zenoh = zenoh::open(zenoh_client_config(&agent_ep)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let heard: Arc<Mutex<Heard>> = Arc::default();
    let sink = heard.clone();
    let _states = zenoh
        .declare_subscriber(format!("msmr/robot/{ROBOT}/state"))
        .callback(move |sample| {
            let Ok(state) = serde_json::from_slice::<Value>(&sample.payload().to_bytes()) else {
                return;
            };
            if let Ok(mut h) = sink.lock() {
                if let Some(r) = state["last_cmd"]["received_ns"].as_u64()
                    && state["mode"] == "teleop"
                {
                    h.last_received_ns = Some(r);
                }
                h.state = Some(state);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sink = heard.clone();
    let _events = zenoh
        .declare_subscriber(format!("msmr/robot/{ROBOT}/event"))
        .callback(move |sample| {
            let Ok(event) = serde_json::from_slice::<Value>(&sample.payload().to_bytes()) else {
                return;
            };
            if event["kind"] == "watchdog"
                && let (Some(stamp), Ok(mut h)) = (event["stamp_ns"].as_u64(), sink.lock())
            {
                h.watchdogs.push(stamp);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    let data = tempfile::tempdir()?;
    let mut stops = Vec::with_capacity(reps);
    for rep in 0..reps {
        let ms = one_kill(&agent_ep, &heard, data.path())
            .await
            .with_context(|| format!("repetition {}", rep + 1))?;
        stops.push(ms);
    }
    stops.sort_by(f64::total_cmp);
    let goal = WATCHDOG_MS + PERIOD_MS;
    let within = stops.iter().filter(|&&s| s <= goal).count();
    println!(
        "server SIGKILLed during teleop at 0.1 m/s, {reps} times: robot stopped (last command -> \
         watchdog tick) min {:.1} / median {:.1} / p95 {:.1} / max {:.1} ms; within {goal} ms: \
         {within} of {reps}",
        stops[0],
        quantile(&stops, 0.5),
        quantile(&stops, 0.95),
        stops[stops.len() - 1],
    );
    Ok(())
}
