//! The hardware path end to end: a real `robot-agent emulate-mcu` process on a pseudo-terminal,
//! a real `robot-agent run --serial` process on its slave, and this test as a Zenoh peer.
//!
//! The contract: the agent pointed at the emulator's terminal drives the emulated robot as
//! `--sim` drives the same plant in-process, and a dead MCU puts the agent in `fault`. The same
//! command gives the same wheel speeds and joint angle:
//! - in the transient, one second after the command, within what the link's timing explains:
//!   the simulator's reading after a tick is the plant at the end of the 10 ms step it just
//!   took, the hardware's is the newest telemetry, sampled up to a telemetry period (5 ms)
//!   before the tick, so the serial run lags the simulated one by about 12 ms (observed: 0.01
//!   rad of a joint swinging at about 0.75 rad/s, 0.02 rad/s on the follower's wheels);
//!   both runs live in wall-clock time, so a busy machine that makes the loop drop ticks does
//!   not slow either robot down: the emulator steps its plant by the time elapsed, and the
//!   `--sim` agent's plant catches up the ticks lost (`LivePlant`; before it did, a loaded CI
//!   run left the simulated joint 0.026 rad behind);
//! - at steady state, three seconds after it, within the wire's resolution (1 mrad/s, 0.1 mrad)
//!   and a little (observed: under 1 mrad/s and 0.1 mrad).

use anyhow::{Context, Result, bail, ensure};
use msmr_tests::{ChildGuard, binary, free_port, zenoh_client_config};
use proto::state::Mode;
use proto::{Message, RobotState};
use std::io::{BufRead, BufReader};
use std::process::{ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};
use zenoh::Session;

type StateSub =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The front's command: 0.1 m/s on a 1/3 m radius turn.
const CMD_V_M_S: f64 = 0.1;
const CMD_OMEGA_RAD_S: f64 = 0.3;
/// When the runs are compared after the command's first tick, s, and how closely the wheel
/// speeds (rad/s; they turn at 1.3 to 2.9 rad/s) and the joint angle (rad) must agree then.
/// At 1 s the rear is mid-transient, its wheel commands swinging by about 1.5 rad/s per second
/// (the paper's law, which turns the rear the wrong way first): the serial path's readings
/// are up to a telemetry period old and each setpoint takes a frame, so the hardware path runs
/// a few milliseconds behind and its rear wheels differ by up to 0.1 rad/s (measured 0.06)
/// while the joint agrees within a milliradian. Settled, at 3 s, everything agrees to the
/// protocol's resolution.
const COMPARISONS: [Comparison; 2] = [
    Comparison {
        at_s: 1.0,
        wheel_tolerance_rad_s: 0.1,
        joint_tolerance_rad: 0.02,
    },
    Comparison {
        at_s: 3.0,
        wheel_tolerance_rad_s: 0.005,
        joint_tolerance_rad: 0.001,
    },
];

struct Comparison {
    at_s: f64,
    wheel_tolerance_rad_s: f64,
    joint_tolerance_rad: f64,
}

/// A running `emulate-mcu` process and its terminal.
struct EmulatorProcess {
    process: ChildGuard,
    device: String,
    /// Kept open: the emulator's stdout stays a live pipe for as long as it runs.
    _stdout: BufReader<ChildStdout>,
}

/// Starts the emulator and reads the `pty <device>` line it prints.
fn start_emulator() -> Result<EmulatorProcess> {
    let mut child = Command::new(binary("robot-agent")?)
        .args(["emulate-mcu", "--plant", "kinematic"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .spawn()
        .context("starting emulate-mcu")?;
    let stdout = child.stdout.take().context("emulator stdout")?;
    let process = ChildGuard(child);
    // Read the first line on a thread, so that an emulator that never prints fails the test
    // at a deadline instead of hanging it.
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut reader = BufReader::new(stdout);
        let mut line = String::new();
        let read = reader.read_line(&mut line).map(|_| line);
        // The receiver is gone only if the test already failed.
        tx.send((read, reader)).ok();
    });
    let (line, stdout) = rx
        .recv_timeout(Duration::from_secs(10))
        .context("emulate-mcu printed no device path within 10 s")?;
    let line = line.context("reading the emulator's stdout")?;
    let device = line
        .trim()
        .strip_prefix("pty ")
        .with_context(|| format!("unexpected first line {line:?}"))?
        .to_string();
    ensure!(
        std::path::Path::new(&device).exists(),
        "{device} does not exist"
    );
    Ok(EmulatorProcess {
        process,
        device,
        _stdout: stdout,
    })
}

/// A running agent and this test's Zenoh session to it.
struct Agent {
    process: ChildGuard,
    session: Session,
    state: StateSub,
    cmd_key: String,
}

async fn start_agent(id: &str, backend: &[&str]) -> Result<Agent> {
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut args = vec!["run", "--id", id];
    args.extend_from_slice(backend);
    args.extend_from_slice(&["--listen", &endpoint, "--no-multicast"]);
    let process = ChildGuard::spawn(&binary("robot-agent")?, &args)?;
    let session = zenoh::open(zenoh_client_config(&endpoint)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let state = session
        .declare_subscriber(format!("msmr/robot/{id}/state"))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut agent = Agent {
        process,
        session,
        state,
        cmd_key: format!("msmr/robot/{id}/cmd"),
    };
    // Zenoh retries the connection while the agent starts: wait for its first state.
    let first = next_state(&mut agent, Duration::from_secs(20)).await?;
    ensure!(first.mode == Mode::Idle, "{first:?}");
    Ok(agent)
}

async fn next_state(agent: &mut Agent, timeout: Duration) -> Result<RobotState> {
    if let Ok(Some(status)) = agent.process.0.try_wait() {
        bail!("the agent exited with {status}");
    }
    let sample = tokio::time::timeout(timeout, agent.state.recv_async())
        .await
        .context("no state in time")?
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(RobotState::from_json(&sample.payload().to_bytes())?)
}

async fn send_cmd(agent: &Agent, seq: u64) -> Result<()> {
    let payload = format!(
        r#"{{"v": {CMD_V_M_S}, "omega": {CMD_OMEGA_RAD_S}, "seq": {seq}, "source": "teleop"}}"#
    );
    agent
        .session
        .put(&agent.cmd_key, payload)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// What one run reports at a comparison instant, interpolated between the two states around
/// it.
#[derive(Debug, Clone, PartialEq)]
struct Outcome {
    /// Measured wheel speeds, module by module, (right, left), rad/s.
    wheel_rad_s: Vec<(f64, f64)>,
    /// Commanded wheel speeds of the front module, (right, left), rad/s.
    front_cmd_rad_s: (f64, f64),
    joint_rad: f64,
    mode: Mode,
}

/// Sends the command (its first copy alone, to learn the tick that applied it; then every
/// 20 ms, well inside the agent's 250 ms watchdog) and reads the states until every comparison
/// instant has passed; returns the outcome at each.
async fn drive(agent: &mut Agent) -> Result<Vec<Outcome>> {
    send_cmd(agent, 0).await?;
    let until = Instant::now() + Duration::from_secs(5);
    let t0_ns = loop {
        let s = next_state(agent, Duration::from_secs(5)).await?;
        if let Some(c) = s.last_cmd.filter(|c| c.seq == Some(0)) {
            break c.applied_ns;
        }
        ensure!(Instant::now() < until, "command 0 never applied: {s:?}");
    };
    let mut instants_ns = COMPARISONS
        .iter()
        .map(|c| t0_ns + (c.at_s * 1e9) as u64)
        .peekable();
    let mut outcomes = Vec::new();
    let mut seq = 1;
    let mut next_send = Instant::now();
    let mut before: Option<RobotState> = None;
    while let Some(&at_ns) = instants_ns.peek() {
        if Instant::now() >= next_send {
            send_cmd(agent, seq).await?;
            seq += 1;
            next_send += Duration::from_millis(20);
        }
        let s = next_state(agent, Duration::from_secs(2)).await?;
        ensure!(
            s.mode == Mode::Teleop,
            "left teleop before the comparison: {s:?}"
        );
        if s.stamp_ns >= at_ns {
            let b = before
                .as_ref()
                .context("no state before the comparison instant")?;
            outcomes.push(interpolate(b, &s, at_ns));
            instants_ns.next();
        }
        before = Some(s);
    }
    Ok(outcomes)
}

fn interpolate(a: &RobotState, b: &RobotState, at_ns: u64) -> Outcome {
    let span = b.stamp_ns.saturating_sub(a.stamp_ns).max(1) as f64;
    let f = (at_ns.saturating_sub(a.stamp_ns) as f64 / span).clamp(0.0, 1.0);
    let lerp = |x: f64, y: f64| x + f * (y - x);
    let wheel_rad_s = a
        .modules
        .iter()
        .zip(&b.modules)
        .map(|(ma, mb)| {
            (
                lerp(ma.wheel.right, mb.wheel.right),
                lerp(ma.wheel.left, mb.wheel.left),
            )
        })
        .collect();
    let front_cmd = b.modules[0].wheel_cmd.unwrap_or_default();
    Outcome {
        wheel_rad_s,
        front_cmd_rad_s: (front_cmd.right, front_cmd.left),
        joint_rad: lerp(a.joints[0].angle, b.joints[0].angle),
        mode: b.mode,
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn serial_agent_drives_the_emulated_robot_like_the_simulator() -> Result<()> {
    // The hardware path: emulator, then the agent on its terminal.
    let mut emulator = start_emulator()?;
    let mut serial = start_agent("serial-1", &["--serial", emulator.device.as_str()]).await?;
    let serial_run = drive(&mut serial).await?;
    eprintln!("serial: {serial_run:?}");

    // The wheels follow the command: the front's measured speeds are at its setpoints (its
    // command is constant, so its wheels settle within a few 30 ms time constants).
    for outcome in &serial_run {
        let (cmd_r, cmd_l) = outcome.front_cmd_rad_s;
        let (got_r, got_l) = outcome.wheel_rad_s[0];
        ensure!(
            cmd_r > 1.0 && cmd_r > cmd_l,
            "a left turn speeds the right wheel: {outcome:?}"
        );
        ensure!(
            (got_r - cmd_r).abs() < 0.005 && (got_l - cmd_l).abs() < 0.005,
            "front wheels do not follow their setpoints: {outcome:?}"
        );
    }

    // Killing the MCU puts the agent in fault, quickly.
    emulator.process.0.kill()?;
    emulator.process.0.wait()?;
    let killed = Instant::now();
    loop {
        let s = next_state(&mut serial, Duration::from_secs(2)).await?;
        if s.mode == Mode::Fault {
            ensure!(
                s.modules
                    .iter()
                    .all(|m| m.wheel_cmd.is_some_and(|w| w.right == 0.0 && w.left == 0.0)),
                "fault with wheels commanded: {s:?}"
            );
            break;
        }
        // The drive's telemetry timeout is 100 ms (its exact detection is tested against the
        // emulator in `robot-agent/tests/serial_drive.rs`); a loose bound here, the time printed.
        ensure!(
            killed.elapsed() < Duration::from_secs(2),
            "no fault within 2 s of the emulator's death: {s:?}"
        );
    }
    let to_fault = killed.elapsed();
    eprintln!("agent in fault {to_fault:?} after the emulator was killed");
    let status = serial.process.terminate()?;
    ensure!(status.success(), "serial agent exited with {status}");

    // The same command through the in-process simulator.
    let mut sim = start_agent("sim-1", &["--sim", "kinematic"]).await?;
    let sim_run = drive(&mut sim).await?;
    eprintln!("sim:    {sim_run:?}");
    let status = sim.process.terminate()?;
    ensure!(status.success(), "sim agent exited with {status}");

    for ((c, serial), sim) in COMPARISONS.iter().zip(&serial_run).zip(&sim_run) {
        let at = c.at_s;
        for (k, (s, m)) in serial.wheel_rad_s.iter().zip(&sim.wheel_rad_s).enumerate() {
            let tolerance = c.wheel_tolerance_rad_s;
            ensure!(
                (s.0 - m.0).abs() < tolerance && (s.1 - m.1).abs() < tolerance,
                "module {k} wheels at {at} s: serial {s:?}, sim {m:?} (tolerance {tolerance})"
            );
        }
        ensure!(
            (serial.joint_rad - sim.joint_rad).abs() < c.joint_tolerance_rad,
            "joint at {at} s: serial {} rad, sim {} rad (tolerance {})",
            serial.joint_rad,
            sim.joint_rad,
            c.joint_tolerance_rad
        );
        ensure!(serial.mode == Mode::Teleop && sim.mode == Mode::Teleop);
    }
    Ok(())
}
