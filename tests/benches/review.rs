//! Session review on long sessions: two one-hour sessions (180,000 states each at 50 Hz, a
//! 2-module chain driving circles) written with the recorder's own writer into a data
//! directory, a real `msmr-server` indexing them at start-up, and the time to answer
//! `GET /api/sessions/{id}/summary` (cold, then cached) and `/track?max_points=2000` (whole
//! session) and a zoomed `/track` (one minute at full resolution); then the time to recover a
//! 100 MB unfinished file (`proto::log::recover`, in this process); and the server's peak
//! resident set after start-up and after each session's reads. Figures only.
//!
//! Run: `cargo build --release --bins && cargo bench -p msmr-tests --bench review`
//! (`MSMR_BENCH_STATES` changes the session length, `MSMR_BENCH_RECOVER_MB` the file size).

use anyhow::{Context, Result, ensure};
use msmr_tests::bench::{ProcUsage, VIEWER, env_count};
use msmr_tests::{ChildGuard, binary, free_port};
use proto::event::EventKind;
use proto::log::SessionWriter;
use proto::{Event, RobotId, RobotState};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;
use std::time::{Duration, Instant};

/// A state of a 2-module chain on a 1 m circle at 8 cm/s, `k` ticks of 20 ms in.
fn state(robot: &RobotId, k: u64, template: &RobotState) -> RobotState {
    let t = k as f64 * 0.02;
    let a = 0.08 * t;
    let mut s = template.clone();
    s.robot = robot.clone();
    s.seq = k + 1;
    s.stamp_ns = START_NS + k * 20_000_000;
    s.modules[0].x = a.sin();
    s.modules[0].y = 1.0 - a.cos();
    s.modules[0].theta = a;
    s.modules[1].x = (a - 0.258).sin();
    s.modules[1].y = 1.0 - (a - 0.258).cos();
    s.modules[1].theta = a - 0.25;
    s.joints[0].angle = 0.25 + 0.01 * (t * 3.0).sin();
    s.joints[0].desired = 0.25;
    s.joints[0].error = s.joints[0].angle - 0.25;
    s
}

const START_NS: u64 = 1_797_000_000_000_000_000;
const TEMPLATE: &str = r#"{"robot": "x", "seq": 1, "stamp_ns": 1, "mode": "teleop",
  "modules": [
    {"x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.08, "omega": 0.08,
     "wheel": {"right": 1.6, "left": 1.5}, "wheel_cmd": {"right": 1.6, "left": 1.5}},
    {"x": -0.258, "y": 0.0, "theta": 0.0, "v": 0.08, "omega": 0.08,
     "wheel": {"right": 1.6, "left": 1.5}, "wheel_cmd": {"right": 1.6, "left": 1.5}}],
  "joints": [{"angle": 0.0, "desired": 0.0, "error": 0.0,
              "terms": {"p": 0.0, "i": 0.0, "d": 0.0, "output": 0.0}}],
  "cmd": {"v": 0.08, "omega": 0.08},
  "last_cmd": {"seq": 1, "source": "teleop", "sent_ns": 1, "received_ns": 1, "applied_ns": 1}}"#;

/// Writes `states` states of `robot`; finished or left as a crash leaves it.
fn write_session(path: &Path, robot: &RobotId, states: u64, finish: bool) -> Result<()> {
    let template: RobotState = serde_json::from_str(TEMPLATE)?;
    let metadata = BTreeMap::from([
        ("start_ns".to_owned(), START_NS.to_string()),
        ("source".to_owned(), "msmr-server".to_owned()),
    ]);
    let mut writer = SessionWriter::new(
        BufWriter::new(std::fs::File::create(path)?),
        robot,
        &metadata,
    )?;
    for k in 0..states {
        let s = state(robot, k, &template);
        writer.write_state(&s, s.stamp_ns, s.stamp_ns)?;
        if k % 50_000 == 0 {
            writer.flush()?;
        }
    }
    if finish {
        writer.finish()?;
    } else {
        writer.flush()?;
    }
    Ok(())
}

/// Writes a finished session of `count` fault and mode events only, 10 ms apart.
fn write_events(path: &Path, count: u64) -> Result<()> {
    let robot = RobotId::new("bench-e")?;
    let metadata = BTreeMap::from([("start_ns".to_owned(), START_NS.to_string())]);
    let mut writer = SessionWriter::new(
        BufWriter::new(std::fs::File::create(path)?),
        &robot,
        &metadata,
    )?;
    for k in 0..count {
        let t = START_NS + k * 10_000_000;
        let (kind, detail) = if k % 2 == 0 {
            (EventKind::Fault, "joint_implausible")
        } else {
            (EventKind::Mode, "fault -> idle")
        };
        let event = Event::new(robot.clone(), t, kind, detail.to_owned());
        writer.write_event(&event, t, t)?;
    }
    writer.finish()?;
    Ok(())
}

fn timed(what: &str, f: impl FnOnce() -> Result<usize>) -> Result<()> {
    let started = Instant::now();
    let size = f()?;
    report(what, started, size);
    Ok(())
}

/// Prints a line of the table: what, the time since `started`, the answer's size.
fn report(what: &str, started: Instant, size: usize) {
    println!(
        "{what:<44} {:>8.1} ms  {:>9} bytes",
        started.elapsed().as_secs_f64() * 1e3,
        size
    );
}

#[tokio::main]
async fn main() -> Result<()> {
    let states = env_count("MSMR_BENCH_STATES", 180_000);
    let dir = tempfile::tempdir()?;
    let ids = ["bench-a-20261216T000000Z", "bench-b-20261216T000000Z"];
    let written = Instant::now();
    for (id, robot) in ids.iter().zip(["bench-a", "bench-b"]) {
        write_session(
            &dir.path().join(format!("{id}.mcap")),
            &RobotId::new(robot)?,
            states,
            true,
        )?;
    }
    println!(
        "two sessions of {states} states written in {:.1} s",
        written.elapsed().as_secs_f64()
    );
    let flapping = "bench-e-20261216T000000Z";
    let events = env_count("MSMR_BENCH_EVENTS", 300_000);
    write_events(&dir.path().join(format!("{flapping}.mcap")), events)?;
    let port = free_port()?;
    let base = format!("http://127.0.0.1:{port}");
    let _server = ChildGuard(
        std::process::Command::new(binary("msmr-server")?)
            .args(["--bind", &format!("127.0.0.1:{port}"), "--sim-robots", "0"])
            .arg("--data-dir")
            .arg(dir.path())
            .env("MSMR_VIEWER_TOKEN", VIEWER)
            .stdin(std::process::Stdio::null())
            .spawn()?,
    );
    let http = reqwest::Client::new();
    let get = |path: String| {
        let http = http.clone();
        let url = format!("{base}{path}");
        async move {
            let response = http.get(url).bearer_auth(VIEWER).send().await?;
            ensure!(response.status() == 200, "{}", response.status());
            Ok(response.bytes().await?.len())
        }
    };
    let until = Instant::now() + Duration::from_secs(30);
    while get("/api/sessions".into()).await.is_err() {
        ensure!(Instant::now() < until, "the server did not come up");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let pid = _server.0.id();
    let peak = |after: &str| -> Result<()> {
        let usage = ProcUsage::sample(pid)?;
        println!(
            "server peak RSS (VmHWM) {after}: {:.1} MiB",
            usage.hwm_kib as f64 / 1024.0
        );
        Ok(())
    };
    peak("after start-up")?;
    for id in ids {
        for label in ["cold", "cached"] {
            let started = Instant::now();
            let size = get(format!("/api/sessions/{id}/summary")).await?;
            report(&format!("{id} summary ({label})"), started, size);
        }
        for _ in 0..2 {
            let started = Instant::now();
            let size = get(format!("/api/sessions/{id}/track?max_points=2000")).await?;
            report(&format!("{id} track, 2000 points"), started, size);
        }
        let from = START_NS + 1_800 * 1_000_000_000;
        let to = from + 60 * 1_000_000_000;
        let started = Instant::now();
        let size = get(format!(
            "/api/sessions/{id}/track?from_ns={from}&to_ns={to}&max_points=20000"
        ))
        .await?;
        report(&format!("{id} track, one minute whole"), started, size);
        peak(&format!("after {id}'s reads"))?;
    }

    // A fault flapping at 100 Hz for 50 minutes: every change an event.
    let started = Instant::now();
    let size = get(format!("/api/sessions/{flapping}/events")).await?;
    report(&format!("{events} events"), started, size);
    peak(&format!("after {flapping}'s events"))?;
    // The faults of one minute of it, through the file's index.
    let from = START_NS + 1_500 * 1_000_000_000;
    let to = from + 60 * 1_000_000_000;
    let started = Instant::now();
    let size = get(format!(
        "/api/sessions/{flapping}/events?kinds=fault&from_ns={from}&to_ns={to}"
    ))
    .await?;
    report(
        &format!("{events} events: the faults of one minute"),
        started,
        size,
    );

    // Recovery of a large unfinished file.
    let megabytes = env_count("MSMR_BENCH_RECOVER_MB", 100);
    let cut = dir.path().join("cut.mcap");
    let robot = RobotId::new("bench-c")?;
    // About 45 bytes a state compressed: size the file from a small sample.
    let sample = dir.path().join("sample.mcap");
    write_session(&sample, &robot, 20_000, false)?;
    let per_state = std::fs::metadata(&sample)?.len() as f64 / 20_000.0;
    let needed = (megabytes as f64 * 1e6 / per_state) as u64;
    write_session(&cut, &robot, needed, false)?;
    let bytes = std::fs::metadata(&cut)?.len();
    timed(
        &format!("recover {:.0} MB unfinished", bytes as f64 / 1e6),
        || {
            let mut input = std::fs::File::open(&cut)?;
            let out = BufWriter::new(std::fs::File::create(dir.path().join("fixed.mcap"))?);
            let recovery = proto::log::recover(&mut input, out, &BTreeMap::new())?;
            ensure!(
                recovery.messages == needed,
                "{} of {needed}",
                recovery.messages
            );
            usize::try_from(std::fs::metadata(dir.path().join("fixed.mcap"))?.len()).context("size")
        },
    )?;
    growing_summary(dir.path(), states)
}

/// The summary of a session still recording, as a review page refreshing it every 5 s asks:
/// read whole each time, against read on from where the last read stopped.
fn growing_summary(dir: &Path, states: u64) -> Result<()> {
    use server::logtool::{GrowingSummary, summarize};
    const FLUSH_EVERY: u64 = 25; // the recorder's 500 ms at 50 Hz
    const FIVE_SECONDS: u64 = 250;
    let path = dir.join("growing.mcap");
    let robot = RobotId::new("bench-d")?;
    let template: RobotState = serde_json::from_str(TEMPLATE)?;
    let metadata = BTreeMap::from([("start_ns".to_owned(), START_NS.to_string())]);
    let mut writer = SessionWriter::new(
        BufWriter::new(std::fs::File::create(&path)?),
        &robot,
        &metadata,
    )?;
    let mut write = |from: u64, to: u64| -> Result<u64> {
        for k in from..to {
            let s = state(&robot, k, &template);
            writer.write_state(&s, s.stamp_ns, s.stamp_ns)?;
            if k % FIVE_SECONDS == 0 {
                let mode = Event::new(robot.clone(), s.stamp_ns, EventKind::Mode, k.to_string());
                writer.write_event(&mode, s.stamp_ns, s.stamp_ns)?;
            }
            if k % FLUSH_EVERY == FLUSH_EVERY - 1 {
                writer.flush()?;
            }
        }
        writer.flush()?;
        Ok(std::fs::metadata(&path)?.len())
    };
    let end = write(0, states)?;
    let mut growing = GrowingSummary::default();
    // Each answer must count every state; the figure printed is the file's size.
    let counted = |summary: server::logtool::Summary, n: u64, bytes: u64| {
        ensure!(summary.states == n, "{} of {n} states", summary.states);
        usize::try_from(bytes).context("size")
    };
    timed(&format!("{states}-state recording: summary whole"), || {
        counted(summarize(&path)?, states, end)
    })?;
    let mut follower = server::review::TrackFollower::default();
    timed("the same, read on from nothing", || {
        counted(
            growing.read_on(&path, end, |r| follower.see(r))?,
            states,
            end,
        )
    })?;
    let mark = follower.mark(growing.point(), growing.events());
    let held = growing.events().get("mode").copied().unwrap_or(0);
    let later = write(states, states + FIVE_SECONDS)?;
    let n = states + FIVE_SECONDS;
    timed("5 s later: summary whole", || {
        counted(summarize(&path)?, n, later)
    })?;
    timed("5 s later: read on", || {
        counted(growing.read_on(&path, later, |_| {})?, n, later)
    })?;
    // The page's refresh then asks for the states after its last row: the last 5 s, read
    // through from the start, or on from where the summary's first read stopped.
    let tail_from = state(&robot, states, &template).stamp_ns;
    let mut tails = Vec::new();
    timed("5 s later: the track's tail, read whole", || {
        tails.push(server::review::track(&path, Some(tail_from), None, 2000)?);
        Ok(tails[0].t_ns.len())
    })?;
    timed("5 s later: the track's tail, read on", || {
        tails.push(server::review::track_on(
            &path, &mark, later, tail_from, None, 2000,
        )?);
        Ok(tails[1].t_ns.len())
    })?;
    ensure!(
        tails[0].t_ns.len() as u64 == FIVE_SECONDS && tails[0] == tails[1],
        "the tails differ: {} and {} rows",
        tails[0].t_ns.len(),
        tails[1].t_ns.len()
    );
    // And the events of a kind after those the page holds (`?kinds=mode&offset=N`), read
    // through from the start or on from the same mark.
    let kinds = std::collections::BTreeSet::from(["mode".to_owned()]);
    let everything = (0, u64::MAX);
    let mut added: Vec<Vec<server::review::EventRow>> = Vec::new();
    timed("5 s later: a kind's new events, read whole", || {
        let mut rows = Vec::new();
        server::review::visit_events(&path, everything, |row| {
            if kinds.contains(&row.kind) {
                rows.push(row);
            }
        })?;
        let rows: Vec<_> = rows.into_iter().skip(usize::try_from(held)?).collect();
        added.push(rows);
        Ok(added[0].len())
    })?;
    timed("5 s later: a kind's new events, read on", || {
        let left_out = mark
            .events_left_out(everything, Some(&kinds), held)
            .context("the mark counts the events before it")?;
        let mut rows = Vec::new();
        server::review::visit_events_on(&path, &mark, later, everything, |row| {
            if kinds.contains(&row.kind) {
                rows.push(row);
            }
        })?;
        let rows: Vec<_> = rows.into_iter().skip(usize::try_from(left_out)?).collect();
        added.push(rows);
        Ok(added[1].len())
    })?;
    ensure!(
        added[0].len() == 1 && added[0] == added[1],
        "the new events differ: {} and {}",
        added[0].len(),
        added[1].len()
    );
    // Dropping the writer would finish the file; it stays a recording.
    std::mem::forget(writer);
    Ok(())
}
