//! A real server on port 0 with simulated robots, and real HTTP and WebSocket clients for it.

#![allow(dead_code)] // Each test binary uses its own part of this.

use anyhow::{Context, Result, bail, ensure};
use futures_util::{SinkExt, StreamExt};
use server::ServerConfig;
use server::config::TokenLists;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;
use tokio_util::sync::CancellationToken;

pub const ADMIN: &str = "test-admin-token";
pub const OPERATOR: &str = "test-operator-token";
pub const OPERATOR_2: &str = "test-operator-2-token";
pub const VIEWER: &str = "test-viewer-token";

/// How long any condition may take before a test gives up.
pub const PATIENCE: Duration = Duration::from_secs(20);

pub type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

pub struct TestServer {
    /// Session logs of a server from [`start`]; removed with it.
    pub data_dir: Option<tempfile::TempDir>,
    pub base: String,
    pub addr: std::net::SocketAddr,
    pub http: reqwest::Client,
    pub session: zenoh::Session,
    shutdown: CancellationToken,
    running: tokio::task::JoinHandle<Result<(), server::ServerError>>,
}

pub fn config(sim_robots: usize) -> Result<ServerConfig> {
    let mut config = ServerConfig {
        bind: "127.0.0.1:0".parse()?,
        sim_robots,
        tokens: TokenLists {
            admin: vec![ADMIN.into()],
            operator: vec![OPERATOR.into(), OPERATOR_2.into()],
            viewer: vec![VIEWER.into()],
        },
        ..ServerConfig::default()
    };
    config.zenoh.multicast_scouting = Some(false);
    Ok(config)
}

/// A server with `sim_robots` simulated robots, its session logs in a fresh temporary directory.
pub async fn start(sim_robots: usize) -> Result<TestServer> {
    let data_dir = tempfile::tempdir()?;
    let mut config = config(sim_robots)?;
    config.data_dir = data_dir.path().to_path_buf();
    start_inner(config, Some(data_dir)).await
}

/// A server of `config` as it is: its `data_dir` is the caller's, unless it is the default
/// (`./msmr-data`), which a test never shares with others: then a fresh temporary directory.
/// (Test processes run side by side; one server starting in a directory where another is
/// recording takes that one's open files for a crashed server's, and each keeps indexing the
/// files all the others left behind.)
pub async fn start_with(mut config: ServerConfig) -> Result<TestServer> {
    if config.data_dir == ServerConfig::default().data_dir {
        let data_dir = tempfile::tempdir()?;
        config.data_dir = data_dir.path().to_path_buf();
        return start_inner(config, Some(data_dir)).await;
    }
    start_inner(config, None).await
}

async fn start_inner(
    config: ServerConfig,
    data_dir: Option<tempfile::TempDir>,
) -> Result<TestServer> {
    let shutdown = CancellationToken::new();
    let running = server::start(config, shutdown.clone()).await?;
    Ok(TestServer {
        data_dir,
        base: format!("http://{}", running.local_addr),
        addr: running.local_addr,
        http: reqwest::Client::new(),
        session: running.session.clone(),
        shutdown,
        running: tokio::spawn(running.wait()),
    })
}

impl TestServer {
    pub async fn get(&self, path: &str, token: Option<&str>) -> Result<(u16, serde_json::Value)> {
        let mut req = self.http.get(format!("{}{path}", self.base));
        if let Some(t) = token {
            req = req.bearer_auth(t);
        }
        answer(req).await
    }

    /// A request with a raw body, to send malformed ones too.
    pub async fn send(
        &self,
        method: reqwest::Method,
        path: &str,
        token: Option<&str>,
        body: Option<String>,
    ) -> Result<(u16, serde_json::Value)> {
        let mut req = self.http.request(method, format!("{}{path}", self.base));
        if let Some(t) = token {
            req = req.bearer_auth(t);
        }
        if let Some(b) = body {
            req = req.header("content-type", "application/json").body(b);
        }
        answer(req).await
    }

    pub async fn post(
        &self,
        path: &str,
        token: &str,
        body: serde_json::Value,
    ) -> Result<(u16, serde_json::Value)> {
        self.send(
            reqwest::Method::POST,
            path,
            Some(token),
            Some(body.to_string()),
        )
        .await
    }

    /// Polls `path` until `done` holds for its body, or fails after [`PATIENCE`].
    pub async fn get_until(
        &self,
        path: &str,
        what: &str,
        done: impl Fn(u16, &serde_json::Value) -> bool,
    ) -> Result<serde_json::Value> {
        let until = Instant::now() + PATIENCE;
        loop {
            let (status, body) = self.get(path, Some(VIEWER)).await?;
            if done(status, &body) {
                return Ok(body);
            }
            ensure!(
                Instant::now() < until,
                "timed out waiting for {what}; last {status} {body}"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Waits until every robot in `ids` is online and has reported a state.
    pub async fn wait_online(&self, ids: &[&str]) -> Result<()> {
        self.get_until("/api/robots", "robots online", |status, body| {
            status == 200
                && ids.iter().all(|id| {
                    body.as_array().is_some_and(|list| {
                        list.iter()
                            .any(|r| r["id"] == *id && r["online"] == true && r["mode"].is_string())
                    })
                })
        })
        .await
        .map(|_| ())
    }

    pub fn ws_url(&self, path: &str, token: &str) -> String {
        format!("ws://{}{path}?token={token}", self.addr)
    }

    /// Opens a WebSocket; the HTTP status when the server refuses the upgrade.
    pub async fn ws(&self, path: &str, token: &str) -> Result<Socket, u16> {
        match tokio_tungstenite::connect_async(self.ws_url(path, token)).await {
            Ok((socket, _)) => Ok(socket),
            Err(tokio_tungstenite::tungstenite::Error::Http(response)) => {
                Err(response.status().as_u16())
            }
            Err(_) => Err(0),
        }
    }

    /// Opens the robot's teleop socket, or fails with the status of the refusal.
    pub async fn teleop(&self, robot: &str, token: &str) -> Result<Socket> {
        self.ws(&format!("/api/robots/{robot}/teleop"), token)
            .await
            .map_err(|status| anyhow::anyhow!("teleop socket refused: {status}"))
    }

    /// Stops the server and hands over its session logs' directory, which then outlives it.
    pub async fn stop_keeping_data(mut self) -> Result<Option<tempfile::TempDir>> {
        let data = self.data_dir.take();
        self.stop().await?;
        Ok(data)
    }

    /// Stops the server (its session files are finished) and reads every event of every
    /// session file it wrote.
    pub async fn stop_and_read_events(self) -> Result<Vec<serde_json::Value>> {
        let data = self
            .stop_keeping_data()
            .await?
            .context("a server of `start`")?;
        let mut all = Vec::new();
        for file in std::fs::read_dir(data.path())? {
            let (_, events) = topics(&std::fs::read(file?.path())?)?;
            all.extend(events);
        }
        Ok(all)
    }

    pub async fn stop(self) -> Result<()> {
        self.shutdown.cancel();
        tokio::time::timeout(Duration::from_secs(10), self.running)
            .await
            .context("server did not stop")???;
        Ok(())
    }
}

async fn answer(req: reqwest::RequestBuilder) -> Result<(u16, serde_json::Value)> {
    let response = req.send().await.context("request")?;
    let status = response.status().as_u16();
    let text = response.text().await.context("body")?;
    let body =
        serde_json::from_str(&text).with_context(|| format!("{status}: not JSON: {text}"))?;
    Ok((status, body))
}

/// Sends one JSON text frame.
pub async fn send_json(socket: &mut Socket, value: &serde_json::Value) -> Result<()> {
    socket
        .send(Message::text(value.to_string()))
        .await
        .context("send")
}

/// The next JSON text frame for which `pick` holds, skipping others, within [`PATIENCE`].
pub async fn next_json(
    socket: &mut Socket,
    what: &str,
    pick: impl Fn(&serde_json::Value) -> bool,
) -> Result<serde_json::Value> {
    let until = tokio::time::Instant::now() + PATIENCE;
    loop {
        let frame = tokio::time::timeout_at(until, socket.next())
            .await
            .with_context(|| format!("timed out waiting for {what}"))?;
        match frame {
            Some(Ok(Message::Text(text))) => {
                let value: serde_json::Value =
                    serde_json::from_str(&text).with_context(|| format!("not JSON: {text}"))?;
                if pick(&value) {
                    return Ok(value);
                }
            }
            Some(Ok(_)) => {}
            Some(Err(e)) => bail!("socket failed while waiting for {what}: {e}"),
            None => bail!("socket closed while waiting for {what}"),
        }
    }
}

/// Messages per topic, and every event, reading the file from the start. The file may
/// lack its summary (still recording) but must end at a record boundary: a cut-off record is
/// an error.
pub fn topics(bytes: &[u8]) -> Result<(BTreeMap<String, u64>, Vec<serde_json::Value>)> {
    use mcap::records::Record;
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut reader =
        LinearReader::new_with_options(LinearReaderOptions::default().with_skip_end_magic(true));
    let mut rest = bytes;
    let mut channels = BTreeMap::new();
    let mut counts = BTreeMap::new();
    let mut kinds = Vec::new();
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(n) => {
                let n = n.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            LinearReadEvent::Record { data, opcode } => match mcap::parse_record(opcode, data)? {
                Record::Channel(channel) => {
                    channels.insert(channel.id, channel.topic);
                }
                Record::Message { header, data } => {
                    let topic = channels
                        .get(&header.channel_id)
                        .context("message before its channel")?
                        .clone();
                    if topic.ends_with("/event") {
                        kinds.push(serde_json::from_slice(&data)?);
                    }
                    *counts.entry(topic).or_insert(0) += 1;
                }
                _ => {}
            },
        }
    }
    Ok((counts, kinds))
}
