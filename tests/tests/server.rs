//! A real `msmr-server` process with a real fleet: `robot-agent run` processes on their own
//! Zenoh endpoints, the server connected to them, this test speaking HTTP to the server and
//! Zenoh to the agents.

use anyhow::{Context, Result, ensure};
use msmr_tests::{ChildGuard, binary, free_port, zenoh_client_config};
use proto::{Message, RobotState};
use serde_json::{Value, json};
use std::time::{Duration, Instant};

const OPERATOR: &str = "e2e-operator-token";
const VIEWER: &str = "e2e-viewer-token";

/// A `robot-agent run` with the kinematic plant, listening on its own endpoint.
fn agent(id: &str, endpoint: &str) -> Result<ChildGuard> {
    msmr_tests::spawn_sim_agent(id, &["--listen", endpoint])
}

/// `msmr-server` for a real fleet (no simulated robots), connected to `agents`.
fn server(http_port: u16, data_dir: &std::path::Path, agents: &[&str]) -> Result<ChildGuard> {
    let bind = format!("127.0.0.1:{http_port}");
    let data = data_dir.display().to_string();
    let mut args = vec![
        "--bind",
        &bind,
        "--sim-robots",
        "0",
        "--data-dir",
        &data,
        "--no-multicast",
    ];
    for endpoint in agents {
        args.extend(["--connect", endpoint]);
    }
    let process = std::process::Command::new(binary("msmr-server")?)
        .args(&args)
        .env("MSMR_OPERATOR_TOKEN", OPERATOR)
        .env("MSMR_VIEWER_TOKEN", VIEWER)
        .stdin(std::process::Stdio::null())
        .spawn()?;
    Ok(ChildGuard(process))
}

struct Http {
    base: String,
    client: reqwest::Client,
}

impl Http {
    fn new(port: u16) -> Self {
        Self {
            base: format!("http://127.0.0.1:{port}"),
            client: reqwest::Client::new(),
        }
    }

    async fn robots(&self) -> Result<Option<Value>> {
        let response = self
            .client
            .get(format!("{}/api/robots", self.base))
            .bearer_auth(VIEWER)
            .send()
            .await;
        // Not listening yet while the server starts.
        let Ok(response) = response else {
            return Ok(None);
        };
        Ok(Some(response.json().await.context("robots JSON")?))
    }

    /// Polls the robot list until `done` holds for it.
    async fn robots_until(
        &self,
        what: &str,
        patience: Duration,
        done: impl Fn(&Value) -> bool,
    ) -> Result<()> {
        let until = Instant::now() + patience;
        loop {
            let robots = self.robots().await?;
            if robots.as_ref().is_some_and(&done) {
                return Ok(());
            }
            ensure!(
                Instant::now() < until,
                "timed out waiting for {what}; last {robots:?}"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Polls `GET /api/sessions` until `done` holds for it.
    async fn sessions_until(&self, what: &str, done: impl Fn(&Value) -> bool) -> Result<()> {
        let until = Instant::now() + Duration::from_secs(30);
        loop {
            let sessions: Value = self
                .client
                .get(format!("{}/api/sessions", self.base))
                .bearer_auth(VIEWER)
                .send()
                .await?
                .json()
                .await?;
            if done(&sessions) {
                return Ok(());
            }
            ensure!(
                Instant::now() < until,
                "timed out waiting for {what}; last {sessions}"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    async fn cmd(&self, robot: &str, body: Value) -> Result<(u16, Value)> {
        let response = self
            .client
            .post(format!("{}/api/robots/{robot}/cmd", self.base))
            .bearer_auth(OPERATOR)
            .json(&body)
            .send()
            .await?;
        let status = response.status().as_u16();
        Ok((status, response.json().await?))
    }
}

fn online(robots: &Value, id: &str) -> Option<bool> {
    robots
        .as_array()?
        .iter()
        .find(|r| r["id"] == id)
        .and_then(|r| r["online"].as_bool())
}

#[tokio::test(flavor = "multi_thread")]
async fn agents_joining_and_dying_change_the_fleet() -> Result<()> {
    let (a, b) = (free_port()?, free_port()?);
    let (endpoint_a, endpoint_b) = (format!("tcp/127.0.0.1:{a}"), format!("tcp/127.0.0.1:{b}"));
    let data = tempfile::tempdir()?;
    let http_port = free_port()?;
    let _first = agent("e2e-a", &endpoint_a)?;
    let _server = server(http_port, data.path(), &[&endpoint_a, &endpoint_b])?;
    let http = Http::new(http_port);
    http.robots_until("e2e-a online", Duration::from_secs(30), |r| {
        online(r, "e2e-a") == Some(true) && online(r, "e2e-b").is_none()
    })
    .await?;

    // A robot started after the server appears without a restart...
    let mut second = agent("e2e-b", &endpoint_b)?;
    http.robots_until("e2e-b online", Duration::from_secs(30), |r| {
        online(r, "e2e-b") == Some(true)
    })
    .await?;

    // ...and one that dies (no clean exit) goes offline within the Zenoh lease (10 s)...
    let recording = |sessions: &Value, robot: &str, open: bool| {
        sessions.as_array().is_some_and(|list| {
            list.iter()
                .any(|s| s["robot"] == robot && s["end_ns"].is_null() == open)
        })
    };
    http.sessions_until("e2e-b recorded", |s| recording(s, "e2e-b", true))
        .await?;
    let killed = Instant::now();
    second.0.kill()?;
    second.0.wait()?;
    http.robots_until("e2e-b offline", Duration::from_secs(20), |r| {
        online(r, "e2e-b") == Some(false) && online(r, "e2e-a") == Some(true)
    })
    .await?;
    println!("SIGKILLed agent offline after {:?}", killed.elapsed());
    // ...and its session closes, while the other robot's goes on.
    http.sessions_until("e2e-b's session closed", |s| {
        recording(s, "e2e-b", false) && !recording(s, "e2e-b", true) && recording(s, "e2e-a", true)
    })
    .await?;
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn stopping_the_server_stops_the_robots_it_was_driving() -> Result<()> {
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let data = tempfile::tempdir()?;
    let http_port = free_port()?;
    let _robot = agent("e2e-driven", &endpoint)?;
    let mut server = server(http_port, data.path(), &[&endpoint])?;
    let http = Http::new(http_port);
    http.robots_until("robot online", Duration::from_secs(30), |r| {
        online(r, "e2e-driven") == Some(true)
    })
    .await?;

    // Watch the robot directly, not through the server that is about to stop.
    let session = zenoh::open(zenoh_client_config(&endpoint)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let states = session
        .declare_subscriber("msmr/robot/e2e-driven/state")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let next_state = || async {
        let sample = tokio::time::timeout(Duration::from_secs(5), states.recv_async())
            .await
            .context("no state")?
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        anyhow::Ok(RobotState::from_json(&sample.payload().to_bytes())?)
    };

    // Drive over HTTP with numbered commands until the robot moves.
    let until = Instant::now() + Duration::from_secs(20);
    let mut seq = 0u64;
    loop {
        seq += 1;
        let (status, answer) = http
            .cmd("e2e-driven", json!({"v": 0.1, "omega": 0.0, "seq": seq}))
            .await?;
        ensure!(status == 200, "{status} {answer}");
        let state = next_state().await?;
        if state.last_cmd.and_then(|c| c.seq).is_some() && state.cmd.v > 0.05 {
            break;
        }
        ensure!(Instant::now() < until, "robot never moved: {state:?}");
    }

    // SIGTERM: the server sends the robot it holds a lease on one zero command (no seq) before
    // it exits, so the robot is stopped by the server, not only by its watchdog.
    let status = server.terminate()?;
    ensure!(status.success(), "server exited with {status}");
    let until = Instant::now() + Duration::from_secs(10);
    loop {
        let state = next_state().await?;
        let zero_applied = state
            .last_cmd
            .is_some_and(|c| c.seq.is_none() && c.source == proto::Source::Api);
        if zero_applied {
            break;
        }
        ensure!(
            Instant::now() < until,
            "no zero command from the stopping server; last {state:?}"
        );
    }
    Ok(())
}

fn entry<'a>(robots: &'a Value, id: &str) -> Option<&'a Value> {
    robots.as_array()?.iter().find(|r| r["id"] == id)
}

/// An e-stop engaged around the server (straight on the robot's Zenoh `estop` key, as a
/// pendant or another service may) must not be lost when the robot's agent dies and comes back:
/// the new agent starts unlatched, so the server stops it again and refuses commands until a
/// release.
#[tokio::test(flavor = "multi_thread")]
async fn a_robots_own_estop_outlives_its_agent_until_released() -> Result<()> {
    const ROBOT: &str = "e2e-pendant";
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let data = tempfile::tempdir()?;
    let http_port = free_port()?;
    let mut first = agent(ROBOT, &endpoint)?;
    let _server = server(http_port, data.path(), &[&endpoint])?;
    let http = Http::new(http_port);
    let patience = Duration::from_secs(30);
    let mode = |r: &Value| entry(r, ROBOT).map(|e| (e["online"].clone(), e["mode"].clone()));
    http.robots_until("robot online", patience, |r| {
        mode(r) == Some((json!(true), json!("idle")))
    })
    .await?;

    // The pendant: this test, on the agent's own endpoint.
    let pendant = zenoh::open(zenoh_client_config(&endpoint)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    pendant
        .put(
            format!("msmr/robot/{ROBOT}/estop"),
            json!({"engage": true, "source": "pendant"}).to_string(),
        )
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    http.robots_until("the robot's e-stop", patience, |r| {
        mode(r) == Some((json!(true), json!("estop")))
    })
    .await?;
    drop(pendant);

    // The agent dies and another starts in its place: it knows nothing of the e-stop.
    first.0.kill()?;
    first.0.wait()?;
    http.robots_until("the dead agent offline", patience, |r| {
        entry(r, ROBOT).is_some_and(|e| e["online"] == json!(false))
    })
    .await?;
    let _second = agent(ROBOT, &endpoint)?;
    http.robots_until("the new agent e-stopped by the server", patience, |r| {
        mode(r) == Some((json!(true), json!("estop")))
    })
    .await?;
    let (status, answer) = http.cmd(ROBOT, json!({"v": 0.1, "omega": 0.0})).await?;
    ensure!(
        status == 409,
        "a command while e-stopped: {status} {answer}"
    );

    // A release through the server ends it, and the robot drives again.
    let released: Value = http
        .client
        .post(format!("{}/api/robots/{ROBOT}/estop/release", http.base))
        .bearer_auth(OPERATOR)
        .send()
        .await?
        .json()
        .await?;
    ensure!(released["confirmed"] == json!(true), "{released}");
    let (status, answer) = http.cmd(ROBOT, json!({"v": 0.1, "omega": 0.0})).await?;
    ensure!(
        status == 200,
        "a command after the release: {status} {answer}"
    );
    Ok(())
}
