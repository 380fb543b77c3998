//! The binaries' logs as a log collector reads them: `--log-format json` gives one JSON object
//! per line on standard error, `RUST_LOG` filters them, the request trace names each request's
//! method and path, and no token ever reaches a log line.

use anyhow::{Context, Result, ensure};
use msmr_tests::{binary, free_port};
use serde_json::Value;
use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const OPERATOR: &str = "log-test-operator-token-5b1e";
const VIEWER: &str = "log-test-viewer-token-77c2";

#[tokio::test(flavor = "multi_thread")]
async fn json_logs_name_each_request_and_never_a_token() -> Result<()> {
    let port = free_port()?;
    let data = tempfile::tempdir()?;
    let server = Command::new(binary("msmr-server")?)
        .args(["--bind", &format!("127.0.0.1:{port}"), "--sim-robots", "1"])
        .arg("--data-dir")
        .arg(data.path())
        .args(["--no-multicast", "--log-format", "json"])
        .env("RUST_LOG", "info,server::api::trace=debug")
        .env("MSMR_OPERATOR_TOKEN", OPERATOR)
        .env("MSMR_VIEWER_TOKEN", VIEWER)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()?;
    let mut guard = msmr_tests::ChildGuard(server);
    let base = format!("http://127.0.0.1:{port}");
    let http = reqwest::Client::new();
    // Up once the robot is listed.
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let listed = http
            .get(format!("{base}/api/robots"))
            .bearer_auth(VIEWER)
            .send()
            .await;
        if let Ok(r) = listed
            && r.status() == 200
            && r.text().await?.contains("sim-1")
        {
            break;
        }
        ensure!(Instant::now() < deadline, "server did not list sim-1");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // Tokens in the header, in the query (as the page's URL has them), and a wrong one.
    let cmd = http
        .post(format!("{base}/api/robots/sim-1/cmd"))
        .bearer_auth(OPERATOR)
        .json(&serde_json::json!({"v": 0.0, "omega": 0.0}))
        .send()
        .await?;
    ensure!(cmd.status() == 200, "{}", cmd.status());
    let query = http
        .get(format!("{base}/api/robots?token={VIEWER}"))
        .send()
        .await?;
    let wrong = http
        .get(format!("{base}/api/whoami"))
        .bearer_auth(format!("{OPERATOR}-wrong"))
        .send()
        .await?;
    ensure!(wrong.status() == 401, "{}", wrong.status());
    let _ = query.status();
    // SIGTERM, then everything it wrote.
    let status = guard.terminate()?;
    ensure!(status.success(), "{status}");
    let mut stderr = String::new();
    guard
        .0
        .stderr
        .take()
        .context("stderr")?
        .read_to_string(&mut stderr)?;

    ensure!(
        !stderr.contains(OPERATOR),
        "a token reached the log:\n{stderr}"
    );
    ensure!(
        !stderr.contains(VIEWER),
        "a token reached the log:\n{stderr}"
    );
    let lines: Vec<Value> = stderr
        .lines()
        .map(|l| serde_json::from_str(l).with_context(|| format!("not JSON: {l}")))
        .collect::<Result<_>>()?;
    ensure!(
        lines
            .iter()
            .all(|l| l["level"].is_string() && l["target"].is_string()),
        "{stderr}"
    );
    // The request trace: each request in a span with its method and path, answered with its
    // status.
    let answered = |method: &str, path: &str, status: u64| {
        lines.iter().any(|l| {
            l["fields"]["message"] == "answered"
                && l["fields"]["status"] == status
                && l["spans"].as_array().is_some_and(|spans| {
                    spans.iter().any(|s| {
                        s["name"] == "request" && s["method"] == method && s["path"] == path
                    })
                })
        })
    };
    ensure!(answered("POST", "/api/robots/sim-1/cmd", 200), "{stderr}");
    ensure!(answered("GET", "/api/robots", 200), "{stderr}");
    ensure!(answered("GET", "/api/whoami", 401), "{stderr}");
    // The simulated robot's lines carry its id in a span.
    ensure!(
        lines.iter().any(|l| l["spans"].as_array().is_some_and(|s| s
            .iter()
            .any(|s| s["name"] == "robot" && s["robot"] == "sim-1"))),
        "no line of the robot's span:\n{stderr}"
    );
    Ok(())
}

#[test]
fn a_bad_log_filter_or_format_is_refused_with_a_reason() -> Result<()> {
    let out = tempfile::tempdir()?;
    let bad_format = Command::new(binary("robot-agent")?)
        .args(["--log-format", "yaml", "sim", "--duration", "1", "--out"])
        .arg(out.path())
        .output()?;
    ensure!(!bad_format.status.success());
    let text = String::from_utf8_lossy(&bad_format.stderr);
    ensure!(text.contains("unknown log format `yaml`"), "{text}");
    let bad_filter = Command::new(binary("msmr-server")?)
        .args(["log", "info", "/nonexistent.mcap"])
        .env("RUST_LOG", "server=[")
        .output()?;
    ensure!(!bad_filter.status.success());
    let text = String::from_utf8_lossy(&bad_filter.stderr);
    ensure!(text.contains("RUST_LOG is not a valid filter"), "{text}");
    Ok(())
}
