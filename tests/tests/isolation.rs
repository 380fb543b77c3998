//! What happens when MSMR processes meet on one machine: two demo servers started side by side
//! with the default Zenoh settings each see only their own simulated robots and drive them; and
//! two agents that claim one robot id on one fleet are reported instead of being merged into
//! one robot, and that robot is not driven until one of them goes.

use anyhow::{Context, Result, ensure};
use msmr_tests::bench::{OPERATOR, PATIENCE, ServerProc, VIEWER, spawn_agent};
use msmr_tests::{ChildGuard, binary, free_port};
use proto::Message as _;
use serde_json::{Value, json};
use std::collections::HashMap;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A demo server as the README starts it, on its own HTTP port and data directory, with every
/// Zenoh setting left at its default.
fn demo(port: u16, data: &std::path::Path) -> Result<ChildGuard> {
    Ok(ChildGuard(
        Command::new(binary("msmr-server")?)
            .args(["--bind", &format!("127.0.0.1:{port}")])
            .arg("--data-dir")
            .arg(data)
            .env("MSMR_OPERATOR_TOKEN", OPERATOR)
            .env("MSMR_VIEWER_TOKEN", VIEWER)
            .stdin(Stdio::null())
            .spawn()?,
    ))
}

async fn get(http: &reqwest::Client, base: &str, path: &str) -> Result<(u16, Value)> {
    let response = http
        .get(format!("{base}{path}"))
        .bearer_auth(VIEWER)
        .send()
        .await?;
    let status = response.status().as_u16();
    Ok((status, response.json().await?))
}

/// Waits until `path` answers 200 with a body `done` accepts; the body.
async fn until(
    http: &reqwest::Client,
    base: &str,
    path: &str,
    what: &str,
    done: impl Fn(&Value) -> bool,
) -> Result<Value> {
    let deadline = Instant::now() + PATIENCE;
    loop {
        if let Ok((200, body)) = get(http, base, path).await
            && done(&body)
        {
            return Ok(body);
        }
        ensure!(Instant::now() < deadline, "{base}{path}: never {what}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The newest mode each agent process reported, by its instance id.
type Modes = Arc<Mutex<HashMap<Vec<u8>, proto::Mode>>>;

/// Waits until two agent processes have reported, and the newest mode of each passes `done`.
async fn both_agents(modes: &Modes, what: &str, done: impl Fn(proto::Mode) -> bool) -> Result<()> {
    let deadline = Instant::now() + PATIENCE;
    loop {
        let now: Vec<proto::Mode> = modes
            .lock()
            .map_err(|_| anyhow::anyhow!("poisoned"))?
            .values()
            .copied()
            .collect();
        if now.len() == 2 && now.iter().all(|m| done(*m)) {
            return Ok(());
        }
        ensure!(
            Instant::now() < deadline,
            "never both agents {what}: {now:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn two_demos_side_by_side_each_see_and_drive_only_their_own_robots() -> Result<()> {
    let (a_data, b_data) = (tempfile::tempdir()?, tempfile::tempdir()?);
    let (a_port, b_port) = (free_port()?, free_port()?);
    let _a = demo(a_port, a_data.path())?;
    let _b = demo(b_port, b_data.path())?;
    let http = reqwest::Client::new();
    for base in [
        format!("http://127.0.0.1:{a_port}"),
        format!("http://127.0.0.1:{b_port}"),
    ] {
        let robots = until(&http, &base, "/api/robots", "two robots online", |b| {
            b.as_array().is_some_and(|r| {
                r.len() == 2
                    && r.iter()
                        .all(|r| r["online"] == true && r["publishers"] == 1)
            })
        })
        .await?;
        let ids: Vec<&str> = robots
            .as_array()
            .context("list")?
            .iter()
            .filter_map(|r| r["id"].as_str())
            .collect();
        ensure!(ids == ["sim-1", "sim-2"], "{base}: {ids:?}");
        // Each robot answers its own server's info query, and moves when told to.
        for robot in ids {
            until(
                &http,
                &base,
                &format!("/api/robots/{robot}/info"),
                "described",
                |b| b["robot"] == robot,
            )
            .await?;
            let response = http
                .post(format!("{base}/api/robots/{robot}/cmd"))
                .bearer_auth(OPERATOR)
                .json(&json!({"v": 0.05, "omega": 0.0}))
                .send()
                .await?;
            let status = response.status();
            let body = response.text().await?;
            ensure!(status == 200, "{base} {robot}: {status} {body}");
            until(
                &http,
                &base,
                &format!("/api/robots/{robot}/state"),
                "moving",
                |s| s["cmd"]["v"].as_f64() > Some(0.0),
            )
            .await?;
        }
    }
    // The two fleets stayed apart: each server's robots have one publisher (their own).
    for port in [a_port, b_port] {
        let (_, robots) = get(&http, &format!("http://127.0.0.1:{port}"), "/api/robots").await?;
        ensure!(
            robots
                .as_array()
                .is_some_and(|r| r.len() == 2 && r.iter().all(|r| r["publishers"] == 1)),
            "{port}: {robots}"
        );
    }
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn two_agents_claiming_one_id_are_reported_and_not_driven_until_one_goes() -> Result<()> {
    let mut server = ServerProc::spawn(0).await?;
    let _first = spawn_agent("crawler-1", &server.zenoh, 50)?;
    server.wait_online(&["crawler-1".to_owned()]).await?;
    let base = server.base.clone();
    let http = server.http.clone();
    until(&http, &base, "/api/robots", "one publisher", |b| {
        b[0]["publishers"] == 1
    })
    .await?;
    let drive = || async {
        let response = http
            .post(format!("{base}/api/robots/crawler-1/cmd"))
            .bearer_auth(OPERATOR)
            .json(&json!({"v": 0.05, "omega": 0.0}))
            .send()
            .await?;
        let status = response.status().as_u16();
        anyhow::Ok((status, response.json::<Value>().await?))
    };
    ensure!(drive().await?.0 == 200);

    let mut second = spawn_agent("crawler-1", &server.zenoh, 50)?;
    let robots = until(&http, &base, "/api/robots", "two publishers", |b| {
        b[0]["publishers"] == 2
    })
    .await?;
    let problem = robots[0]["problem"].as_str().unwrap_or_default();
    ensure!(
        problem.contains("2 agents publish states as `crawler-1`"),
        "{robots}"
    );
    let (status, body) = drive().await?;
    ensure!(
        status == 409
            && body["error"]
                .as_str()
                .is_some_and(|e| e.contains("two agents claim robot `crawler-1`")),
        "{status} {body}"
    );
    // The fault is in the robot's session log.
    let sessions = until(&http, &base, "/api/sessions", "a session", |b| {
        b.as_array()
            .is_some_and(|l| l.iter().any(|s| s["end_ns"].is_null()))
    })
    .await?;
    let id = sessions
        .as_array()
        .and_then(|l| l.iter().find(|s| s["end_ns"].is_null()))
        .and_then(|s| s["id"].as_str())
        .context("recording session")?
        .to_owned();
    until(
        &http,
        &base,
        &format!("/api/sessions/{id}/events"),
        "the fault logged",
        |b| {
            b.as_array().is_some_and(|e| {
                e.iter().any(|e| {
                    e["kind"] == "fault"
                        && e["detail"].as_str().is_some_and(|d| {
                            d.starts_with("two agents publish states as `crawler-1`")
                        })
                })
            })
        },
    )
    .await?;
    // E-stop and release still work: they reach both agents, each seen in its own states
    // (told apart by their instance id attachment).
    // A client of the server's peer (which routes for its clients): the agents listen on
    // nothing, so a peer would hear only the server itself.
    let settings = bus::ZenohSettings {
        mode: Some("client".into()),
        connect: vec![server.zenoh.clone()],
        multicast_scouting: Some(false),
        ..bus::ZenohSettings::default()
    };
    let zenoh = zenoh::open(bus::zenoh_config(&settings)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let modes: Modes = Arc::default();
    let sink = modes.clone();
    let _states = zenoh
        .declare_subscriber("msmr/robot/crawler-1/state")
        .callback(move |sample| {
            let (Some(instance), Ok(state)) = (
                sample.attachment().map(|a| a.to_bytes().to_vec()),
                proto::RobotState::from_json(&sample.payload().to_bytes()),
            ) else {
                return;
            };
            if let Ok(mut modes) = sink.lock() {
                modes.insert(instance, state.mode);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    both_agents(&modes, "in their own mode", |_| true).await?;
    let estop = http
        .post(format!("{base}/api/robots/crawler-1/estop"))
        .bearer_auth(OPERATOR)
        .json(&json!({}))
        .send()
        .await?;
    ensure!(estop.status() == 200, "{}", estop.status());
    both_agents(&modes, "e-stopped", |m| m == proto::Mode::Estop).await?;
    let release = http
        .post(format!("{base}/api/robots/crawler-1/estop/release"))
        .bearer_auth(OPERATOR)
        .json(&json!({}))
        .send()
        .await?;
    ensure!(release.status() == 200, "{}", release.status());
    both_agents(&modes, "out of the e-stop", |m| m != proto::Mode::Estop).await?;

    // The second one goes: within the window the robot is one again and drives.
    second.0.kill()?;
    second.0.wait()?;
    until(&http, &base, "/api/robots", "one publisher again", |b| {
        b[0]["publishers"] == 1 && b[0]["problem"].is_null()
    })
    .await?;
    let deadline = Instant::now() + PATIENCE;
    loop {
        let (status, body) = drive().await?;
        if status == 200 {
            break;
        }
        // Until the robot leaves e-stop after the release.
        ensure!(
            Instant::now() < deadline,
            "never driven again: {status} {body}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    ensure!(server.stop()?.success());
    Ok(())
}
