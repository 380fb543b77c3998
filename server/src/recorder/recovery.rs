//! Recovery of session files cut off by a crash: each is rewritten into a finished file
//! (summary, indexes, a note of what was kept) on a thread of its own, while the recorder
//! already records, and put in the original's place with the index locked.
//!
//! Until its rewrite is in place, a file is listed `recovering` and served as it is (up to its
//! last complete record). A rewrite that fails, or is stopped by shutdown, leaves the original
//! as it was, for the next start-up.

use super::index::{self, Sessions};
use proto::log;
use std::collections::BTreeMap;
use std::io::{Read, Seek};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The thread recovering the files a start-up found unfinished; [`Self::stop`] ends it.
pub struct Recovery {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Recovery {
    /// Starts recovering `unfinished` (session ids and paths, as indexed), one after another.
    pub fn start(unfinished: Vec<(String, PathBuf)>, sessions: Sessions) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        if unfinished.is_empty() {
            return Self { stop, thread: None };
        }
        let stopped = stop.clone();
        let spawned = std::thread::Builder::new()
            .name("msmr-recovery".into())
            .spawn(move || {
                for (id, path) in unfinished {
                    if stopped.load(Ordering::Relaxed) {
                        break;
                    }
                    recover(&id, &path, &sessions, &stopped);
                }
            });
        match spawned {
            Ok(thread) => Self {
                stop,
                thread: Some(thread),
            },
            Err(e) => {
                tracing::error!(
                    "recorder: cannot start the recovery of crashed files ({e}); they are served \
                     as they are"
                );
                Self { stop, thread: None }
            }
        }
    }

    /// Stops the recovery (a rewrite under way is abandoned, its original left as it was) and
    /// waits for its thread.
    pub fn stop(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.join();
    }

    /// Waits until every file has been tried.
    #[cfg(test)]
    pub fn wait(mut self) {
        self.join();
    }

    fn join(&mut self) {
        if let Some(thread) = self.thread.take()
            && thread.join().is_err()
        {
            tracing::error!("recorder: the recovery of crashed files panicked");
        }
    }
}

/// Recovers one file and updates its entry; says how it went.
fn recover(id: &str, path: &Path, sessions: &Sessions, stop: &AtomicBool) {
    let recovered = rewrite(path, stop).and_then(|rewritten| {
        put_in_place(&rewritten, id, path, sessions)?;
        Ok(rewritten.what)
    });
    match recovered {
        Ok(what) => tracing::warn!("recorder: {} was left unfinished: {what}", path.display()),
        Err(why) => {
            sessions.update(id, |s| s.recovering = false);
            tracing::warn!(
                "recorder: {} was left unfinished and is not recovered ({why}); served as it is",
                path.display()
            );
        }
    }
}

/// A finished file rewritten from an unfinished one, beside it and synced to disk.
struct Rewritten {
    path: PathBuf,
    info: log::SessionFileInfo,
    what: String,
}

/// Rewrites the unfinished session file at `path` into a finished one beside it (summary,
/// indexes, an `msmr.recovered` record saying when, from how many bytes, and how many were
/// lost), keeping every complete record, and reads it back whole. The original is not touched.
fn rewrite(path: &Path, stop: &AtomicBool) -> Result<Rewritten, String> {
    let fail = |what: &str, e: &dyn std::fmt::Display| format!("{what}: {e}");
    let mut original = std::fs::File::open(path).map_err(|e| fail("open", &e))?;
    let len = original.metadata().map_err(|e| fail("size", &e))?.len();
    let prefix = log::complete_prefix(&mut original).map_err(|e| fail("scan", &e))?;
    original
        .seek(std::io::SeekFrom::Start(0))
        .map_err(|e| fail("seek", &e))?;
    let recovering = path.with_extension("mcap.recovering");
    let extra = BTreeMap::from([
        ("from_bytes".to_owned(), len.to_string()),
        ("lost_bytes".to_owned(), (len - prefix).to_string()),
        (
            "recovered_ns".to_owned(),
            crate::command::now_ns().to_string(),
        ),
    ]);
    let mut input = Stoppable {
        inner: original.take(prefix),
        stop,
    };
    let written = std::fs::File::create(&recovering)
        .map_err(|e| fail("create", &e))
        .and_then(|out| {
            log::recover(&mut input, std::io::BufWriter::new(out), &extra)
                .map_err(|e| fail("rewrite", &e))
        });
    let checked = written.and_then(|recovery| {
        let info = log::read_session_file(&recovering).map_err(|e| fail("read back", &e))?;
        if !(info.finished && info.messages == recovery.messages) {
            return Err(format!(
                "read back {} of {} messages",
                info.messages, recovery.messages
            ));
        }
        // The data on disk before the rename: without it, some filesystems may keep the new
        // name with no data after a power cut (an empty session).
        std::fs::File::open(&recovering)
            .and_then(|f| f.sync_all())
            .map_err(|e| fail("sync", &e))?;
        Ok(Rewritten {
            path: recovering.clone(),
            info,
            what: format!(
                "recovered {} messages, up to {prefix} of {len} bytes",
                recovery.messages
            ),
        })
    });
    if checked.is_err() {
        let _ = std::fs::remove_file(&recovering);
    }
    checked
}

/// Renames the rewritten file over the original and updates its entry, with the index locked
/// so that no reader opens the file between the two; then syncs the directory, so that a power
/// cut leaves one file or the other whole.
fn put_in_place(
    rewritten: &Rewritten,
    id: &str,
    path: &Path,
    sessions: &Sessions,
) -> Result<(), String> {
    let bytes = std::fs::metadata(&rewritten.path)
        .map_err(|e| format!("size: {e}"))?
        .len();
    let entry = index::from_file(id.to_owned(), path.to_owned(), bytes, &rewritten.info)?;
    let replaced = sessions.replace_file(id, |info| {
        std::fs::rename(&rewritten.path, path)?;
        *info = entry;
        Ok(())
    });
    match replaced {
        Ok(true) => {}
        Ok(false) => {
            let _ = std::fs::remove_file(&rewritten.path);
            return Err("no longer indexed".into());
        }
        Err(e) => {
            let _ = std::fs::remove_file(&rewritten.path);
            return Err(format!("replace: {e}"));
        }
    }
    let dir = match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir,
        _ => Path::new("."),
    };
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| format!("sync the directory: {e}"))
}

/// A reader that fails once `stop` is set: a long rewrite ends at shutdown.
struct Stoppable<'a, R> {
    inner: R,
    stop: &'a AtomicBool,
}

impl<R: Read> Read for Stoppable<'_, R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.stop.load(Ordering::Relaxed) {
            return Err(std::io::Error::other(
                "stopped: the server is shutting down",
            ));
        }
        self.inner.read(buf)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::RobotId;

    /// A session file of `states` states left as a crash leaves it (no summary, the last chunk
    /// open), in `dir`; its path.
    fn crashed(dir: &Path, states: u64) -> PathBuf {
        let path = dir.join("r1-20260101T000000Z.mcap");
        let robot = RobotId::new("r1").expect("valid id");
        let file = std::fs::File::create(&path).expect("create");
        let mut writer = log::SessionWriter::new(
            std::io::BufWriter::new(file),
            &robot,
            &BTreeMap::from([("start_ns".to_owned(), "1000".to_owned())]),
        )
        .expect("writer");
        for k in 0..states {
            let t = 1000 + k * 20_000_000;
            let json = format!(r#"{{"robot":"r1","seq":{k},"stamp_ns":{t}}}"#);
            writer
                .write_raw(writer.state_channel(), json.as_bytes(), t, t)
                .expect("write");
        }
        writer.flush().expect("flush");
        // Dropping would finish the file.
        std::mem::forget(writer);
        path
    }

    #[test]
    fn a_crashed_file_is_listed_as_it_is_then_replaced_by_its_recovery() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = crashed(dir.path(), 5_000);
        let sessions = Sessions::default();
        let report = index::scan_dir(dir.path(), &sessions).expect("scan");
        assert_eq!(report.unfinished.len(), 1);
        let (id, listed) = report.unfinished[0].clone();
        let before = sessions.get(&id).expect("indexed");
        assert!(before.recovering && before.messages > 0, "{before:?}");
        assert!(!log::read_session_file(&path).expect("read").finished);

        Recovery::start(report.unfinished, sessions.clone()).wait();
        assert_eq!(listed, path);
        let after = sessions.get(&id).expect("still indexed");
        let file = log::read_session_file(&path).expect("read");
        assert!(file.finished && !after.recovering, "{after:?}");
        assert_eq!(after.messages, before.messages);
        assert_eq!(after.bytes, std::fs::metadata(&path).expect("size").len());
        let (opened, handle) = sessions.open(&id).expect("indexed");
        assert_eq!(opened, after);
        assert_eq!(
            handle.expect("opens").metadata().expect("size").len(),
            after.bytes
        );
        assert!(!path.with_extension("mcap.recovering").exists());
    }

    #[test]
    fn a_recovery_stopped_by_shutdown_leaves_the_original_as_it_was() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = crashed(dir.path(), 2_000);
        let original = std::fs::read(&path).expect("read");
        let sessions = Sessions::default();
        let report = index::scan_dir(dir.path(), &sessions).expect("scan");
        let (id, _) = report.unfinished[0].clone();
        let stop = AtomicBool::new(true);
        recover(&id, &path, &sessions, &stop);
        assert_eq!(std::fs::read(&path).expect("read"), original);
        assert!(!path.with_extension("mcap.recovering").exists());
        let entry = sessions.get(&id).expect("indexed");
        assert!(!entry.recovering, "served as it is: {entry:?}");
    }
}
