//! Session logs through a real server: a simulated robot is recorded, its file is listed and
//! downloaded over real HTTP while recording, finished at shutdown, and found again by a
//! server restarted on the same data directory. Files are read back with the `mcap` crate.

mod common;

use anyhow::{Context, Result, ensure};
use common::{OPERATOR, PATIENCE, VIEWER, config, start_with, topics};
use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};

fn recording(body: &serde_json::Value) -> Option<&serde_json::Value> {
    body.as_array()?.iter().find(|s| {
        s["robot"] == "sim-1" && s["end_ns"].is_null() && s["messages"].as_u64() > Some(0)
    })
}

/// The id of sim-1's session being recorded, once it is listed.
async fn recording_id(server: &common::TestServer) -> Result<String> {
    let listed = server
        .get_until("/api/sessions", "a recording session of sim-1", |s, b| {
            s == 200 && recording(b).is_some()
        })
        .await?;
    Ok(recording(&listed).context("recording")?["id"]
        .as_str()
        .context("id")?
        .to_owned())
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

#[tokio::test(flavor = "multi_thread")]
async fn a_session_is_reviewed_by_summary_track_events_and_byte_ranges() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let mut config = config(1)?;
    config.data_dir = dir.path().to_path_buf();
    let server = start_with(config).await?;
    server.wait_online(&["sim-1"]).await?;
    // Drive a turn for a second, mark a place, stop.
    let until = Instant::now() + Duration::from_secs(1);
    while Instant::now() < until {
        let (status, _) = server
            .post(
                "/api/robots/sim-1/cmd",
                OPERATOR,
                serde_json::json!({"v": 0.1, "omega": 0.3}),
            )
            .await?;
        ensure!(status == 200);
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let (status, mark) = server
        .post(
            "/api/robots/sim-1/mark",
            OPERATOR,
            serde_json::json!({"note": "anode"}),
        )
        .await?;
    ensure!(status == 200, "{mark}");
    let listed = server
        .get_until("/api/sessions", "the session", |s, b| {
            s == 200 && recording(b).is_some()
        })
        .await?;
    let id = recording(&listed)
        .and_then(|s| s["id"].as_str())
        .context("id")?
        .to_owned();
    // Stopping finishes the file; a restarted server reviews it.
    let _kept = server.stop_keeping_data().await?;
    let mut again = config_for(dir.path())?;
    again.sim_robots = 0;
    let server = start_with(again).await?;

    let (status, summary) = server
        .get(&format!("/api/sessions/{id}/summary"), Some(VIEWER))
        .await?;
    ensure!(
        status == 200 && summary["recording"] == false,
        "{status} {summary}"
    );
    ensure!(
        summary["front_distance_m"].as_f64() > Some(0.05),
        "{summary}"
    );
    ensure!(
        summary["joints"].as_array().is_some_and(|j| j.len() == 1),
        "{summary}"
    );
    ensure!(
        summary["rear_xtrack_max_m"].as_f64() > Some(0.0),
        "{summary}"
    );
    ensure!(summary["events"]["mark"] == 1, "{summary}");
    ensure!(summary["commands"]["api"].as_u64() > Some(5), "{summary}");

    let (status, whole) = server
        .get(&format!("/api/sessions/{id}/track"), Some(VIEWER))
        .await?;
    ensure!(status == 200 && whole["decimated"] == false, "{status}");
    // One row per state of the file (the summary counts them), and there are many: the robot
    // was driven for a second at 50 states a second (how many exactly depends on how busy the
    // machine was).
    let rows = whole["t_ns"].as_array().context("t_ns")?.len();
    ensure!(
        summary["states"].as_u64() == Some(rows as u64) && rows > 25,
        "{rows} rows, {} states",
        summary["states"]
    );
    for column in ["mode", "cmd_v", "asked_v", "source"] {
        ensure!(
            whole[column].as_array().map(Vec::len) == Some(rows),
            "{column}"
        );
    }
    ensure!(whole["x"][1].as_array().map(Vec::len) == Some(rows));
    ensure!(whole["joint_error"][0].as_array().map(Vec::len) == Some(rows));
    let turned = whole["joint_angle"][0]
        .as_array()
        .context("joint")?
        .iter()
        .filter_map(Value::as_f64)
        .fold(0.0f64, |m, a| m.max(a.abs()));
    let (status, small) = server
        .get(
            &format!("/api/sessions/{id}/track?max_points=20"),
            Some(VIEWER),
        )
        .await?;
    ensure!(status == 200 && small["decimated"] == true, "{status}");
    ensure!(small["t_ns"].as_array().is_some_and(|t| t.len() <= 20));
    let kept = small["joint_angle"][0]
        .as_array()
        .context("joint")?
        .iter()
        .filter_map(Value::as_f64)
        .fold(0.0f64, |m, a| m.max(a.abs()));
    ensure!(
        kept == turned,
        "the largest joint angle survives decimation: {kept} {turned}"
    );
    let t0 = whole["t_ns"][rows / 2].as_u64().context("t")?;
    let (status, window) = server
        .get(
            &format!("/api/sessions/{id}/track?from_ns={t0}"),
            Some(VIEWER),
        )
        .await?;
    ensure!(status == 200);
    ensure!(
        window["t_ns"][0].as_u64() >= Some(t0),
        "{}",
        window["t_ns"][0]
    );

    let (status, events) = server
        .get(&format!("/api/sessions/{id}/events"), Some(VIEWER))
        .await?;
    ensure!(status == 200, "{events}");
    let mark_row = events
        .as_array()
        .and_then(|l| l.iter().find(|e| e["kind"] == "mark"))
        .context("the mark")?;
    ensure!(mark_row["pose"]["x"] == mark["x"], "{mark_row} {mark}");
    ensure!(
        mark_row["detail"]
            .as_str()
            .is_some_and(|d| d.contains("anode"))
    );
    // The events after those a reader holds.
    let all = events.as_array().context("events")?;
    ensure!(all.len() >= 2, "{events}");
    let (status, rest) = server
        .get(&format!("/api/sessions/{id}/events?offset=1"), Some(VIEWER))
        .await?;
    ensure!(
        status == 200 && rest.as_array().map(Vec::as_slice) == Some(&all[1..]),
        "{status} {rest}"
    );
    let (status, none) = server
        .get(
            &format!("/api/sessions/{id}/events?offset={}", all.len()),
            Some(VIEWER),
        )
        .await?;
    ensure!(
        status == 200 && none == serde_json::json!([]),
        "{status} {none}"
    );
    let (status, bad) = server
        .get(
            &format!("/api/sessions/{id}/events?offset=-1"),
            Some(VIEWER),
        )
        .await?;
    ensure!(status == 400 && bad["error"].is_string(), "{status} {bad}");
    // Some kinds only, and the offset among them.
    let kept: Vec<&Value> = all
        .iter()
        .filter(|e| e["kind"] == "mark" || e["kind"] == "estop")
        .collect();
    ensure!(!kept.is_empty() && kept.len() < all.len(), "{events}");
    let (status, only) = server
        .get(
            &format!("/api/sessions/{id}/events?kinds=mark,estop"),
            Some(VIEWER),
        )
        .await?;
    ensure!(
        status == 200
            && only.as_array().map(|o| o.iter().collect::<Vec<_>>()) == Some(kept.clone()),
        "{status} {only}"
    );
    let (status, rest) = server
        .get(
            &format!("/api/sessions/{id}/events?kinds=mark,estop&offset=1"),
            Some(VIEWER),
        )
        .await?;
    ensure!(
        status == 200
            && rest.as_array().map(|o| o.iter().collect::<Vec<_>>()) == Some(kept[1..].to_vec()),
        "{status} {rest}"
    );
    // A list that names no kind is every kind.
    let (status, every) = server
        .get(&format!("/api/sessions/{id}/events?kinds=,"), Some(VIEWER))
        .await?;
    ensure!(status == 200 && every == events, "{status} {every}");
    // A window of log time (both ends in it), read through the finished file's index; with
    // the kinds and the offset among them.
    let times: Vec<u64> = all.iter().filter_map(|e| e["t_ns"].as_u64()).collect();
    let (from, to) = (times[1], times[times.len() - 1]);
    let within: Vec<&Value> = all[1..].iter().collect();
    let (status, window) = server
        .get(
            &format!("/api/sessions/{id}/events?from_ns={from}&to_ns={to}"),
            Some(VIEWER),
        )
        .await?;
    ensure!(
        status == 200 && window.as_array().map(|o| o.iter().collect::<Vec<_>>()) == Some(within),
        "{status} {window}"
    );
    let marks_after: Vec<&Value> = all
        .iter()
        .filter(|e| e["kind"] == "mark" && e["t_ns"].as_u64() >= Some(from))
        .collect();
    let (status, marks) = server
        .get(
            &format!("/api/sessions/{id}/events?kinds=mark&from_ns={from}"),
            Some(VIEWER),
        )
        .await?;
    ensure!(
        status == 200
            && marks.as_array().map(|o| o.iter().collect::<Vec<_>>()) == Some(marks_after),
        "{status} {marks}"
    );
    let (status, none) = server
        .get(
            &format!("/api/sessions/{id}/events?to_ns={}", times[0] - 1),
            Some(VIEWER),
        )
        .await?;
    ensure!(
        status == 200 && none == serde_json::json!([]),
        "{status} {none}"
    );
    // A window that ends before it begins holds nothing, as a track's does.
    let (status, none) = server
        .get(
            &format!(
                "/api/sessions/{id}/events?from_ns={}&to_ns={from}",
                from + 1
            ),
            Some(VIEWER),
        )
        .await?;
    ensure!(
        status == 200 && none == serde_json::json!([]),
        "{status} {none}"
    );

    // Byte ranges, for readers that seek by the file's index.
    let url = format!("{}/api/sessions/{id}/mcap", server.base);
    let whole_file = server.http.get(&url).bearer_auth(VIEWER).send().await?;
    ensure!(whole_file.headers()["accept-ranges"] == "bytes");
    let bytes = whole_file.bytes().await?;
    let part = server
        .http
        .get(&url)
        .bearer_auth(VIEWER)
        .header("range", "bytes=8-99")
        .send()
        .await?;
    ensure!(part.status().as_u16() == 206);
    ensure!(
        part.headers()["content-range"] == format!("bytes 8-99/{}", bytes.len()).as_str(),
        "{:?}",
        part.headers()
    );
    ensure!(part.bytes().await?[..] == bytes[8..100]);
    let tail = server
        .http
        .get(&url)
        .bearer_auth(VIEWER)
        .header("range", "bytes=-8")
        .send()
        .await?;
    ensure!(tail.status().as_u16() == 206);
    ensure!(
        tail.bytes().await?[..] == bytes[bytes.len() - 8..],
        "the end magic"
    );
    let beyond = server
        .http
        .get(&url)
        .bearer_auth(VIEWER)
        .header("range", format!("bytes={}-", bytes.len() + 10))
        .send()
        .await?;
    ensure!(beyond.status().as_u16() == 416);
    ensure!(beyond.headers()["accept-ranges"] == "bytes");
    // A suffix longer than the file is the whole file (RFC 9110), and several ranges, even
    // overlapping ones, are answered whole.
    let longer = server
        .http
        .get(&url)
        .bearer_auth(VIEWER)
        .header("range", format!("bytes=-{}", bytes.len() + 1000))
        .send()
        .await?;
    ensure!(longer.status().as_u16() == 206, "{}", longer.status());
    ensure!(
        longer.headers()["content-range"]
            == format!("bytes 0-{}/{}", bytes.len() - 1, bytes.len()).as_str(),
        "{:?}",
        longer.headers()
    );
    ensure!(longer.bytes().await? == bytes);
    for several in [
        "bytes=0-9,20-29",
        "bytes=0-99,50-149",
        "bytes=0-9,999999999-",
    ] {
        let whole = server
            .http
            .get(&url)
            .bearer_auth(VIEWER)
            .header("range", several)
            .send()
            .await?;
        ensure!(
            whole.status().as_u16() == 200,
            "{several}: {}",
            whole.status()
        );
        ensure!(whole.bytes().await? == bytes, "{several}: the whole file");
    }
    server.stop().await
}

/// A server configuration whose sessions live in `dir`.
fn config_for(dir: &Path) -> Result<server::ServerConfig> {
    let mut c = config(0)?;
    c.data_dir = dir.to_path_buf();
    Ok(c)
}

#[tokio::test(flavor = "multi_thread")]
async fn the_foxglove_layout_of_a_session_reads_only_what_its_file_has() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let mut c = config(1)?;
    c.data_dir = dir.path().to_path_buf();
    let server = start_with(c).await?;
    let id = recording_id(&server).await?;
    let response = server
        .http
        .get(format!("{}/api/sessions/{id}/foxglove-layout", server.base))
        .bearer_auth(VIEWER)
        .send()
        .await?;
    ensure!(response.status() == 200, "{}", response.status());
    ensure!(
        response.headers()["content-disposition"]
            .to_str()?
            .contains("foxglove-layout.json"),
        "a download"
    );
    let layout: Value = response.json().await?;
    let (status, _) = server
        .get("/api/sessions/nope/foxglove-layout", Some(VIEWER))
        .await?;
    ensure!(status == 404);
    let (status, _) = server
        .get(&format!("/api/sessions/{id}/foxglove-layout"), None)
        .await?;
    ensure!(status == 401);
    server.stop().await?;

    let bytes = std::fs::read(dir.path().join(format!("{id}.mcap")))?;
    let summary = mcap::Summary::read(&bytes)?.context("summary")?;
    let channels: Vec<&str> = summary
        .channels
        .values()
        .map(|c| c.topic.as_str())
        .collect();
    let (topics, frames) = server::review::layout::references(&layout);
    ensure!(!topics.is_empty() && !frames.is_empty(), "{layout}");
    for topic in &topics {
        ensure!(
            channels.contains(&topic.as_str()),
            "the layout reads {topic}, the file has {channels:?}"
        );
    }
    let tf = mcap::MessageStream::new(&bytes)?
        .filter_map(Result::ok)
        .find(|m| m.channel.topic == "/robot/sim-1/tf")
        .context("a transform")?;
    let tf: Value = serde_json::from_slice(&tf.data)?;
    for frame in &frames {
        ensure!(
            tf["transforms"]
                .as_array()
                .is_some_and(|t| t.iter().any(|t| t["child_frame_id"] == frame.as_str())),
            "the layout follows {frame}, the file's frames are {tf}"
        );
    }
    Ok(())
}

/// The `seq` of every command in a session file, in file order (`None` for those without one).
fn command_seqs(bytes: &[u8]) -> Result<Vec<Option<u64>>> {
    let mut seqs = Vec::new();
    for message in mcap::MessageStream::new(bytes)? {
        let message = message?;
        if message.channel.topic.ends_with("/cmd") {
            let cmd: Value = serde_json::from_slice(&message.data)?;
            seqs.push(cmd["seq"].as_u64());
        }
    }
    Ok(seqs)
}

/// Every command is recorded once, whoever sends it: the server's own (over HTTP) through the
/// recorder's tap, another process's from Zenoh. Neither is missed, and the server's are not
/// recorded a second time on their way back through Zenoh.
#[tokio::test(flavor = "multi_thread")]
async fn every_command_is_recorded_once_whoever_sends_it() -> Result<()> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut settings = config(1)?;
    settings.zenoh.listen = vec![endpoint.clone()];
    let server = start_with(settings).await?;
    server.wait_online(&["sim-1"]).await?;
    let session = server
        .get_until("/api/sessions", "a recording session of sim-1", |s, b| {
            s == 200 && recording(b).is_some()
        })
        .await?;
    let id = recording(&session).context("recording")?["id"]
        .as_str()
        .context("id")?
        .to_owned();

    for seq in 1..=3 {
        let (status, body) = server
            .post(
                "/api/robots/sim-1/cmd",
                OPERATOR,
                serde_json::json!({"v": 0.02, "omega": 0.0, "seq": seq}),
            )
            .await?;
        ensure!(status == 200, "cmd {seq}: {status} {body}");
    }

    // Another process's commands, straight on Zenoh: put (a new seq each time) until the
    // server's session hears one, so that the route to the recorder is known to exist.
    let outside = bus::open(&bus::ZenohSettings {
        connect: vec![endpoint],
        multicast_scouting: Some(false),
        ..bus::ZenohSettings::default()
    })
    .await?;
    let heard = server
        .session
        .declare_subscriber("msmr/robot/sim-1/cmd")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut outside_seqs = Vec::new();
    let until = Instant::now() + PATIENCE;
    'putting: for seq in 100.. {
        ensure!(
            Instant::now() < until,
            "the server never heard the outside commands"
        );
        let cmd = serde_json::json!({"v": 0.0, "omega": 0.0, "seq": seq}).to_string();
        outside
            .put("msmr/robot/sim-1/cmd", cmd)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        outside_seqs.push(seq);
        let wait = tokio::time::timeout(Duration::from_millis(100), heard.recv_async()).await;
        if let Ok(Ok(sample)) = wait {
            let said: Value = serde_json::from_slice(&sample.payload().to_bytes())?;
            if said["seq"].as_u64() >= Some(100) {
                break 'putting;
            }
        }
    }
    // The file while recording holds them all (the three over HTTP and the one heard) within
    // a flush period.
    let url = format!("{}/api/sessions/{id}/mcap", server.base);
    loop {
        let partial = server
            .http
            .get(&url)
            .bearer_auth(VIEWER)
            .send()
            .await?
            .bytes()
            .await?;
        let (counts, _) = topics(&partial)?;
        if counts.get("/robot/sim-1/cmd").copied().unwrap_or(0) >= 4 {
            break;
        }
        ensure!(
            Instant::now() < until,
            "the commands were not recorded: {counts:?}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    outside.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let dir = server.stop_keeping_data().await?.context("data dir")?;

    let bytes = std::fs::read(dir.path().join(format!("{id}.mcap")))?;
    let seqs = command_seqs(&bytes)?;
    for seq in 1..=3 {
        let n = seqs.iter().filter(|s| **s == Some(seq)).count();
        ensure!(n == 1, "HTTP command {seq} recorded {n} times: {seqs:?}");
    }
    let outside_recorded: Vec<u64> = seqs
        .iter()
        .flatten()
        .copied()
        .filter(|s| *s >= 100)
        .collect();
    ensure!(
        !outside_recorded.is_empty(),
        "no outside command recorded: {seqs:?}"
    );
    let mut unique = outside_recorded.clone();
    unique.dedup();
    ensure!(
        unique.len() == outside_recorded.len() && unique.iter().all(|s| outside_seqs.contains(s)),
        "outside commands recorded twice or unknown: {seqs:?}"
    );
    Ok(())
}

/// The tail of a session still recording, asked for after a summary of it (as the review page
/// refreshes it), is read on from where that summary's read stopped; it must be what the
/// finished file answers for the same window, the command asked for before the mark included.
#[tokio::test(flavor = "multi_thread")]
async fn a_recording_s_tail_after_its_summary_is_what_the_finished_file_answers() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let mut config = config(1)?;
    config.data_dir = dir.path().to_path_buf();
    let server = start_with(config).await?;
    server.wait_online(&["sim-1"]).await?;
    // One command, then none: the tail's rows ask for it although it came before the mark.
    let (status, body) = server
        .post(
            "/api/robots/sim-1/cmd",
            OPERATOR,
            serde_json::json!({"v": 0.04, "omega": 0.1}),
        )
        .await?;
    ensure!(status == 200, "{body}");
    let listed = server
        .get_until("/api/sessions", "the command recorded", |s, b| {
            s == 200 && recording(b).is_some_and(|r| r["messages"].as_u64() > Some(60))
        })
        .await?;
    let session = recording(&listed).context("recording")?.clone();
    let id = session["id"].as_str().context("id")?.to_owned();
    let (status, summary) = server
        .get(&format!("/api/sessions/{id}/summary"), Some(VIEWER))
        .await?;
    ensure!(status == 200 && summary["recording"] == true, "{summary}");
    ensure!(summary["commands"]["api"] == 1, "{summary}");
    // The page's track, then its refresh: the states after its last row.
    let (status, first) = server
        .get(&format!("/api/sessions/{id}/track"), Some(VIEWER))
        .await?;
    ensure!(status == 200, "{first}");
    let last = first["t_ns"]
        .as_array()
        .and_then(|t| t.last())
        .and_then(Value::as_u64)
        .context("a row")?;
    let messages = session["messages"].as_u64().context("messages")?;
    server
        .get_until("/api/sessions", "more recorded", |s, b| {
            s == 200 && recording(b).is_some_and(|r| r["messages"].as_u64() > Some(messages + 100))
        })
        .await?;
    let from = last + 1;
    let (status, tail) = server
        .get(
            &format!("/api/sessions/{id}/track?from_ns={from}"),
            Some(VIEWER),
        )
        .await?;
    ensure!(status == 200, "{tail}");
    let rows = tail["t_ns"].as_array().context("t_ns")?.len();
    ensure!(rows > 10, "{rows} rows in the tail");
    let to = tail["t_ns"][rows - 1].as_u64().context("t")?;
    ensure!(tail["asked_v"][0] == 0.04, "{}", tail["asked_v"][0]);

    let _kept = server.stop_keeping_data().await?;
    let mut again = config_for(dir.path())?;
    again.sim_robots = 0;
    let server = start_with(again).await?;
    let (status, finished) = server
        .get(
            &format!("/api/sessions/{id}/track?from_ns={from}&to_ns={to}"),
            Some(VIEWER),
        )
        .await?;
    ensure!(status == 200, "{finished}");
    for column in [
        "t_ns",
        "mode",
        "source",
        "x",
        "y",
        "theta",
        "joint_angle",
        "cmd_v",
        "asked_v",
        "asked_omega",
        "wheel_right",
        "wheel_cmd_left",
    ] {
        ensure!(
            tail[column] == finished[column],
            "{column}: recording {} against finished {}",
            tail[column],
            finished[column]
        );
    }
    ensure!(tail["start_ns"] == finished["start_ns"] && tail["robot"] == finished["robot"]);
    Ok(())
}

/// A recording's events after those a reader holds (`offset`), asked after a summary of it, are
/// read on from where that summary's read stopped; they must be the events a read from the
/// start gives, and what the finished file answers for the same offset.
#[tokio::test(flavor = "multi_thread")]
async fn a_recording_s_new_events_after_its_summary_are_what_the_finished_file_answers()
-> Result<()> {
    let dir = tempfile::tempdir()?;
    let mut config = config(1)?;
    config.data_dir = dir.path().to_path_buf();
    let server = start_with(config).await?;
    server.wait_online(&["sim-1"]).await?;
    let mark = |note: &str| {
        server.post(
            "/api/robots/sim-1/mark",
            OPERATOR,
            serde_json::json!({ "note": note }),
        )
    };
    for note in ["a", "b", "c"] {
        let (status, body) = mark(note).await?;
        ensure!(status == 200, "{body}");
    }
    let id = recording_id(&server).await?;
    // The page's summary, as it opens: it counts the three marks (and leaves a mark of where
    // its read stopped).
    let summary = server
        .get_until(
            &format!("/api/sessions/{id}/summary"),
            "the marks summed up",
            |s, b| s == 200 && b["events"]["mark"] == 3,
        )
        .await?;
    let held = summary["events"]
        .as_object()
        .context("events")?
        .values()
        .filter_map(Value::as_u64)
        .sum::<u64>();
    for note in ["d", "e"] {
        let (status, body) = mark(note).await?;
        ensure!(status == 200, "{body}");
    }
    // The refresh: the marks after the three held, then every event after those held.
    let new_marks = server
        .get_until(
            &format!("/api/sessions/{id}/events?kinds=mark&offset=3"),
            "the new marks",
            |s, b| s == 200 && b.as_array().is_some_and(|a| a.len() >= 2),
        )
        .await?;
    let notes: Vec<&str> = new_marks
        .as_array()
        .context("array")?
        .iter()
        .filter_map(|e| e["detail"].as_str()?.split(' ').next())
        .collect();
    ensure!(notes == ["d", "e"], "{new_marks}");
    let (status, after) = server
        .get(
            &format!("/api/sessions/{id}/events?offset={held}"),
            Some(VIEWER),
        )
        .await?;
    ensure!(status == 200, "{after}");
    let after = after.as_array().context("array")?.clone();
    ensure!(
        after.iter().filter(|e| e["kind"] == "mark").count() == 2,
        "{after:?}"
    );

    let _kept = server.stop_keeping_data().await?;
    let mut again = config_for(dir.path())?;
    again.sim_robots = 0;
    let server = start_with(again).await?;
    let (status, finished) = server
        .get(
            &format!("/api/sessions/{id}/events?kinds=mark&offset=3"),
            Some(VIEWER),
        )
        .await?;
    ensure!(
        status == 200 && finished == new_marks,
        "{finished} against {new_marks}"
    );
    let (status, finished) = server
        .get(
            &format!("/api/sessions/{id}/events?offset={held}"),
            Some(VIEWER),
        )
        .await?;
    ensure!(status == 200, "{finished}");
    // The finished file has the events recorded after the read too (its end among them).
    let finished = finished.as_array().context("array")?;
    ensure!(
        finished.len() >= after.len() && finished[..after.len()] == after[..],
        "{finished:?} against {after:?}"
    );
    Ok(())
}
