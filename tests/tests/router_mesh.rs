//! A fleet across two Zenoh routers: two `zenohd` processes on loopback, linked; a robot
//! connected to the first, the server to the second (and, for comparison in the same run,
//! straight to a second robot). The fleet must work unchanged through the mesh: both robots
//! online, commands applied. The one-way cost of the extra hops is printed: each command's
//! `sent_ns` (this test, just before `POST /cmd`) to the agent's `last_cmd.received_ns`.
//!
//! Needs `zenohd` of the workspace's Zenoh version (the test command installs it with `cargo
//! install zenohd --locked`); `MSMR_ZENOHD` names another binary.

use anyhow::{Context, Result, ensure};
use msmr_tests::{ChildGuard, binary, free_port, spawn_sim_agent};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const OPERATOR: &str = "mesh-operator-token";
const VIEWER: &str = "mesh-viewer-token";
const PATIENCE: Duration = Duration::from_secs(30);
const COMMANDS: u64 = 40;

fn zenohd() -> Result<PathBuf> {
    if let Ok(path) = std::env::var("MSMR_ZENOHD") {
        return Ok(path.into());
    }
    let cargo_bin = std::env::var("CARGO_HOME")
        .map(PathBuf::from)
        .or_else(|_| std::env::var("HOME").map(|h| PathBuf::from(h).join(".cargo")))
        .map(|home| home.join("bin/zenohd"));
    if let Ok(path) = cargo_bin
        && path.exists()
    {
        return Ok(path);
    }
    let found = Command::new("sh")
        .args(["-c", "command -v zenohd"])
        .output()?;
    ensure!(
        found.status.success(),
        "zenohd is missing: run ./scripts/test.sh, which installs it (cargo install zenohd)"
    );
    Ok(String::from_utf8(found.stdout)?.trim().into())
}

fn router(listen: &str, connect: Option<&str>) -> Result<ChildGuard> {
    let mut command = Command::new(zenohd()?);
    command
        .args(["--listen", listen, "--no-multicast-scouting"])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null());
    if let Some(peer) = connect {
        command.args(["--connect", peer]);
    }
    Ok(ChildGuard(command.spawn().context("zenohd")?))
}

async fn get(http: &reqwest::Client, url: String) -> Result<Value> {
    Ok(http
        .get(url)
        .bearer_auth(VIEWER)
        .send()
        .await?
        .json()
        .await?)
}

/// One-way latencies of `COMMANDS` commands to `robot`, ns, each applied before the next.
async fn latencies(http: &reqwest::Client, base: &str, robot: &str) -> Result<Vec<u64>> {
    let mut out = Vec::new();
    for seq in 1..=COMMANDS {
        let sent_ns = proto::clock::now_ns();
        let body = json!({"v": 0.05, "omega": 0.0, "seq": seq, "sent_ns": sent_ns});
        let answer = http
            .post(format!("{base}/api/robots/{robot}/cmd"))
            .bearer_auth(OPERATOR)
            .json(&body)
            .send()
            .await?;
        ensure!(
            answer.status() == 200,
            "{robot}: command {seq}: {}",
            answer.status()
        );
        let until = Instant::now() + PATIENCE;
        loop {
            let state = get(http, format!("{base}/api/robots/{robot}/state")).await?;
            if state["last_cmd"]["seq"] == seq {
                let received = state["last_cmd"]["received_ns"]
                    .as_u64()
                    .context("received_ns")?;
                out.push(received.saturating_sub(sent_ns));
                break;
            }
            ensure!(
                Instant::now() < until,
                "{robot}: command {seq} never applied"
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }
    Ok(out)
}

fn median_us(mut ns: Vec<u64>) -> (f64, f64) {
    ns.sort_unstable();
    let at = |q: f64| ns[((ns.len() - 1) as f64 * q).round() as usize] as f64 / 1e3;
    (at(0.5), at(0.9))
}

#[tokio::test(flavor = "multi_thread")]
async fn a_fleet_across_two_routers_works_unchanged() -> Result<()> {
    let (a, b, direct, http_port) = (free_port()?, free_port()?, free_port()?, free_port()?);
    let (router_a, router_b) = (format!("tcp/127.0.0.1:{a}"), format!("tcp/127.0.0.1:{b}"));
    let _a = router(&router_a, None)?;
    let _b = router(&router_b, Some(&router_a))?;
    // Robots on router A; one more straight on its own endpoint, for comparison.
    let _meshed = spawn_sim_agent("mesh-1", &["--connect", &router_a])?;
    let direct_ep = format!("tcp/127.0.0.1:{direct}");
    let _direct = spawn_sim_agent("direct-1", &["--listen", &direct_ep])?;
    let data = tempfile::tempdir()?;
    let _server = ChildGuard(
        Command::new(binary("msmr-server")?)
            .args([
                "--bind",
                &format!("127.0.0.1:{http_port}"),
                "--sim-robots",
                "0",
            ])
            .args([
                "--no-multicast",
                "--connect",
                &router_b,
                "--connect",
                &direct_ep,
            ])
            .arg("--data-dir")
            .arg(data.path())
            .env("MSMR_OPERATOR_TOKEN", OPERATOR)
            .env("MSMR_VIEWER_TOKEN", VIEWER)
            .env("RUST_LOG", "error")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()?,
    );
    let base = format!("http://127.0.0.1:{http_port}");
    let http = reqwest::Client::new();
    let until = Instant::now() + PATIENCE;
    loop {
        let online = |robots: &Value, id: &str| {
            robots.as_array().is_some_and(|l| {
                l.iter()
                    .any(|r| r["id"] == id && r["online"] == true && r["mode"].is_string())
            })
        };
        if let Ok(robots) = get(&http, format!("{base}/api/robots")).await
            && online(&robots, "mesh-1")
            && online(&robots, "direct-1")
        {
            break;
        }
        ensure!(
            Instant::now() < until,
            "the robots never came online through the mesh"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // Its description answers through both routers too.
    let info = get(&http, format!("{base}/api/robots/mesh-1/info")).await?;
    ensure!(info["robot"] == "mesh-1", "info through the mesh: {info}");

    let (mesh_p50, mesh_p90) = median_us(latencies(&http, &base, "mesh-1").await?);
    let (direct_p50, direct_p90) = median_us(latencies(&http, &base, "direct-1").await?);
    println!(
        "command one-way (sent_ns -> agent received_ns), {COMMANDS} each: through two routers \
         p50 {mesh_p50:.0} us, p90 {mesh_p90:.0} us; direct p50 {direct_p50:.0} us, p90 \
         {direct_p90:.0} us; the hops cost {:.0} us at the median",
        mesh_p50 - direct_p50
    );
    Ok(())
}
