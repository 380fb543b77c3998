//! Held commands and the stop, through a real server and a simulated robot on real Zenoh: one
//! `POST /cmd` with `duration_ms` drives the robot past its watchdog time and stops it at the
//! end; a newer command or a stop ends the hold at once; bad durations change nothing.

mod common;

use anyhow::{Context, Result, ensure};
use common::{OPERATOR, TestServer, start};
use serde_json::{Value, json};
use std::time::{Duration, Instant};

/// The robot's watchdog time, from its description.
async fn watchdog(server: &TestServer) -> Result<Duration> {
    let info = server
        .get_until("/api/robots/sim-1/info", "described", |s, _| s == 200)
        .await?;
    let ms = info["limits"]["watchdog_ms"]
        .as_u64()
        .context("watchdog_ms")?;
    Ok(Duration::from_millis(ms))
}

async fn state(server: &TestServer) -> Result<Value> {
    let (status, body) = server
        .get("/api/robots/sim-1/state", Some(OPERATOR))
        .await?;
    ensure!(status == 200, "{status} {body}");
    Ok(body)
}

/// Polls the state until `done`, or fails after [`PATIENCE`].
async fn state_until(
    server: &TestServer,
    what: &str,
    done: impl Fn(&Value) -> bool,
) -> Result<Value> {
    server
        .get_until("/api/robots/sim-1/state", what, |s, b| s == 200 && done(b))
        .await
}

/// Holds 5 cm/s for `ms` (as the operator); the answer.
async fn hold_for(server: &TestServer, ms: u64) -> Result<Value> {
    let (status, body) = server
        .post(
            "/api/robots/sim-1/cmd",
            OPERATOR,
            json!({"v": 0.05, "omega": 0.0, "duration_ms": ms}),
        )
        .await?;
    ensure!(status == 200, "{status} {body}");
    Ok(body)
}

fn moving(s: &Value) -> bool {
    s["mode"] == "api" && s["cmd"]["v"].as_f64() > Some(0.0)
}

#[tokio::test(flavor = "multi_thread")]
async fn a_held_command_outlives_the_watchdog_and_stops_at_its_end() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let watchdog = watchdog(&server).await?;
    let commands = server
        .session
        .declare_subscriber("msmr/robot/sim-1/cmd")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let before = state(&server).await?["seq"].as_u64().context("seq")?;

    for bad in [json!(0), json!(10_001), json!("2s"), json!(-5), json!(1.5)] {
        let (status, body) = server
            .post(
                "/api/robots/sim-1/cmd",
                OPERATOR,
                json!({"v": 0.05, "omega": 0.0, "duration_ms": bad}),
            )
            .await?;
        ensure!(
            status == 422 && body["error"].is_string(),
            "{bad}: {status} {body}"
        );
    }
    // Ten states on, nothing was sent and nothing moves.
    let later = state_until(&server, "ten states later", |s| {
        s["seq"].as_u64().is_some_and(|seq| seq >= before + 10)
    })
    .await?;
    ensure!(
        !moving(&later),
        "a refused command moved the robot: {later}"
    );
    ensure!(
        commands.try_recv().ok().flatten().is_none(),
        "a refused command was put on the robot's key"
    );
    let hold = Duration::from_millis(1500);
    let asked = Instant::now();
    let sent_ns = server::command::now_ns();
    let body = hold_for(&server, 1500).await?;
    let until_ns = body["until_ns"].as_u64().context("until_ns")?;
    ensure!(
        until_ns >= sent_ns + 1_400_000_000 && until_ns <= sent_ns + 2_500_000_000,
        "until {until_ns}, asked at {sent_ns}"
    );
    // Moving, and still moving well after one watchdog time.
    state_until(&server, "moving", moving).await?;
    let mut checked_late = false;
    while asked.elapsed() < hold - Duration::from_millis(200) {
        let s = state(&server).await?;
        ensure!(
            s["mode"] != "watchdog",
            "the watchdog stopped a held command: {s}"
        );
        if asked.elapsed() > 3 * watchdog {
            ensure!(
                moving(&s),
                "not moving {:?} into a held command: {s}",
                asked.elapsed()
            );
            checked_late = true;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    ensure!(
        checked_late,
        "the hold was not observed past three watchdog times"
    );
    // At its end the server stops the robot: a zero command on the wire, sent at the end (a
    // watchdog stop would zero the state's `cmd` too, so the wire is what tells them apart)...
    let zero = next_zero(&commands).await?;
    ensure!(zero["source"] == "api", "{zero}");
    let zero_at = zero["sent_ns"].as_u64().context("the zero's sent_ns")?;
    ensure!(
        zero_at + 100_000_000 >= until_ns,
        "the zero came {} ms before the hold's end",
        (until_ns - zero_at) / 1_000_000
    );
    // ...and the robot stops by it, before its watchdog could have: then the server sends
    // nothing more, and the robot's watchdog sees silence.
    state_until(&server, "stopped by the hold's end", |s| {
        s["cmd"]["v"] == 0.0 && s["last_cmd"]["sent_ns"] == zero_at && s["mode"] == "api"
    })
    .await?;
    state_until(&server, "silence after the hold", |s| {
        s["mode"] == "watchdog"
    })
    .await?;
    // Standing still, the robot reads idle again (the watchdog stop stays an event).
    state_until(&server, "idle once still", |s| s["mode"] == "idle").await?;
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn a_newer_command_or_a_stop_ends_a_hold_at_once() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let long = json!({"v": 0.05, "omega": 0.0, "duration_ms": 10_000});

    // A newer plain command: sent once, so the watchdog stops the robot long before 10 s.
    let started = Instant::now();
    let (status, body) = server
        .post("/api/robots/sim-1/cmd", OPERATOR, long.clone())
        .await?;
    ensure!(status == 200, "{status} {body}");
    state_until(&server, "moving", moving).await?;
    let (status, body) = server
        .post(
            "/api/robots/sim-1/cmd",
            OPERATOR,
            json!({"v": 0.02, "omega": 0.0}),
        )
        .await?;
    ensure!(
        status == 200 && body.get("until_ns").is_none(),
        "{status} {body}"
    );
    state_until(&server, "the watchdog after the newer command", |s| {
        s["mode"] == "watchdog"
    })
    .await?;
    ensure!(
        started.elapsed() < Duration::from_secs(9),
        "the hold went on"
    );

    // A stop: zero at once, the lease kept, and no re-send after it.
    let (status, body) = server.post("/api/robots/sim-1/cmd", OPERATOR, long).await?;
    ensure!(status == 200, "{status} {body}");
    state_until(&server, "moving again", moving).await?;
    let (status, body) = server
        .send(
            reqwest::Method::POST,
            "/api/robots/sim-1/stop",
            Some(OPERATOR),
            None,
        )
        .await?;
    ensure!(status == 200 && body["cmd"]["v"] == 0.0, "{status} {body}");
    let (_, robots) = server.get("/api/robots", Some(OPERATOR)).await?;
    ensure!(
        robots[0]["lease"]["holder"] == "operator-1",
        "the stop kept the lease: {robots}"
    );
    state_until(&server, "silence after the stop", |s| {
        s["mode"] == "watchdog"
    })
    .await?;
    let s = state(&server).await?;
    ensure!(!moving(&s), "{s}");
    server.stop().await
}

/// An e-stop put on the robot's `estop` key by something other than this server (a pendant),
/// and released there at once (a tap, over before the robot's next state may tell of it). It
/// must end the hold and the lease as an e-stop engaged here does: after the release nothing
/// moves until a fresh command.
#[tokio::test(flavor = "multi_thread")]
async fn an_e_stop_put_around_the_server_ends_a_hold_and_the_lease() -> Result<()> {
    let mut config = common::config(1)?;
    // A lease that cannot lapse within the test: only the e-stop may end it.
    config.lease_ms = 120_000;
    let server = common::start_with(config).await?;
    server.wait_online(&["sim-1"]).await?;
    hold_for(&server, 10_000).await?;
    state_until(&server, "moving", moving).await?;

    let keys = proto::keys::KeySpace::new(proto::keys::DEFAULT_PREFIX)?;
    let estop = keys.estop(&proto::RobotId::new("sim-1")?);
    let pendant = |engage: bool| {
        let payload = json!({"engage": engage, "source": "pendant"}).to_string();
        server.session.put(estop.clone(), payload)
    };
    pendant(true).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    pendant(false).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    // The e-stop ended the operator's lease (the hold's re-sends would have kept it).
    server
        .get_until("/api/robots", "the lease ended by the e-stop", |s, b| {
            s == 200 && b[0]["lease"].is_null()
        })
        .await?;
    // The robot took the tap: its release forgot the command it had.
    state_until(&server, "stopped by the tap", |s| s["mode"] == "idle").await?;
    // And the hold: a re-send after the release would drive again within its period (a
    // third of the watchdog time). The robot stays still for three watchdog times.
    let watchdog = watchdog(&server).await?;
    let until = Instant::now() + 3 * watchdog;
    while Instant::now() < until {
        let s = state(&server).await?;
        ensure!(!moving(&s), "moving again after the release: {s}");
        tokio::time::sleep(watchdog / 10).await;
    }
    server.stop().await
}

/// A second agent claiming the robot mid-hold: the server refuses to drive it, so the hold's
/// next re-send is refused and the hold ends. It must end with its zero command (which waits
/// out congestion and reaches both agents), not leave the robot on its last command until its
/// watchdog stops it.
#[tokio::test(flavor = "multi_thread")]
async fn a_hold_refused_midway_ends_with_its_zero_command() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let commands = server
        .session
        .declare_subscriber("msmr/robot/sim-1/cmd")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    hold_for(&server, 10_000).await?;
    let moving_state = state_until(&server, "moving", moving).await?;

    // Another agent process publishes states as sim-1 (its own instance id).
    let impostor = {
        let session = server.session.clone();
        let state = moving_state.to_string();
        tokio::spawn(async move {
            loop {
                let _ = session
                    .put("msmr/robot/sim-1/state", state.clone())
                    .attachment(b"impostor".to_vec())
                    .await;
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        })
    };
    server
        .get_until("/api/robots", "two agents claiming sim-1", |s, b| {
            s == 200 && b[0]["publishers"].as_u64() >= Some(2)
        })
        .await?;
    // The hold's end: a zero command on the wire.
    let zero = next_zero(&commands).await?;
    ensure!(zero["source"] == "api", "{zero}");
    impostor.abort();
    server.stop().await
}

type Commands =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The next command put on the robot's key, within [`common::PATIENCE`].
async fn next_command(commands: &Commands) -> Result<Value> {
    let sample = tokio::time::timeout(common::PATIENCE, commands.recv_async())
        .await
        .context("no command in time: the hold ended without stopping the robot?")?
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(serde_json::from_slice(&sample.payload().to_bytes())?)
}

/// The next zero command put on the robot's key (the commands before it skipped).
async fn next_zero(commands: &Commands) -> Result<Value> {
    loop {
        let cmd = next_command(commands).await?;
        if cmd["v"] == 0.0 && cmd["omega"] == 0.0 {
            return Ok(cmd);
        }
    }
}

/// The holder gives the lease up mid-hold (`DELETE /lease`): the hold ends at once with its
/// zero, and re-sends nothing after it (a re-send must not take the lease back).
#[tokio::test(flavor = "multi_thread")]
async fn giving_up_the_lease_ends_a_hold_with_its_zero() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let watchdog = watchdog(&server).await?;
    let commands = server
        .session
        .declare_subscriber("msmr/robot/sim-1/cmd")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    hold_for(&server, 10_000).await?;
    state_until(&server, "moving", moving).await?;
    let (status, body) = server
        .send(
            reqwest::Method::DELETE,
            "/api/robots/sim-1/lease",
            Some(OPERATOR),
            None,
        )
        .await?;
    ensure!(status == 200 && body["released"] == true, "{status} {body}");
    let given_up = Instant::now();
    // The zero comes before the robot's watchdog would have stopped it.
    loop {
        let cmd = next_command(&commands).await?;
        if cmd["v"] == 0.0 && cmd["omega"] == 0.0 {
            break;
        }
        ensure!(
            given_up.elapsed() < watchdog,
            "no zero within the watchdog time of giving up the lease: {cmd}"
        );
    }
    // Nothing after it for three watchdog times (nine re-send periods), and the lease stays
    // free.
    let quiet = tokio::time::timeout(3 * watchdog, commands.recv_async()).await;
    ensure!(quiet.is_err(), "a command after the zero: {quiet:?}");
    let (_, robots) = server.get("/api/robots", Some(OPERATOR)).await?;
    ensure!(robots[0]["lease"].is_null(), "{robots}");
    server.stop().await
}

/// A lease shorter than the re-send period a watchdog alone would give: the hold re-sends
/// often enough to keep it, drives for its whole duration, and stops with its zero.
#[tokio::test(flavor = "multi_thread")]
async fn a_hold_keeps_a_lease_shorter_than_the_watchdog() -> Result<()> {
    let mut config = common::config(1)?;
    // Under the watchdog time (250 ms), with room for a late timer between two re-sends.
    config.lease_ms = 150;
    let server = common::start_with(config).await?;
    server.wait_online(&["sim-1"]).await?;
    let watchdog = watchdog(&server).await?;
    let asked = Instant::now();
    let body = hold_for(&server, 1500).await?;
    let until_ns = body["until_ns"].as_u64().context("until_ns")?;
    state_until(&server, "moving", moving).await?;
    while asked.elapsed() < Duration::from_millis(1200) {
        let s = state(&server).await?;
        if asked.elapsed() > 2 * watchdog {
            ensure!(
                moving(&s),
                "the hold stopped {:?} into 1.5 s: {s}",
                asked.elapsed()
            );
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    state_until(&server, "stopped by the hold's zero", |s| {
        s["mode"] == "api" && s["cmd"]["v"] == 0.0
    })
    .await?;
    ensure!(server::command::now_ns() + 200_000_000 >= until_ns);
    server.stop().await
}
