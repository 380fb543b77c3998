//! The index of session files ([`Sessions`]): ids, robots, times, sizes; rebuilt from the data
//! directory at start-up.

use proto::RobotId;
use proto::log::{self, SessionFileInfo};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, RwLock};

/// File extension of session files.
pub const SESSION_EXTENSION: &str = "mcap";
/// Longest session id, characters: a 64-character robot id, the stamp and a suffix fit.
pub const SESSION_ID_MAX_LEN: usize = 100;

/// One session file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SessionInfo {
    /// `{robot}-{YYYYMMDDTHHMMSSZ}` (UTC start), plus `-N` if that was taken: safe in a URL and
    /// a file name.
    pub id: String,
    /// The robot recorded.
    pub robot: RobotId,
    /// When the session opened, ns since the Unix epoch.
    pub start_ns: u64,
    /// When it closed, or `None` while recording.
    pub end_ns: Option<u64>,
    /// Bytes a download gets: while recording, the file up to its last flush; then all of it.
    pub bytes: u64,
    /// Messages in those bytes, on every channel.
    pub messages: u64,
    /// The mission the session belongs to, if one was running.
    pub mission: Option<String>,
    /// The file's place in its chain, from 1: a session split by size or duration, or cut by
    /// the robot going offline during a mission, goes on in the next part.
    pub part: u32,
    /// The session this one continues (the previous part), if any.
    pub previous: Option<String>,
    /// Whether the file, cut off by a crash before this start-up, is being rewritten into a
    /// finished one ([`super::recovery`]); until then it is served as it is.
    pub recovering: bool,
    /// Where the file is.
    #[serde(skip)]
    pub path: PathBuf,
}

impl SessionInfo {
    /// Whether the session is still being written.
    pub fn recording(&self) -> bool {
        self.end_ns.is_none()
    }
}

/// What the recorder lost or refused, counted since start-up.
#[derive(Debug, Default)]
pub struct RecorderStats {
    /// Messages dropped because the writer thread was behind (its queue was full), or server
    /// events missed because the recorder fell behind their broadcast.
    pub dropped: AtomicU64,
    /// Payloads that did not decode or validate, or named another robot than their key.
    pub bad_payloads: AtomicU64,
    /// Messages of a robot that had just gone offline, after its session closed.
    pub late: AtomicU64,
    /// Files that could not be created, written or finished.
    pub write_errors: AtomicU64,
    /// Robots whose recording is failing now, and since when.
    failures: std::sync::Mutex<BTreeMap<RobotId, RecordingFailure>>,
}

/// A robot whose messages are not being recorded: its file could not be created or written
/// (a full or unwritable data directory).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, utoipa::ToSchema)]
pub struct RecordingFailure {
    /// When it began, ns since the Unix epoch.
    pub since_ns: u64,
    /// The latest error, in words.
    pub error: String,
}

impl RecorderStats {
    pub(crate) fn count(counter: &AtomicU64) -> u64 {
        counter.fetch_add(1, Ordering::Relaxed) + 1
    }

    /// Counts a message dropped because the writer thread's queue was full; says so the
    /// first time and every thousandth.
    pub(crate) fn writer_behind(&self) {
        let n = Self::count(&self.dropped);
        if n == 1 || n.is_multiple_of(1000) {
            tracing::warn!("recorder: the writer is behind; {n} messages dropped so far");
        }
    }

    fn failing(&self) -> std::sync::MutexGuard<'_, BTreeMap<RobotId, RecordingFailure>> {
        // A poisoned lock only means a panic mid-update of plain data; keep going.
        self.failures.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Notes that `robot`'s recording failed at `at_ns` (keeping when the failure began).
    pub(crate) fn fail(&self, robot: &RobotId, at_ns: u64, error: &str) {
        let mut failing = self.failing();
        let failure = failing
            .entry(robot.clone())
            .or_insert_with(|| RecordingFailure {
                since_ns: at_ns,
                error: String::new(),
            });
        error.clone_into(&mut failure.error);
    }

    /// Notes that `robot` is recorded again; the failure it had, if any.
    pub(crate) fn recovered(&self, robot: &RobotId) -> Option<RecordingFailure> {
        self.failing().remove(robot)
    }

    /// The failure of `robot`'s recording now, if any.
    pub fn failure(&self, robot: &RobotId) -> Option<RecordingFailure> {
        self.failing().get(robot).cloned()
    }

    /// Every robot whose recording is failing now.
    pub fn failures(&self) -> Vec<(RobotId, RecordingFailure)> {
        self.failing()
            .iter()
            .map(|(r, f)| (r.clone(), f.clone()))
            .collect()
    }
}

/// Every session, shared between the recorder and the HTTP handlers; clones share one index.
///
/// The lock is a `std` one, taken only to copy or update an entry, never across an `.await`.
#[derive(Debug, Clone, Default)]
pub struct Sessions {
    entries: Arc<RwLock<BTreeMap<String, SessionInfo>>>,
    stats: Arc<RecorderStats>,
    /// Whether the files already in the data directory have been indexed.
    indexed: Arc<tokio::sync::watch::Sender<bool>>,
}

impl Sessions {
    /// Marks the start-up scan of the data directory done (whether or not it succeeded), so
    /// that [`Self::wait_indexed`] returns.
    pub fn mark_indexed(&self) {
        self.indexed.send_replace(true);
    }

    /// Waits until the start-up scan is done, at most `patience`: a list asked for in the first
    /// moments after start-up still shows the sessions of earlier runs.
    pub async fn wait_indexed(&self, patience: std::time::Duration) {
        let mut indexed = self.indexed.subscribe();
        // Timing out (a recorder that never started) serves what is there.
        let _waited = tokio::time::timeout(patience, indexed.wait_for(|done| *done)).await;
    }

    /// Every session, oldest first (by start, then id).
    pub fn list(&self) -> Vec<SessionInfo> {
        let mut all: Vec<SessionInfo> = self.read(|m| m.values().cloned().collect());
        all.sort_by(|a, b| (a.start_ns, &a.id).cmp(&(b.start_ns, &b.id)));
        all
    }

    /// The session `id`, if indexed. Only indexed ids lead to a file: nothing here turns a
    /// caller's string into a path.
    pub fn get(&self, id: &str) -> Option<SessionInfo> {
        self.read(|m| m.get(id).cloned())
    }

    /// Whether `id` is indexed.
    pub fn contains(&self, id: &str) -> bool {
        self.read(|m| m.contains_key(id))
    }

    /// What the recorder lost or refused.
    pub fn stats(&self) -> &RecorderStats {
        &self.stats
    }

    pub(crate) fn insert(&self, info: SessionInfo) {
        self.write(|m| {
            m.insert(info.id.clone(), info);
        });
    }

    pub(crate) fn update(&self, id: &str, f: impl FnOnce(&mut SessionInfo)) {
        self.write(|m| {
            if let Some(info) = m.get_mut(id) {
                f(info);
            }
        });
    }

    /// Runs `f` on the entry `id` with the index locked, so that no reader opens the file while
    /// `f` replaces it (see [`Self::open`]); `Ok(false)` if `id` is not indexed.
    pub(crate) fn replace_file(
        &self,
        id: &str,
        f: impl FnOnce(&mut SessionInfo) -> std::io::Result<()>,
    ) -> std::io::Result<bool> {
        let mut guard = self.entries.write().unwrap_or_else(|e| e.into_inner());
        match guard.get_mut(id) {
            Some(info) => f(info).map(|()| true),
            None => Ok(false),
        }
    }

    /// The session `id` and its file, opened together: the entry (its `bytes` above all)
    /// describes the very file opened, even while a recovery puts a rewritten file in its place.
    pub fn open(&self, id: &str) -> Option<(SessionInfo, std::io::Result<std::fs::File>)> {
        self.read(|m| {
            m.get(id)
                .map(|info| (info.clone(), std::fs::File::open(&info.path)))
        })
    }

    fn read<R>(&self, f: impl FnOnce(&BTreeMap<String, SessionInfo>) -> R) -> R {
        // A poisoned lock only means a writer panicked mid-update of plain data; keep serving.
        let guard = self.entries.read().unwrap_or_else(|e| e.into_inner());
        f(&guard)
    }

    fn write(&self, f: impl FnOnce(&mut BTreeMap<String, SessionInfo>)) {
        let mut guard = self.entries.write().unwrap_or_else(|e| e.into_inner());
        f(&mut guard);
    }
}

/// Whether `id` could be a session id: 1 to [`SESSION_ID_MAX_LEN`] characters of
/// `[A-Za-z0-9_-]` (so no `/`, `.` or `%`, nothing a path or URL would interpret).
pub fn is_session_id(id: &str) -> bool {
    (1..=SESSION_ID_MAX_LEN).contains(&id.len())
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// A new session id for `robot` starting at `start_ns`: `{robot}-{YYYYMMDDTHHMMSSZ}`, then
/// the slug of the mission's name if one runs (as long as it fits), or with `-2`, `-3`, ...
/// appended while `taken` says the id is in use.
pub fn session_id(
    robot: &RobotId,
    start_ns: u64,
    mission: Option<&str>,
    taken: impl Fn(&str) -> bool,
) -> String {
    /// Room kept for a `-N` suffix.
    const SUFFIX_ROOM: usize = 4;
    let mut base = format!("{robot}-{}", utc_stamp(start_ns));
    let room = SESSION_ID_MAX_LEN.saturating_sub(base.len() + 1 + SUFFIX_ROOM);
    let slug = mission.map(|name| super::mission::slug(name, room.min(40)));
    if let Some(slug) = slug.filter(|s| !s.is_empty()) {
        base.push('-');
        base.push_str(&slug);
    }
    if !taken(&base) {
        return base;
    }
    (2u64..)
        .map(|n| format!("{base}-{n}"))
        .find(|id| !taken(id))
        .unwrap_or(base)
}

/// `stamp_ns` as a compact ISO 8601 UTC time, e.g. `20251214T081320Z`.
pub fn utc_stamp(stamp_ns: u64) -> String {
    const SECONDS_PER_DAY: u64 = 86_400;
    let secs = stamp_ns / 1_000_000_000;
    let (days, of_day) = (secs / SECONDS_PER_DAY, secs % SECONDS_PER_DAY);
    let (year, month, day) = civil_from_days(days);
    format!(
        "{year:04}{month:02}{day:02}T{:02}{:02}{:02}Z",
        of_day / 3600,
        of_day / 60 % 60,
        of_day % 60
    )
}

/// Proleptic Gregorian date of a day count since 1970-01-01 (H. Hinnant's `civil_from_days`,
/// restricted to days after the epoch): eras of 400 years are 146 097 days, and counting years
/// from March puts the leap day last.
fn civil_from_days(days: u64) -> (u64, u64, u64) {
    let z = days + 719_468; // days since 0000-03-01
    let era = z / 146_097;
    let doe = z % 146_097; // day of the era, 0..=146 096
    let yoe = (doe - doe / 1_460 + doe / 36_524 - doe / 146_096) / 365; // year of the era
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100); // day of the year from March 1
    let mp = (5 * doy + 2) / 153; // month from March, 0..=11
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + u64::from(month <= 2);
    (year, month, day)
}

/// What [`scan_dir`] did with each file.
#[derive(Debug, Default)]
pub struct ScanReport {
    /// Sessions indexed.
    pub indexed: usize,
    /// Files left out, with why.
    pub skipped: Vec<(PathBuf, String)>,
    /// Files cut off by a crash (no summary), indexed as they are, to be recovered: their
    /// session ids and paths.
    pub unfinished: Vec<(String, PathBuf)>,
}

/// Indexes every session file already in `dir` (a `.mcap` whose stem is a session id):
/// finished ones from their summary; unfinished ones (the server was killed) by reading them
/// through up to their last complete record, marked `recovering` and listed in the report,
/// for [`super::recovery`] to rewrite once recording has started.
pub fn scan_dir(dir: &Path, sessions: &Sessions) -> std::io::Result<ScanReport> {
    let mut report = ScanReport::default();
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        if path.extension().and_then(|e| e.to_str()) != Some(SESSION_EXTENSION) {
            continue;
        }
        let Some(id) = path
            .file_stem()
            .and_then(|s| s.to_str())
            .filter(|s| is_session_id(s))
            .map(str::to_owned)
        else {
            report.skipped.push((path, "not a session id".into()));
            continue;
        };
        let indexed = log::read_session_file(&path)
            .map_err(|e| e.to_string())
            .and_then(|file| {
                // A file cut off by a crash is served up to its last complete record, so that
                // readers end cleanly instead of on the placeholder length of a chunk.
                let bytes = if file.finished {
                    std::fs::metadata(&path).map_err(|e| e.to_string())?.len()
                } else {
                    std::fs::File::open(&path)
                        .and_then(|mut f| log::complete_prefix(&mut f))
                        .map_err(|e| e.to_string())?
                };
                from_file(id.clone(), path.clone(), bytes, &file).map(|info| SessionInfo {
                    recovering: !file.finished,
                    ..info
                })
            });
        match indexed {
            Ok(info) => {
                if info.recovering {
                    report.unfinished.push((id, path));
                }
                sessions.insert(info);
                report.indexed += 1;
            }
            Err(why) => report.skipped.push((path, why)),
        }
    }
    Ok(report)
}

/// The index entry of a file that is no longer being recorded. The recorder's metadata gives
/// the times; a file without it (written by something else, or cut off before the end record)
/// falls back to its messages' log times.
pub(super) fn from_file(
    id: String,
    path: PathBuf,
    bytes: u64,
    file: &SessionFileInfo,
) -> Result<SessionInfo, String> {
    let robot = file
        .session
        .get(log::METADATA_ROBOT)
        .ok_or("no robot in its msmr.session metadata")?;
    let robot = RobotId::new(robot).map_err(|e| e.to_string())?;
    let number = |map: Option<&BTreeMap<String, String>>, key: &str| {
        map.and_then(|m| m.get(key))
            .and_then(|v| v.parse::<u64>().ok())
    };
    let (first_ns, last_ns) = file.log_time_range_ns.unzip();
    let start_ns = number(Some(&file.session), log::METADATA_START_NS)
        .or(first_ns)
        .unwrap_or(0);
    let end_ns = number(file.session_end.as_ref(), log::METADATA_END_NS)
        .or(last_ns)
        .unwrap_or(start_ns)
        .max(start_ns);
    let text = |key: &str| file.session.get(key).filter(|v| !v.is_empty()).cloned();
    Ok(SessionInfo {
        id,
        robot,
        start_ns,
        end_ns: Some(end_ns),
        bytes,
        messages: file.messages,
        mission: text(log::METADATA_MISSION),
        part: text(log::METADATA_PART)
            .and_then(|p| p.parse().ok())
            .unwrap_or(1),
        previous: text(log::METADATA_PREVIOUS).filter(|p| is_session_id(p)),
        recovering: false,
        path,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot(id: &str) -> RobotId {
        RobotId::new(id).expect("valid id")
    }

    #[test]
    fn utc_stamps_match_known_dates() {
        assert_eq!(utc_stamp(0), "19700101T000000Z");
        // 2000-02-29: a leap day of a year divisible by 400 (day 11 016 since the epoch).
        assert_eq!(utc_stamp(951_782_400 * 1_000_000_000), "20000229T000000Z");
        // The contract's example stamp, 1 765 700 000 s: 2025-12-14 08:13:20.
        assert_eq!(utc_stamp(1_765_700_000_012_345_678), "20251214T081320Z");
        // The last second of 2024 (a leap year: 366 days).
        assert_eq!(utc_stamp(1_735_689_599 * 1_000_000_000), "20241231T235959Z");
    }

    #[test]
    fn ids_get_a_suffix_while_taken_and_are_url_and_file_safe() {
        let r = robot("sim-1");
        let t = 1_765_700_000_000_000_000;
        assert_eq!(session_id(&r, t, None, |_| false), "sim-1-20251214T081320Z");
        let taken = ["sim-1-20251214T081320Z", "sim-1-20251214T081320Z-2"];
        let id = session_id(&r, t, None, |c| taken.contains(&c));
        assert_eq!(id, "sim-1-20251214T081320Z-3");
        assert!(is_session_id(&id));
        let named = session_id(&r, t, Some("Hull, port side"), |_| false);
        assert_eq!(named, "sim-1-20251214T081320Z-hull-port-side");
        let long_robot = robot(&"a".repeat(64));
        let longest = session_id(&long_robot, t, None, |_| false);
        assert!(is_session_id(&longest), "{longest}");
        let long_mission = "m".repeat(80);
        let taken = |c: &str| !c.ends_with("-9");
        let longest = session_id(&long_robot, t, Some(&long_mission), taken);
        assert!(
            is_session_id(&longest) && longest.ends_with("-9"),
            "{longest}"
        );
    }

    #[test]
    fn path_tricks_are_not_session_ids() {
        for bad in [
            "",
            "..",
            "../etc/passwd",
            "a/b",
            "a.mcap",
            "%2e%2e",
            "a b",
            "a\\b",
            &"x".repeat(SESSION_ID_MAX_LEN + 1),
        ] {
            assert!(!is_session_id(bad), "{bad:?}");
        }
    }

    #[test]
    fn the_list_is_ordered_by_start_and_updates_reach_every_clone() {
        let sessions = Sessions::default();
        let entry = |id: &str, start_ns| SessionInfo {
            id: id.into(),
            robot: robot("r"),
            start_ns,
            end_ns: None,
            bytes: 0,
            messages: 0,
            mission: None,
            part: 1,
            previous: None,
            recovering: false,
            path: PathBuf::from(format!("{id}.mcap")),
        };
        sessions.insert(entry("b", 1));
        sessions.insert(entry("a", 2));
        sessions.insert(entry("c", 1));
        let ids: Vec<String> = sessions.list().into_iter().map(|s| s.id).collect();
        assert_eq!(ids, ["b", "c", "a"]);
        let clone = sessions.clone();
        clone.update("a", |s| {
            s.end_ns = Some(9);
            s.messages = 4;
        });
        let a = sessions.get("a").expect("indexed");
        assert_eq!((a.end_ns, a.messages, a.recording()), (Some(9), 4, false));
        assert!(sessions.get("../a").is_none());
    }

    #[tokio::test]
    async fn a_list_waits_for_the_start_up_scan_but_not_forever() {
        use std::time::Duration;
        let sessions = Sessions::default();
        // Nobody marks it: the wait gives up after its patience.
        tokio::time::timeout(
            Duration::from_secs(5),
            sessions.wait_indexed(Duration::from_millis(20)),
        )
        .await
        .expect("gave up after 20 ms");
        let waiting = sessions.clone();
        let waiter = tokio::spawn(async move {
            waiting.wait_indexed(Duration::from_secs(3600)).await;
        });
        sessions.mark_indexed();
        tokio::time::timeout(Duration::from_secs(5), waiter)
            .await
            .expect("the wait ends once marked")
            .expect("no panic");
    }

    #[test]
    fn a_file_without_end_metadata_takes_its_times_from_its_messages() {
        let file = SessionFileInfo {
            finished: false,
            messages: 7,
            log_time_range_ns: Some((100, 900)),
            session: BTreeMap::from([(log::METADATA_ROBOT.to_owned(), "r1".to_owned())]),
            session_end: None,
        };
        let info = from_file("r1-x".into(), "r1-x.mcap".into(), 55, &file).expect("indexed");
        assert_eq!(
            (info.start_ns, info.end_ns, info.messages),
            (100, Some(900), 7)
        );
        let anonymous = SessionFileInfo {
            session: BTreeMap::new(),
            ..file
        };
        assert!(from_file("x".into(), "x.mcap".into(), 1, &anonymous).is_err());
    }
}
