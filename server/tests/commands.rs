//! Commands through a real server: the HTTP command API's statuses, the lease rules, e-stop,
//! gains, and both WebSockets, against simulated robots on real Zenoh.

mod common;

use anyhow::{Context, Result, ensure};
use common::{
    ADMIN, OPERATOR, OPERATOR_2, PATIENCE, Socket, TestServer, VIEWER, next_json, send_json, start,
};
use futures_util::SinkExt;
use proto::Message as _;
use reqwest::Method;
use serde_json::{Value, json};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;
use tokio_util::sync::CancellationToken;

/// Starts an extra simulated agent on the server's own Zenoh session; cancel the token to take
/// it offline.
fn extra_robot(server: &TestServer, id: &str) -> CancellationToken {
    let stop = CancellationToken::new();
    let config = robot_agent::config::AgentConfig {
        robot_id: id.into(),
        ..Default::default()
    };
    let drive =
        robot_agent::plant::build(robot_agent::plant::PlantKind::Kinematic, &config.robot, 0.0);
    let (session, agent_stop) = (server.session.clone(), stop.clone());
    tokio::spawn(async move {
        if let Err(e) = robot_agent::agent::run_on(&session, &config, drive, agent_stop).await {
            eprintln!("extra robot failed: {e}");
        }
    });
    stop
}

/// The newest state of `robot` once `done` holds for it.
async fn state_until(
    server: &TestServer,
    robot: &str,
    what: &str,
    done: impl Fn(&Value) -> bool,
) -> Result<Value> {
    server
        .get_until(&format!("/api/robots/{robot}/state"), what, |status, s| {
            status == 200 && done(s)
        })
        .await
}

#[tokio::test(flavor = "multi_thread")]
async fn every_status_of_the_command_api() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let cmd = "/api/robots/sim-1/cmd";
    let post_raw = |token: Option<&'static str>, body: &str| {
        server.send(Method::POST, cmd, token, Some(body.to_owned()))
    };

    // 200, clamped: far over the speed limit (at top speed nothing is left for turning)...
    let (status, body) = server
        .post(cmd, OPERATOR, json!({"v": 5.0, "omega": 3.0}))
        .await?;
    ensure!(status == 200 && body["accepted"] == true, "{status} {body}");
    let v = body["cmd"]["v"].as_f64().context("v")?;
    ensure!(
        v <= 0.28 && v > 0.27,
        "speed clamped to v_max (or the wheels' top speed): {body}"
    );
    ensure!(
        body["cmd"]["omega"] == 0.0,
        "no turn left at top speed: {body}"
    );
    // ...and over the turn limit the joint range allows.
    let (status, body) = server
        .post(cmd, OPERATOR, json!({"v": 0.1, "omega": 3.0}))
        .await?;
    ensure!(status == 200 && body["cmd"]["v"] == 0.1, "{status} {body}");
    let omega = body["cmd"]["omega"].as_f64().context("omega")?;
    ensure!(omega > 0.0 && omega < 1.0, "turn clamped: {body}");

    // Bad bodies: 400 for not JSON, 422 for wrong fields or values, 413 for oversized.
    for (body, want) in [
        ("{\"v\": 0.1,", 400),
        ("[0.1, 0.0]", 400),
        ("{\"v\": NaN, \"omega\": 0}", 400),
        ("{\"v\": \"fast\", \"omega\": 0}", 422),
        ("{\"v\": 0.1}", 422),
        ("{\"v\": 0.1, \"omgea\": 0}", 422),
        ("{\"v\": 0.1, \"omega\": 0, \"source\": \"robot\"}", 422),
    ] {
        let (status, answer) = post_raw(Some(OPERATOR), body).await?;
        ensure!(status == want, "{body}: {status} {answer}, wanted {want}");
        ensure!(answer["error"].is_string(), "{answer}");
    }
    let huge = format!(
        "{{\"v\": 0.1, \"omega\": 0.0, \"pad\": \"{}\"}}",
        "x".repeat(100_000)
    );
    let (status, answer) = post_raw(Some(OPERATOR), &huge).await?;
    ensure!(
        status == 413 && answer["error"].is_string(),
        "{status} {answer}"
    );

    // Auth: 401 without or with a wrong token, 403 for a viewer.
    let good = r#"{"v": 0.05, "omega": 0.0}"#;
    for token in [None, Some("wrong-token")] {
        let (status, answer) = post_raw(token, good).await?;
        ensure!(
            status == 401 && answer["error"].is_string(),
            "{status} {answer}"
        );
    }
    let (status, answer) = post_raw(Some(VIEWER), good).await?;
    ensure!(
        status == 403 && answer["error"].is_string(),
        "{status} {answer}"
    );

    // 404 unknown robot (also for an id that is not even valid).
    for robot in ["sim-9", "Not%20An%20Id"] {
        let (status, answer) = server
            .post(
                &format!("/api/robots/{robot}/cmd"),
                OPERATOR,
                json!({"v": 0, "omega": 0}),
            )
            .await?;
        ensure!(
            status == 404 && answer["error"].is_string(),
            "{status} {answer}"
        );
    }

    // 409: another operator's program while the first one's lease is live.
    let (status, answer) = server
        .post(cmd, OPERATOR_2, json!({"v": 0.05, "omega": 0}))
        .await?;
    ensure!(status == 409, "{status} {answer}");
    ensure!(
        answer["error"]
            .as_str()
            .is_some_and(|e| e.contains("operator-1")),
        "the holder is named: {answer}"
    );

    // 503: a robot that went offline.
    let gone = extra_robot(&server, "gone");
    server.wait_online(&["gone"]).await?;
    gone.cancel();
    server
        .get_until("/api/robots", "robot gone offline", |_, body| {
            body.as_array()
                .is_some_and(|l| l.iter().any(|r| r["id"] == "gone" && r["online"] == false))
        })
        .await?;
    let (status, answer) = server
        .post(
            "/api/robots/gone/cmd",
            OPERATOR,
            json!({"v": 0.05, "omega": 0}),
        )
        .await?;
    ensure!(
        status == 503 && answer["error"].is_string(),
        "{status} {answer}"
    );

    // Refused requests changed nothing: the lease is still the first operator's.
    let (_, robots) = server.get("/api/robots", Some(VIEWER)).await?;
    let sim = robots
        .as_array()
        .and_then(|l| l.iter().find(|r| r["id"] == "sim-1"))
        .context("sim-1 listed")?;
    ensure!(sim["lease"]["holder"] == "operator-1", "{sim}");
    ensure!(sim["lease"]["source"] == "api", "{sim}");
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn lease_priority_teleop_over_api_admin_over_all_and_release() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let cmd = "/api/robots/sim-1/cmd";
    let drive = |token: &'static str, source: &'static str| {
        server.post(
            cmd,
            token,
            json!({"v": 0.05, "omega": 0.0, "source": source}),
        )
    };
    let holder = || async {
        let (_, robots) = server.get("/api/robots", Some(VIEWER)).await?;
        let lease = robots
            .as_array()
            .and_then(|l| l.iter().find(|r| r["id"] == "sim-1"))
            .map(|r| r["lease"].clone())
            .context("sim-1 listed")?;
        anyhow::Ok(lease)
    };

    ensure!(
        drive(OPERATOR, "api").await?.0 == 200,
        "first operator gets the lease"
    );
    ensure!(drive(OPERATOR, "api").await?.0 == 200, "and renews it");
    ensure!(
        drive(OPERATOR_2, "api").await?.0 == 409,
        "api does not take from api"
    );
    // The body's source does not count: HTTP is a program's (`api`) whatever it says.
    let (status, answer) = drive(OPERATOR_2, "teleop").await?;
    ensure!(status == 409, "a teleop claim over HTTP: {status} {answer}");
    // A person, on a teleop socket, overrides the autonomy...
    let mut person = server.teleop("sim-1", OPERATOR_2).await?;
    send_json(&mut person, &json!({"v": 0.05, "omega": 0.0, "seq": 1})).await?;
    next_json(&mut person, "teleop takes from api", |f| {
        f["type"] == "lease" && f["you"] == true
    })
    .await?;
    ensure!(holder().await?["holder"] == "operator-2");
    ensure!(holder().await?["source"] == "teleop");
    // ...and the autonomy waits while the person drives.
    let (status, answer) = drive(OPERATOR, "api").await?;
    ensure!(status == 409, "api waits for teleop: {status} {answer}");
    // An admin takes any lease, and the override holds: no lapse, and the person's socket
    // cannot take it back however long it keeps sending.
    ensure!(drive(ADMIN, "api").await?.0 == 200, "admin over all");
    ensure!(holder().await?["holder"] == "admin-1");
    ensure!(holder().await?["until_released"] == true);
    let past_lease = Instant::now() + Duration::from_millis(2500);
    let mut seq = 2;
    while Instant::now() < past_lease {
        send_json(&mut person, &json!({"v": 0.05, "omega": 0.0, "seq": seq})).await?;
        seq += 1;
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    ensure!(
        holder().await?["holder"] == "admin-1",
        "the override held past the lease time"
    );
    next_json(&mut person, "only an admin takes an admin's", |f| {
        f["type"] == "error"
            && f["error"]
                .as_str()
                .is_some_and(|e| e.contains("only an admin may take an admin's lease"))
    })
    .await?;
    drop(person);

    // Only the holder releases; then the lease is free for anyone.
    let release = |token| server.send(Method::DELETE, "/api/robots/sim-1/lease", Some(token), None);
    let (status, answer) = release(OPERATOR).await?;
    ensure!(
        status == 200 && answer["released"] == false,
        "{status} {answer}"
    );
    let (status, answer) = release(ADMIN).await?;
    ensure!(
        status == 200 && answer["released"] == true,
        "{status} {answer}"
    );
    ensure!(holder().await?.is_null());
    ensure!(drive(OPERATOR, "api").await?.0 == 200, "free again");

    // A lease lapses after 2 s without commands (the server's default lease time).
    let lapse_by = Instant::now() + Duration::from_millis(2000) + PATIENCE;
    loop {
        if holder().await?.is_null() {
            break;
        }
        ensure!(Instant::now() < lapse_by, "lease never lapsed");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    ensure!(
        drive(OPERATOR_2, "api").await?.0 == 200,
        "a lapsed lease is free"
    );
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn viewers_are_refused_on_every_command_route_and_socket() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let gains = json!({"kp": 1.0, "ki": 0.0, "kd": 0.0}).to_string();
    let cmd = json!({"v": 0.05, "omega": 0.0}).to_string();
    for (method, path, body) in [
        (Method::POST, "/api/robots/sim-1/cmd", Some(cmd)),
        (Method::POST, "/api/robots/sim-1/estop", None),
        (Method::POST, "/api/robots/sim-1/estop/release", None),
        (Method::PUT, "/api/robots/sim-1/gains", Some(gains)),
        (Method::DELETE, "/api/robots/sim-1/lease", None),
        // The role is checked before the body is read: 403, not 400 or 422.
        (
            Method::POST,
            "/api/robots/sim-1/cmd",
            Some("not json".into()),
        ),
        (
            Method::PUT,
            "/api/robots/sim-1/gains",
            Some(r#"{"kp": -1}"#.into()),
        ),
    ] {
        let (status, answer) = server
            .send(method.clone(), path, Some(VIEWER), body)
            .await?;
        ensure!(
            status == 403 && answer["error"].is_string(),
            "{method} {path}: {status} {answer}"
        );
    }
    ensure!(
        server.ws("/api/robots/sim-1/teleop", VIEWER).await.err() == Some(403),
        "viewer teleop socket refused"
    );
    ensure!(
        server.ws("/api/robots/sim-1/teleop", "wrong").await.err() == Some(401),
        "bad token refused"
    );
    ensure!(
        server.ws("/api/robots/sim-9/teleop", OPERATOR).await.err() == Some(404),
        "unknown robot refused"
    );
    // A page of another site may not open a socket, whatever token it carries.
    let mut request =
        tokio_tungstenite::tungstenite::client::IntoClientRequest::into_client_request(
            server.ws_url("/api/robots/sim-1/telemetry", VIEWER),
        )?;
    request
        .headers_mut()
        .insert("origin", "http://evil.example".parse()?);
    match tokio_tungstenite::connect_async(request).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
            ensure!(r.status().as_u16() == 403, "{}", r.status());
        }
        other => anyhow::bail!("foreign origin accepted: {:?}", other.map(|_| ())),
    }
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn gains_are_validated_and_applied_live() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let put = |body: Value| {
        server.send(
            Method::PUT,
            "/api/robots/sim-1/gains",
            Some(OPERATOR),
            Some(body.to_string()),
        )
    };
    for bad in [
        json!({"kp": -1.0, "ki": 0.0, "kd": 0.0}),
        json!({"kp": 1.0, "ki": 0.0}),
        json!({"kp": 1.0, "ki": 0.0, "kd": 0.0, "kf": 2.0}),
        json!({"kp": "1", "ki": 0.0, "kd": 0.0}),
    ] {
        let (status, answer) = put(bad.clone()).await?;
        ensure!(
            status == 422 && answer["error"].is_string(),
            "{bad}: {status} {answer}"
        );
    }
    let (status, answer) = put(json!({"kp": 0.7, "ki": 0.1, "kd": 0.05})).await?;
    ensure!(
        status == 200 && answer["accepted"] == true,
        "{status} {answer}"
    );

    // The robot says it applied them: its info now carries the new gains.
    let keys = proto::keys::KeySpace::new(proto::keys::DEFAULT_PREFIX)?;
    let robot = proto::RobotId::new("sim-1")?;
    let until = Instant::now() + PATIENCE;
    loop {
        let replies = server
            .session
            .get(keys.info(&robot))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if let Ok(reply) = replies.recv_async().await
            && let Ok(sample) = reply.result()
        {
            let info = proto::RobotInfo::from_json(&sample.payload().to_bytes())?;
            if info.gains.kp == 0.7 && info.gains.ki == 0.1 && info.gains.kd == 0.05 {
                break;
            }
        }
        ensure!(Instant::now() < until, "gains never applied");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    server.stop().await
}

/// Sends teleop commands at 50 Hz until cancelled, with increasing `seq` from `first_seq`.
fn stream_teleop(
    mut socket: Socket,
    first_seq: u64,
    stop: CancellationToken,
) -> tokio::task::JoinHandle<Socket> {
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_millis(20));
        let mut seq = first_seq;
        loop {
            tokio::select! {
                () = stop.cancelled() => break,
                _ = tick.tick() => {
                    let frame = json!({"v": 0.08, "omega": 0.0, "seq": seq});
                    if socket.send(Message::text(frame.to_string())).await.is_err() {
                        break;
                    }
                    seq += 1;
                }
            }
        }
        socket
    })
}

#[tokio::test(flavor = "multi_thread")]
async fn teleop_commands_reach_the_robot_and_a_closed_socket_stops_it() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let mut socket = server.teleop("sim-1", OPERATOR).await?;
    let hello = next_json(&mut socket, "lease frame", |f| f["type"] == "lease").await?;
    ensure!(hello["lease"].is_null() && hello["you"] == false, "{hello}");

    // A command shows up in the robot's last_cmd with its seq, as a teleop command.
    send_json(&mut socket, &json!({"v": 0.06, "omega": 0.02, "seq": 4242})).await?;
    let granted = next_json(&mut socket, "lease granted", |f| f["type"] == "lease").await?;
    ensure!(
        granted["you"] == true && granted["lease"]["source"] == "teleop",
        "{granted}"
    );
    let state = state_until(&server, "sim-1", "seq 4242 applied", |s| {
        s["last_cmd"]["seq"] == 4242
    })
    .await?;
    ensure!(state["last_cmd"]["source"] == "teleop", "{state}");
    ensure!(state["mode"] == "teleop", "{state}");

    // Closing the socket stops the robot: one zero command (no seq) from the server, so the
    // robot is commanded to rest before its own watchdog would fire.
    let streaming = CancellationToken::new();
    let streamer = stream_teleop(socket, 5000, streaming.clone());
    state_until(&server, "sim-1", "streamed commands applied", |s| {
        s["last_cmd"]["seq"].as_u64().is_some_and(|q| q >= 5000)
    })
    .await?;
    streaming.cancel();
    let mut socket = streamer.await?;
    socket.close(None).await?;
    // The zero command (no seq) applied, and the robot slowed to rest under its own
    // acceleration limit.
    state_until(&server, "sim-1", "zero command after close", |s| {
        s["last_cmd"].is_object()
            && s["last_cmd"]["seq"].is_null()
            && s["cmd"]["v"] == 0.0
            && s["cmd"]["omega"] == 0.0
    })
    .await?;
    let (_, robots) = server.get("/api/robots", Some(VIEWER)).await?;
    ensure!(
        robots
            .as_array()
            .is_some_and(|l| l.iter().all(|r| r["lease"].is_null())),
        "lease released on close: {robots}"
    );
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn a_silent_teleop_socket_stops_the_robot_and_gives_up_the_lease() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let mut socket = server.teleop("sim-1", OPERATOR).await?;
    // Taken before the command goes: the server's silence clock starts later, when it
    // receives it (after the grant, the time measured could be short of the silence).
    let sent = Instant::now();
    send_json(&mut socket, &json!({"v": 0.06, "omega": 0.0, "seq": 1})).await?;
    next_json(&mut socket, "lease granted", |f| {
        f["type"] == "lease" && f["you"] == true
    })
    .await?;
    // No more commands: after the silence time the server releases the lease and says so.
    let released = next_json(&mut socket, "lease released", |f| {
        f["type"] == "lease" && f["change"] == "released"
    })
    .await?;
    ensure!(released["lease"].is_null(), "{released}");
    ensure!(
        sent.elapsed() >= server::api::teleop::SILENCE,
        "released only after the silence time"
    );
    state_until(&server, "sim-1", "zero command after silence", |s| {
        s["last_cmd"].is_object() && s["last_cmd"]["seq"].is_null() && s["cmd"]["v"] == 0.0
    })
    .await?;
    // The socket still works: the next command takes the lease again.
    send_json(&mut socket, &json!({"v": 0.05, "omega": 0.0, "seq": 2})).await?;
    next_json(&mut socket, "lease again", |f| {
        f["type"] == "lease" && f["you"] == true
    })
    .await?;
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn malformed_frames_get_error_frames_and_the_socket_keeps_working() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let mut socket = server.teleop("sim-1", OPERATOR).await?;
    next_json(&mut socket, "hello", |f| f["type"] == "lease").await?;
    for bad in [
        "not json",
        "{\"v\": NaN, \"omega\": 0}",
        "{\"v\": \"fast\", \"omega\": 0}",
        "{\"v\": 1e999, \"omega\": 0}",
        "{\"v\": 0.1, \"omgea\": 0}",
        "[]",
    ] {
        socket.send(Message::text(bad)).await?;
        let error = next_json(&mut socket, "error frame", |f| f["type"] == "error").await?;
        ensure!(error["error"].is_string(), "{bad}: {error}");
    }
    // A refused frame's own seq is echoed, even when the rest of it is wrong.
    socket
        .send(Message::text(r#"{"v": 0.1, "omgea": 0, "seq": 5}"#))
        .await?;
    let error = next_json(&mut socket, "error frame", |f| f["type"] == "error").await?;
    ensure!(error["seq"] == 5, "{error}");
    // Written as a JSON writer may put every number: the same integer.
    socket
        .send(Message::text(r#"{"v": 0.1, "omgea": 0, "seq": 6.0}"#))
        .await?;
    let error = next_json(&mut socket, "error frame", |f| f["type"] == "error").await?;
    ensure!(error["seq"] == 6, "{error}");
    socket.send(Message::binary(vec![1u8, 2, 3])).await?;
    next_json(&mut socket, "binary refused", |f| f["type"] == "error").await?;
    // None of it took the lease or moved the robot; a good frame still works.
    let (_, robots) = server.get("/api/robots", Some(VIEWER)).await?;
    ensure!(
        robots
            .as_array()
            .is_some_and(|l| l.iter().all(|r| r["lease"].is_null())),
        "{robots}"
    );
    send_json(&mut socket, &json!({"v": 0.05, "omega": 0.0, "seq": 77})).await?;
    state_until(&server, "sim-1", "seq 77", |s| s["last_cmd"]["seq"] == 77).await?;
    server.stop().await
}

/// Sends `FLOOD` copies of `frame` at once; how many were answered one by one, once every one
/// is accounted for (answered, or dropped and counted in the notices that come once a second
/// while frames are dropped).
async fn flood_answers(socket: &mut Socket, frame: Message) -> Result<u64> {
    for _ in 0..FLOOD {
        socket.feed(frame.clone()).await?;
    }
    socket.flush().await?;
    let (mut answered, mut dropped) = (0u64, 0u64);
    while answered + dropped < FLOOD {
        let frame = next_json(socket, "an answer or a notice", |f| f["type"] == "error").await?;
        let error = frame["error"].as_str().unwrap_or_default();
        match error.strip_prefix("rate limit: ") {
            Some(rest) => {
                dropped += rest
                    .split(' ')
                    .next()
                    .and_then(|n| n.parse::<u64>().ok())
                    .unwrap_or(0);
            }
            None => answered += 1,
        }
    }
    println!("{FLOOD} malformed frames: {answered} answered, {dropped} dropped");
    ensure!(
        answered + dropped == FLOOD,
        "{answered} answered and {dropped} dropped of {FLOOD}"
    );
    Ok(answered)
}

/// Frames of a malformed flood.
const FLOOD: u64 = 300;

#[tokio::test(flavor = "multi_thread")]
async fn a_flood_of_malformed_frames_over_the_rate_is_dropped_not_answered() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let mut socket = server.teleop("sim-1", OPERATOR).await?;
    next_json(&mut socket, "hello", |f| f["type"] == "lease").await?;
    // Text that is no command, then binary frames: each kind over the rate is dropped.
    for frame in [Message::text("not json"), Message::binary(vec![0u8; 16])] {
        let answered = flood_answers(&mut socket, frame.clone()).await?;
        ensure!(
            answered < FLOOD / 2,
            "{answered} of {FLOOD} malformed frames ({frame:?}) over the rate were answered one by one"
        );
    }
    // Over the rate or not, an arm frame is answered.
    send_json(&mut socket, &json!({"type": "arm"})).await?;
    next_json(&mut socket, "the arm answer", |f| {
        f["type"] == "arm" && f["why"] == "armed by the operator"
    })
    .await?;
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn estop_wins_over_a_streaming_teleop_client_until_released() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let socket = server.teleop("sim-1", OPERATOR).await?;
    let streaming = CancellationToken::new();
    let streamer = stream_teleop(socket, 1, streaming.clone());
    state_until(&server, "sim-1", "robot driving", |s| {
        s["mode"] == "teleop" && s["cmd"]["v"].as_f64().is_some_and(|v| v > 0.0)
    })
    .await?;

    // Another operator e-stops while the first keeps streaming.
    let (status, answer) = server
        .post("/api/robots/sim-1/estop", OPERATOR_2, json!({}))
        .await?;
    ensure!(
        status == 200 && answer["estop"] == true,
        "{status} {answer}"
    );
    let stopped = state_until(&server, "sim-1", "estop mode", |s| s["mode"] == "estop").await?;
    ensure!(stopped["cmd"]["v"] == 0.0, "{stopped}");
    // It stays stopped while the commands keep coming: the server refuses them (409) and the
    // robot holds its latch.
    let (status, answer) = server
        .post(
            "/api/robots/sim-1/cmd",
            ADMIN,
            json!({"v": 0.05, "omega": 0.0}),
        )
        .await?;
    ensure!(
        status == 409,
        "commands refused while e-stopped: {status} {answer}"
    );
    let later = Instant::now() + Duration::from_millis(300);
    while Instant::now() < later {
        let (_, s) = server.get("/api/robots/sim-1/state", Some(VIEWER)).await?;
        ensure!(
            s["mode"] == "estop",
            "e-stop held against streaming teleop: {s}"
        );
        ensure!(
            s["modules"][0]["wheel_cmd"]["left"].as_f64().unwrap_or(0.0) == 0.0,
            "wheels stay commanded to zero: {s}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // Only who engaged it (or an admin) releases it.
    let (status, answer) = server
        .post("/api/robots/sim-1/estop/release", OPERATOR, json!({}))
        .await?;
    ensure!(
        status == 403
            && answer["error"]
                .as_str()
                .is_some_and(|e| e.contains("operator-2")),
        "another operator cannot release it: {status} {answer}"
    );
    // Released while the first operator's stream keeps sending: resetting must not restart.
    let (status, answer) = server
        .post("/api/robots/sim-1/estop/release", OPERATOR_2, json!({}))
        .await?;
    ensure!(
        status == 200 && answer["estop"] == false && answer["confirmed"] == true,
        "{status} {answer}"
    );
    let (_, s) = server.get("/api/robots/sim-1/state", Some(VIEWER)).await?;
    ensure!(
        s["mode"] != "estop",
        "confirmed, yet the state says e-stop: {s}"
    );
    let still = Instant::now() + Duration::from_millis(600);
    while Instant::now() < still {
        let (_, s) = server.get("/api/robots/sim-1/state", Some(VIEWER)).await?;
        let wheel = s["modules"][0]["wheel_cmd"]["left"].as_f64().unwrap_or(1.0);
        ensure!(
            s["cmd"]["v"] == 0.0 && wheel == 0.0,
            "a stream that kept sending restarted the robot after the release: {s}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    streaming.cancel();
    let mut socket = streamer.await?;
    let refused = next_json(&mut socket, "disarmed error frame", |f| {
        f["type"] == "error" && f["error"].as_str().is_some_and(|e| e.contains("arm"))
    })
    .await?;
    ensure!(
        refused["seq"].is_u64(),
        "the refused frame's seq is echoed: {refused}"
    );
    // The operator re-arms explicitly; then the socket drives again.
    send_json(&mut socket, &json!({"type": "arm"})).await?;
    next_json(&mut socket, "armed", |f| {
        f["type"] == "arm" && f["armed"] == true
    })
    .await?;
    send_json(&mut socket, &json!({"v": 0.05, "omega": 0.0, "seq": 900})).await?;
    state_until(&server, "sim-1", "driving after re-arming", |s| {
        s["last_cmd"]["seq"] == 900 && s["mode"] == "teleop"
    })
    .await?;
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn an_estop_disarms_open_sockets_and_ends_the_lease() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let mut socket = server.teleop("sim-1", OPERATOR).await?;
    next_json(&mut socket, "armed on connecting", |f| {
        f["type"] == "arm" && f["armed"] == true
    })
    .await?;
    send_json(&mut socket, &json!({"v": 0.05, "omega": 0.0, "seq": 1})).await?;
    next_json(&mut socket, "lease granted", |f| {
        f["type"] == "lease" && f["you"] == true
    })
    .await?;
    let (status, _) = server
        .post("/api/robots/sim-1/estop", ADMIN, json!({}))
        .await?;
    ensure!(status == 200);
    // Both frames come, in either order: the lease ended, and the socket disarmed.
    let (mut ended, mut disarmed) = (None, None);
    while ended.is_none() || disarmed.is_none() {
        let frame = next_json(&mut socket, "lease end and disarm", |f| {
            (f["type"] == "lease" && f["change"] == "estop") || f["type"] == "arm"
        })
        .await?;
        if frame["type"] == "lease" {
            ended = Some(frame);
        } else {
            disarmed = Some(frame);
        }
    }
    let (ended, disarmed) = (ended.unwrap_or_default(), disarmed.unwrap_or_default());
    ensure!(ended["lease"].is_null(), "{ended}");
    ensure!(
        disarmed["armed"] == false
            && disarmed["why"]
                .as_str()
                .is_some_and(|w| w.contains("admin-1")),
        "{disarmed}"
    );
    // Arming is refused while the e-stop holds.
    send_json(&mut socket, &json!({"type": "arm"})).await?;
    next_json(&mut socket, "cannot arm", |f| {
        f["type"] == "error"
            && f["error"]
                .as_str()
                .is_some_and(|e| e.contains("cannot arm"))
    })
    .await?;
    // The admin releases; an HTTP command arms itself, so an autonomy client may drive again.
    // The release answers once the robot has left the e-stop, so the next command is taken.
    let (status, answer) = server
        .post("/api/robots/sim-1/estop/release", ADMIN, json!({}))
        .await?;
    ensure!(
        status == 200 && answer["confirmed"] == true,
        "{status} {answer}"
    );
    let (status, answer) = server
        .post(
            "/api/robots/sim-1/cmd",
            OPERATOR_2,
            json!({"v": 0.05, "omega": 0.0}),
        )
        .await?;
    ensure!(status == 200, "{status} {answer}");
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn telemetry_reaches_every_viewer_as_robot_states() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let mut viewers = Vec::new();
    for _ in 0..3 {
        viewers.push(
            server
                .ws("/api/robots/sim-1/telemetry", VIEWER)
                .await
                .map_err(|s| anyhow::anyhow!("telemetry refused: {s}"))?,
        );
    }
    for viewer in &mut viewers {
        let mut last_seq = None;
        for _ in 0..5 {
            let state = next_json(viewer, "a state", |_| true).await?;
            let parsed = proto::RobotState::from_json(state.to_string().as_bytes())?;
            ensure!(parsed.robot.as_str() == "sim-1");
            if let Some(prev) = last_seq {
                ensure!(parsed.seq > prev, "states in order");
            }
            last_seq = Some(parsed.seq);
        }
    }
    let (status, stats) = server.get("/api/stats", Some(VIEWER)).await?;
    ensure!(status == 200, "{status} {stats}");
    ensure!(stats["telemetry"]["viewers"] == 3, "{stats}");
    ensure!(
        stats["telemetry"]["delivered"]
            .as_u64()
            .is_some_and(|d| d >= 15),
        "{stats}"
    );
    ensure!(
        server.ws("/api/robots/sim-9/telemetry", VIEWER).await.err() == Some(404),
        "unknown robot"
    );
    drop(viewers);
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn two_teleop_sockets_of_one_token_cannot_both_drive() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let open = || async {
        let mut socket = server.teleop("sim-1", OPERATOR).await?;
        next_json(&mut socket, "hello", |f| f["type"] == "lease").await?;
        Ok::<_, anyhow::Error>(socket)
    };
    let mut first = open().await?;
    let mut second = open().await?;
    send_json(&mut first, &json!({"v": 0.06, "omega": 0.0, "seq": 1})).await?;
    next_json(&mut first, "lease granted", |f| {
        f["type"] == "lease" && f["you"] == true
    })
    .await?;
    // The second sees the first holding the lease, not itself.
    let seen = next_json(&mut second, "the first one's lease", |f| {
        f["type"] == "lease"
    })
    .await?;
    ensure!(seen["you"] == false, "{seen}");

    // The second socket's commands are refused and never reach the robot.
    send_json(&mut second, &json!({"v": 0.2, "omega": 0.0, "seq": 2})).await?;
    let refused = next_json(&mut second, "refusal", |f| f["type"] == "error").await?;
    ensure!(refused["seq"] == 2, "{refused}");

    // Closing the second one leaves the first one driving: no zero command, no release. The
    // first keeps its lease alive while the server finishes closing the second (its socket
    // count drops once the socket's stop has run).
    second.close(None).await?;
    drop(second);
    let until = Instant::now() + PATIENCE;
    let mut seq = 100;
    loop {
        send_json(&mut first, &json!({"v": 0.06, "omega": 0.0, "seq": seq})).await?;
        seq += 1;
        let (_, stats) = server.get("/api/stats", Some(VIEWER)).await?;
        if stats["sockets"] == 1 {
            break;
        }
        ensure!(
            Instant::now() < until,
            "the second socket never closed: {stats}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    state_until(
        &server,
        "sim-1",
        "the first socket's commands applied",
        |s| s["last_cmd"]["seq"].as_u64().is_some_and(|q| q >= 100),
    )
    .await?;
    // An admin's command takes the lease now. Lease frames arrive in order, so had the
    // second socket's close released the first one's lease, the first would hear of it before
    // this change.
    let (status, _) = server
        .post(
            "/api/robots/sim-1/cmd",
            ADMIN,
            json!({"v": 0.0, "omega": 0.0}),
        )
        .await?;
    ensure!(status == 200, "{status}");
    let heard = std::cell::RefCell::new(Vec::new());
    next_json(&mut first, "taken by the admin", |f| {
        heard.borrow_mut().push(f.clone());
        f["type"] == "lease" && f["change"] == "taken"
    })
    .await?;
    let heard = heard.into_inner();
    ensure!(
        heard
            .iter()
            .all(|f| f["type"] != "lease" || f["change"] == "taken"),
        "the first socket's lease changed before the admin took it: {heard:?}"
    );
    first.close(None).await?;
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn an_unseen_robot_can_be_estopped_and_is_stopped_when_it_appears() -> Result<()> {
    let server = start(0).await?;
    let (status, answer) = server
        .post("/api/robots/ghost-7/estop", OPERATOR, json!({}))
        .await?;
    ensure!(
        status == 200 && answer["estop"] == true,
        "{status} {answer}"
    );
    // It is listed (offline) from then on, and commands to it are refused.
    let (_, robots) = server.get("/api/robots", Some(VIEWER)).await?;
    ensure!(
        robots.as_array().is_some_and(|l| l
            .iter()
            .any(|r| r["id"] == "ghost-7" && r["online"] == false)),
        "{robots}"
    );
    let (status, _) = server
        .post(
            "/api/robots/ghost-7/cmd",
            OPERATOR,
            json!({"v": 0.1, "omega": 0.0}),
        )
        .await?;
    ensure!(status == 503 || status == 409, "{status}");
    // Released while it is away: refused, and the latch holds.
    let (status, answer) = server
        .post("/api/robots/ghost-7/estop/release", OPERATOR, json!({}))
        .await?;
    ensure!(status == 503, "{status} {answer}");
    let (_, robots) = server.get("/api/robots", Some(VIEWER)).await?;
    ensure!(
        robots.as_array().is_some_and(|l| l
            .iter()
            .any(|r| r["id"] == "ghost-7" && r["estop"]["latched"] == true)),
        "{robots}"
    );
    // When it comes online it is stopped at once, and stays so until released: the server's
    // latch outlives the agent (a restarted agent forgets its own).
    let robot = extra_robot(&server, "ghost-7");
    state_until(&server, "ghost-7", "latched e-stop re-asserted", |s| {
        s["mode"] == "estop"
    })
    .await?;
    let (status, _) = server
        .post("/api/robots/ghost-7/estop/release", OPERATOR, json!({}))
        .await?;
    ensure!(status == 200, "{status}");
    state_until(&server, "ghost-7", "released", |s| s["mode"] == "idle").await?;
    robot.cancel();
    // Not a robot id at all: 404, nothing sent.
    let (status, _) = server
        .post("/api/robots/Not%20An%20Id/estop", OPERATOR, json!({}))
        .await?;
    ensure!(status == 404, "{status}");
    server.stop().await
}

/// The robot's e-stop as `GET /api/robots` lists it.
async fn estop_view(server: &TestServer, robot: &str) -> Result<Value> {
    let (_, robots) = server.get("/api/robots", Some(VIEWER)).await?;
    robots
        .as_array()
        .and_then(|l| l.iter().find(|r| r["id"] == robot))
        .map(|r| r["estop"].clone())
        .with_context(|| format!("{robot} not listed: {robots}"))
}

#[tokio::test(flavor = "multi_thread")]
async fn a_release_naming_the_estop_it_saw_leaves_a_newer_one_standing() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let before = estop_view(&server, "sim-1").await?["epoch"]
        .as_u64()
        .context("epoch listed")?;
    let (status, _) = server
        .post("/api/robots/sim-1/estop", OPERATOR, json!({}))
        .await?;
    ensure!(status == 200, "{status}");
    let seen = estop_view(&server, "sim-1").await?;
    let first = seen["epoch"].as_u64().context("epoch listed")?;
    ensure!(first > before, "the e-stop advanced the epoch: {seen}");
    let estopped = state_until(&server, "sim-1", "e-stopped", |s| s["mode"] == "estop").await?;
    // The server's own put, heard back on the robot's key, and the state that reports the
    // e-stop are that one e-stop: ten states on, the epoch is still the same.
    let seq = estopped["seq"].as_u64().context("seq")?;
    state_until(&server, "sim-1", "ten states on", |s| {
        s["seq"].as_u64().is_some_and(|n| n >= seq + 10)
    })
    .await?;
    let still = estop_view(&server, "sim-1").await?;
    ensure!(
        still["epoch"] == first,
        "one e-stop, one epoch: {still} after {first}"
    );
    // The operator looks at this e-stop and decides to release it; before the release goes
    // out, someone at the robot presses a pendant (an engage put straight on its key; the
    // robot is stopped already, and stays so)...
    let keys = proto::keys::KeySpace::new(proto::keys::DEFAULT_PREFIX)?;
    let key = keys.estop(&proto::RobotId::new("sim-1")?);
    server
        .session
        .put(
            key,
            json!({"engage": true, "source": "pendant"}).to_string(),
        )
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let pendant = server
        .get_until("/api/robots", "the pendant's e-stop counted", |_, b| {
            b[0]["estop"]["epoch"].as_u64() > Some(first)
        })
        .await?[0]["estop"]["epoch"]
        .as_u64()
        .context("epoch")?;
    let release = |epoch: &str| format!("/api/robots/sim-1/estop/release?epoch={epoch}");
    let (status, answer) = server
        .post(&release(&first.to_string()), OPERATOR, json!({}))
        .await?;
    ensure!(
        status == 409,
        "a release decided before the pendant's e-stop is refused: {status} {answer}"
    );
    // ...and another operator e-stops it too.
    let (status, _) = server
        .post("/api/robots/sim-1/estop", OPERATOR, json!({}))
        .await?;
    ensure!(status == 200, "{status}");
    let newest = estop_view(&server, "sim-1").await?["epoch"]
        .as_u64()
        .context("epoch listed")?;
    ensure!(newest > pendant, "the second e-stop advanced it too");
    let (status, answer) = server
        .post(&release(&first.to_string()), OPERATOR, json!({}))
        .await?;
    ensure!(
        status == 409
            && answer["error"]
                .as_str()
                .is_some_and(|e| e.contains(&format!("epoch {newest}"))),
        "a release of the older e-stop is refused: {status} {answer}"
    );
    // An epoch the robot has not reached, and one that is no number: refused too.
    let (status, answer) = server
        .post(&release(&(newest + 1).to_string()), OPERATOR, json!({}))
        .await?;
    ensure!(status == 409, "{status} {answer}");
    let (status, answer) = server.post(&release("soon"), OPERATOR, json!({})).await?;
    ensure!(
        status == 400 && answer["error"].is_string(),
        "{status} {answer}"
    );
    let (status, answer) = server
        .post(
            &format!("/api/robots/sim-1/estop/release?epoc={newest}"),
            OPERATOR,
            json!({}),
        )
        .await?;
    ensure!(
        status == 400,
        "a misspelt epoch is no release of the newest: {status} {answer}"
    );
    // None of them released anything.
    let view = estop_view(&server, "sim-1").await?;
    ensure!(view["latched"] == true, "still latched: {view}");
    let (_, s) = server.get("/api/robots/sim-1/state", Some(VIEWER)).await?;
    ensure!(s["mode"] == "estop", "still e-stopped: {s}");
    // Naming the newest, it releases.
    let (status, answer) = server
        .post(&release(&newest.to_string()), OPERATOR, json!({}))
        .await?;
    ensure!(
        status == 200 && answer["estop"] == false,
        "{status} {answer}"
    );
    let view = estop_view(&server, "sim-1").await?;
    ensure!(
        view["latched"] == false && view["epoch"] == newest,
        "released, the epoch kept: {view}"
    );
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn a_release_that_goes_around_the_server_is_undone() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let mut watch = server
        .ws("/api/robots/sim-1/telemetry", VIEWER)
        .await
        .map_err(|s| anyhow::anyhow!("telemetry refused: {s}"))?;
    let (status, _) = server
        .post("/api/robots/sim-1/estop", OPERATOR, json!({}))
        .await?;
    ensure!(status == 200);
    next_json(&mut watch, "latched", |s| s["mode"] == "estop").await?;
    // A Zenoh client that bypasses the server releases the robot's own latch...
    server
        .session
        .put(
            "msmr/robot/sim-1/estop",
            r#"{"engage": false, "source": "intruder"}"#,
        )
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    next_json(&mut watch, "the robot released", |s| s["mode"] != "estop").await?;
    // ...and the server, still latched, stops it again.
    next_json(&mut watch, "the server's latch re-asserted", |s| {
        s["mode"] == "estop"
    })
    .await?;
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn gains_change_only_while_nobody_else_drives_and_are_logged() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let gains = json!({"kp": 0.5, "ki": 0.0, "kd": 0.0});
    let put = |token: &'static str| {
        server.send(
            Method::PUT,
            "/api/robots/sim-1/gains",
            Some(token),
            Some(gains.to_string()),
        )
    };
    ensure!(
        put(OPERATOR_2).await?.0 == 200,
        "free lease: any operator tunes"
    );
    let (status, _) = server
        .post(
            "/api/robots/sim-1/cmd",
            OPERATOR,
            json!({"v": 0.05, "omega": 0.0}),
        )
        .await?;
    ensure!(status == 200);
    let (status, answer) = put(OPERATOR_2).await?;
    ensure!(
        status == 409
            && answer["error"]
                .as_str()
                .is_some_and(|e| e.contains("operator-1")),
        "another operator drives: {status} {answer}"
    );
    ensure!(put(OPERATOR).await?.0 == 200, "the holder tunes");
    ensure!(put(ADMIN).await?.0 == 200, "an admin tunes");
    let changes: Vec<String> = server
        .stop_and_read_events()
        .await?
        .into_iter()
        .filter(|e| e["kind"] == "gains")
        .filter_map(|e| e["detail"].as_str().map(str::to_owned))
        .collect();
    for who in ["operator-2", "operator-1", "admin-1"] {
        ensure!(
            changes.iter().any(|d| d.contains(&format!("set by {who}"))),
            "{who}'s change is in the session log: {changes:?}"
        );
    }
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn a_mark_lands_in_the_session_log_with_the_front_pose() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let mark =
        |token: &'static str, body: Value| server.post("/api/robots/sim-1/mark", token, body);
    let (status, made) = mark(OPERATOR, json!({"note": "weld crack here"})).await?;
    ensure!(
        status == 200 && made["note"] == "weld crack here",
        "{status} {made}"
    );
    ensure!(made["x"].is_f64() && made["theta"].is_f64(), "{made}");
    let (status, _) = mark(VIEWER, json!({"note": "x"})).await?;
    ensure!(status == 403, "a viewer marks nothing");
    let (status, _) = mark(OPERATOR, json!({"note": "two\nlines"})).await?;
    ensure!(status == 422);
    let (status, _) = mark(OPERATOR, json!({"note": "n".repeat(501)})).await?;
    ensure!(status == 422);
    let (status, _) = mark(OPERATOR, json!({"note": "x"})).await?;
    ensure!(status == 200);
    // The robot moves on before the next mark, so that each mark's pose is its own.
    let (status, _) = server
        .post(
            "/api/robots/sim-1/cmd",
            OPERATOR,
            json!({"v": 0.1, "omega": 0.0, "duration_ms": 600}),
        )
        .await?;
    ensure!(status == 200);
    let start_x = made["x"].as_f64().context("x")?;
    state_until(&server, "sim-1", "moved 3 cm", |s| {
        s["modules"][0]["x"]
            .as_f64()
            .is_some_and(|x| x > start_x + 0.03)
    })
    .await?;
    // A bare mark needs no body at all; a body of another type is still refused.
    let (status, bare) = server
        .send(
            reqwest::Method::POST,
            "/api/robots/sim-1/mark",
            Some(OPERATOR),
            None,
        )
        .await?;
    ensure!(status == 200 && bare["note"] == "", "{status} {bare}");
    ensure!(
        bare["x"] != made["x"],
        "the bare mark is elsewhere: {bare} vs {made}"
    );
    let refused = reqwest::Client::new()
        .post(format!("{}/api/robots/sim-1/mark", server.base))
        .bearer_auth(OPERATOR)
        .header("content-type", "text/plain")
        .body("hello")
        .send()
        .await?;
    ensure!(refused.status() == 415, "{}", refused.status());
    let (status, _) = server
        .post("/api/robots/nobody/mark", OPERATOR, json!({}))
        .await?;
    ensure!(status == 404);
    let marks: Vec<Value> = server
        .stop_and_read_events()
        .await?
        .into_iter()
        .filter(|e| e["kind"] == "mark")
        .collect();
    ensure!(marks.len() == 3, "{marks:?}");
    let first = &marks[0];
    ensure!(
        first["detail"]
            .as_str()
            .is_some_and(|d| d.contains("weld crack here") && d.contains("operator-1")),
        "{first}"
    );
    // The first mark's event has the pose its answer gave, and so has the bare one's.
    ensure!(
        first["pose"]["x"] == made["x"] && first["pose"]["theta"] == made["theta"],
        "{first} vs {made}"
    );
    let last = &marks[2];
    ensure!(
        last["pose"]["x"] == bare["x"] && last["pose"]["theta"] == bare["theta"],
        "{last} vs {bare}"
    );
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn a_preview_shows_where_the_chain_goes_and_moves_nothing() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let before = state_until(&server, "sim-1", "a state", |_| true).await?;
    let commands = server
        .session
        .declare_subscriber("msmr/robot/sim-1/cmd")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let (status, preview) = server
        .post(
            "/api/robots/sim-1/preview",
            OPERATOR,
            json!({"v": 0.08, "omega": 0.3}),
        )
        .await?;
    ensure!(status == 200, "{status} {preview}");
    let modules = preview["modules"].as_array().context("modules")?;
    ensure!(modules.len() == 2, "{preview}");
    let front = modules[0].as_array().context("front")?;
    ensure!(
        front.len() == 31,
        "3 s every 0.1 s and the start: {}",
        front.len()
    );
    let (x0, y0) = (
        before["modules"][0]["x"].as_f64(),
        before["modules"][0]["y"].as_f64(),
    );
    let (x0, y0) = (x0.context("x")?, y0.context("y")?);
    let end = &front[30];
    let (dx, dy) = (
        end["x"].as_f64().context("x")? - x0,
        end["y"].as_f64().context("y")? - y0,
    );
    ensure!(dx > 0.1 && dy > 0.005, "forward and left: {dx} {dy}");
    // Ten states on (200 ms: a command would have come and been applied long before), the
    // robot is idle and no command was put on its key.
    let before_seq = before["seq"].as_u64().context("seq")?;
    let still = state_until(&server, "sim-1", "ten states later", |s| {
        s["seq"].as_u64().is_some_and(|seq| seq >= before_seq + 10)
    })
    .await?;
    ensure!(still["mode"] == "idle", "a preview drives nothing: {still}");
    ensure!(
        commands.try_recv().ok().flatten().is_none(),
        "a preview put a command on the robot's key"
    );
    for (token, body, want) in [
        (VIEWER, json!({"v": 0.05, "omega": 0.0}), 403),
        (
            OPERATOR,
            json!({"v": 0.05, "omega": 0.0, "horizon_s": 60}),
            422,
        ),
        (OPERATOR, json!({"v": 0.05}), 422),
    ] {
        let (status, answer) = server
            .post("/api/robots/sim-1/preview", token, body)
            .await?;
        ensure!(status == want, "{status} {answer}, wanted {want}");
    }
    server.stop().await
}

/// A command whose request was under way as the server began to stop (its body still coming)
/// must not reach the robot after the stop the server sent it: it is refused with a 503, and
/// the last command on the wire is the zero.
#[tokio::test(flavor = "multi_thread")]
async fn a_command_still_coming_in_as_the_server_stops_is_refused() -> Result<()> {
    use tokio::io::{AsyncBufReadExt, AsyncWriteExt};
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    // Leased over HTTP, so that the shutdown stops the robot with a zero.
    let (status, body) = server
        .post(
            "/api/robots/sim-1/cmd",
            OPERATOR,
            json!({"v": 0.05, "omega": 0.0}),
        )
        .await?;
    ensure!(status == 200, "{status} {body}");
    let commands = server
        .session
        .declare_subscriber("msmr/robot/sim-1/cmd")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    // The head of a command, its body held back; the server's 100 Continue says the handler
    // has the request and waits for the body.
    let late = r#"{"v": 0.1, "omega": 0.0}"#;
    let tcp = tokio::net::TcpStream::connect(server.addr).await?;
    let mut tcp = tokio::io::BufReader::new(tcp);
    tcp.get_mut()
        .write_all(
            format!(
                "POST /api/robots/sim-1/cmd HTTP/1.1\r\nHost: {}\r\nAuthorization: Bearer \
                 {OPERATOR}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\
                 Expect: 100-continue\r\n\r\n",
                server.addr,
                late.len()
            )
            .as_bytes(),
        )
        .await?;
    let mut line = String::new();
    tokio::time::timeout(PATIENCE, tcp.read_line(&mut line)).await??;
    ensure!(line.starts_with("HTTP/1.1 100"), "{line}");
    let mut blank = String::new();
    tcp.read_line(&mut blank).await?;

    let stopped = tokio::spawn(server.stop());
    // The shutdown's zero on the wire: the robot is stopped, the server still answering.
    loop {
        let sample = tokio::time::timeout(PATIENCE, commands.recv_async())
            .await
            .context("no zero from the shutdown")?
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let cmd: Value = serde_json::from_slice(&sample.payload().to_bytes())?;
        if cmd["v"] == 0.0 {
            break;
        }
    }
    tcp.get_mut().write_all(late.as_bytes()).await?;
    let mut status_line = String::new();
    tokio::time::timeout(PATIENCE, tcp.read_line(&mut status_line)).await??;
    ensure!(
        status_line.starts_with("HTTP/1.1 503"),
        "the late command was answered {status_line:?}"
    );
    // Whatever was put is delivered by now (the put comes before the answer): only zeros.
    while let Ok(Some(sample)) = commands.try_recv() {
        let cmd: Value = serde_json::from_slice(&sample.payload().to_bytes())?;
        ensure!(
            cmd["v"] == 0.0,
            "a command after the shutdown's zero: {cmd}"
        );
    }
    stopped.await??;
    Ok(())
}

/// A state of the largest size a robot may publish (64 KiB, its frame a few bytes more) reaches
/// a viewer like any other: it does not overflow the socket's write buffer and drop the viewer.
#[tokio::test(flavor = "multi_thread")]
async fn a_state_of_the_largest_size_reaches_a_viewer() -> Result<()> {
    use futures_util::StreamExt;
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let mut viewer = server
        .ws("/api/robots/sim-1/telemetry", VIEWER)
        .await
        .map_err(|s| anyhow::anyhow!("telemetry refused: {s}"))?;
    let (status, mut state) = server.get("/api/robots/sim-1/state", Some(VIEWER)).await?;
    ensure!(status == 200, "{status} {state}");
    // Padded with a field of its own to a few bytes under the payload limit.
    state["pad"] = "".into();
    let room = proto::MAX_PAYLOAD_BYTES - 2 - state.to_string().len();
    state["pad"] = "x".repeat(room).into();
    let big = state.to_string();
    ensure!(
        big.len() == proto::MAX_PAYLOAD_BYTES - 2,
        "{} bytes",
        big.len()
    );
    server
        .session
        .put("msmr/robot/sim-1/state", big.clone())
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let until = Instant::now() + PATIENCE;
    loop {
        let left = until.saturating_duration_since(Instant::now());
        let frame = tokio::time::timeout(left, viewer.next())
            .await
            .context("the big state never came")?
            .context("the viewer's socket closed")??;
        match frame {
            Message::Text(text) if text.len() == big.len() => break,
            Message::Close(why) => anyhow::bail!("the viewer was dropped: {why:?}"),
            _ => {}
        }
    }
    server.stop().await
}

/// An admin's teleop socket whose client vanished (it reads nothing, so answers no ping): its
/// lease, which does not lapse, would lock every operator out for good. The server pings every
/// socket and closes one whose client said nothing for 15 s; the lease goes with it.
#[tokio::test(flavor = "multi_thread")]
async fn a_teleop_socket_whose_client_vanished_is_closed_and_lets_go_of_its_lease() -> Result<()> {
    let server = start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let mut admin = server.teleop("sim-1", ADMIN).await?;
    next_json(&mut admin, "hello", |f| f["type"] == "lease").await?;
    send_json(&mut admin, &json!({"v": 0.02, "omega": 0.0})).await?;
    next_json(&mut admin, "the admin's lease", |f| {
        f["type"] == "lease" && f["you"] == true && f["lease"]["until_released"] == true
    })
    .await?;
    // From now on the admin's client reads nothing: its socket is left as it is, unpolled.
    let (status, body) = server
        .post(
            "/api/robots/sim-1/cmd",
            OPERATOR,
            json!({"v": 0.0, "omega": 0.0}),
        )
        .await?;
    ensure!(status == 409, "the admin holds the lease: {status} {body}");
    let until = Instant::now() + Duration::from_secs(45);
    loop {
        let (status, body) = server
            .post(
                "/api/robots/sim-1/cmd",
                OPERATOR,
                json!({"v": 0.0, "omega": 0.0}),
            )
            .await?;
        if status == 200 {
            break;
        }
        ensure!(
            Instant::now() < until,
            "the vanished admin still holds the lease: {status} {body}"
        );
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    drop(admin);
    server.stop().await
}

/// A flood of `GET /info` shares queries: a robot (here one made by hand on the server's
/// session, its `info` queryable counting and answering slowly) is asked a few times, not once
/// per request; after new gains, the next request asks again.
#[tokio::test(flavor = "multi_thread")]
async fn info_requests_at_once_share_one_query_and_new_gains_ask_again() -> Result<()> {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicU64, Ordering};
    let server = start(0).await?;
    let id = proto::RobotId::new("hand-1")?;
    let config = robot_agent::config::AgentConfig {
        robot_id: id.to_string(),
        ..Default::default()
    };
    let info = robot_agent::agent::robot_info(&config, &id).to_json()?;
    let asked = Arc::new(AtomicU64::new(0));
    let counter = asked.clone();
    let _queryable = server
        .session
        .declare_queryable("msmr/robot/hand-1/info")
        .callback(move |query| {
            counter.fetch_add(1, Ordering::SeqCst);
            let info = info.clone();
            std::thread::spawn(move || {
                // A robot on a slow link.
                std::thread::sleep(Duration::from_millis(100));
                let _ = zenoh::Wait::wait(query.reply(query.key_expr().clone(), info));
            });
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let _alive = server
        .session
        .liveliness()
        .declare_token("msmr/robot/hand-1/alive")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    server
        .get_until("/api/robots", "hand-1 online", |s, b| {
            s == 200 && b[0]["online"] == true
        })
        .await?;
    let (status, _) = server.get("/api/robots/hand-1/info", Some(VIEWER)).await?;
    ensure!(status == 200, "{status}");
    tokio::time::sleep(relay_shared()).await;
    let before = asked.load(Ordering::SeqCst);
    let flood: Vec<_> = (0..40)
        .map(|_| server.get("/api/robots/hand-1/info", Some(VIEWER)))
        .collect();
    for answer in futures_util::future::join_all(flood).await {
        let (status, body) = answer?;
        ensure!(
            status == 200 && body["robot"] == "hand-1",
            "{status} {body}"
        );
    }
    let during = asked.load(Ordering::SeqCst) - before;
    println!("40 info requests at once asked the robot {during} times");
    ensure!(
        during <= 4,
        "40 requests at once asked the robot {during} times"
    );
    // New gains: the next request asks again, whatever the shared answer's age.
    let (status, answer) = server
        .send(
            Method::PUT,
            "/api/robots/hand-1/gains",
            Some(OPERATOR),
            Some(json!({"kp": 0.5, "ki": 0.0, "kd": 0.0}).to_string()),
        )
        .await?;
    ensure!(status == 200, "{status} {answer}");
    let after_gains = asked.load(Ordering::SeqCst);
    let (status, _) = server.get("/api/robots/hand-1/info", Some(VIEWER)).await?;
    ensure!(status == 200, "{status}");
    ensure!(
        asked.load(Ordering::SeqCst) > after_gains,
        "the request after new gains was answered from before them"
    );
    server.stop().await
}

/// How long a shared `info` answer serves, and a little more.
fn relay_shared() -> Duration {
    server::relay::INFO_SHARED_FOR + Duration::from_millis(50)
}
