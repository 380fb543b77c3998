//! `msmr-server` started under a low soft limit on open files (a common 1024, here 512): its
//! connection caps (1024 connections, 16 kept for e-stops, 512 WebSockets) need more, or
//! `accept` fails under a connection flood before the e-stop reserve is reached. The server
//! raises its soft limit up to the hard one; under a hard limit too low it says so.

use anyhow::{Context, Result, ensure};
use msmr_tests::{ChildGuard, binary, free_port};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// What the default caps need, with the server's headroom for its own files.
const NEEDED: u64 = 1024 + 16 + 512 + 256;

/// `msmr-server` on a free port after `limits` (a `ulimit` command line) in the shell that
/// execs it; its port, and its data directory (removed when dropped).
fn server_under(limits: &str) -> Result<(ChildGuard, u16, tempfile::TempDir)> {
    let port = free_port()?;
    let data = tempfile::tempdir()?;
    let child = Command::new("bash")
        .arg("-c")
        .arg(format!("{limits}; exec \"$0\" \"$@\""))
        .arg(binary("msmr-server")?)
        .args(["--bind", &format!("127.0.0.1:{port}")])
        .args(["--sim-robots", "0", "--no-multicast"])
        .arg("--data-dir")
        .arg(data.path())
        .env("MSMR_OPERATOR_TOKEN", "file-limit-operator")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()?;
    Ok((ChildGuard(child), port, data))
}

/// Waits until the server answers its health check.
async fn serving(port: u16) -> Result<()> {
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        if let Ok(r) = reqwest::get(format!("http://127.0.0.1:{port}/api/health")).await
            && r.status().is_success()
        {
            return Ok(());
        }
        ensure!(Instant::now() < until, "the server never answered");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The soft and hard limits on open files of process `pid`.
fn open_files(pid: u32) -> Result<(u64, u64)> {
    let limits = std::fs::read_to_string(format!("/proc/{pid}/limits"))?;
    let line = limits
        .lines()
        .find(|l| l.starts_with("Max open files"))
        .context("no open-files line")?;
    let mut numbers = line
        .split_whitespace()
        .filter_map(|w| w.parse::<u64>().ok());
    Ok((
        numbers.next().context("soft")?,
        numbers.next().context("hard")?,
    ))
}

#[tokio::test(flavor = "multi_thread")]
async fn the_server_raises_a_low_soft_limit_on_open_files_to_what_its_caps_need() -> Result<()> {
    let hard = rlimit_hard()?;
    // As far as the hard limit lets it (on a machine whose hard limit is below the caps, up
    // to that limit: the warning case below covers the shortfall).
    let expected = hard.min(NEEDED);
    let low = (hard / 2).min(512);
    let (server, port, _data) = server_under(&format!("ulimit -Sn {low}"))?;
    serving(port).await?;
    let (soft, _) = open_files(server.0.id())?;
    ensure!(
        soft >= expected,
        "soft limit {soft} (started at {low}), the caps need {NEEDED}, the hard limit is {hard}"
    );
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn under_a_hard_limit_below_its_caps_the_server_says_so() -> Result<()> {
    let (mut server, port, _data) = server_under("ulimit -n 700")?;
    serving(port).await?;
    let (soft, hard) = open_files(server.0.id())?;
    ensure!((soft, hard) == (700, 700), "{soft} {hard}");
    // The warning comes before the server listens: it is in what stderr holds by now.
    let _ = server.0.kill();
    let out = server.0.wait_with_output_taken()?;
    ensure!(
        out.contains("at most 700 open files") && out.contains("e-stop reserve"),
        "{out}"
    );
    Ok(())
}

/// This process's hard limit on open files (the child's, which inherits it).
fn rlimit_hard() -> Result<u64> {
    open_files(std::process::id()).map(|(_, hard)| hard)
}

/// Reads what a killed child wrote on its piped stderr.
trait TakenOutput {
    fn wait_with_output_taken(&mut self) -> Result<String>;
}

impl TakenOutput for std::process::Child {
    fn wait_with_output_taken(&mut self) -> Result<String> {
        use std::io::Read;
        let mut text = String::new();
        if let Some(mut stderr) = self.stderr.take() {
            stderr.read_to_string(&mut text)?;
        }
        let _ = self.wait();
        Ok(text)
    }
}
