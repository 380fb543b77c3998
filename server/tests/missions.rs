//! Missions through a real server: an operator starts and ends a mission over HTTP, the list
//! shows the mission's file, the files carry the mission and link up; a data directory that
//! stops taking files is reported in `/api/stats` while driving goes on; and a server whose
//! data directory cannot be written refuses to start, saying why.

mod common;

use anyhow::{Context, Result, ensure};
use common::{OPERATOR, PATIENCE, VIEWER, config, start, start_with, topics};
use serde_json::{Value, json};
use std::time::{Duration, Instant};

fn sim1_recording(list: &Value) -> Option<&Value> {
    list.as_array()?
        .iter()
        .find(|s| s["robot"] == "sim-1" && s["end_ns"].is_null())
}

fn listed<'a>(list: &'a Value, id: &str) -> Option<&'a Value> {
    list.as_array()?.iter().find(|s| s["id"] == id)
}

#[tokio::test(flavor = "multi_thread")]
async fn a_mission_gets_its_own_file_in_the_list_and_bad_requests_change_nothing() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let mut c = config(1)?;
    c.data_dir = dir.path().to_path_buf();
    let server = start_with(c).await?;
    let list = server
        .get_until("/api/sessions", "sim-1 recording", |s, b| {
            s == 200 && sim1_recording(b).is_some()
        })
        .await?;
    let before = sim1_recording(&list).context("recording")?["id"]
        .as_str()
        .context("id")?
        .to_owned();

    // Refused, and nothing is cut: no mission to end, bad names, wrong robot, wrong role.
    let (status, body) = server
        .send(
            reqwest::Method::DELETE,
            "/api/robots/sim-1/mission",
            Some(OPERATOR),
            None,
        )
        .await?;
    ensure!(
        status == 409
            && body["error"]
                .as_str()
                .is_some_and(|e| e.contains("no mission")),
        "{status} {body}"
    );
    for (bad, want) in [
        (json!({"name": "   "}), 422),
        (json!({"name": "two\nlines"}), 422),
        (json!({"name": "x".repeat(81)}), 422),
        (json!({"name": "m", "nmae": "typo"}), 422),
        (json!({"title": "m"}), 422),
        (json!(["m"]), 400),
    ] {
        let (status, body) = server
            .post("/api/robots/sim-1/mission", OPERATOR, bad.clone())
            .await?;
        ensure!(
            status == want && body["error"].is_string(),
            "{bad}: {status} {body}"
        );
    }
    let (status, _) = server
        .post("/api/robots/nope/mission", OPERATOR, json!({"name": "m"}))
        .await?;
    ensure!(status == 404, "unknown robot: {status}");
    let (status, _) = server
        .post("/api/robots/sim-1/mission", VIEWER, json!({"name": "m"}))
        .await?;
    ensure!(status == 403, "viewer: {status}");
    let (_, list) = server.get("/api/sessions", Some(VIEWER)).await?;
    ensure!(
        sim1_recording(&list).and_then(|s| s["id"].as_str()) == Some(before.as_str()),
        "a refused request cut the file: {list}"
    );

    let (status, started) = server
        .post(
            "/api/robots/sim-1/mission",
            OPERATOR,
            json!({"name": " Hull port side, frames 30-40 "}),
        )
        .await?;
    ensure!(status == 200, "{status} {started}");
    ensure!(started["closed"] == before.as_str(), "{started}");
    ensure!(
        started["mission"] == "Hull port side, frames 30-40",
        "{started}"
    );
    let mission_file = started["session"].as_str().context("session")?.to_owned();
    ensure!(
        mission_file.starts_with("sim-1-")
            && mission_file.ends_with("-hull-port-side-frames-30-40"),
        "{mission_file}"
    );

    // Driving during the mission is recorded in the mission's file.
    let (status, body) = server
        .post(
            "/api/robots/sim-1/cmd",
            OPERATOR,
            json!({"v": 0.05, "omega": 0.1}),
        )
        .await?;
    ensure!(status == 200, "cmd: {status} {body}");
    let list = server
        .get_until(
            "/api/sessions",
            "the mission's file with messages",
            |s, b| {
                s == 200
                    && listed(b, &mission_file).is_some_and(|m| m["messages"].as_u64() > Some(20))
            },
        )
        .await?;
    let entry = listed(&list, &mission_file).context("listed")?;
    ensure!(
        entry["mission"] == "Hull port side, frames 30-40"
            && entry["part"] == 1
            && entry["previous"].is_null(),
        "{entry}"
    );
    let old = listed(&list, &before).context("the file before")?;
    ensure!(
        old["end_ns"].as_u64().is_some() && old["mission"].is_null(),
        "{old}"
    );

    let (status, ended) = server
        .send(
            reqwest::Method::DELETE,
            "/api/robots/sim-1/mission",
            Some(OPERATOR),
            None,
        )
        .await?;
    ensure!(
        status == 200 && ended["closed"] == mission_file.as_str(),
        "{status} {ended}"
    );
    let after = ended["session"]
        .as_str()
        .context("a plain file after")?
        .to_owned();
    let data = server.stop_keeping_data().await?;
    ensure!(data.is_none());

    let read = |id: &str| proto::log::read_session_file(&dir.path().join(format!("{id}.mcap")));
    let mission = read(&mission_file)?;
    ensure!(mission.finished, "{mission:?}");
    ensure!(mission.session[proto::log::METADATA_MISSION] == "Hull port side, frames 30-40");
    let end = mission.session_end.clone().context("end record")?;
    ensure!(
        end[proto::log::METADATA_END_REASON] == "mission end",
        "{end:?}"
    );
    ensure!(
        !read(&after)?
            .session
            .contains_key(proto::log::METADATA_MISSION)
    );
    let (counts, events) = topics(&std::fs::read(
        dir.path().join(format!("{mission_file}.mcap")),
    )?)?;
    ensure!(counts.get("/robot/sim-1/cmd") >= Some(&1), "{counts:?}");
    let said: Vec<&str> = events
        .iter()
        .filter(|e| e["kind"] == "mission")
        .filter_map(|e| e["detail"].as_str())
        .collect();
    ensure!(
        said == [
            "operator-1 started mission 'Hull port side, frames 30-40'",
            "operator-1 ended mission 'Hull port side, frames 30-40'"
        ],
        "{said:?}"
    );
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn a_data_directory_that_stops_taking_files_is_reported_and_driving_goes_on() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let data = dir.path().join("data");
    let mut c = config(1)?;
    c.data_dir = data.clone();
    let server = start_with(c).await?;
    server
        .get_until("/api/sessions", "sim-1 recording", |s, b| {
            s == 200 && sim1_recording(b).is_some()
        })
        .await?;
    let (status, stats) = server.get("/api/stats", Some(VIEWER)).await?;
    ensure!(
        status == 200 && stats["recorder"]["status"] == "ok",
        "{stats}"
    );

    // The directory goes away under the server (a disk unmounted, a clean-up script).
    std::fs::remove_dir_all(&data)?;
    let (status, body) = server
        .post(
            "/api/robots/sim-1/mission",
            OPERATOR,
            json!({"name": "tank 3"}),
        )
        .await?;
    ensure!(status == 503, "{status} {body}");
    let error = body["error"].as_str().unwrap_or_default();
    ensure!(
        error.contains("cannot open a new session file") && error.contains("still be driven"),
        "{error}"
    );
    let (_, stats) = server.get("/api/stats", Some(VIEWER)).await?;
    let recorder = &stats["recorder"];
    ensure!(recorder["status"] == "failing", "{stats}");
    ensure!(
        recorder["failures"][0]["robot"] == "sim-1"
            && recorder["failures"][0]["since_ns"].as_u64() > Some(0),
        "{stats}"
    );
    ensure!(
        recorder["line"]
            .as_str()
            .is_some_and(|l| l.contains("FAILING") && l.contains("driving is not affected")),
        "{stats}"
    );

    // Driving goes on.
    let (status, body) = server
        .post(
            "/api/robots/sim-1/cmd",
            OPERATOR,
            json!({"v": 0.05, "omega": 0.0}),
        )
        .await?;
    ensure!(
        status == 200,
        "cmd while the recorder fails: {status} {body}"
    );
    let state = server
        .get_until("/api/robots/sim-1/state", "the robot moving", |s, b| {
            s == 200 && b["cmd"]["v"].as_f64() > Some(0.0)
        })
        .await?;
    ensure!(state["mode"] == "api", "{state}");

    // Back: within the retry wait the mission's file opens and says what was missed.
    std::fs::create_dir(&data)?;
    let until = Instant::now() + PATIENCE;
    loop {
        let (_, stats) = server.get("/api/stats", Some(VIEWER)).await?;
        if stats["recorder"]["status"] == "ok" {
            break;
        }
        ensure!(
            Instant::now() < until,
            "the recorder did not recover: {stats}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let (_, list) = server.get("/api/sessions", Some(VIEWER)).await?;
    let resumed = sim1_recording(&list).context("recording again")?.clone();
    ensure!(resumed["mission"] == "tank 3", "{resumed}");
    let id = resumed["id"].as_str().context("id")?.to_owned();
    server.stop().await?;
    let (_, events) = topics(&std::fs::read(data.join(format!("{id}.mcap")))?)?;
    ensure!(
        events.iter().any(|e| e["kind"] == "fault"
            && e["detail"]
                .as_str()
                .is_some_and(|d| d.starts_with("recording of sim-1 failed for"))),
        "{events:?}"
    );
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn a_second_server_on_the_same_data_directory_refuses_to_start_and_says_why() -> Result<()> {
    let first = start(1).await?;
    first.wait_online(&["sim-1"]).await?;
    let dir = first.data_dir.as_ref().context("a data directory")?.path();
    let started = std::time::Instant::now();
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_msmr-server"))
        .args(["--sim-robots", "0", "--bind", "127.0.0.1:0", "--data-dir"])
        .arg(dir)
        .env("MSMR_OPERATOR_TOKEN", "t")
        .output()?;
    let stderr = String::from_utf8_lossy(&output.stderr);
    ensure!(!output.status.success(), "started anyway: {stderr}");
    ensure!(
        stderr.contains("another msmr-server records into") && stderr.contains("--data-dir"),
        "{stderr}"
    );
    // It waited a moment for a server on its way out, no more.
    ensure!(started.elapsed() < std::time::Duration::from_secs(30));
    // The first server's recording is untouched: it still records, and its file is its own.
    let (status, sessions) = first.get("/api/sessions", Some(VIEWER)).await?;
    ensure!(status == 200, "{status}");
    ensure!(
        sessions
            .as_array()
            .is_some_and(|l| l.iter().any(|s| s["end_ns"].is_null())),
        "{sessions}"
    );
    first.stop().await
}
#[test]
fn a_server_whose_data_directory_cannot_be_written_refuses_to_start_and_says_why() -> Result<()> {
    let dir = tempfile::tempdir()?;
    // A file where the directory should be: nothing can be created under it.
    let blocked = dir.path().join("msmr-data");
    std::fs::write(&blocked, b"not a directory")?;
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_msmr-server"))
        .args(["--sim-robots", "0", "--bind", "127.0.0.1:0", "--data-dir"])
        .arg(blocked.join("sessions"))
        .env("MSMR_OPERATOR_TOKEN", "t")
        .output()?;
    let stderr = String::from_utf8_lossy(&output.stderr);
    ensure!(!output.status.success(), "started anyway: {stderr}");
    ensure!(
        stderr.contains("cannot record session logs in") && stderr.contains("--data-dir"),
        "{stderr}"
    );
    Ok(())
}
