//! The fake fleet the load benchmarks run in a child process: `n` robots as a server sees them
//! on the network, each its own Zenoh session (client mode, connected to the server) with a
//! liveliness token, an `info` queryable, a `cmd` subscriber and a 2-module `RobotState` at
//! 50 Hz, staggered over the period. No control loops: real ones would load the benchmark's
//! machine in a way the robots' own computers spare a real server.

use anyhow::{Result, anyhow};
use msmr_tests::bench::zenoh_config;
use proto::clock::now_ns;
use proto::keys::KeySpace;
use proto::state::{CmdInForce, JointState, Mode, ModuleState, PidTerms, WheelSpeeds};
use proto::{Message, RobotId, RobotState};
use std::time::Duration;
use tokio::time::Instant;

/// The state period of each fake robot.
const PERIOD: Duration = Duration::from_millis(20);

/// The fake fleet (child process): `n` robots as the server sees them on the network, until
/// killed.
pub async fn run(endpoint: &str, n: usize) -> Result<()> {
    let mut robots = tokio::task::JoinSet::new();
    for i in 1..=n {
        let endpoint = endpoint.to_string();
        // Staggered over one state period, as independent robots would be.
        let offset = PERIOD.mul_f64(i as f64 / n as f64);
        robots.spawn(async move { fake_robot(&endpoint, i, offset).await });
    }
    while let Some(done) = robots.join_next().await {
        done??;
    }
    Ok(())
}

async fn fake_robot(endpoint: &str, i: usize, offset: Duration) -> Result<()> {
    let zerr = |e: zenoh::Error| anyhow!("fleet-{i}: {e}");
    let session = zenoh::open(zenoh_config("client", "connect", endpoint)?)
        .await
        .map_err(zerr)?;
    let keys = KeySpace::default();
    let id = RobotId::new(&format!("fleet-{i}"))?;
    let info = robot_agent::agent::robot_info(&robot_agent::config::AgentConfig::default(), &id)
        .to_json()?;
    let queryable = session
        .declare_queryable(keys.info(&id))
        .await
        .map_err(zerr)?;
    let _cmd = session
        .declare_subscriber(keys.cmd(&id))
        .callback(|_| {})
        .await
        .map_err(zerr)?;
    let publisher = session
        .declare_publisher(keys.state(&id))
        .await
        .map_err(zerr)?;
    let _token = session
        .liveliness()
        .declare_token(keys.alive(&id))
        .await
        .map_err(zerr)?;
    let module = ModuleState {
        wheel_cmd: Some(WheelSpeeds::default()),
        ..ModuleState::default()
    };
    let mut state = RobotState {
        robot: id.clone(),
        seq: 0,
        stamp_ns: 0,
        mode: Mode::Idle,
        modules: vec![
            module,
            ModuleState {
                x: -0.258,
                ..module
            },
        ],
        joints: vec![JointState {
            terms: Some(PidTerms::default()),
            ..JointState::default()
        }],
        cmd: CmdInForce::default(),
        last_cmd: None,
        estop_input: false,
    };
    let mut buf = Vec::new();
    let mut tick = tokio::time::interval_at(Instant::now() + offset, PERIOD);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            _ = tick.tick() => {
                state.seq += 1;
                state.stamp_ns = now_ns();
                state.to_json_into(&mut buf)?;
                publisher.put(buf.clone()).await.map_err(zerr)?;
            }
            query = queryable.recv_async() => {
                let query = query.map_err(|e| anyhow!("fleet-{i}: {e}"))?;
                query.reply(keys.info(&id), info.clone()).await.map_err(zerr)?;
            }
        }
    }
}
