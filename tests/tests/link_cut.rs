//! The Zenoh link between a real `msmr-server` and a real `robot-agent` cut and restored, three
//! times, with nothing restarted: the server connects to the agent through a TCP relay in this
//! test, which drops every connection and stops listening (the cut), then listens again (the
//! link back). While cut, the robot stops by its own watchdog (this test watches it directly on
//! the agent's endpoint); once the link is back, server and agent find each other by themselves
//! and teleop drives the robot again. The time from the link's return to the first command
//! applied is printed (goal: under 2 s).

use anyhow::{Context, Result, bail, ensure};
use futures_util::SinkExt;
use msmr_tests::{ChildGuard, binary, free_port, spawn_sim_agent, zenoh_client_config};
use proto::{Message, Mode, RobotState};
use serde_json::json;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::net::{TcpListener, TcpStream};
use tokio::task::{JoinHandle, JoinSet};
use tokio_tungstenite::tungstenite::Message as Frame;

const ROBOT: &str = "cut-1";
const OPERATOR: &str = "cut-operator-token";
const PATIENCE: Duration = Duration::from_secs(30);
const CUTS: usize = 3;

/// A TCP relay from `listen` to `to` on loopback; dropping (aborting) it cuts every connection
/// it carries and frees the port.
async fn relay(listen: u16, to: u16) -> Result<JoinHandle<()>> {
    let listener = TcpListener::bind(("127.0.0.1", listen)).await?;
    Ok(tokio::spawn(async move {
        let mut links = JoinSet::new();
        while let Ok((mut inbound, _)) = listener.accept().await {
            links.spawn(async move {
                if let Ok(mut outbound) = TcpStream::connect(("127.0.0.1", to)).await {
                    let _ = tokio::io::copy_bidirectional(&mut inbound, &mut outbound).await;
                }
            });
        }
    }))
}

/// The newest state the agent published, heard directly on its endpoint.
type Newest = Arc<Mutex<Option<RobotState>>>;

fn newest(heard: &Newest) -> Result<Option<RobotState>> {
    Ok(heard
        .lock()
        .map_err(|_| anyhow::anyhow!("poisoned"))?
        .clone())
}

type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// Opens a teleop socket and drives at 0.1 m/s until the agent has applied one of its
/// commands; returns how long that took, the socket (still open) and the last `seq` sent.
async fn drive_until_applied(
    port: u16,
    heard: &Newest,
    first_seq: u64,
) -> Result<(Duration, Socket, u64)> {
    let started = Instant::now();
    let url = format!("ws://127.0.0.1:{port}/api/robots/{ROBOT}/teleop?token={OPERATOR}");
    let mut seq = first_seq;
    loop {
        ensure!(
            started.elapsed() < PATIENCE,
            "teleop never drove the robot again"
        );
        // The socket is refused (404/503) until the server knows the robot is back.
        let Ok((mut socket, _)) = tokio_tungstenite::connect_async(url.as_str()).await else {
            tokio::time::sleep(Duration::from_millis(20)).await;
            continue;
        };
        while started.elapsed() < PATIENCE {
            seq += 1;
            let frame = json!({"v": 0.1, "omega": 0.0, "seq": seq}).to_string();
            if socket.send(Frame::text(frame)).await.is_err() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
            let applied = newest(heard)?.is_some_and(|s| {
                s.mode == Mode::Teleop
                    && s.last_cmd
                        .and_then(|c| c.seq)
                        .is_some_and(|applied| applied > first_seq)
            });
            if applied {
                return Ok((started.elapsed(), socket, seq));
            }
        }
    }
}

/// Keeps `socket` sending frames every 20 ms from `seq` on, through a cut; the task answers
/// how many it sent (it stops at the first that fails, or when aborted).
fn keep_driving(mut socket: Socket, mut seq: u64) -> (JoinHandle<()>, Arc<AtomicU64>) {
    let sent = Arc::new(AtomicU64::new(0));
    let count = sent.clone();
    let task = tokio::spawn(async move {
        loop {
            seq += 1;
            let frame = json!({"v": 0.1, "omega": 0.0, "seq": seq}).to_string();
            if socket.send(Frame::text(frame)).await.is_err() {
                return;
            }
            count.fetch_add(1, Ordering::Relaxed);
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    });
    (task, sent)
}

/// Waits until the server lists the robot with `online` as given.
async fn until_listed(http: &reqwest::Client, port: u16, online: bool) -> Result<()> {
    let started = Instant::now();
    loop {
        let robots: serde_json::Value = http
            .get(format!("http://127.0.0.1:{port}/api/robots"))
            .bearer_auth(OPERATOR)
            .send()
            .await?
            .json()
            .await?;
        let listed = robots
            .as_array()
            .and_then(|l| l.iter().find(|r| r["id"] == ROBOT))
            .is_some_and(|r| r["online"] == online);
        if listed {
            return Ok(());
        }
        ensure!(
            started.elapsed() < PATIENCE,
            "the server never listed {ROBOT} online={online}: {robots}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_cut_link_stops_the_robot_and_both_sides_reconnect_by_themselves() -> Result<()> {
    let (agent_port, relay_port, http_port) = (free_port()?, free_port()?, free_port()?);
    let _agent = spawn_sim_agent(ROBOT, &["--listen", &format!("tcp/127.0.0.1:{agent_port}")])?;
    let mut link = relay(relay_port, agent_port).await?;
    let data = tempfile::tempdir()?;
    let mut server = ChildGuard(
        Command::new(binary("msmr-server")?)
            .args([
                "--bind",
                &format!("127.0.0.1:{http_port}"),
                "--sim-robots",
                "0",
            ])
            .args([
                "--no-multicast",
                "--connect",
                &format!("tcp/127.0.0.1:{relay_port}"),
            ])
            .arg("--data-dir")
            .arg(data.path())
            .env("MSMR_OPERATOR_TOKEN", OPERATOR)
            .env("RUST_LOG", "error")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()?,
    );

    // This test hears the robot on its own endpoint, past the relay.
    let zenoh = zenoh::open(zenoh_client_config(&format!("tcp/127.0.0.1:{agent_port}"))?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let heard: Newest = Arc::default();
    let sink = heard.clone();
    let _states = zenoh
        .declare_subscriber(format!("msmr/robot/{ROBOT}/state"))
        .callback(move |sample| {
            if let (Ok(state), Ok(mut slot)) = (
                RobotState::from_json(&sample.payload().to_bytes()),
                sink.lock(),
            ) {
                *slot = Some(state);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    let http = reqwest::Client::new();
    let (first, mut socket, mut seq) = drive_until_applied(http_port, &heard, 0).await?;
    println!("first drive after start-up: {first:?}");
    for cut in 1..=CUTS {
        // Cut while driving, the operator's commands still coming: the robot must stop by
        // itself.
        let (driver, sent) = keep_driving(socket, seq);
        let fresh = newest(&heard)?.is_some_and(|s| {
            s.mode == Mode::Teleop && s.last_cmd.and_then(|c| c.seq) > Some(seq.saturating_sub(10))
        });
        ensure!(
            fresh,
            "cut {cut}: not driving by fresh commands before the cut"
        );
        link.abort();
        let _ = (&mut link).await;
        let cut_at = Instant::now();
        let sent_at_cut = sent.load(Ordering::Relaxed);
        loop {
            let stopped = newest(&heard)?.is_some_and(|s| {
                s.mode == Mode::Watchdog
                    && s.modules
                        .iter()
                        .all(|m| m.wheel_cmd.is_some_and(|w| w.right == 0.0 && w.left == 0.0))
            });
            if stopped {
                break;
            }
            if cut_at.elapsed() > PATIENCE {
                bail!("cut {cut}: the robot never stopped by its watchdog");
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let stopped_after = cut_at.elapsed();
        ensure!(
            !driver.is_finished() && sent.load(Ordering::Relaxed) > sent_at_cut,
            "cut {cut}: the operator's socket stopped sending, so the stop proves nothing"
        );
        // The server lost the robot: the cut is real.
        until_listed(&http, http_port, false)
            .await
            .with_context(|| format!("cut {cut}"))?;
        driver.abort();
        if let Some(status) = server.0.try_wait()? {
            bail!("cut {cut}: the server exited: {status}");
        }
        // The link comes back on the same port; nothing is restarted.
        link = relay(relay_port, agent_port)
            .await
            .with_context(|| format!("cut {cut}: relay port back"))?;
        seq += 1_000;
        let back;
        (back, socket, seq) = drive_until_applied(http_port, &heard, seq).await?;
        println!(
            "cut {cut}: robot stopped by its watchdog {stopped_after:?} after the cut, the \
             operator still sending; teleop drove it again {back:?} after the link was back"
        );
    }
    Ok(())
}
