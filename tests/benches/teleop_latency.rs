//! Teleop latency through the server, end to end across processes: a `DriveCommand` text frame
//! on the teleop WebSocket of a real `msmr-server` process, relayed on Zenoh to a real
//! `robot-agent run` process, to the agent's `received_ns` (echoed in its state's `last_cmd`,
//! read back on the telemetry WebSocket). Beside it in the same run, at the same rate: the raw
//! Zenoh one-way floor (a bare publisher here, a bare subscriber in a child process).
//! Goal: the teleop p99 within 1.5 times the floor's p99, with 1 and with 50 robots online.
//!
//! Cases:
//! - `1`: the server and the commanded agent only.
//! - `50`: 49 more robots as the server sees them on the network, from one child process: each
//!   its own Zenoh session (client mode, connected to the server), with a liveliness token, an
//!   `info` queryable, a `cmd` subscriber and a 2-module `RobotState` at 50 Hz (staggered), so
//!   the server tracks, fans out and records 2,450 more states a second. The fakes have no
//!   control loops: 49 real ones (SCHED_FIFO, spinning 200 us before each tick) would load this
//!   2-core machine in a way the robots' own computers spare a real server.
//! - `sim49`: the other way, for comparison: `--sim-robots 49` inside the server process,
//!   control loops and all.
//! - `flood`: a second `robot-agent` process (`flooded`), whose teleop socket another client
//!   floods with 10,000 frames a second all through the run: the measured operator's latency
//!   while the server sheds someone else's flood.
//!
//! Run: `cargo build --release --bins && cargo bench -p msmr-tests --bench teleop_latency`
//! (5,000 commands at 50 Hz per case, 100 s each; `MSMR_BENCH_COMMANDS=500` shortens it,
//! `MSMR_BENCH_CASES=1,50` picks cases).

#[path = "support/fleet.rs"]
mod fleet;
#[path = "support/teleop.rs"]
mod teleop;

use anyhow::{Context, Result};
use futures_util::{SinkExt, StreamExt};
use msmr_tests::ChildGuard;
use msmr_tests::bench::{
    Floor, ProcUsage, ServerProc, Summary, env_count, floor_echo, load_average, spawn_agent,
};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use teleop::{Run, send};
use tokio::time::Instant;

/// The commanded robot.
const ROBOT: &str = "bench";
/// Its state rate: fast enough that nearly every command shows up in some state's `last_cmd`.
const AGENT_STATE_HZ: u32 = 200;
/// One command every 20 ms.
const PERIOD: Duration = Duration::from_millis(20);
/// Commands sent (and not counted) before the measured ones.
const WARMUP_COMMANDS: u64 = 50;
/// Where warm-up commands' `seq` starts, far from the measured ones.
const WARMUP_SEQ: u64 = 1 << 40;
/// The other robots of the 50-robot cases.
const OTHERS: usize = 49;
/// The child-process flag that runs the fake fleet.
const FLEET_FLAG: &str = "--fleet";

#[derive(Debug, Clone, Copy, PartialEq)]
enum Others {
    None,
    Fleet,
    Sim,
    Flood,
}

struct Case {
    key: &'static str,
    name: &'static str,
    others: Others,
}

const CASES: [Case; 4] = [
    Case {
        key: "1",
        name: "1 robot",
        others: Others::None,
    },
    Case {
        key: "50",
        name: "50 robots (agent + 49 on the wire)",
        others: Others::Fleet,
    },
    Case {
        key: "sim49",
        name: "50 robots (agent + --sim-robots 49)",
        others: Others::Sim,
    },
    Case {
        key: "flood",
        name: "1 robot, another robot's socket flooded at 10,000 frames/s",
        others: Others::Flood,
    },
];
/// The flooded robot of the `flood` case.
const FLOODED: &str = "flooded";
/// Frames a second the flood sends.
const FLOOD_RATE: u64 = 10_000;

struct Outcome {
    teleop: Summary,
    floor: Summary,
    sent: u64,
    errors: u64,
    server_cpu_pct: f64,
    server_hwm_mib: f64,
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let arg = |i: usize| args.get(i).cloned().unwrap_or_default();
    if let Some(i) = args.iter().position(|a| a == Floor::ECHO_FLAG) {
        return floor_echo(&arg(i + 1)).await;
    }
    if let Some(i) = args.iter().position(|a| a == FLEET_FLAG) {
        let n = arg(i + 2).parse().context("fleet size")?;
        return fleet::run(&arg(i + 1), n).await;
    }
    if !args.iter().any(|a| a == "--bench") {
        return Ok(()); // `cargo test --benches` only checks that it builds
    }
    let commands = env_count("MSMR_BENCH_COMMANDS", 5_000);
    let chosen = std::env::var("MSMR_BENCH_CASES").unwrap_or_else(|_| "1,50,sim49,flood".into());
    let mut results = Vec::new();
    for case in CASES
        .iter()
        .filter(|c| chosen.split(',').any(|k| k.trim() == c.key))
    {
        println!(
            "== {}: {commands} commands at 50 Hz; load average {}",
            case.name,
            load_average()
        );
        let outcome = run_case(case, commands)
            .await
            .with_context(|| case.name.to_string())?;
        results.push((case, outcome));
    }
    println!();
    println!(
        "{commands} commands per case at 50 Hz; teleop = WebSocket send -> agent received_ns; \
         load average at the end {}",
        load_average()
    );
    for (case, o) in &results {
        println!(
            "{}",
            o.floor.row(&format!("[{}] raw zenoh floor", case.key))
        );
        println!(
            "{}",
            o.teleop
                .row(&format!("[{}] teleop ws -> received_ns", case.key))
        );
        println!(
            "[{}] p99 ratio {:.2} (goal <= 1.5); {} of {} commands seen in last_cmd, {} refused; \
             server CPU {:.1}% of a core, VmHWM {:.1} MiB",
            case.key,
            o.teleop.p99_us / o.floor.p99_us,
            o.teleop.n,
            o.sent,
            o.errors,
            o.server_cpu_pct,
            o.server_hwm_mib,
        );
    }
    Ok(())
}

async fn run_case(case: &Case, commands: u64) -> Result<Outcome> {
    let sim = if case.others == Others::Sim {
        OTHERS
    } else {
        0
    };
    let mut server = ServerProc::spawn(sim).await?;
    let _agent = spawn_agent(ROBOT, &server.zenoh, AGENT_STATE_HZ)?;
    let mut ids = vec![ROBOT.to_string()];
    let _fleet = match case.others {
        Others::None => None,
        Others::Flood => {
            ids.push(FLOODED.to_string());
            Some(spawn_agent(FLOODED, &server.zenoh, 50)?)
        }
        Others::Sim => {
            ids.extend((1..=OTHERS).map(|i| format!("sim-{i}")));
            None
        }
        Others::Fleet => {
            ids.extend((1..=OTHERS).map(|i| format!("fleet-{i}")));
            let child = Command::new(std::env::current_exe()?)
                .args([FLEET_FLAG, &server.zenoh, &OTHERS.to_string()])
                .stdin(Stdio::null())
                .spawn()?;
            Some(ChildGuard(child))
        }
    };
    server.wait_online(&ids).await?;
    let floor = Floor::start().await?;
    let (mut telemetry, mut teleop) = teleop::connect(&server, ROBOT).await?;
    let flooded = Arc::new(AtomicU64::new(0));
    let mut flood = match case.others {
        Others::Flood => {
            let (_, socket) = teleop::connect(&server, FLOODED).await?;
            Some(flood_socket(socket, FLOOD_RATE, flooded.clone()))
        }
        _ => None,
    };

    let mut run = Run::new(usize::try_from(commands)?);
    // Warm-up: the lease, the robot's description, every connection's buffers.
    let mut next = Instant::now();
    for seq in WARMUP_SEQ..WARMUP_SEQ + WARMUP_COMMANDS {
        send(&mut teleop, seq).await?;
        next += PERIOD;
        run.listen_until(next, &mut telemetry, &mut teleop).await?;
    }
    run.errors = 0;
    let before = ProcUsage::sample(server.pid())?;
    let started = Instant::now();
    for seq in 0..commands {
        let t = send(&mut teleop, seq).await?;
        floor.put().await?;
        run.sent_at(seq, t);
        next += PERIOD;
        run.listen_until(next, &mut telemetry, &mut teleop).await?;
    }
    // The last commands' states.
    run.listen_until(
        Instant::now() + Duration::from_millis(300),
        &mut telemetry,
        &mut teleop,
    )
    .await?;
    let after = ProcUsage::sample(server.pid())?;
    let elapsed = started.elapsed().as_secs_f64();
    if let Some(flood) = flood.as_mut() {
        flood.abort_all();
        println!(
            "the flood sent {} frames to {FLOODED} ({:.0} a second)",
            flooded.load(Ordering::Relaxed),
            flooded.load(Ordering::Relaxed) as f64 / elapsed
        );
    }
    let floor = floor.finish().await?;
    teleop.close(None).await.ok();
    telemetry.close(None).await.ok();
    let status = server.stop()?;
    if !status.success() {
        println!("note: msmr-server exited with {status}");
    }
    Ok(Outcome {
        teleop: Summary::of(run.latencies()),
        floor: Summary::of(floor),
        sent: commands,
        errors: run.errors,
        server_cpu_pct: 100.0 * (after.cpu_s - before.cpu_s) / elapsed,
        server_hwm_mib: after.hwm_kib as f64 / 1024.0,
    })
}

/// Floods `socket` (a teleop socket of another robot) with `rate` command frames a second, in
/// bursts every 10 ms, reading whatever the server answers so that its side never backs up,
/// until the task is aborted. Counts the frames sent into `sent`.
fn flood_socket(
    socket: teleop::Socket,
    rate: u64,
    sent: std::sync::Arc<std::sync::atomic::AtomicU64>,
) -> tokio::task::JoinSet<()> {
    let burst_period = std::time::Duration::from_millis(10);
    let per_burst = rate * burst_period.as_millis() as u64 / 1000;
    let (mut tx, mut rx) = socket.split();
    let mut tasks = tokio::task::JoinSet::new();
    tasks.spawn(async move { while let Some(Ok(_)) = rx.next().await {} });
    tasks.spawn(async move {
        let mut tick = tokio::time::interval(burst_period);
        let mut seq = 0u64;
        loop {
            tick.tick().await;
            for _ in 0..per_burst {
                seq += 1;
                let frame = format!(r#"{{"v": 0.08, "omega": 0.1, "seq": {seq}}}"#);
                if tx
                    .feed(tokio_tungstenite::tungstenite::Message::text(frame))
                    .await
                    .is_err()
                {
                    return;
                }
            }
            if tx.flush().await.is_err() {
                return;
            }
            sent.store(seq, std::sync::atomic::Ordering::Relaxed);
        }
    });
    tasks
}
