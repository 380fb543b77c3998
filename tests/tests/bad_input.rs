//! Bad input against a real `msmr-server` process over real HTTP and a real teleop WebSocket:
//! every endpoint that takes a body gets damaged bodies (arbitrary bytes, arbitrary JSON, the
//! contract's examples with a value replaced or bytes edited) and paths with arbitrary robot
//! ids; the teleop socket gets damaged frames. The server must answer each with a status
//! below 500 and a JSON body (`{"error": "..."}` for a refusal), agree with `proto` on what is
//! valid (accept nothing `proto` refuses, refuse more only for unknown or repeated fields), stay
//! up, and still drive the robot afterwards.
//!
//! Cases per endpoint: `MSMR_FUZZ_CASES` (default 64; the test command's short run).

use anyhow::{Context, Result, bail, ensure};
use futures_util::{SinkExt, StreamExt};
use msmr_tests::fuzz::{damaged, golden};
use msmr_tests::{ChildGuard, binary, free_port};
use proptest::strategy::{Strategy, ValueTree};
use proptest::test_runner::TestRunner;
use proto::{CmdRequest, Gains, MarkRequest, Message, MissionStart, PreviewRequest};
use serde_json::{Value, json};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message as Frame;

const OPERATOR: &str = "fuzz-operator-token";
const ADMIN: &str = "fuzz-admin-token";
const ROBOT: &str = "sim-1";
const PATIENCE: Duration = Duration::from_secs(30);

fn cases() -> usize {
    std::env::var("MSMR_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(64)
}

/// What `proto` says of a body, to compare the server's answer with.
type Verdict = fn(&[u8]) -> bool;

/// An endpoint that takes a body: its path under the robot, a valid body, and the decoder.
struct Endpoint {
    method: reqwest::Method,
    path: &'static str,
    valid: Value,
    proto_accepts: Verdict,
}

fn endpoints() -> Result<Vec<Endpoint>> {
    Ok(vec![
        Endpoint {
            method: reqwest::Method::POST,
            path: "cmd",
            valid: serde_json::from_str(golden("drive-command"))?,
            proto_accepts: |b| CmdRequest::from_json(b).is_ok(),
        },
        Endpoint {
            method: reqwest::Method::PUT,
            path: "gains",
            valid: serde_json::from_str(golden("gains"))?,
            proto_accepts: |b| Gains::from_json(b).is_ok(),
        },
        Endpoint {
            method: reqwest::Method::POST,
            path: "preview",
            valid: json!({"v": 0.1, "omega": 0.2, "horizon_s": 2.0}),
            proto_accepts: |b| PreviewRequest::from_json(b).is_ok(),
        },
        Endpoint {
            method: reqwest::Method::POST,
            path: "mark",
            valid: json!({"note": "weld seam 14"}),
            // The contract: a mark's body may be left out altogether, a bare mark.
            proto_accepts: |b| b.is_empty() || MarkRequest::from_json(b).is_ok(),
        },
        Endpoint {
            method: reqwest::Method::POST,
            path: "mission",
            valid: json!({"name": "hull port side"}),
            proto_accepts: |b| MissionStart::from_json(b).is_ok(),
        },
    ])
}

/// Shows a body in a failure message.
fn shown(body: &[u8]) -> String {
    String::from_utf8_lossy(&body[..body.len().min(300)]).into_owned()
}

/// The answer's status and JSON body; fails unless the status is below 500 and a refusal
/// carries a non-empty `error` string.
async fn checked(response: reqwest::Response, what: &str) -> Result<(u16, Value)> {
    let status = response.status().as_u16();
    let text = response.text().await.context("body")?;
    ensure!(status < 500, "{what}: {status} {text}");
    let body: Value = serde_json::from_str(&text)
        .with_context(|| format!("{what}: {status}, not JSON: {text}"))?;
    if status >= 400 {
        ensure!(
            body["error"].as_str().is_some_and(|e| !e.is_empty()),
            "{what}: {status} without an error message: {text}"
        );
    }
    Ok((status, body))
}

struct Server {
    child: ChildGuard,
    base: String,
    port: u16,
    http: reqwest::Client,
}

impl Server {
    async fn start(data: &std::path::Path) -> Result<Self> {
        let port = free_port()?;
        let child = ChildGuard(
            Command::new(binary("msmr-server")?)
                .args(["--bind", &format!("127.0.0.1:{port}"), "--sim-robots", "1"])
                .arg("--data-dir")
                .arg(data)
                .env("MSMR_OPERATOR_TOKEN", OPERATOR)
                .env("MSMR_ADMIN_TOKEN", ADMIN)
                .env("MSMR_VIEWER_TOKEN", "fuzz-viewer-token")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .spawn()?,
        );
        let server = Self {
            child,
            base: format!("http://127.0.0.1:{port}"),
            port,
            http: reqwest::Client::new(),
        };
        server
            .wait_until("sim-1 online", |s| async move {
                let list: Value = s
                    .http
                    .get(format!("{}/api/robots", s.base))
                    .bearer_auth(OPERATOR)
                    .send()
                    .await?
                    .json()
                    .await?;
                Ok(list
                    .as_array()
                    .is_some_and(|l| l.iter().any(|r| r["id"] == ROBOT && r["online"] == true)))
            })
            .await?;
        Ok(server)
    }

    /// Polls `done` until it holds, or fails after [`PATIENCE`].
    async fn wait_until<'a, F, Fut>(&'a self, what: &str, done: F) -> Result<()>
    where
        F: Fn(&'a Self) -> Fut,
        Fut: std::future::Future<Output = Result<bool>>,
    {
        let until = Instant::now() + PATIENCE;
        loop {
            if done(self).await.unwrap_or(false) {
                return Ok(());
            }
            ensure!(Instant::now() < until, "timed out waiting for {what}");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    async fn post(&self, path: &str, body: Vec<u8>) -> Result<reqwest::Response> {
        self.send(reqwest::Method::POST, path, body).await
    }

    async fn send(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Vec<u8>,
    ) -> Result<reqwest::Response> {
        Ok(self
            .http
            .request(method, format!("{}{path}", self.base))
            .bearer_auth(OPERATOR)
            .header("content-type", "application/json")
            .body(body)
            .send()
            .await?)
    }

    fn alive(&mut self) -> Result<()> {
        if let Some(status) = self.child.0.try_wait()? {
            bail!("the server exited: {status}");
        }
        Ok(())
    }
}

/// The next teleop frame of `kind`; every frame before it must be JSON, and an error frame must
/// say what was wrong.
async fn next_of_type(socket: &mut Socket, kind: &str) -> Result<Value> {
    loop {
        match socket.next().await {
            Some(Ok(Frame::Text(text))) => {
                let v: Value = serde_json::from_str(&text)
                    .with_context(|| format!("a teleop frame is not JSON: {text}"))?;
                if v["type"] == kind {
                    return Ok(v);
                }
                ensure!(
                    v["type"] != "error" || v["error"].as_str().is_some_and(|e| !e.is_empty()),
                    "an error frame without a message: {text}"
                );
            }
            Some(Ok(_)) => {}
            other => bail!("the teleop socket ended under bad frames: {other:?}"),
        }
    }
}

type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// `count` draws from `strategy` (no shrinking: a failure shows its input).
fn draws<S: Strategy>(strategy: S, count: usize) -> Result<Vec<S::Value>> {
    let mut runner = TestRunner::default();
    (0..count)
        .map(|_| {
            strategy
                .new_tree(&mut runner)
                .map(|tree| tree.current())
                .map_err(|e| anyhow::anyhow!("{e}"))
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread")]
async fn damaged_bodies_ids_and_frames_get_clear_refusals_and_change_nothing() -> Result<()> {
    let data = tempfile::tempdir()?;
    let mut server = Server::start(data.path()).await?;
    let n = cases();

    for endpoint in endpoints()? {
        let path = format!("/api/robots/{ROBOT}/{}", endpoint.path);
        // The valid body is accepted: the damage below starts from something that works.
        let valid = endpoint.valid.to_string().into_bytes();
        let (status, _) = checked(
            server.send(endpoint.method.clone(), &path, valid).await?,
            &path,
        )
        .await?;
        ensure!(status < 300, "{path}: the valid body got {status}");
        // No body at all, every time (the draws make one only now and then).
        let bodies = std::iter::once(Vec::new()).chain(draws(damaged(endpoint.valid.clone()), n)?);
        for body in bodies {
            let what = format!("{} {path} {}", endpoint.method, shown(&body));
            let proto_ok = (endpoint.proto_accepts)(&body);
            let answer = server.send(endpoint.method.clone(), &path, body).await?;
            let (status, body) = checked(answer, &what).await?;
            // The server and the contract agree on what is malformed; HTTP bodies are
            // stricter only where the server says so (a field the message does not have, or
            // one given twice: typos people make, which the Zenoh side ignores).
            if matches!(status, 400 | 413 | 415 | 422) && proto_ok {
                let error = body["error"].as_str().unwrap_or_default();
                ensure!(
                    error.contains("unknown field") || error.contains("more than once"),
                    "{what}: refused with {status} ({error}), but proto accepts it"
                );
            }
            if status < 300 {
                ensure!(
                    proto_ok,
                    "{what}: accepted with {status}, but proto refuses it"
                );
            }
        }
        server.alive()?;
    }

    // Robot ids that are unknown, malformed, long, or full of escapes.
    let ids = draws(proptest::string::string_regex(".{0,80}")?, n)?;
    for id in ids {
        let escaped: String = id.bytes().map(|b| format!("%{b:02X}")).collect();
        let path = format!("/api/robots/{escaped}/cmd");
        let body = golden("drive-command").as_bytes().to_vec();
        let (status, _) = checked(server.post(&path, body).await?, &path).await?;
        ensure!(
            id == ROBOT || status >= 400,
            "{path}: a command to robot {id:?} got {status}"
        );
    }
    server.alive()?;

    // The teleop socket: damaged frames, as text when they are text, else binary.
    let url = format!(
        "ws://127.0.0.1:{}/api/robots/{ROBOT}/teleop?token={OPERATOR}",
        server.port
    );
    let (mut socket, _) = tokio_tungstenite::connect_async(url.as_str()).await?;
    // The socket says whether it is armed on connecting; the next arm frame answers ours.
    next_of_type(&mut socket, "arm").await?;
    let valid: Value = serde_json::from_str(golden("drive-command"))?;
    for frame in draws(damaged(valid), 4 * n)? {
        let frame = match String::from_utf8(frame) {
            Ok(text) => Frame::text(text),
            Err(e) => Frame::binary(e.into_bytes()),
        };
        socket
            .send(frame)
            .await
            .context("the socket closed under bad frames")?;
    }
    // It still answers. Frames over the socket's rate are dropped, so ask until it does.
    let until = Instant::now() + PATIENCE;
    loop {
        ensure!(
            Instant::now() < until,
            "the socket never answered an arm frame again"
        );
        socket.send(Frame::text(r#"{"type": "arm"}"#)).await?;
        let wait =
            tokio::time::timeout(Duration::from_millis(200), next_of_type(&mut socket, "arm"));
        if let Ok(answer) = wait.await {
            answer?;
            break;
        }
    }
    drop(socket);
    server.alive()?;

    // After all of it, a fresh command still reaches the robot.
    let mut cmd: Value = serde_json::from_str(golden("drive-command"))?;
    cmd["seq"] = json!(987_654_321u64);
    let path = format!("/api/robots/{ROBOT}/cmd");
    // The closed socket gives its lease up as the server notices the close: until then the
    // command may find it held (409).
    let until = Instant::now() + PATIENCE;
    loop {
        let answer = server.post(&path, cmd.to_string().into_bytes()).await?;
        let (status, body) = checked(answer, &path).await?;
        if status < 300 {
            break;
        }
        ensure!(
            status == 409 && Instant::now() < until,
            "the last command got {status}: {body}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    server
        .wait_until("the last command applied", |s| async move {
            let state: Value = s
                .http
                .get(format!("{}/api/robots/{ROBOT}/state", s.base))
                .bearer_auth(OPERATOR)
                .send()
                .await?
                .json()
                .await?;
            Ok(state["last_cmd"]["seq"] == json!(987_654_321u64))
        })
        .await?;
    server.alive()?;
    Ok(())
}
