//! A real server on port 0 with two simulated robots, spoken to over real HTTP.

mod common;

use anyhow::{Context, Result, ensure};
use common::{OPERATOR, VIEWER, start};

fn online_with_mode(robots: &serde_json::Value, id: &str) -> bool {
    robots.as_array().is_some_and(|list| {
        list.iter()
            .any(|r| r["id"] == id && r["online"] == true && r["mode"].is_string())
    })
}

#[tokio::test(flavor = "multi_thread")]
async fn fleet_state_auth_and_openapi_over_real_http() -> Result<()> {
    let server = start(2).await?;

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

    // `?token=` counts on WebSocket upgrades only (browsers cannot set headers on them); in
    // any other URL it would end up in logs and histories.
    let response = server
        .http
        .get(format!("{}/api/robots?token={VIEWER}", server.base))
        .send()
        .await?;
    ensure!(response.status().as_u16() == 401);

    // Swagger UI, for people exploring the API.
    let docs = server
        .http
        .get(format!("{}/docs/", server.base))
        .send()
        .await?;
    ensure!(docs.status().as_u16() == 200, "docs: {}", docs.status());
    ensure!(docs.text().await?.contains("swagger"), "Swagger UI page");

    // An unknown path is a JSON 404 too.
    let (status, body) = server.get("/api/robtos", Some(VIEWER)).await?;
    ensure!(
        status == 404
            && body["error"]
                .as_str()
                .is_some_and(|e| e.contains("/api/robtos")),
        "{status} {body}"
    );

    // What axum refuses by itself is a JSON error too: a path that is not UTF-8, a method the
    // route does not have.
    let (status, body) = server.get("/api/robots/%FF/state", Some(VIEWER)).await?;
    ensure!(
        status == 400 && body["error"].as_str().is_some_and(|e| e.contains("UTF-8")),
        "{status} {body}"
    );
    let (status, body) = server.get("/api/robots/sim-1/cmd", Some(VIEWER)).await?;
    ensure!(
        status == 405 && body["error"].is_string(),
        "{status} {body}"
    );

    // The OpenAPI description needs no token and lists every endpoint of the contract.
    let (status, openapi) = server.get("/openapi.json", None).await?;
    ensure!(status == 200);
    ensure!(
        openapi["openapi"]
            .as_str()
            .is_some_and(|v| v.starts_with("3.")),
        "{openapi}"
    );
    let paths = openapi["paths"].as_object().context("paths")?;
    for (path, method) in [
        ("/api/robots", "get"),
        ("/api/robots/{id}/state", "get"),
        ("/api/robots/{id}/cmd", "post"),
        ("/api/robots/{id}/estop", "post"),
        ("/api/robots/{id}/estop/release", "post"),
        ("/api/robots/{id}/gains", "put"),
        ("/api/robots/{id}/telemetry", "get"),
        ("/api/robots/{id}/teleop", "get"),
        ("/api/sessions", "get"),
        ("/api/sessions/{id}/mcap", "get"),
    ] {
        ensure!(
            paths.get(path).is_some_and(|p| p.get(method).is_some()),
            "{method} {path} missing from {:?}",
            paths.keys().collect::<Vec<_>>()
        );
    }

    server.stop().await
}
