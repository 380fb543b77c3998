//! End-to-end tests of MSMR live in `tests/`: each one starts real binaries of the workspace and
//! talks to them over real sockets and files. This library holds the helpers they share.

pub mod bench;
pub mod fuzz;

use anyhow::Context;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// The workspace's root folder. Taken from the environment cargo gives a running test first:
/// a target directory shared by two clones may hold this library built in the other one, with
/// the other clone's path compiled in.
pub fn workspace_root() -> PathBuf {
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR")
        .map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from);
    manifest
        .parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
}

/// Path of a workspace binary built into the same target folder as the running test (the
/// README's test command builds every binary first: `cargo build --workspace --bins`).
pub fn binary(name: &str) -> anyhow::Result<PathBuf> {
    // The test executable lives in `<target>/<profile>/deps/`; binaries in `<target>/<profile>/`.
    let exe = std::env::current_exe()?;
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .ok_or_else(|| anyhow::anyhow!("cannot find the target folder from {}", exe.display()))?;
    let path = profile_dir.join(name);
    anyhow::ensure!(
        path.exists(),
        "{} is missing: build the binaries first (cargo build --workspace --bins)",
        path.display()
    );
    Ok(path)
}

/// A free TCP port on loopback (bound and released; good enough for tests on one machine).
pub fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// How long a child may take to exit after SIGTERM (its shutdown stops robots and closes files:
/// well under a second when all is well).
pub const EXIT_PATIENCE: std::time::Duration = std::time::Duration::from_secs(20);

/// A child process that is killed when dropped, so a failing test leaves nothing behind.
pub struct ChildGuard(pub Child);

impl ChildGuard {
    /// Starts `binary` with `args`, stdout and stderr inherited (shown by the test runner).
    pub fn spawn(binary: &Path, args: &[&str]) -> anyhow::Result<Self> {
        Ok(Self(
            Command::new(binary)
                .args(args)
                .stdin(Stdio::null())
                .spawn()?,
        ))
    }

    /// Sends SIGTERM and waits for the exit status, at most [`EXIT_PATIENCE`]: a child that
    /// ignores it is an error (and is killed when the guard drops), not a hung test.
    pub fn terminate(&mut self) -> anyhow::Result<std::process::ExitStatus> {
        let pid = self.0.id().to_string();
        Command::new("kill").args(["-TERM", &pid]).status()?;
        let until = std::time::Instant::now() + EXIT_PATIENCE;
        loop {
            if let Some(status) = self.0.try_wait()? {
                return Ok(status);
            }
            anyhow::ensure!(
                std::time::Instant::now() < until,
                "pid {pid} did not exit within {EXIT_PATIENCE:?} of SIGTERM"
            );
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// A `robot-agent run` process simulating the kinematic plant, without multicast scouting;
/// `zenoh` says how it joins the network (`["--listen", endpoint]` or `["--connect", ...]`) and
/// may add more flags.
pub fn spawn_sim_agent(id: &str, zenoh: &[&str]) -> anyhow::Result<ChildGuard> {
    let mut args = vec!["run", "--id", id, "--sim", "kinematic", "--no-multicast"];
    args.extend_from_slice(zenoh);
    ChildGuard::spawn(&binary("robot-agent")?, &args)
}

/// A Zenoh configuration for a test client, built as the binaries build theirs
/// (`bus::zenoh_config`): peer mode, listening nowhere, no multicast scouting,
/// connected to `endpoint` only.
pub fn zenoh_client_config(endpoint: &str) -> anyhow::Result<zenoh::Config> {
    let settings = bus::ZenohSettings {
        connect: vec![endpoint.to_string()],
        ..bus::ZenohSettings::default()
    };
    Ok(bus::zenoh_config(&settings)?)
}

/// Warnings of `pymcap-cli doctor` that do not fail a file: `CHUNK_COMPRESSION_INEFFICIENT`
/// is about size, not conformance. A recorder flushes (closing a chunk) every 500 ms, so a chunk
/// cut right after the previous one, or the last one of a file cut off by a crash, may hold a
/// couple of small messages that zstd cannot shrink.
const DOCTOR_TOLERATED: &[&str] = &["CHUNK_COMPRESSION_INEFFICIENT"];

/// Runs `pymcap-cli doctor` (from PyPI, installed by the test command) on an MCAP file: an
/// independent check of the file's structure against the MCAP specification. The file fails
/// on any error, and on any warning but the [`DOCTOR_TOLERATED`] ones. Its findings, one JSON
/// line each, or an error with them when the file fails.
pub fn mcap_doctor(file: &Path) -> anyhow::Result<String> {
    let out = Command::new("pymcap-cli")
        .args(["doctor", "--format", "jsonl"])
        .arg(file)
        .env("NO_COLOR", "1")
        .output()
        .context("pymcap-cli did not start: run ./scripts/test.sh, which installs it (pip)")?;
    let report = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let summary = lines.iter().find(|l| l["type"] == "summary");
    let failing: Vec<&serde_json::Value> = lines
        .iter()
        .filter(|l| l["type"] == "finding")
        .filter(|l| match l["severity"].as_str() {
            Some("error") => true,
            Some("warning") => !l["code"]
                .as_str()
                .is_some_and(|c| DOCTOR_TOLERATED.contains(&c)),
            _ => false,
        })
        .collect();
    anyhow::ensure!(
        out.status.success()
            && summary.is_some_and(|s| s["errors"] == 0 && s["complete"] == true)
            && failing.is_empty(),
        "pymcap-cli doctor {}: {report}",
        file.display()
    );
    Ok(report)
}
