//! A schema-driven test of every HTTP endpoint: `schemathesis` (from PyPI, installed by the
//! test command) reads a real `msmr-server`'s `/openapi.json` and sends it requests made from
//! the description, valid and invalid, single and in sequences following the description's
//! links, as an admin. It checks every answer against the description: the status documented,
//! the body of the documented type and schema, valid requests accepted, invalid ones refused.
//!
//! Left out, with reasons: the two WebSocket endpoints (`/teleop`, `/telemetry`; a plain GET
//! of them is a documented 400, tested in the server's own tests), and schemathesis's
//! `not_a_server_error` check, because `503` is a documented answer (a robot offline, or one
//! that never described itself); an undocumented `500` still fails `status_code_conformance`.
//!
//! `MSMR_SCHEMATHESIS_EXAMPLES` (default 30 per operation) and `MSMR_SCHEMATHESIS_SEED` (default
//! fixed, for a repeatable test command; `random` for a fresh one each run) widen the search.

use anyhow::{Context, Result, ensure};
use msmr_tests::{ChildGuard, binary, free_port};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const ADMIN: &str = "openapi-admin-token";

#[tokio::test(flavor = "multi_thread")]
async fn every_endpoint_answers_as_its_openapi_description_says() -> Result<()> {
    let data = tempfile::tempdir()?;
    let port = free_port()?;
    let _server = ChildGuard(
        Command::new(binary("msmr-server")?)
            .args(["--bind", &format!("127.0.0.1:{port}"), "--sim-robots", "1"])
            .arg("--data-dir")
            .arg(data.path())
            .env("MSMR_ADMIN_TOKEN", ADMIN)
            .env("MSMR_OPERATOR_TOKEN", "openapi-operator-token")
            .env("MSMR_VIEWER_TOKEN", "openapi-viewer-token")
            .env("RUST_LOG", "error")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()?,
    );
    let base = format!("http://127.0.0.1:{port}");
    let http = reqwest::Client::new();
    let until = Instant::now() + Duration::from_secs(30);
    while http
        .get(format!("{base}/api/robots/sim-1/state"))
        .bearer_auth(ADMIN)
        .send()
        .await
        .map_or(true, |r| !r.status().is_success())
    {
        ensure!(
            Instant::now() < until,
            "the server never showed sim-1's state"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    // The operations schemathesis is to test: every one the description has but the sockets.
    let description: serde_json::Value = http
        .get(format!("{base}/openapi.json"))
        .send()
        .await?
        .json()
        .await?;
    let operations = description["paths"]
        .as_object()
        .context("no paths in /openapi.json")?
        .iter()
        .filter(|(path, _)| !path.ends_with("/teleop") && !path.ends_with("/telemetry"))
        .flat_map(|(_, item)| item.as_object().into_iter().flat_map(|m| m.keys()))
        .filter(|method| ["get", "put", "post", "delete", "patch"].contains(&method.as_str()))
        .count();

    let examples = std::env::var("MSMR_SCHEMATHESIS_EXAMPLES").unwrap_or_else(|_| "30".into());
    let seed = std::env::var("MSMR_SCHEMATHESIS_SEED").unwrap_or_else(|_| "20261216".into());
    let mut args = vec![
        "run".to_owned(),
        format!("{base}/openapi.json"),
        "--header".into(),
        format!("Authorization: Bearer {ADMIN}"),
        "--max-examples".into(),
        examples,
        "--exclude-path-regex".into(),
        "/(teleop|telemetry)$".into(),
        "--exclude-checks".into(),
        "not_a_server_error".into(),
        "--generation-database".into(),
        "none".into(),
        "--workers".into(),
        "1".into(),
    ];
    if seed != "random" {
        args.extend(["--seed".into(), seed]);
    }
    let work = tempfile::tempdir()?;
    let output = tokio::task::spawn_blocking(move || {
        Command::new("schemathesis")
            .args(&args)
            .current_dir(work.path())
            .env("NO_COLOR", "1")
            .output()
    })
    .await?
    .context("schemathesis did not start: run ./scripts/test.sh, which installs it (pip)")?;
    let report = format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    ensure!(
        output.status.success(),
        "schemathesis found problems:\n{report}"
    );
    // It ran the operations (not, say, zero of them for a description it could not read).
    ensure!(
        report.contains(&format!("Tested: {operations}")),
        "schemathesis did not test all {operations} operations:\n{report}"
    );
    println!("{report}");
    Ok(())
}
