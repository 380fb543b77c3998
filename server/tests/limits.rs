//! How the server holds up against clients that are slow, greedy or malformed, over real TCP:
//! header timeouts, connection caps with the e-stop reserve, WebSocket caps, request heads and
//! bodies over the limits, foreign hosts and origins, undeclared bodies. Every refusal is a
//! JSON error.

mod common;

use anyhow::{Context, Result, ensure};
use common::{ADMIN, OPERATOR, PATIENCE, VIEWER, config, start_with};
use futures_util::{SinkExt, StreamExt};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;

/// Reads what the server sends until it closes the connection (or `PATIENCE` runs out).
async fn read_to_close(stream: &mut TcpStream) -> Result<String> {
    let mut all = Vec::new();
    tokio::time::timeout(PATIENCE, stream.read_to_end(&mut all))
        .await
        .context("the server never closed the connection")??;
    Ok(String::from_utf8_lossy(&all).into_owned())
}

/// One raw request on a fresh connection; the whole answer.
async fn raw(addr: std::net::SocketAddr, request: &str) -> Result<String> {
    let mut stream = TcpStream::connect(addr).await?;
    stream.write_all(request.as_bytes()).await?;
    read_to_close(&mut stream).await
}

/// Sends a request until it is answered 200 on a reserve connection. The slot of an earlier
/// request's connection may take a moment to be freed after its answer: a refusal for the
/// connection limit is retried; any other answer fails.
async fn served(what: &str, request: impl Fn() -> reqwest::RequestBuilder) -> Result<()> {
    let until = Instant::now() + PATIENCE;
    loop {
        let answer = request().send().await?;
        let status = answer.status().as_u16();
        let body: serde_json::Value = answer.json().await?;
        if status == 200 {
            return Ok(());
        }
        let at_limit = body["error"]
            .as_str()
            .is_some_and(|e| e.contains("connection limit"));
        ensure!(
            at_limit && Instant::now() < until,
            "{what}: {status} {body}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// A client that opens a new connection for every request.
fn fresh_client() -> Result<reqwest::Client> {
    Ok(reqwest::Client::builder()
        .pool_max_idle_per_host(0)
        .build()?)
}

#[tokio::test(flavor = "multi_thread")]
async fn slow_headers_are_cut_off_and_idle_connections_closed() -> Result<()> {
    let mut config = config(0)?;
    config.http.header_timeout_ms = 300;
    let server = start_with(config).await?;
    // Slowloris: a request head that never ends.
    let mut slow = TcpStream::connect(server.addr).await?;
    slow.write_all(b"GET /api/robots HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")
        .await?;
    let opened = Instant::now();
    read_to_close(&mut slow).await?;
    ensure!(
        opened.elapsed() < Duration::from_secs(5),
        "a slow head was held {:?}",
        opened.elapsed()
    );
    // A kept-alive connection that says nothing more is closed as well.
    let mut idle = TcpStream::connect(server.addr).await?;
    idle.write_all(
        format!(
            "GET /api/robots HTTP/1.1\r\nHost: {}\r\nAuthorization: Bearer {VIEWER}\r\n\r\n",
            server.addr
        )
        .as_bytes(),
    )
    .await?;
    let answer = read_to_close(&mut idle).await?;
    ensure!(answer.starts_with("HTTP/1.1 200"), "{answer}");
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn over_the_connection_caps_only_the_estop_reserve_is_served() -> Result<()> {
    let mut config = config(1)?;
    config.http.max_connections = 6;
    config.http.max_connections_per_ip = 6;
    config.http.reserve_connections = 2;
    config.http.header_timeout_ms = 60_000;
    let server = start_with(config).await?;
    // Only fresh connections here: a pooled one of the test's own would take a slot.
    let client = fresh_client()?;
    let url = |path: &str| format!("{}{path}", server.base);
    let until = Instant::now() + PATIENCE;
    while client
        .get(url("/api/robots/sim-1/state"))
        .bearer_auth(VIEWER)
        .send()
        .await?
        .status()
        != 200
    {
        ensure!(Instant::now() < until, "sim-1 never reported");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let hog: Vec<TcpStream> = {
        let mut hog = Vec::new();
        for _ in 0..6 {
            hog.push(TcpStream::connect(server.addr).await?);
        }
        hog
    };
    // A connection on the reserve: the e-stop is served, the rest is a JSON 503.
    let until = Instant::now() + PATIENCE;
    loop {
        let answer = client
            .get(url("/api/robots"))
            .bearer_auth(VIEWER)
            .send()
            .await?;
        if answer.status().as_u16() == 503 {
            let body: serde_json::Value = answer.json().await?;
            ensure!(
                body["error"].as_str().is_some_and(|e| e.contains("e-stop")),
                "{body}"
            );
            break;
        }
        // The hog's connections may not all be accepted yet.
        ensure!(Instant::now() < until, "the cap never applied");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    served("the e-stop at the cap", || {
        client
            .post(url("/api/robots/sim-1/estop"))
            .bearer_auth(OPERATOR)
    })
    .await?;
    served("the health check at the cap", || {
        client.get(url("/api/health"))
    })
    .await?;
    // The reserve taken too: refused at once, with a JSON reason. (Connections of the requests
    // above may still hold reserve slots for a moment; whenever a probe is served, one more
    // idle connection takes the slot it found.)
    let mut reserve: Vec<TcpStream> = vec![
        TcpStream::connect(server.addr).await?,
        TcpStream::connect(server.addr).await?,
    ];
    let until = Instant::now() + PATIENCE;
    loop {
        let answer = raw(
            server.addr,
            "GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n",
        )
        .await?;
        if answer.starts_with("HTTP/1.1 503") && answer.contains("connection limit") {
            break;
        }
        ensure!(Instant::now() < until, "the reserve never filled: {answer}");
        reserve.push(TcpStream::connect(server.addr).await?);
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // Once the hog lets go, everything is served again (as soon as the server has seen the
    // connections close).
    drop((hog, reserve));
    let until = Instant::now() + PATIENCE;
    loop {
        let answer = client
            .get(url("/api/robots"))
            .bearer_auth(VIEWER)
            .send()
            .await;
        if answer.is_ok_and(|a| a.status().as_u16() == 200) {
            break;
        }
        ensure!(Instant::now() < until, "never served again");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let (status, _) = server
        .post(
            "/api/robots/sim-1/estop/release",
            OPERATOR,
            serde_json::json!({}),
        )
        .await?;
    ensure!(status == 200);
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn websockets_are_capped() -> Result<()> {
    let mut config = config(1)?;
    config.http.max_websockets = 2;
    let server = start_with(config).await?;
    server.wait_online(&["sim-1"]).await?;
    let path = "/api/robots/sim-1/telemetry";
    let _a = server
        .ws(path, VIEWER)
        .await
        .map_err(|s| anyhow::anyhow!("{s}"))?;
    let _b = server
        .ws(path, VIEWER)
        .await
        .map_err(|s| anyhow::anyhow!("{s}"))?;
    // Counted from the handshake on: the third is refused at once.
    match server.ws(path, VIEWER).await {
        Err(503) => {}
        Ok(_) => anyhow::bail!("a third socket opened with a cap of 2"),
        Err(other) => anyhow::bail!("refused with {other}"),
    }
    drop(_a);
    // A socket closed gives its place back (once the server sees the close).
    let until = Instant::now() + PATIENCE;
    while let Err(status) = server.ws(path, VIEWER).await {
        ensure!(status == 503, "refused with {status}");
        ensure!(Instant::now() < until, "a closed socket kept its place");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn websocket_handshakes_at_once_cannot_overshoot_the_cap() -> Result<()> {
    let mut config = config(1)?;
    // 6 for viewers, 2 kept for teleop.
    config.http.max_websockets = 8;
    let server = start_with(config).await?;
    server.wait_online(&["sim-1"]).await?;
    // 24 connections made first, then their handshakes sent together.
    let mut streams = Vec::new();
    for _ in 0..24 {
        streams.push(TcpStream::connect(server.addr).await?);
    }
    let handshake = format!(
        "GET /api/robots/sim-1/telemetry HTTP/1.1\r\nHost: {}\r\nAuthorization: Bearer \
         {VIEWER}\r\nConnection: Upgrade\r\nUpgrade: websocket\r\nSec-WebSocket-Version: \
         13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
        server.addr
    );
    futures_util::future::try_join_all(
        streams
            .iter_mut()
            .map(|s| s.write_all(handshake.as_bytes())),
    )
    .await?;
    let mut statuses = Vec::new();
    for stream in &mut streams {
        let mut head = [0u8; 12];
        tokio::time::timeout(PATIENCE, stream.read_exact(&mut head))
            .await
            .context("no answer to a handshake")??;
        statuses.push(String::from_utf8_lossy(&head[9..12]).into_owned());
    }
    let opened = statuses.iter().filter(|s| *s == "101").count();
    ensure!(
        opened == 6 && statuses.iter().all(|s| s == "101" || s == "503"),
        "24 viewer handshakes at once, with room for 6: {statuses:?}"
    );
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn viewers_cannot_take_the_sockets_kept_for_teleop() -> Result<()> {
    let mut config = config(1)?;
    // A quarter, 2 of 8, kept for teleop.
    config.http.max_websockets = 8;
    let server = start_with(config).await?;
    server.wait_online(&["sim-1"]).await?;
    let path = "/api/robots/sim-1/telemetry";
    let mut viewers = Vec::new();
    loop {
        match server.ws(path, VIEWER).await {
            Ok(socket) => viewers.push(socket),
            Err(503) => break,
            Err(other) => anyhow::bail!("refused with {other}"),
        }
        ensure!(viewers.len() <= 8, "{} viewers open", viewers.len());
    }
    ensure!(
        viewers.len() == 6,
        "{} viewers, not 8 less the 2 kept",
        viewers.len()
    );
    let teleop = server.teleop("sim-1", OPERATOR).await;
    ensure!(
        teleop.is_ok(),
        "teleop refused with the viewers at their cap"
    );
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn an_oversized_websocket_frame_gets_close_code_1009() -> Result<()> {
    let server = common::start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let mut socket = server
        .ws("/api/robots/sim-1/telemetry", VIEWER)
        .await
        .map_err(|s| anyhow::anyhow!("{s}"))?;
    socket.send(Message::text("x".repeat(10_000))).await?;
    let until = tokio::time::Instant::now() + PATIENCE;
    loop {
        let frame = tokio::time::timeout_at(until, socket.next())
            .await
            .context("no close frame")?;
        match frame {
            Some(Ok(Message::Close(Some(close)))) => {
                ensure!(u16::from(close.code) == 1009, "{close:?}");
                break;
            }
            Some(Ok(Message::Close(None))) => anyhow::bail!("closed without a code"),
            Some(Ok(_)) => {}
            Some(Err(e)) => anyhow::bail!("the socket broke without a close frame: {e}"),
            None => anyhow::bail!("the socket ended without a close frame"),
        }
    }
    server.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn malformed_and_foreign_requests_get_json_errors() -> Result<()> {
    let server = common::start(1).await?;
    server.wait_online(&["sim-1"]).await?;
    let host = server.addr.to_string();
    let json_status = |answer: &str, status: &str| {
        answer.starts_with(&format!("HTTP/1.1 {status}"))
            && answer.contains("application/json")
            && answer.contains("\"error\"")
    };
    // Headers over 16 KiB: 431; a target over 8 KiB: 414.
    let big = "a".repeat(20_000);
    let answer = raw(
        server.addr,
        &format!(
            "GET /api/robots HTTP/1.1\r\nHost: {host}\r\nX-Big: {big}\r\nConnection: close\r\n\r\n"
        ),
    )
    .await?;
    ensure!(json_status(&answer, "431"), "{answer}");
    let answer = raw(
        server.addr,
        &format!("GET /api/robots?{big} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"),
    )
    .await?;
    ensure!(json_status(&answer, "414"), "{answer}");
    // A huge declared body with `Expect: 100-continue`: 413 at once, never `100 Continue`.
    let answer = raw(
        server.addr,
        &format!(
            "POST /api/robots/sim-1/cmd HTTP/1.1\r\nHost: {host}\r\nAuthorization: Bearer {OPERATOR}\r\n\
             Content-Type: application/json\r\nContent-Length: 10000000\r\nExpect: 100-continue\r\n\
             Connection: close\r\n\r\n"
        ),
    )
    .await?;
    ensure!(json_status(&answer, "413"), "{answer}");
    ensure!(!answer.contains("100 Continue"), "{answer}");
    // A host name that is not the server's (DNS rebinding): 421.
    let answer = raw(
        server.addr,
        &format!(
            "GET /api/robots HTTP/1.1\r\nHost: evil.example:{}\r\nAuthorization: Bearer {VIEWER}\r\nConnection: close\r\n\r\n",
            server.addr.port()
        ),
    )
    .await?;
    ensure!(json_status(&answer, "421"), "{answer}");
    // A command from another site's page: 403; a body not declared as JSON: 415.
    let body = r#"{"v": 0.05, "omega": 0.0}"#;
    let answer = raw(
        server.addr,
        &format!(
            "POST /api/robots/sim-1/cmd HTTP/1.1\r\nHost: {host}\r\nAuthorization: Bearer {OPERATOR}\r\n\
             Origin: http://evil.example\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\
             Connection: close\r\n\r\n{body}",
            body.len()
        ),
    )
    .await?;
    ensure!(json_status(&answer, "403"), "{answer}");
    let answer = raw(
        server.addr,
        &format!(
            "POST /api/robots/sim-1/cmd HTTP/1.1\r\nHost: {host}\r\nAuthorization: Bearer {OPERATOR}\r\n\
             Content-Type: application/x-www-form-urlencoded\r\nContent-Length: {}\r\n\
             Connection: close\r\n\r\n{body}",
            body.len()
        ),
    )
    .await?;
    ensure!(json_status(&answer, "415"), "{answer}");
    // A repeated field: 422. A 10 kB robot id is not echoed whole.
    let (status, answer) = server
        .send(
            reqwest::Method::POST,
            "/api/robots/sim-1/cmd",
            Some(ADMIN),
            Some(r#"{"v": 0.05, "omega": 0.0, "v": 1.0}"#.into()),
        )
        .await?;
    ensure!(status == 422, "{status} {answer}");
    let long = "r".repeat(7_000);
    let (status, answer) = server
        .get(&format!("/api/robots/{long}/state"), Some(VIEWER))
        .await?;
    ensure!(
        status == 404 && answer.to_string().len() < 400,
        "{status} {answer}"
    );
    server.stop().await
}
