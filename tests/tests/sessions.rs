//! `msmr-server` records a session log as an operator would meet it: the real binary with one
//! simulated robot, its sessions listed and downloaded over real HTTP while recording, stopped
//! with SIGTERM, and every file read back by the official Python MCAP reader.

use anyhow::{Context, Result, ensure};
use msmr_tests::{ChildGuard, binary, free_port, workspace_root};
use serde_json::Value;
use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const VIEWER: &str = "e2e-viewer-token";
const OPERATOR: &str = "e2e-operator-token";
/// How long the server may take to come up and record its first flush.
const PATIENCE: Duration = Duration::from_secs(30);

/// Runs one of the Python readers in `tests/python` on `file` and parses its JSON output.
fn python_reader(script: &str, file: &Path) -> Result<Value> {
    let out = Command::new("python3")
        .arg(workspace_root().join("tests/python").join(script))
        .arg(file)
        .output()?;
    ensure!(
        out.status.success(),
        "{script}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(serde_json::from_slice(&out.stdout)?)
}

/// `msmr-server` run under a file size limit of `kib` KiB (`ulimit -f`, with SIGXFSZ
/// ignored): a write past it fails with `EFBIG`, as one on a full disk fails.
fn size_limited(kib: u64) -> Result<Command> {
    let mut command = Command::new("bash");
    command
        .arg("-c")
        .arg(format!("trap '' XFSZ; ulimit -f {kib}; exec \"$0\" \"$@\""))
        .arg(binary("msmr-server")?);
    Ok(command)
}

/// The session's MCAP file as `GET /api/sessions/{id}/mcap` serves it.
async fn download(http: &reqwest::Client, base: &str, id: &str) -> Result<Vec<u8>> {
    Ok(http
        .get(format!("{base}/api/sessions/{id}/mcap"))
        .bearer_auth(VIEWER)
        .send()
        .await?
        .bytes()
        .await?
        .to_vec())
}

/// `command` (`msmr-server`, or what runs it) with the arguments of a server of one simulated
/// robot on `port`, recording into `data`, with the test's tokens.
fn with_one_robot(mut command: Command, port: u16, data: &Path) -> Command {
    command
        .args(["--bind", &format!("127.0.0.1:{port}")])
        .args(["--sim-robots", "1", "--no-multicast"])
        .arg("--data-dir")
        .arg(data)
        .env("MSMR_VIEWER_TOKEN", VIEWER)
        .env("MSMR_OPERATOR_TOKEN", OPERATOR)
        .stdin(Stdio::null());
    command
}

fn recording_with_messages(sessions: &Value) -> Option<Value> {
    sessions
        .as_array()?
        .iter()
        .find(|s| {
            s["robot"] == "sim-1" && s["end_ns"].is_null() && s["messages"].as_u64() > Some(0)
        })
        .cloned()
}

#[tokio::test(flavor = "multi_thread")]
async fn the_server_records_a_session_readable_while_recording_and_finished_at_sigterm()
-> Result<()> {
    let data = tempfile::tempdir()?;
    let port = free_port()?;
    let base = format!("http://127.0.0.1:{port}");
    let mut server = ChildGuard(
        with_one_robot(Command::new(binary("msmr-server")?), port, data.path())
            .stdout(Stdio::piped())
            .spawn()?,
    );
    let http = reqwest::Client::new();

    // Wait for the first flush of sim-1's session (the server may still be starting: a
    // refused connection is retried until the deadline).
    let until = Instant::now() + PATIENCE;
    let session = loop {
        let answer = http
            .get(format!("{base}/api/sessions"))
            .bearer_auth(VIEWER)
            .send()
            .await;
        if let Ok(response) = answer {
            ensure!(response.status() == 200, "{}", response.status());
            let sessions: Value = response.json().await?;
            if let Some(session) = recording_with_messages(&sessions) {
                break session;
            }
        }
        ensure!(Instant::now() < until, "no recording session listed");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let id = session["id"].as_str().context("session id")?.to_owned();

    // Download it while it records: every record up to the last flush, nothing cut off.
    let response = http
        .get(format!("{base}/api/sessions/{id}/mcap"))
        .bearer_auth(VIEWER)
        .send()
        .await?;
    ensure!(response.status() == 200, "{}", response.status());
    let partial_path = data.path().join("downloaded-while-recording.mcap.part");
    std::fs::write(&partial_path, response.bytes().await?)?;
    let partial = python_reader("mcap_partial.py", &partial_path)?;
    ensure!(partial["ends_at_record_boundary"] == true, "{partial}");
    ensure!(
        partial["footer"] == false,
        "a recording has no footer yet: {partial}"
    );
    ensure!(partial["states_decoded"].as_u64() > Some(0), "{partial}");
    ensure!(partial["log_times_ordered"] == true, "{partial}");
    ensure!(
        partial["channels"]["/robot/sim-1/state"]["schema_name"] == "msmr.RobotState",
        "{partial}"
    );

    // SIGTERM: a graceful shutdown finishes the file, and says so.
    let status = server.terminate()?;
    ensure!(status.success(), "msmr-server exited with {status}");
    let mut printed = String::new();
    std::io::Read::read_to_string(&mut server.0.stdout.take().context("stdout")?, &mut printed)?;
    ensure!(
        printed.contains("msmr-server: stopping: HTTP closed")
            && printed.contains(&format!(
                "finished 1 session file(s) in {}: {id}.mcap",
                data.path().display()
            ))
            && printed.trim_end().ends_with("msmr-server: stopped"),
        "{printed}"
    );

    let finished = python_reader("mcap_summary.py", &data.path().join(format!("{id}.mcap")))?;
    msmr_tests::mcap_doctor(&data.path().join(format!("{id}.mcap")))?;
    for (topic, schema) in [
        ("/robot/sim-1/state", "msmr.RobotState"),
        ("/robot/sim-1/cmd", "msmr.DriveCommand"),
        ("/robot/sim-1/event", "msmr.Event"),
        ("/robot/sim-1/tf", "foxglove.FrameTransforms"),
        ("/robot/sim-1/scene", "foxglove.SceneUpdate"),
    ] {
        let channel = &finished["channels"][topic];
        ensure!(
            channel["schema_name"] == schema
                && channel["message_encoding"] == "json"
                && channel["schema_encoding"] == "jsonschema",
            "{topic}: {channel}"
        );
    }
    ensure!(
        finished["chunked"] == true && finished["compression"] == serde_json::json!(["zstd"]),
        "{finished}"
    );
    ensure!(finished["log_times_ordered"] == true, "{finished}");
    let states = finished["counts"]["/robot/sim-1/state"]
        .as_u64()
        .context("state count")?;
    ensure!(
        states
            >= partial["counts"]["/robot/sim-1/state"]
                .as_u64()
                .unwrap_or(0)
            && states > 0,
        "{states} states in the finished file; {partial}"
    );
    ensure!(
        finished["counts"]["/robot/sim-1/tf"].as_u64() == Some(states),
        "one transform set per state: {finished}"
    );
    let last: proto::RobotState = serde_json::from_value(finished["last_state"].clone())?;
    ensure!(last.robot.as_str() == "sim-1" && last.modules.len() == 2);
    let metadata = finished["metadata"].as_array().context("metadata")?;
    for name in ["msmr.session", "msmr.session_end"] {
        ensure!(metadata.iter().any(|m| m == name), "no {name}: {finished}");
    }
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn a_session_cut_off_by_sigkill_is_recovered_at_restart_with_every_complete_record()
-> Result<()> {
    let data = tempfile::tempdir()?;
    let port = free_port()?;
    let base = format!("http://127.0.0.1:{port}");
    let start = || -> Result<ChildGuard> {
        Ok(ChildGuard(
            with_one_robot(Command::new(binary("msmr-server")?), port, data.path()).spawn()?,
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
    let mut server = start()?;
    let until = Instant::now() + PATIENCE;
    let id = loop {
        if let Ok(list) = sessions().await
            && let Some(session) = recording_with_messages(&list)
            && session["messages"].as_u64() > Some(100)
        {
            break session["id"].as_str().context("id")?.to_owned();
        }
        ensure!(Instant::now() < until, "no recording session");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    // Killed mid-session, as by the OOM killer: states stream in, a chunk is open.
    server.0.kill()?;
    server.0.wait()?;
    let file = data.path().join(format!("{id}.mcap"));
    // The kill loses what was still in the writer's buffer; a crash while the buffer was being
    // written out (or a power cut) leaves the open chunk's header with its placeholder length
    // and part of its data, as here.
    // (The kill itself may have cut the file inside a record: whatever the writer's buffer
    // had handed to the file. The complete prefix is what can be kept.)
    let clean = proto::log::complete_prefix(&mut std::fs::File::open(&file)?)?;
    let mut tail = vec![0x06u8];
    tail.extend_from_slice(&u64::MAX.to_le_bytes());
    tail.extend_from_slice(&[0x5a; 300]);
    std::fs::OpenOptions::new()
        .append(true)
        .open(&file)?
        .write_all(&tail)?;
    let on_disk = std::fs::metadata(&file)?.len();
    // What the crash left readable, by the independent reader: the states to recover.
    let before = data.path().join("before.mcap");
    std::fs::write(&before, &std::fs::read(&file)?[..usize::try_from(clean)?])?;
    let kept = python_reader("mcap_partial.py", &before)?;
    let states = kept["counts"]["/robot/sim-1/state"]
        .as_u64()
        .context("states")?;
    ensure!(states > 0, "{kept}");

    let _server = start()?;
    let until = Instant::now() + PATIENCE;
    let listed = loop {
        if let Ok(list) = sessions().await
            && let Some(s) = list
                .as_array()
                .and_then(|l| l.iter().find(|s| s["id"] == id.as_str()))
            && s["recovering"] != true
        {
            break s.clone();
        }
        ensure!(
            Instant::now() < until,
            "the cut-off session is not listed as recovered"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    // Rewritten into a finished file after start-up: summary, indexes, a note of the recovery.
    let info = proto::log::read_session_file(&file)?;
    ensure!(info.finished, "{info:?}");
    msmr_tests::mcap_doctor(&file)?;
    let download = download(&http, &base, &id).await?;
    ensure!(
        Some(download.len() as u64) == listed["bytes"].as_u64(),
        "listed {listed}, downloaded {}",
        download.len()
    );
    let copy = data.path().join("download.mcap");
    std::fs::write(&copy, &download)?;
    let read = python_reader("mcap_partial.py", &copy)?;
    ensure!(read["footer"] == true, "a finished file: {read}");
    ensure!(
        read["counts"]["/robot/sim-1/state"].as_u64() == Some(states),
        "every complete state recovered: {read} vs {kept}"
    );
    let recovered = python_reader("mcap_summary.py", &copy)?;
    ensure!(
        recovered.to_string().contains("msmr.recovered"),
        "the recovery is noted in the metadata: {recovered}"
    );
    println!(
        "cut-off session: {on_disk} bytes on disk, {clean} complete, recovered into {}: {states} states",
        download.len()
    );
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn a_file_cut_off_by_a_write_error_is_listed_up_to_its_last_complete_record() -> Result<()> {
    // The server under a file size limit (`ulimit -f`, in KiB, with SIGXFSZ ignored): a write
    // past it fails as on a full disk, so each session file breaks off there, mid-record.
    const LIMIT_KIB: u64 = 24;
    let data = tempfile::tempdir()?;
    let port = free_port()?;
    let base = format!("http://127.0.0.1:{port}");
    let _server = ChildGuard(
        with_one_robot(size_limited(LIMIT_KIB)?, port, data.path())
            .stdout(Stdio::null())
            .spawn()?,
    );
    let http = reqwest::Client::new();
    // The first file ends when its write fails (about 3 s of states).
    let until = Instant::now() + PATIENCE;
    let ended = loop {
        if let Ok(response) = http
            .get(format!("{base}/api/sessions"))
            .bearer_auth(VIEWER)
            .send()
            .await
        {
            let sessions: Value = response.json().await?;
            if let Some(s) = sessions
                .as_array()
                .and_then(|l| l.iter().find(|s| !s["end_ns"].is_null()))
            {
                break s.clone();
            }
        }
        ensure!(
            Instant::now() < until,
            "no session ended by the write error"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let id = ended["id"].as_str().context("an id")?;
    let on_disk = std::fs::read(data.path().join(format!("{id}.mcap")))?;
    let complete = proto::log::complete_prefix(&mut std::io::Cursor::new(&on_disk))?;
    ensure!(
        (complete as usize) < on_disk.len() && on_disk.len() as u64 <= LIMIT_KIB * 1024,
        "the write error did not tear the file: {} bytes, {complete} complete",
        on_disk.len()
    );
    ensure!(
        ended["bytes"] == complete,
        "listed with {} bytes; its records end at {complete} (on disk {})",
        ended["bytes"],
        on_disk.len()
    );
    // Its download ends at that record boundary.
    let download = download(&http, &base, id).await?;
    ensure!(
        download.len() as u64 == complete,
        "{} bytes served",
        download.len()
    );
    ensure!(
        proto::log::complete_prefix(&mut std::io::Cursor::new(&download))? == complete,
        "the download ends inside a record"
    );
    // After the retry wait the robot's recording goes on in a next file that continues its
    // chain (part 2, after the torn one), as after a split.
    let until = Instant::now() + PATIENCE;
    let next = loop {
        let sessions: Value = http
            .get(format!("{base}/api/sessions"))
            .bearer_auth(VIEWER)
            .send()
            .await?
            .json()
            .await?;
        if let Some(s) = sessions.as_array().and_then(|l| {
            l.iter()
                .find(|s| s["id"] != id && s["messages"].as_u64() > Some(0))
        }) {
            break s.clone();
        }
        ensure!(
            Instant::now() < until,
            "no file after the write error: {sessions}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    ensure!(
        next["part"] == 2 && next["previous"] == id && ended["part"] == 1,
        "the file after the write error does not continue the chain: {next} after {ended}"
    );
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn a_session_file_whose_header_cannot_be_written_is_not_left_behind() -> Result<()> {
    // A file size limit under the size of a session file's header (about 8 KiB): every file
    // the recorder opens fails as on a full disk.
    let data = tempfile::tempdir()?;
    let port = free_port()?;
    let base = format!("http://127.0.0.1:{port}");
    let _server = ChildGuard(
        with_one_robot(size_limited(4)?, port, data.path())
            .stdout(Stdio::null())
            .spawn()?,
    );
    let http = reqwest::Client::new();
    let until = Instant::now() + PATIENCE;
    loop {
        if let Ok(response) = http
            .get(format!("{base}/api/stats"))
            .bearer_auth(VIEWER)
            .send()
            .await
        {
            let stats: Value = response.json().await?;
            if stats["recorder"]["status"] == "failing" {
                break;
            }
        }
        ensure!(Instant::now() < until, "the recorder never failed");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let left: Vec<String> = std::fs::read_dir(data.path())?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|name| name.ends_with(".mcap"))
        .collect();
    ensure!(left.is_empty(), "left behind: {left:?}");
    let (status, sessions) = {
        let response = http
            .get(format!("{base}/api/sessions"))
            .bearer_auth(VIEWER)
            .send()
            .await?;
        (response.status(), response.json::<Value>().await?)
    };
    ensure!(
        status == 200 && sessions.as_array().is_some_and(Vec::is_empty),
        "{status} {sessions}"
    );
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn what_comes_while_crashed_files_are_recovered_at_start_up_is_recorded() -> Result<()> {
    // A session left unfinished by a crash, long enough that its recovery takes a while.
    let data = tempfile::tempdir()?;
    let crashed = data.path().join("old-20260101T000000Z.mcap");
    const T0_NS: u64 = 1_767_225_600_000_000_000;
    let robot = proto::RobotId::new("old")?;
    let mut writer = proto::log::SessionWriter::new(
        std::io::BufWriter::new(std::fs::File::create(&crashed)?),
        &robot,
        &std::collections::BTreeMap::from([("start_ns".to_owned(), T0_NS.to_string())]),
    )?;
    /// Enough that the rewrite takes seconds.
    const STATES: u64 = 2_000_000;
    for k in 0..STATES {
        let t = T0_NS + k * 20_000_000;
        let json = format!(
            r#"{{"robot":"old","seq":{k},"stamp_ns":{t},"mode":"teleop","modules":[{{"x":{x},"y":0.5,"theta":0.1,"v":0.08,"omega":0.0,"wheel":{{"right":1.6,"left":1.5}}}}],"joints":[],"cmd":{{"v":0.08,"omega":0.0}},"last_cmd":null}}"#,
            x = k as f64 * 0.0016
        );
        writer.write_raw(writer.state_channel(), json.as_bytes(), t, t)?;
    }
    writer.flush()?;
    // Dropping would finish the file: leave it as a crash leaves it.
    std::mem::forget(writer);

    let port = free_port()?;
    let base = format!("http://127.0.0.1:{port}");
    let mut server = ChildGuard(
        with_one_robot(Command::new(binary("msmr-server")?), port, data.path()).spawn()?,
    );
    let http = reqwest::Client::new();
    let list = || async {
        let response = http
            .get(format!("{base}/api/sessions"))
            .bearer_auth(VIEWER)
            .send()
            .await?;
        anyhow::Ok(response.json::<Value>().await?)
    };
    let old = |list: &Value| {
        list.as_array()
            .and_then(|l| l.iter().find(|s| s["robot"] == "old"))
            .cloned()
    };
    let until = Instant::now() + PATIENCE;
    let session = loop {
        if let Ok(list) = list().await
            && let Some(session) = recording_with_messages(&list)
        {
            break session;
        }
        ensure!(Instant::now() < until, "sim-1 is not recorded");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    // The crashed file is listed as it is while it is rewritten, and sim-1 is recorded
    // meanwhile: its file grows while the crashed one is still `recovering`.
    let until = Instant::now() + PATIENCE;
    let mut recorded_during: Option<u64> = None;
    let mut grew_during = false;
    let mut last_seen = None;
    loop {
        let listed = list().await?;
        let old = old(&listed).context("the crashed session is not listed")?;
        ensure!(old["messages"].as_u64() == Some(STATES), "{old}");
        if old["recovering"] != true {
            break;
        }
        let messages = recording_with_messages(&listed).and_then(|s| s["messages"].as_u64());
        grew_during |= recorded_during.is_some_and(|before| messages > Some(before));
        recorded_during = recorded_during.or(messages);
        last_seen = messages.or(last_seen);
        ensure!(Instant::now() < until, "the recovery does not end: {old}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    ensure!(
        grew_during,
        "sim-1's recording did not grow while the crashed file was recovered (first seen with \
         {recorded_during:?} messages)"
    );
    println!(
        "while the crashed file was recovered, sim-1's recording grew from {recorded_during:?} \
         to {last_seen:?} messages"
    );
    server.terminate()?;
    // The crashed file was recovered after start-up, and says when.
    let recovered = proto::log::read_session_file(&crashed)?;
    ensure!(recovered.finished, "{recovered:?}");
    // The rewrite's last write, once all of it was read back.
    let rewritten_ns = u64::try_from(
        std::fs::metadata(&crashed)?
            .modified()?
            .duration_since(std::time::UNIX_EPOCH)?
            .as_nanos(),
    )?;
    let mut recovered_ns: Option<u64> = None;
    proto::log::visit_records(&mut std::fs::read(&crashed)?.as_slice(), |record| {
        if let proto::log::FileRecord::Metadata(m) = record
            && m.name == proto::log::RECOVERED_METADATA_NAME
        {
            recovered_ns = m.metadata.get("recovered_ns").and_then(|t| t.parse().ok());
        }
    })?;
    ensure!(
        recovered_ns.is_some(),
        "no recovery note in the recovered file"
    );
    // sim-1's first state was received, and recorded, before that recovery ended.
    let id = session["id"].as_str().context("an id")?;
    let file = data.path().join(format!("{id}.mcap"));
    let first_ns = {
        let bytes = std::fs::read(&file)?;
        let mut first = None;
        proto::log::visit_records(&mut bytes.as_slice(), |record| {
            if let proto::log::FileRecord::Message {
                schema_name: <proto::RobotState as proto::Message>::SCHEMA_NAME,
                log_time_ns,
                ..
            } = record
            {
                first.get_or_insert(log_time_ns);
            }
        })?;
        first.context("no state recorded")?
    };
    ensure!(
        first_ns < rewritten_ns,
        "sim-1's first recorded state came {} ms after the crashed file was rewritten: what \
         came during it was missed",
        (first_ns - rewritten_ns) / 1_000_000
    );
    Ok(())
}
