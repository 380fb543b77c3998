//! Session logs through a real server: a simulated robot is recorded, its file is listed and
//! downloaded over real HTTP while recording, finished at shutdown, and found again by a
//! server restarted on the same data directory. Files are read back with the `mcap` crate.

mod common;

use anyhow::{Context, Result, ensure};
use common::{OPERATOR, PATIENCE, VIEWER, config, start_with, topics};
use std::path::Path;
use std::time::{Duration, Instant};

fn recording(body: &serde_json::Value) -> Option<&serde_json::Value> {
    body.as_array()?.iter().find(|s| {
        s["robot"] == "sim-1" && s["end_ns"].is_null() && s["messages"].as_u64() > Some(0)
    })
}

#[tokio::test(flavor = "multi_thread")]
async fn a_session_is_recorded_listed_downloaded_finished_and_indexed_again() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let mut first = config(1)?;
    first.data_dir = dir.path().to_path_buf();
    let server = start_with(first).await?;

    let listed = server
        .get_until(
            "/api/sessions",
            "a recording session of sim-1",
            |status, body| status == 200 && recording(body).is_some(),
        )
        .await?;
    let session = recording(&listed).context("recording")?.clone();
    let id = session["id"].as_str().context("id")?.to_owned();
    ensure!(
        id.starts_with("sim-1-") && id.ends_with('Z'),
        "session id {id}"
    );
    ensure!(session["start_ns"].as_u64() > Some(0), "{session}");

    // A command relayed through the server takes the lease: both are recorded.
    let (status, body) = server
        .post(
            "/api/robots/sim-1/cmd",
            OPERATOR,
            serde_json::json!({"v": 0.05, "omega": 0.0}),
        )
        .await?;
    ensure!(status == 200, "cmd: {status} {body}");

    // The file while recording: what was flushed, complete records only. Within a flush
    // period it holds the command and the lease change too.
    let url = format!("{}/api/sessions/{id}/mcap", server.base);
    let until = Instant::now() + PATIENCE;
    loop {
        let response = server.http.get(&url).bearer_auth(VIEWER).send().await?;
        ensure!(response.status().as_u16() == 200);
        let headers = response.headers().clone();
        ensure!(
            headers["content-type"] == "application/octet-stream",
            "{headers:?}"
        );
        ensure!(
            headers["content-disposition"]
                .to_str()?
                .contains(&format!("{id}.mcap")),
            "{headers:?}"
        );
        let partial = response.bytes().await?;
        let (counts, events) = topics(&partial)?;
        let kinds: Vec<String> = events
            .iter()
            .map(|e| e["kind"].as_str().unwrap_or_default().to_owned())
            .collect();
        ensure!(
            counts.get("/robot/sim-1/state").copied().unwrap_or(0) > 0,
            "{counts:?}"
        );
        ensure!(counts.contains_key("/robot/sim-1/tf"), "{counts:?}");
        if counts.contains_key("/robot/sim-1/cmd") && kinds.iter().any(|k| k == "lease") {
            break;
        }
        ensure!(
            Instant::now() < until,
            "no command or lease change in the recording: {counts:?} {kinds:?}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // A signed link downloads without a token; a tampered or borrowed signature does not.
    let (status, link) = server
        .send(
            reqwest::Method::POST,
            &format!("/api/sessions/{id}/link"),
            Some(VIEWER),
            None,
        )
        .await?;
    ensure!(status == 200, "{status} {link}");
    let signed = link["url"].as_str().context("url")?;
    ensure!(!signed.contains(VIEWER), "no token in the link: {signed}");
    let fetch = |path: String| {
        let client = server.http.clone();
        let url = format!("{}{path}", server.base);
        async move { anyhow::Ok(client.get(url).send().await?.status().as_u16()) }
    };
    ensure!(fetch(signed.to_owned()).await? == 200, "{signed}");
    let tampered = format!("{}0", &signed[..signed.len() - 1]);
    let tampered = if tampered == signed {
        format!("{}1", &signed[..signed.len() - 1])
    } else {
        tampered
    };
    ensure!(fetch(tampered).await? == 401);
    let borrowed = signed.replace(&id, "sim-1-20000101T000000Z");
    ensure!(fetch(borrowed).await? == 401);
    ensure!(fetch(format!("/api/sessions/{id}/mcap")).await? == 401);

    // Only indexed ids are served; nothing a caller sends becomes a path.
    for bad in ["nope", "..%2F..%2Fetc%2Fpasswd", "sim-1-20000101T000000Z"] {
        let (status, body) = server
            .get(&format!("/api/sessions/{bad}/mcap"), Some(VIEWER))
            .await?;
        ensure!(
            status == 404 && body["error"].is_string(),
            "{bad}: {status} {body}"
        );
    }
    let (status, body) = server.get("/api/sessions", None).await?;
    ensure!(
        status == 401 && body["error"].is_string(),
        "{status} {body}"
    );

    // Shutdown finishes the file.
    server.stop().await?;

    let path = dir.path().join(format!("{id}.mcap"));
    let info = proto::log::read_session_file(&path)?;
    ensure!(info.finished, "not finished: {info:?}");
    let end = info.session_end.clone().context("no end record")?;
    ensure!(
        ["shutdown", "offline"].contains(&end[proto::log::METADATA_END_REASON].as_str()),
        "{end:?}"
    );
    let bytes = std::fs::read(&path)?;
    let summary = mcap::Summary::read(&bytes)?.context("no summary")?;
    ensure!(!summary.chunk_indexes.is_empty());
    let (counts, events) = topics(&bytes)?;
    let kinds: Vec<String> = events
        .iter()
        .map(|e| e["kind"].as_str().unwrap_or_default().to_owned())
        .collect();
    ensure!(counts.get("/robot/sim-1/cmd") >= Some(&1), "{counts:?}");
    ensure!(kinds.iter().any(|k| k == "lease"), "events: {kinds:?}");
    ensure!(counts.get("/robot/sim-1/scene") >= Some(&1), "{counts:?}");
    let total: u64 = counts.values().sum();
    ensure!(
        total == info.messages,
        "{total} read, {} in the summary",
        info.messages
    );

    // A new server on the same directory lists the finished session from the file.
    let mut second = config(0)?;
    second.data_dir = dir.path().to_path_buf();
    let server = start_with(second).await?;
    let (status, listed) = server.get("/api/sessions", Some(VIEWER)).await?;
    ensure!(status == 200, "{status} {listed}");
    let again = listed
        .as_array()
        .and_then(|all| all.iter().find(|s| s["id"] == id.as_str()))
        .with_context(|| format!("{id} not listed after a restart: {listed}"))?;
    ensure!(
        again["end_ns"].as_u64() >= again["start_ns"].as_u64(),
        "{again}"
    );
    ensure!(again["messages"].as_u64() == Some(info.messages), "{again}");
    ensure!(
        again["bytes"].as_u64() == Some(bytes.len() as u64),
        "{again}"
    );
    let downloaded = server
        .http
        .get(format!("{}/api/sessions/{id}/mcap", server.base))
        .bearer_auth(VIEWER)
        .send()
        .await?
        .bytes()
        .await?;
    ensure!(
        downloaded.as_ref() == bytes.as_slice(),
        "the download differs from the file"
    );
    server.stop().await?;
    ensure!(Path::new(&path).exists());
    Ok(())
}
