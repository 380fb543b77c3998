//! The HTTP command API under load: `POST /api/robots/{id}/cmd` with auth on, on a real
//! `msmr-server` process relaying to a real `robot-agent run` process, driven by `wrk` (another
//! process, closed loop) with a Lua script for the body, the bearer token and per-status counts.
//! Beside it, the same load on a trivial axum handler in a child process of this benchmark (same
//! Tokio runtime settings as the server: multi-thread, one worker per core) that checks the
//! token, parses the JSON body and answers a small JSON object: the floor of HTTP on this
//! machine. And the fair baseline (the issue's): the same trivial handler that also decodes the
//! body into a `DriveCommand` and puts it on Zenoh, `express` as the server's relay does, to an
//! agent of its own: a second `robot-agent run` process of the same id, connected to the
//! baseline only, so that neither Zenoh network reaches the other (were they to meet, the
//! server would see two agents claim the robot and refuse the commands: the `other` column).
//! The floor of HTTP plus the relay. One operator token holds the robot's lease, so every
//! request uses it. `cpu%` is the target process's CPU time over the run (100 = one core),
//! `agent%` that of the agent receiving its commands, on the same two cores.
//!
//! Run: `cargo build --release --bins && cargo bench -p msmr-tests --bench http_api`
//! (20 s per run; `MSMR_BENCH_SECONDS=5` shortens it, `MSMR_BENCH_CONNECTIONS=64` runs only
//! the loads with 64 connections). `MSMR_BENCH_ROUNDS=N` (N > 1) runs the server and the fair
//! baseline in turns instead, N rounds of each per load (the first of the two alternating), so
//! that both meet the machine in the same state; it prints each round's ratio and the median
//! with its range, and the trivial handler once per load. Needs `wrk` on PATH
//! (`apt-get install -y wrk`); without it the benchmark says so and fails.

use anyhow::{Context, Result, anyhow, bail, ensure};
use axum::http::{HeaderMap, StatusCode};
use axum::routing::post;
use axum::{Json, Router};
use msmr_tests::bench::{
    OPERATOR, ProcUsage, ServerProc, env_count, load_average, median_range, spawn_agent,
};
use msmr_tests::{ChildGuard, free_port};
use proto::keys::KeySpace;
use proto::{DriveCommand, Message, RobotId};
use std::collections::HashMap;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const ROBOT: &str = "bench";
const TRIVIAL_FLAG: &str = "--trivial";
/// The fair baseline's flag: `--fair PORT ZENOH_ENDPOINT` (it listens on the endpoint).
const FAIR_FLAG: &str = "--fair";
const BODY: &str = r#"{"v": 0.05, "omega": 0.0, "source": "api"}"#;
/// wrk runs: (threads, connections).
const LOADS: [(u32, u32); 3] = [(1, 1), (2, 16), (2, 64)];

/// The load script: POST with the body and the token; counts statuses per thread and prints
/// one `BENCH key=value ...` line at the end (latencies in microseconds).
fn lua_script() -> String {
    format!(
        r#"wrk.method = "POST"
wrk.body = '{BODY}'
wrk.headers["Content-Type"] = "application/json"
wrk.headers["Authorization"] = "Bearer {OPERATOR}"
local threads = {{}}
function setup(thread) table.insert(threads, thread) end
function init(args) ok = 0; other = 0; first_other = "" end
function response(status, headers, body)
  if status == 200 then ok = ok + 1 else
    other = other + 1
    if first_other == "" then first_other = status .. " " .. body end
  end
end
function done(summary, latency, requests)
  local ok_n, other_n, sample = 0, 0, ""
  for _, t in ipairs(threads) do
    ok_n = ok_n + t:get("ok")
    other_n = other_n + t:get("other")
    local f = t:get("first_other")
    if f ~= "" and sample == "" then sample = f end
  end
  local e = summary.errors
  io.write(string.format("BENCH requests=%d duration_us=%d socket_errors=%d status_200=%d status_other=%d p50_us=%.1f p90_us=%.1f p99_us=%.1f max_us=%.1f\n",
    summary.requests, summary.duration, e.connect + e.read + e.write + e.timeout, ok_n, other_n,
    latency:percentile(50), latency:percentile(90), latency:percentile(99), latency.max))
  if sample ~= "" then io.write("BENCH_SAMPLE " .. sample .. "\n") end
end
"#
    )
}

/// One wrk run's figures.
struct Load {
    rps: f64,
    p50_us: f64,
    p90_us: f64,
    p99_us: f64,
    max_us: f64,
    ok: u64,
    other: u64,
    socket_errors: u64,
    sample: Option<String>,
    target_cpu_pct: f64,
    robot_cpu_pct: f64,
}

impl Load {
    /// The target's CPU time per request answered, microseconds.
    fn cpu_us_per_request(&self) -> f64 {
        self.target_cpu_pct / 100.0 * 1e6 / self.rps
    }
}

fn run_wrk(
    script: &std::path::Path,
    url: &str,
    (threads, connections): (u32, u32),
    seconds: u64,
    (target_pid, robot_pid): (u32, u32),
) -> Result<Load> {
    let before = ProcUsage::sample(target_pid)?;
    let robot_before = ProcUsage::sample(robot_pid)?;
    let started = Instant::now();
    let out = Command::new("wrk")
        .args([
            "-t",
            &threads.to_string(),
            "-c",
            &connections.to_string(),
            "-d",
            &format!("{seconds}s"),
            "--timeout",
            "5s",
            "-s",
        ])
        .arg(script)
        .arg(url)
        .stdin(Stdio::null())
        .output()
        .context("wrk")?;
    let elapsed = started.elapsed().as_secs_f64();
    let after = ProcUsage::sample(target_pid)?;
    let robot_after = ProcUsage::sample(robot_pid)?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    ensure!(
        out.status.success(),
        "wrk failed: {}\n{stdout}{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let line = stdout
        .lines()
        .find_map(|l| l.strip_prefix("BENCH "))
        .ok_or_else(|| anyhow!("no BENCH line in wrk's output:\n{stdout}"))?;
    let fields: HashMap<&str, f64> = line
        .split_whitespace()
        .filter_map(|kv| kv.split_once('='))
        .filter_map(|(k, v)| Some((k, v.parse().ok()?)))
        .collect();
    let f = |k: &str| {
        fields
            .get(k)
            .copied()
            .ok_or_else(|| anyhow!("wrk's BENCH line has no {k}: {line}"))
    };
    Ok(Load {
        rps: f("requests")? / (f("duration_us")? / 1e6),
        p50_us: f("p50_us")?,
        p90_us: f("p90_us")?,
        p99_us: f("p99_us")?,
        max_us: f("max_us")?,
        ok: f("status_200")? as u64,
        other: f("status_other")? as u64,
        socket_errors: f("socket_errors")? as u64,
        sample: stdout
            .lines()
            .find_map(|l| l.strip_prefix("BENCH_SAMPLE "))
            .map(str::to_owned),
        target_cpu_pct: 100.0 * (after.cpu_s - before.cpu_s) / elapsed,
        robot_cpu_pct: 100.0 * (robot_after.cpu_s - robot_before.cpu_s) / elapsed,
    })
}

/// The baselines' token check: the operator's bearer token, compared as bytes.
fn authorized(headers: &HeaderMap) -> Result<(), StatusCode> {
    let expected = format!("Bearer {OPERATOR}");
    match headers.get(axum::http::header::AUTHORIZATION) {
        Some(h) if h.as_bytes() == expected.as_bytes() => Ok(()),
        _ => Err(StatusCode::UNAUTHORIZED),
    }
}

/// The trivial handler: the token checked, the body parsed, a small JSON answer.
async fn trivial_cmd(
    headers: HeaderMap,
    Json(cmd): Json<serde_json::Value>,
) -> Result<Json<serde_json::Value>, StatusCode> {
    authorized(&headers)?;
    let (Some(v), Some(omega)) = (cmd["v"].as_f64(), cmd["omega"].as_f64()) else {
        return Err(StatusCode::UNPROCESSABLE_ENTITY);
    };
    Ok(Json(
        serde_json::json!({"accepted": true, "cmd": {"v": v, "omega": omega}}),
    ))
}

/// The trivial server (child process), until killed.
async fn trivial(port: &str) -> Result<()> {
    let app = Router::new().route("/api/robots/{id}/cmd", post(trivial_cmd));
    let listener = tokio::net::TcpListener::bind(format!("127.0.0.1:{port}")).await?;
    axum::serve(listener, app).await?;
    Ok(())
}

/// The fair baseline's handler: the token checked, the body decoded into a `DriveCommand`, put
/// on the robot's `cmd` key as the relay puts it (express, dropped under congestion), a small
/// JSON answer.
async fn fair_cmd(
    axum::extract::State(relay): axum::extract::State<(zenoh::Session, String)>,
    headers: HeaderMap,
    body: axum::body::Bytes,
) -> Result<Json<serde_json::Value>, StatusCode> {
    authorized(&headers)?;
    let mut cmd = DriveCommand::from_json(&body).map_err(|_| StatusCode::UNPROCESSABLE_ENTITY)?;
    cmd.sent_ns = Some(proto::clock::now_ns());
    let json = cmd
        .to_json()
        .map_err(|_| StatusCode::UNPROCESSABLE_ENTITY)?;
    let (session, key) = &relay;
    session
        .put(key.as_str(), json)
        .express(true)
        .priority(zenoh::qos::Priority::InteractiveHigh)
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .await
        .map_err(|_| StatusCode::SERVICE_UNAVAILABLE)?;
    Ok(Json(
        serde_json::json!({"accepted": true, "cmd": {"v": cmd.v, "omega": cmd.omega}}),
    ))
}

/// The fair baseline (child process), until killed: HTTP on `port`, Zenoh listening on
/// `endpoint` for the agent.
async fn fair(port: &str, endpoint: &str) -> Result<()> {
    let session = bus::open(&bus::ZenohSettings {
        listen: vec![endpoint.to_owned()],
        ..bus::ZenohSettings::default()
    })
    .await?;
    let key = KeySpace::default().cmd(&RobotId::new(ROBOT)?).to_string();
    let app = Router::new()
        .route("/api/robots/{id}/cmd", post(fair_cmd))
        .with_state((session, key));
    let listener = tokio::net::TcpListener::bind(format!("127.0.0.1:{port}")).await?;
    axum::serve(listener, app).await?;
    Ok(())
}

/// Waits until `url` answers the body with 200.
async fn wait_answering(http: &reqwest::Client, url: &str, body: &serde_json::Value) -> Result<()> {
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        let answer = http.post(url).bearer_auth(OPERATOR).json(body).send().await;
        if answer.is_ok_and(|a| a.status() == 200) {
            return Ok(());
        }
        ensure!(Instant::now() < until, "{url} did not answer");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == TRIVIAL_FLAG) {
        return trivial(args.get(i + 1).map_or("", String::as_str)).await;
    }
    if let Some(i) = args.iter().position(|a| a == FAIR_FLAG) {
        let port = args.get(i + 1).context("fair port")?;
        let endpoint = args.get(i + 2).context("fair endpoint")?;
        return fair(port, endpoint).await;
    }
    if !args.iter().any(|a| a == "--bench") {
        return Ok(()); // `cargo test --benches` only checks that it builds
    }
    if Command::new("wrk")
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_err()
    {
        bail!(
            "this benchmark needs the load generator wrk on PATH: `apt-get install -y wrk` \
             (Debian, Ubuntu), `brew install wrk` (macOS), or build https://github.com/wg/wrk"
        );
    }
    let seconds = env_count("MSMR_BENCH_SECONDS", 20);

    let server = ServerProc::spawn(0).await?;
    let agent = spawn_agent(ROBOT, &server.zenoh, 50)?;
    // The fair baseline and its own agent: a Zenoh network apart from the server's.
    let fair_zenoh = format!("tcp/127.0.0.1:{}", free_port()?);
    let fair_port = free_port()?;
    let fair_child = ChildGuard(
        Command::new(std::env::current_exe()?)
            .args([FAIR_FLAG, &fair_port.to_string(), &fair_zenoh])
            .stdin(Stdio::null())
            .spawn()?,
    );
    let fair_agent = spawn_agent(ROBOT, &fair_zenoh, 50)?;
    server.wait_online(&[ROBOT.to_string()]).await?;
    let body: serde_json::Value = serde_json::from_str(BODY)?;
    let path = format!("/api/robots/{ROBOT}/cmd");
    let (status, answer) = server.post(&path, OPERATOR, &body).await?;
    ensure!(status == 200, "first command: {status} {answer}");

    let trivial_port = free_port()?;
    let trivial_child = ChildGuard(
        Command::new(std::env::current_exe()?)
            .args([TRIVIAL_FLAG, &trivial_port.to_string()])
            .stdin(Stdio::null())
            .spawn()?,
    );
    let trivial_url = format!("http://127.0.0.1:{trivial_port}{path}");
    let fair_url = format!("http://127.0.0.1:{fair_port}{path}");
    wait_answering(&server.http, &trivial_url, &body).await?;
    wait_answering(&server.http, &fair_url, &body).await?;

    let dir = tempfile::tempdir()?;
    let script = dir.path().join("cmd.lua");
    std::fs::write(&script, lua_script())?;
    // (name, url, the target's pid, the pid of the agent its commands reach).
    let targets = [
        (
            "msmr-server POST /cmd",
            format!("{}{path}", server.base),
            server.pid(),
            agent.0.id(),
        ),
        (
            "trivial + zenoh put",
            fair_url,
            fair_child.0.id(),
            fair_agent.0.id(),
        ),
        (
            "trivial axum handler",
            trivial_url,
            trivial_child.0.id(),
            agent.0.id(),
        ),
    ];
    println!(
        "wrk, {seconds} s per run, closed loop; latencies from wrk (us); load average {}",
        load_average()
    );
    println!(
        "{:<24} {:>7} {:>10} {:>8} {:>8} {:>8} {:>9} {:>10} {:>7} {:>6} {:>6}",
        "target", "t x c", "req/s", "p50", "p90", "p99", "max", "200s", "other", "cpu%", "agent%"
    );
    // A short unreported run on each first: the first seconds of a fresh process (its
    // allocator, the agent's link, the CPU's clock) are not what it does once running.
    for (_, url, pid, robot) in &targets {
        run_wrk(&script, url, (1, 1), 2, (*pid, *robot))?;
    }
    // `MSMR_BENCH_CONNECTIONS=64` runs only the loads with that many connections (to profile one).
    let only = std::env::var("MSMR_BENCH_CONNECTIONS").ok();
    let loads = LOADS
        .into_iter()
        .filter(|(_, c)| only.as_deref().is_none_or(|o| o.trim() == c.to_string()));
    let rounds = env_count("MSMR_BENCH_ROUNDS", 1);
    for load in loads {
        if rounds <= 1 {
            for (name, url, pid, robot) in &targets {
                let r = run_wrk(&script, url, load, seconds, (*pid, *robot))?;
                print_row(name, load, &r);
            }
            continue;
        }
        let [server, fair, trivial] = &targets;
        let (mut ratios, mut server_us, mut fair_us) = (Vec::new(), Vec::new(), Vec::new());
        for round in 0..rounds {
            let order = if round % 2 == 0 {
                [server, fair]
            } else {
                [fair, server]
            };
            let mut rps = HashMap::new();
            for (name, url, pid, robot) in order {
                let r = run_wrk(&script, url, load, seconds, (*pid, *robot))?;
                print_row(name, load, &r);
                rps.insert(*name, (r.rps, r.cpu_us_per_request()));
            }
            let ((s_rps, s_us), (f_rps, f_us)) = (rps[server.0], rps[fair.0]);
            println!(
                "  round {}: server / fair baseline {:.2}x; CPU per request {s_us:.1} us / {f_us:.1} us",
                round + 1,
                s_rps / f_rps
            );
            ratios.push(s_rps / f_rps);
            server_us.push(s_us);
            fair_us.push(f_us);
        }
        let (ratio, lo, hi) = median_range(&mut ratios);
        let (s_us, s_lo, s_hi) = median_range(&mut server_us);
        let (f_us, f_lo, f_hi) = median_range(&mut fair_us);
        println!(
            "{}x{}: server / fair baseline, median of {rounds} rounds {ratio:.2}x ({lo:.2}-{hi:.2}x); \
             CPU per request: server {s_us:.1} us ({s_lo:.1}-{s_hi:.1}), fair baseline {f_us:.1} us \
             ({f_lo:.1}-{f_hi:.1})",
            load.0, load.1
        );
        let r = run_wrk(&script, &trivial.1, load, seconds, (trivial.2, trivial.3))?;
        print_row(trivial.0, load, &r);
    }
    println!("load average at the end: {}", load_average());
    Ok(())
}

/// One run's row of the table.
fn print_row(name: &str, load: (u32, u32), r: &Load) {
    println!(
        "{name:<24} {:>7} {:>10.0} {:>8.0} {:>8.0} {:>8.0} {:>9.0} {:>10} {:>7} {:>6.0} {:>6.0}",
        format!("{}x{}", load.0, load.1),
        r.rps,
        r.p50_us,
        r.p90_us,
        r.p99_us,
        r.max_us,
        r.ok,
        r.other + r.socket_errors,
        r.target_cpu_pct,
        r.robot_cpu_pct
    );
    if let Some(sample) = &r.sample {
        println!("  first non-200 answer: {sample}");
    }
}
