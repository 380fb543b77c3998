//! A real `robot-agent run` process and this test as a separate Zenoh peer on loopback.

use anyhow::{Context, Result, ensure};
use msmr_tests::{ChildGuard, free_port, zenoh_client_config};
use proto::{Event, Message, RobotInfo, RobotState};
use std::time::{Duration, Instant};
use zenoh::Session;

struct Agent {
    process: ChildGuard,
    session: Session,
}

async fn start_agent(id: &str) -> Result<Agent> {
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let process = msmr_tests::spawn_sim_agent(id, &["--listen", &endpoint])?;
    // Connect (zenoh retries the connection while the agent starts) and wait for its token.
    let session = zenoh::open(zenoh_client_config(&endpoint)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let alive = format!("msmr/robot/{id}/alive");
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        let replies = session
            .liveliness()
            .get(&alive)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if replies.recv_async().await.is_ok() {
            break;
        }
        ensure!(
            Instant::now() < until,
            "agent {id} never declared its liveliness token"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Ok(Agent { process, session })
}

async fn next<T: Message>(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) -> Result<T> {
    let sample = tokio::time::timeout(Duration::from_secs(5), sub.recv_async())
        .await
        .context("timed out")?
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(T::from_json(&sample.payload().to_bytes())?)
}

/// Reads states until `done` holds (or times out).
async fn state_until(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    what: &str,
    done: impl Fn(&RobotState) -> bool,
) -> Result<RobotState> {
    let until = Instant::now() + Duration::from_secs(10);
    loop {
        let s: RobotState = next(sub).await?;
        if done(&s) {
            return Ok(s);
        }
        ensure!(
            Instant::now() < until,
            "timed out waiting for {what}; last state {s:?}"
        );
    }
}

/// Reads every state stamped before `until_ns` (the test and the agent share the system
/// clock), and then one after it: `each` must hold for every one of them.
async fn states_through(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    until_ns: u64,
    what: &str,
    each: impl Fn(&RobotState) -> bool,
) -> Result<usize> {
    let mut seen = 0;
    loop {
        let s: RobotState = next(sub).await?;
        seen += 1;
        ensure!(each(&s), "{what}: {s:?}");
        if s.stamp_ns > until_ns {
            return Ok(seen);
        }
    }
}

/// Two state periods (50 Hz), ns: what a state may lag behind what caused it.
const TWO_STATES_NS: u64 = 40_000_000;

/// Asks the agent's `info` queryable.
async fn query_info(session: &Session, id: &str) -> Result<RobotInfo> {
    let replies = session
        .get(format!("msmr/robot/{id}/info"))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let reply = replies
        .recv_async()
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sample = reply.result().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok(RobotInfo::from_json(&sample.payload().to_bytes())?)
}

/// A subscriber of the robot's states.
async fn states(
    session: &Session,
    id: &str,
) -> Result<zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>> {
    session
        .declare_subscriber(format!("msmr/robot/{id}/state"))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
}

async fn put(session: &Session, key: &str, payload: &str) -> Result<()> {
    session
        .put(key, payload.to_string())
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// A put that waits out congestion rather than being dropped (a put's default), for a test that
/// counts what each put causes: on a busy machine Zenoh's queue may not drain within the 1 ms
/// a dropping put waits, most of all for a payload in fragments.
async fn put_every_one(session: &Session, key: &str, payload: &str) -> Result<()> {
    session
        .put(key, payload.to_string())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
}

#[tokio::test(flavor = "multi_thread")]
async fn agent_over_zenoh() -> Result<()> {
    let id = "e2e-agent";
    let mut agent = start_agent(id).await?;
    let s = &agent.session;
    let state_sub = states(s, id).await?;
    let event_sub = s
        .declare_subscriber(format!("msmr/robot/{id}/event"))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let cmd_key = format!("msmr/robot/{id}/cmd");

    // State arrives at the set rate (50 Hz: stamps 20 ms apart, median of 50) with the fields.
    // `seq` counts published states (a gap would be a lost state) and no control tick is
    // published twice.
    let mut stamps = Vec::new();
    let mut seqs = Vec::new();
    for _ in 0..50 {
        let st: RobotState = next(&state_sub).await?;
        ensure!(st.robot.as_str() == id && st.modules.len() == 2 && st.joints.len() == 1);
        stamps.push(st.stamp_ns);
        seqs.push(st.seq);
    }
    ensure!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "state seq does not count published states: {seqs:?}"
    );
    ensure!(
        stamps.windows(2).all(|w| w[1] > w[0]),
        "a control tick was published twice: {stamps:?}"
    );
    let mut gaps: Vec<u64> = stamps.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_unstable();
    let median_ms = gaps[gaps.len() / 2] as f64 / 1e6;
    ensure!(
        (15.0..25.0).contains(&median_ms),
        "median state period {median_ms} ms"
    );

    // The info queryable answers with the contract's RobotInfo.
    let info = query_info(s, id).await?;
    ensure!(
        info.modules == 2 && info.gains.kp == 1.0 && info.limits.watchdog_ms == 250,
        "{info:?}"
    );

    // A command changes the wheel speeds and is echoed with its seq.
    for seq in 0..20u64 {
        put(
            s,
            &cmd_key,
            &format!(r#"{{"v": 0.1, "omega": 0.0, "seq": {seq}, "source": "teleop"}}"#),
        )
        .await?;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let st = state_until(&state_sub, "the command to move the wheels", |st| {
        st.modules[0].wheel.right > 1.0 && st.last_cmd.is_some_and(|c| c.seq == Some(19))
    })
    .await?;
    ensure!(st.mode == proto::state::Mode::Teleop, "{st:?}");
    let last = st.last_cmd.context("last_cmd")?;

    // Silence trips the watchdog within 250 ms plus one control period (agent clock to agent
    // clock: the watchdog event's stamp against the last command's received_ns).
    let st = state_until(&state_sub, "the watchdog", |st| {
        st.mode == proto::state::Mode::Watchdog
    })
    .await?;
    ensure!(
        st.cmd.v == 0.0
            && st
                .modules
                .iter()
                .all(|m| m.wheel_cmd.is_some_and(|w| w.right == 0.0 && w.left == 0.0))
    );
    let until = Instant::now() + Duration::from_secs(5);
    let tripped = loop {
        let e: Event = next(&event_sub).await?;
        if e.kind.as_str() == "watchdog" {
            break e.stamp_ns;
        }
        ensure!(Instant::now() < until, "no watchdog event");
    };
    // Never before the watchdog time; after it by at most a control period on an idle
    // machine (tested to the tick on simulated time in `robot-agent/tests/loop_core.rs`), here
    // with room for a busy one. The figure is printed.
    let after_ms = (tripped - last.received_ns) as f64 / 1e6;
    println!("the watchdog tripped {after_ms:.1} ms after the last command");
    ensure!(
        (250.0..=400.0).contains(&after_ms),
        "watchdog tripped {after_ms} ms after the last command"
    );

    // Bad payloads change nothing and are reported: every state from the first bad put to
    // two periods after the last is stopped, by the last good command.
    let stopped_by_19 = |st: &RobotState| {
        matches!(
            st.mode,
            proto::state::Mode::Watchdog | proto::state::Mode::Idle
        ) && st.last_cmd.is_some_and(|c| c.seq == Some(19))
            && st
                .modules
                .iter()
                .all(|m| m.wheel_cmd.is_some_and(|w| w.right == 0.0 && w.left == 0.0))
    };
    // (States queued before the watchdog state read above are from before the bad puts.)
    while let Ok(Some(_)) = state_sub.try_recv() {}
    for bad in [
        r#"{"v": NaN, "omega": 0}"#,
        "not json",
        r#"{"v": "fast", "omega": 0}"#,
        r#"{"omega": 0.1}"#,
        r#"{"v": 1e999, "omega": 0}"#,
    ] {
        put_every_one(s, &cmd_key, bad).await?;
    }
    put_every_one(s, &cmd_key, &"x".repeat(100_000)).await?;
    let mut bad_events = 0;
    let until = Instant::now() + Duration::from_secs(5);
    while bad_events < 6 && Instant::now() < until {
        let e: Event = next(&event_sub).await?;
        if e.kind.as_str() == "bad_input" {
            bad_events += 1;
        }
    }
    ensure!(
        bad_events == 6,
        "{bad_events} bad_input events for 6 bad payloads"
    );
    states_through(
        &state_sub,
        proto::clock::now_ns() + TWO_STATES_NS,
        "a bad payload changed the robot",
        stopped_by_19,
    )
    .await?;

    // E-stop latches over commands until released.
    put(
        s,
        &format!("msmr/robot/{id}/estop"),
        r#"{"engage": true, "source": "test"}"#,
    )
    .await?;
    for seq in 100..110u64 {
        put(
            s,
            &cmd_key,
            &format!(r#"{{"v": 0.1, "omega": 0.0, "seq": {seq}}}"#),
        )
        .await?;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let last_put_ns = proto::clock::now_ns();
    state_until(&state_sub, "estop", |st| {
        st.mode == proto::state::Mode::Estop
    })
    .await?;
    // From the e-stop on, through every command put after it and two periods more: stopped,
    // and none of those commands ever applied.
    let seen = states_through(
        &state_sub,
        last_put_ns + TWO_STATES_NS,
        "a command moved the e-stopped robot",
        |st| {
            st.mode == proto::state::Mode::Estop
                && st.last_cmd.is_none_or(|c| c.seq < Some(100))
                && st
                    .modules
                    .iter()
                    .all(|m| m.wheel_cmd.is_some_and(|w| w.right == 0.0 && w.left == 0.0))
        },
    )
    .await?;
    ensure!(seen >= 2, "only {seen} states seen after the e-stop");
    put(
        s,
        &format!("msmr/robot/{id}/estop"),
        r#"{"engage": false, "source": "test"}"#,
    )
    .await?;
    state_until(&state_sub, "release", |st| {
        st.mode == proto::state::Mode::Idle
    })
    .await?;

    // Gains change live, and invalid gains are refused (said in an event) and change nothing.
    put_every_one(
        s,
        &format!("msmr/robot/{id}/gains"),
        r#"{"kp": -1, "ki": 0, "kd": 0}"#,
    )
    .await?;
    let until = Instant::now() + Duration::from_secs(5);
    loop {
        let e: Event = next(&event_sub).await?;
        if e.kind.as_str() == "bad_input" && e.detail.starts_with("gains") {
            break;
        }
        ensure!(
            Instant::now() < until,
            "no bad_input event for the invalid gains"
        );
    }
    let info = query_info(s, id).await?;
    ensure!(info.gains.kp == 1.0, "invalid gains were applied: {info:?}");
    put(
        s,
        &format!("msmr/robot/{id}/gains"),
        r#"{"kp": 0.35, "ki": 5e-05, "kd": 0.0}"#,
    )
    .await?;
    let until = Instant::now() + Duration::from_secs(5);
    loop {
        let info = query_info(s, id).await?;
        if info.gains.kp == 0.35 {
            break;
        }
        ensure!(info.gains.kp == 1.0, "invalid gains were applied: {info:?}");
        ensure!(Instant::now() < until, "gains never applied");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    // SIGTERM: the agent exits cleanly.
    let status = agent.process.terminate()?;
    ensure!(status.success(), "agent exited with {status}");
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn killing_the_agent_removes_its_liveliness_token() -> Result<()> {
    let id = "e2e-killed";
    let mut agent = start_agent(id).await?;
    let alive = agent
        .session
        .liveliness()
        .declare_subscriber(format!("msmr/robot/{id}/alive"))
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let first = tokio::time::timeout(Duration::from_secs(5), alive.recv_async())
        .await?
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    ensure!(first.kind() == zenoh::sample::SampleKind::Put);
    agent.process.0.kill()?;
    agent.process.0.wait()?;
    // Zenoh's default lease is 10 s; the token must go within it (plus a little).
    let gone = tokio::time::timeout(Duration::from_secs(15), alive.recv_async())
        .await?
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    ensure!(gone.kind() == zenoh::sample::SampleKind::Delete);
    Ok(())
}

/// A simulated robot lives in wall-clock time: a `--sim` agent whose process is stopped three
/// times for 40 ms (the control loop drops ticks, as on a loaded machine) still travels as far
/// as its speed and its states' stamps say. Before the plant caught up the ticks lost, it
/// travelled about a fifth short over this window.
#[tokio::test(flavor = "multi_thread")]
async fn a_stalled_sim_agent_keeps_pace_with_the_clock() -> Result<()> {
    const V_M_S: f64 = 0.1;
    let id = "e2e-stalled";
    let agent = start_agent(id).await?;
    let s = &agent.session;
    let state_sub = states(s, id).await?;
    let cmd_key = format!("msmr/robot/{id}/cmd");
    // Commands every 20 ms, well inside the 250 ms watchdog, on a task of their own.
    let (stop, mut stopped) = tokio::sync::oneshot::channel::<()>();
    let sender = {
        let (s, key) = (s.clone(), cmd_key.clone());
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(20));
            for seq in 0u64.. {
                tokio::select! {
                    _ = &mut stopped => break,
                    _ = tick.tick() => {}
                }
                let cmd =
                    format!(r#"{{"v": {V_M_S}, "omega": 0.0, "seq": {seq}, "source": "teleop"}}"#);
                put(&s, &key, &cmd).await?;
            }
            anyhow::Ok(())
        })
    };
    let front_moves = |st: &RobotState| (st.modules[0].v - V_M_S).abs() < 1e-3;
    let start = state_until(&state_sub, "the front at speed", front_moves).await?;

    let pid = agent.process.0.id().to_string();
    let signal = |sig: &str| {
        let status = std::process::Command::new("kill")
            .args([sig, &pid])
            .status()?;
        ensure!(status.success(), "kill {sig} {pid}: {status}");
        Ok(())
    };
    for _ in 0..3 {
        signal("-STOP")?;
        tokio::time::sleep(Duration::from_millis(40)).await;
        signal("-CONT")?;
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // Drain what came during the stalls, then take the newest state.
    let until = start.stamp_ns + 600_000_000;
    let end = state_until(&state_sub, "600 ms after the start", |st| {
        st.stamp_ns >= until
    })
    .await?;
    stop.send(()).ok();
    sender.await??;

    ensure!(front_moves(&end), "the front slowed down: {end:?}");
    let (a, b) = (&start.modules[0], &end.modules[0]);
    let travelled_m = (b.x - a.x).hypot(b.y - a.y);
    let elapsed_s = (end.stamp_ns - start.stamp_ns) as f64 / 1e9;
    let ratio = travelled_m / (V_M_S * elapsed_s);
    eprintln!("travelled {travelled_m:.4} m in {elapsed_s:.3} s of stamps: {ratio:.3} of v t");
    ensure!(
        (0.95..1.05).contains(&ratio),
        "the robot travelled {travelled_m} m in {elapsed_s} s at {V_M_S} m/s ({ratio} of it)"
    );
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn a_command_that_came_before_a_release_never_drives_after_it() -> Result<()> {
    let id = "order-1";
    let agent = start_agent(id).await?;
    let s = &agent.session;
    let state_sub = states(s, id).await?;
    let (cmd_key, estop_key) = (
        format!("msmr/robot/{id}/cmd"),
        format!("msmr/robot/{id}/estop"),
    );
    for round in 0..50u64 {
        put_every_one(s, &estop_key, r#"{"engage": true, "source": "test"}"#).await?;
        state_until(&state_sub, "the e-stop", |st| {
            st.mode == proto::state::Mode::Estop
        })
        .await?;
        // A command, then at once the release: the command came first, and must not drive
        // after the release, however the agent reads its two inboxes.
        put_every_one(
            s,
            &cmd_key,
            &format!(r#"{{"v": 0.1, "omega": 0.0, "seq": {round}}}"#),
        )
        .await?;
        put_every_one(s, &estop_key, r#"{"engage": false, "source": "test"}"#).await?;
        let mut st = state_until(&state_sub, "the release", |st| {
            st.mode != proto::state::Mode::Estop
        })
        .await?;
        for _ in 0..5 {
            let still = st.mode == proto::state::Mode::Idle
                && st
                    .modules
                    .iter()
                    .all(|m| m.wheel_cmd.is_none_or(|w| w.right == 0.0 && w.left == 0.0));
            ensure!(
                still,
                "round {round}: a command sent before the release drives after it: {st:?}"
            );
            st = next(&state_sub).await?;
        }
    }
    Ok(())
}
