//! A real server on port 0 with two simulated robots, spoken to over real HTTP.

use anyhow::{Context, Result, ensure};
use server::ServerConfig;
use server::config::TokenLists;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

const OPERATOR: &str = "test-operator-token";
const VIEWER: &str = "test-viewer-token";

struct TestServer {
    base: String,
    http: reqwest::Client,
    shutdown: CancellationToken,
    running: tokio::task::JoinHandle<Result<(), server::ServerError>>,
}

async fn start() -> Result<TestServer> {
    let mut config = ServerConfig {
        bind: "127.0.0.1:0".parse()?,
        sim_robots: 2,
        tokens: TokenLists {
            operator: vec![OPERATOR.into()],
            viewer: vec![VIEWER.into()],
            ..TokenLists::default()
        },
        ..ServerConfig::default()
    };
    config.zenoh.multicast_scouting = Some(false);
    config.zenoh.listen = vec!["tcp/127.0.0.1:0".into()];
    let shutdown = CancellationToken::new();
    let running = server::start(config, shutdown.clone()).await?;
    ensure!(running.generated_token.is_none(), "tokens were configured");
    let base = format!("http://{}", running.local_addr);
    Ok(TestServer {
        base,
        http: reqwest::Client::new(),
        shutdown,
        running: tokio::spawn(running.wait()),
    })
}

impl TestServer {
    async fn get(&self, path: &str, token: Option<&str>) -> Result<(u16, serde_json::Value)> {
        let mut req = self.http.get(format!("{}{path}", self.base));
        if let Some(t) = token {
            req = req.bearer_auth(t);
        }
        let response = req.send().await.context("request")?;
        let status = response.status().as_u16();
        let body = response.json().await.context("JSON body")?;
        Ok((status, body))
    }

    /// Polls `path` until `done` holds for its body, or fails after a deadline.
    async fn get_until(
        &self,
        path: &str,
        what: &str,
        done: impl Fn(u16, &serde_json::Value) -> bool,
    ) -> Result<serde_json::Value> {
        let until = Instant::now() + Duration::from_secs(20);
        loop {
            let (status, body) = self.get(path, Some(VIEWER)).await?;
            if done(status, &body) {
                return Ok(body);
            }
            ensure!(
                Instant::now() < until,
                "timed out waiting for {what}; last {status} {body}"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    async fn stop(self) -> Result<()> {
        self.shutdown.cancel();
        tokio::time::timeout(Duration::from_secs(10), self.running)
            .await
            .context("server did not stop")???;
        Ok(())
    }
}

fn online_with_mode(robots: &serde_json::Value, id: &str) -> bool {
    robots.as_array().is_some_and(|list| {
        list.iter()
            .any(|r| r["id"] == id && r["online"] == true && r["mode"].is_string())
    })
}

#[tokio::test(flavor = "multi_thread")]
async fn fleet_state_auth_and_openapi_over_real_http() -> Result<()> {
    let server = start().await?;

    // Both simulated robots come online and report a mode; nobody holds a lease.
    let robots = server
        .get_until("/api/robots", "sim-1 and sim-2 online", |status, body| {
            status == 200 && online_with_mode(body, "sim-1") && online_with_mode(body, "sim-2")
        })
        .await?;
    for r in robots.as_array().context("array")? {
        ensure!(r["lease"].is_null(), "lease {r}");
    }

    // The newest state of a robot, with its two modules and one joint.
    let (status, state) = server.get("/api/robots/sim-1/state", Some(VIEWER)).await?;
    ensure!(status == 200, "state: {status} {state}");
    ensure!(state["robot"] == "sim-1");
    ensure!(
        state["modules"].as_array().map(Vec::len) == Some(2),
        "{state}"
    );
    ensure!(
        state["joints"].as_array().map(Vec::len) == Some(1),
        "{state}"
    );

    // An operator token reads too (roles include the ones below).
    let (status, _) = server.get("/api/robots", Some(OPERATOR)).await?;
    ensure!(status == 200);

    // Unknown robot: 404 with a JSON error.
    let (status, body) = server.get("/api/robots/sim-9/state", Some(VIEWER)).await?;
    ensure!(
        status == 404 && body["error"].is_string(),
        "{status} {body}"
    );

    // No token and a bad token: 401 with a JSON error.
    let (status, body) = server.get("/api/robots", None).await?;
    ensure!(
        status == 401 && body["error"].is_string(),
        "{status} {body}"
    );
    let (status, body) = server.get("/api/robots/sim-1/state", Some("wrong")).await?;
    ensure!(
        status == 401 && body["error"].is_string(),
        "{status} {body}"
    );

    // `?token=` works too (for WebSockets, which cannot set headers).
    let response = server
        .http
        .get(format!("{}/api/robots?token={VIEWER}", server.base))
        .send()
        .await?;
    ensure!(response.status().as_u16() == 200);

    // The OpenAPI description needs no token and lists both endpoints.
    let (status, openapi) = server.get("/openapi.json", None).await?;
    ensure!(status == 200);
    ensure!(
        openapi["openapi"]
            .as_str()
            .is_some_and(|v| v.starts_with("3.")),
        "{openapi}"
    );
    let paths = openapi["paths"].as_object().context("paths")?;
    ensure!(paths.contains_key("/api/robots"), "{paths:?}");
    ensure!(paths.contains_key("/api/robots/{id}/state"), "{paths:?}");

    server.stop().await
}
