//! The recorder's loss bound: a real `msmr-server` recording a real `robot-agent` process is
//! killed with SIGKILL at a random moment while an operator drives over the teleop socket,
//! three times over. Each cut-off file is recovered at the next start-up, and read back by the
//! official Python MCAP reader, it holds exactly what the robot sent (this test hears the robot
//! on Zenoh itself), every state in order, up to at most 1 s before the kill.

use anyhow::{Context, Result, ensure};
use futures_util::SinkExt;
use msmr_tests::{
    ChildGuard, binary, free_port, spawn_sim_agent, workspace_root, zenoh_client_config,
};
use serde_json::Value;
use std::collections::BTreeMap;
use std::hash::{BuildHasher, Hasher};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

const VIEWER: &str = "crash-viewer-token";
const OPERATOR: &str = "crash-operator-token";
const ROBOT: &str = "crawler-1";
const PATIENCE: Duration = Duration::from_secs(30);
/// The most a kill may lose, in the robot's time: the recorder's promise.
const LOSS_BOUND_NS: u64 = 1_000_000_000;
const KILLS: usize = 3;

/// A state the robot sent, as this test heard it.
struct Heard {
    at: Instant,
    stamp_ns: u64,
    json: Value,
}

/// A random duration in `[lo, hi)` ms, from the standard library's per-process random keys.
fn random_ms(lo: u64, hi: u64) -> Duration {
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u64(lo);
    Duration::from_millis(lo + h.finish() % (hi - lo))
}

fn python_messages(file: &Path) -> Result<Value> {
    let out = Command::new("python3")
        .arg(workspace_root().join("tests/python/mcap_messages.py"))
        .arg(file)
        .output()?;
    ensure!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(serde_json::from_slice(&out.stdout)?)
}

#[tokio::test(flavor = "multi_thread")]
async fn a_server_killed_during_teleop_loses_at_most_a_second_of_what_the_robot_sent() -> Result<()>
{
    let data = tempfile::tempdir()?;
    let agent_ep = format!("tcp/127.0.0.1:{}", free_port()?);
    let _agent = spawn_sim_agent(ROBOT, &["--listen", &agent_ep])?;
    let zenoh = zenoh::open(zenoh_client_config(&agent_ep)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let heard: Arc<Mutex<BTreeMap<u64, Heard>>> = Arc::default();
    let sink = heard.clone();
    let _states = zenoh
        .declare_subscriber(format!("msmr/robot/{ROBOT}/state"))
        .callback(move |sample| {
            let Ok(json) = serde_json::from_slice::<Value>(&sample.payload().to_bytes()) else {
                return;
            };
            let (Some(seq), Some(stamp_ns)) = (json["seq"].as_u64(), json["stamp_ns"].as_u64())
            else {
                return;
            };
            let at = Instant::now();
            if let Ok(mut heard) = sink.lock() {
                heard.insert(seq, Heard { at, stamp_ns, json });
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    // Hearing the robot before any server starts: every state a server records was heard.
    let until = Instant::now() + PATIENCE;
    while heard
        .lock()
        .map_err(|_| anyhow::anyhow!("poisoned"))?
        .is_empty()
    {
        ensure!(Instant::now() < until, "the robot was never heard");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    let port = free_port()?;
    let base = format!("http://127.0.0.1:{port}");
    let start = || -> Result<ChildGuard> {
        Ok(ChildGuard(
            Command::new(binary("msmr-server")?)
                .args(["--bind", &format!("127.0.0.1:{port}")])
                .args([
                    "--sim-robots",
                    "0",
                    "--no-multicast",
                    "--connect",
                    &agent_ep,
                ])
                .arg("--data-dir")
                .arg(data.path())
                .env("MSMR_VIEWER_TOKEN", VIEWER)
                .env("MSMR_OPERATOR_TOKEN", OPERATOR)
                .stdin(Stdio::null())
                .spawn()?,
        ))
    };
    let http = reqwest::Client::new();
    let sessions = || async {
        let response = http
            .get(format!("{base}/api/sessions"))
            .bearer_auth(VIEWER)
            .send()
            .await?;
        anyhow::Ok(response.json::<Value>().await?)
    };
    let recording = |list: &Value| -> Option<String> {
        list.as_array()?
            .iter()
            .find(|s| {
                s["robot"] == ROBOT && s["end_ns"].is_null() && s["messages"].as_u64() > Some(0)
            })
            .and_then(|s| s["id"].as_str())
            .map(str::to_owned)
    };

    // (session id, when it was killed)
    let mut killed: Vec<(String, Instant)> = Vec::new();
    for round in 0..=KILLS {
        let mut server = start()?;
        let until = Instant::now() + PATIENCE;
        let id = loop {
            if let Ok(list) = sessions().await
                && let Some(id) = recording(&list)
            {
                break id;
            }
            ensure!(
                Instant::now() < until,
                "round {round}: no recording session"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        };
        if round == KILLS {
            // The last start recovers the last cut-off file while it records; once that is
            // done, stop cleanly.
            let until = Instant::now() + PATIENCE;
            loop {
                let listed = sessions().await?;
                let mut recovering = false;
                for (cut, _) in &killed {
                    let entry = listed
                        .as_array()
                        .and_then(|l| l.iter().find(|s| s["id"] == cut.as_str()))
                        .with_context(|| format!("{cut} not listed: {listed}"))?;
                    ensure!(entry["end_ns"].as_u64().is_some(), "{entry}");
                    recovering |= entry["recovering"] == true;
                }
                if !recovering {
                    break;
                }
                ensure!(
                    Instant::now() < until,
                    "the recovery does not end: {listed}"
                );
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            ensure!(server.terminate()?.success());
            break;
        }
        let (mut socket, _) = tokio_tungstenite::connect_async(format!(
            "ws://127.0.0.1:{port}/api/robots/{ROBOT}/teleop?token={OPERATOR}"
        ))
        .await
        .context("teleop socket")?;
        let drive = random_ms(1000, 3000);
        let driving = Instant::now();
        let mut tick = tokio::time::interval(Duration::from_millis(50));
        let mut seq = 0u64;
        while driving.elapsed() < drive {
            tick.tick().await;
            seq += 1;
            let omega = if seq % 40 < 20 { 0.2 } else { -0.2 };
            let frame = format!(r#"{{"v": 0.06, "omega": {omega}, "seq": {seq}}}"#);
            socket.send(Message::text(frame)).await?;
        }
        server.0.kill()?;
        let at = Instant::now();
        server.0.wait()?;
        killed.push((id, at));
    }

    let heard = heard.lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
    for (id, killed_at) in &killed {
        let file = data.path().join(format!("{id}.mcap"));
        msmr_tests::mcap_doctor(&file)?;
        let read = python_messages(&file)?;
        ensure!(
            read["metadata"]["msmr.recovered"].is_object(),
            "{id} not marked recovered"
        );
        let states = read["topics"]["state"].as_array().context("states")?;
        let seqs: Vec<u64> = states
            .iter()
            .filter_map(|s| s["data"]["seq"].as_u64())
            .collect();
        ensure!(
            seqs.len() == states.len() && !seqs.is_empty(),
            "{id}: states without seq"
        );
        // Exactly what the robot sent, every state in order from the first recorded.
        for state in states {
            let seq = state["data"]["seq"].as_u64().unwrap_or_default();
            let sent = heard
                .get(&seq)
                .with_context(|| format!("{id}: state {seq} never sent"))?;
            ensure!(
                sent.json == state["data"],
                "{id}: state {seq} differs from what was sent"
            );
        }
        let (first, last) = (seqs[0], seqs[seqs.len() - 1]);
        ensure!(
            seqs == (first..=last).collect::<Vec<_>>(),
            "{id}: states missing in the middle"
        );
        // The loss: what the robot sent before the kill and the file does not have.
        let last_sent = heard
            .range(first..)
            .take_while(|(_, h)| h.at <= *killed_at)
            .last()
            .map(|(_, h)| h.stamp_ns)
            .context("nothing heard before the kill")?;
        let last_kept = heard.get(&last).map(|h| h.stamp_ns).context("last kept")?;
        let lost_ns = last_sent.saturating_sub(last_kept);
        println!(
            "{id}: {} states kept, {:.0} ms lost before the kill",
            seqs.len(),
            lost_ns as f64 / 1e6
        );
        ensure!(
            lost_ns <= LOSS_BOUND_NS,
            "{id}: {:.0} ms of states lost (bound {} ms)",
            lost_ns as f64 / 1e6,
            LOSS_BOUND_NS / 1_000_000
        );
        let cmds = read["topics"]["cmd"].as_array().context("commands")?;
        ensure!(
            cmds.iter().any(|c| c["data"]["source"] == "teleop"),
            "{id}: no teleop command recorded"
        );
    }
    Ok(())
}
