//! A real `robot-agent run` process whose link to a subscriber is congested: the subscriber
//! reaches the agent through a TCP relay in this test, and the relay stops reading what the
//! agent sends (as a stalled or overloaded process would). The agent's states fill the link and
//! are dropped, as they should be (only the newest matters). Events must not be: every
//! `bad_input` event the agent reports while the link is full reaches the subscriber, in order,
//! once the relay reads again; and the agent keeps serving its other peers meanwhile.

use anyhow::{Context, Result, bail, ensure};
use msmr_tests::{free_port, spawn_sim_agent, zenoh_client_config};
use proto::{Event, EventKind, Message, RobotState};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpSocket};
use tokio::sync::watch;
use zenoh::Session;

const ROBOT: &str = "congested-1";
const PATIENCE: Duration = Duration::from_secs(20);
/// Bad commands put while the link is stalled, one every [`BAD_INPUT_PERIOD`].
const BAD_INPUTS: usize = 30;
const BAD_INPUT_PERIOD: Duration = Duration::from_millis(50);
/// Kernel socket buffers of the stalled direction, bytes (Linux doubles and floors them): small,
/// so that Zenoh's own queue fills within the stall.
const SOCKET_BUFFER: u32 = 4096;
/// The agent's Zenoh queue for states made small too (one batch of 4 KiB, a state or two), so
/// that it fills within the stall even when a busy machine slows the agent's states down; the
/// queue of events keeps Zenoh's default size (two batches).
const AGENT_ZENOH: &str = "{ transport: { link: { tx: { batch_size: 4096, queue: { size: { \
    control: 2, real_time: 2, interactive_high: 2, interactive_low: 2, data_high: 2, data: 1, \
    data_low: 2, background: 2 } } } } } }";

/// A TCP relay on `listen` to `to`: what comes from `to` is passed on only while `flowing`
/// holds; the other direction always flows.
async fn stallable_relay(listen: u16, to: u16, flowing: watch::Receiver<bool>) -> Result<()> {
    let listener = TcpListener::bind(("127.0.0.1", listen)).await?;
    tokio::spawn(async move {
        while let Ok((inbound, _)) = listener.accept().await {
            let mut flowing = flowing.clone();
            tokio::spawn(async move {
                let Ok(socket) = TcpSocket::new_v4() else {
                    return;
                };
                if socket.set_recv_buffer_size(SOCKET_BUFFER).is_err() {
                    return;
                }
                let Ok(outbound) = socket.connect(([127, 0, 0, 1], to).into()).await else {
                    return;
                };
                let (mut in_read, mut in_write) = inbound.into_split();
                let (mut out_read, mut out_write) = outbound.into_split();
                let upstream = tokio::io::copy(&mut in_read, &mut out_write);
                let downstream = async {
                    let mut buf = vec![0u8; 16 * 1024];
                    loop {
                        if flowing.wait_for(|on| *on).await.is_err() {
                            return;
                        }
                        match out_read.read(&mut buf).await {
                            Ok(0) | Err(_) => return,
                            Ok(n) => {
                                if in_write.write_all(&buf[..n]).await.is_err() {
                                    return;
                                }
                            }
                        }
                    }
                };
                tokio::select! {
                    _ = upstream => {}
                    () = downstream => {}
                }
            });
        }
    });
    Ok(())
}

/// Waits until something listens on `port`.
async fn listening(port: u16) -> Result<()> {
    let until = Instant::now() + PATIENCE;
    while tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .is_err()
    {
        ensure!(Instant::now() < until, "nothing ever listened on {port}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Ok(())
}

/// A Zenoh client (it never connects anywhere else by itself) of `endpoint`.
async fn client(endpoint: &str) -> Result<Session> {
    let mut config = zenoh_client_config(endpoint)?;
    config
        .insert_json5("mode", "\"client\"")
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
}

fn zerr(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// What the subscriber behind the relay heard.
#[derive(Default)]
struct Heard {
    states: Vec<u64>,
    events: Vec<Event>,
}

fn bad_inputs(heard: &Mutex<Heard>) -> Result<Vec<Event>> {
    let heard = heard.lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
    Ok(heard
        .events
        .iter()
        .filter(|e| e.kind == EventKind::BadInput)
        .cloned()
        .collect())
}

fn states(heard: &Mutex<Heard>) -> Result<Vec<u64>> {
    Ok(heard
        .lock()
        .map_err(|_| anyhow::anyhow!("poisoned"))?
        .states
        .clone())
}

/// Waits until `done` holds of what was heard.
async fn heard_until(
    heard: &Mutex<Heard>,
    what: &str,
    done: impl Fn(&Heard) -> bool,
) -> Result<()> {
    let until = Instant::now() + PATIENCE;
    loop {
        if done(&*heard.lock().map_err(|_| anyhow::anyhow!("poisoned"))?) {
            return Ok(());
        }
        if Instant::now() > until {
            bail!("timed out waiting for {what}");
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn events_survive_a_congested_link_and_states_give_way() -> Result<()> {
    let (agent_port, relay_port) = (free_port()?, free_port()?);
    // A long chain at a high rate, so that its states fill a stalled link quickly.
    let dir = tempfile::tempdir()?;
    let config = dir.path().join("agent.toml");
    std::fs::write(
        &config,
        "state_hz = 500.0\n[robot]\nmodules = 8\ncontrol_hz = 500.0\n",
    )?;
    let zenoh_config = dir.path().join("zenoh.json5");
    std::fs::write(&zenoh_config, AGENT_ZENOH)?;
    let agent_endpoint = format!("tcp/127.0.0.1:{agent_port}#so_sndbuf={SOCKET_BUFFER}");
    let config_arg = config.to_string_lossy().into_owned();
    let zenoh_arg = zenoh_config.to_string_lossy().into_owned();
    let _agent = spawn_sim_agent(
        ROBOT,
        &[
            "--config",
            &config_arg,
            "--zenoh-config",
            &zenoh_arg,
            "--listen",
            &agent_endpoint,
        ],
    )?;
    let (flow, flowing) = watch::channel(true);
    stallable_relay(relay_port, agent_port, flowing).await?;

    // The subscriber behind the relay, and a second client straight to the agent that puts
    // the bad input and asks for the robot's info. (A client gives up on an endpoint that is
    // not there yet.)
    listening(agent_port).await?;
    let behind = client(&format!("tcp/127.0.0.1:{relay_port}")).await?;
    let direct = client(&format!("tcp/127.0.0.1:{agent_port}")).await?;
    let heard = Arc::new(Mutex::new(Heard::default()));
    let on_state = heard.clone();
    let _states = behind
        .declare_subscriber(format!("msmr/robot/{ROBOT}/state"))
        .callback(move |sample| {
            if let (Ok(s), Ok(mut heard)) = (
                RobotState::from_json(&sample.payload().to_bytes()),
                on_state.lock(),
            ) {
                heard.states.push(s.seq);
            }
        })
        .await
        .map_err(zerr)?;
    let on_event = heard.clone();
    let _events = behind
        .declare_subscriber(format!("msmr/robot/{ROBOT}/event"))
        .callback(move |sample| {
            if let (Ok(e), Ok(mut heard)) = (
                Event::from_json(&sample.payload().to_bytes()),
                on_event.lock(),
            ) {
                heard.events.push(e);
            }
        })
        .await
        .map_err(zerr)?;
    heard_until(&heard, "states through the relay", |h| h.states.len() > 10).await?;
    // One bad input before the stall: the subscriber is known to the agent's routes for events.
    let cmd_key = format!("msmr/robot/{ROBOT}/cmd");
    let put_bad = |n: usize| {
        direct
            .put(&cmd_key, format!("not a command {n}"))
            .congestion_control(zenoh::qos::CongestionControl::Block)
    };
    put_bad(0).await.map_err(zerr)?;
    heard_until(&heard, "the first bad_input event", |h| {
        h.events.iter().any(|e| e.kind == EventKind::BadInput)
    })
    .await?;
    let before = bad_inputs(&heard)?.len();

    // The stall: the relay stops reading what the agent sends, while bad input keeps coming.
    flow.send_replace(false);
    let stalled_at_state = states(&heard)?.last().copied().unwrap_or(0);
    let mut tick = tokio::time::interval(BAD_INPUT_PERIOD);
    for n in 1..=BAD_INPUTS {
        tick.tick().await;
        put_bad(n).await.map_err(zerr)?;
        if n == BAD_INPUTS / 2 {
            // The agent still answers its other peers while this link is full.
            let replies = direct
                .get(format!("msmr/robot/{ROBOT}/info"))
                .timeout(Duration::from_secs(5))
                .await
                .map_err(zerr)?;
            let reply = replies
                .recv_async()
                .await
                .map_err(|e| anyhow::anyhow!("no info reply while the link was stalled: {e}"))?;
            ensure!(reply.result().is_ok(), "the info query failed");
        }
    }
    tick.tick().await;
    flow.send_replace(true);

    heard_until(&heard, "states after the stall", |h| {
        h.states.iter().filter(|&&s| s > stalled_at_state).count() > 10
    })
    .await?;
    // Only a congested link proves anything: some states must have given way to it.
    let seqs = states(&heard)?;
    let lost_states = seqs
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0] + 1))
        .sum::<u64>();
    ensure!(
        lost_states > 0,
        "no state was dropped: the link was never congested, so this test proves nothing \
         ({} states heard, seq {:?} to {:?}, the stall from seq {stalled_at_state})",
        seqs.len(),
        seqs.first(),
        seqs.last()
    );
    let wanted = before + BAD_INPUTS;
    let outcome = heard_until(&heard, "every bad_input event", |h| {
        h.events
            .iter()
            .filter(|e| e.kind == EventKind::BadInput)
            .count()
            >= wanted
    })
    .await;
    let got = bad_inputs(&heard)?;
    println!(
        "stalled link: {lost_states} states dropped, {} of {wanted} bad_input events heard",
        got.len()
    );
    outcome.with_context(|| format!("heard {} of {wanted} bad_input events", got.len()))?;
    ensure!(
        got.len() == wanted,
        "heard {} bad_input events, more than the {wanted} caused",
        got.len()
    );
    ensure!(
        got.windows(2).all(|w| w[0].stamp_ns <= w[1].stamp_ns),
        "the events came out of order"
    );
    Ok(())
}
