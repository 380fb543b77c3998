//! The agent's link stalled while a command arrives (its runtime's one thread blocked, as a
//! reply waiting out congestion or a starved machine would block it): the watchdog counts
//! from when the command came, in Zenoh's callback, not from when the stalled link got to it.
//! A command that waited out the stall in the inbox for longer than the watchdog time must
//! never drive. A real agent (`agent::run_on`, the live plant) on a real Zenoh session, with
//! the test's puts and subscriber on the same session.

use proto::{Message, RobotState};
use robot_agent::config::AgentConfig;
use robot_agent::driver::live_plant::LivePlant;
use robot_agent::plant::{self, PlantKind};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;
use zenoh::Wait;

/// Longer than the watchdog (250 ms by default) with room to spare.
const STALL: Duration = Duration::from_millis(800);
/// How long the test waits for a state it expects.
const PATIENCE: Duration = Duration::from_secs(20);

fn moving(s: &RobotState) -> bool {
    matches!(s.mode, proto::state::Mode::Api) && s.cmd.v > 0.0
}

#[test]
fn a_command_that_waited_out_a_stall_of_the_link_never_drives() {
    let settings = bus::ZenohSettings {
        multicast_scouting: Some(false),
        ..bus::ZenohSettings::default()
    };
    let session = zenoh::open(bus::zenoh_config(&settings).expect("config"))
        .wait()
        .expect("session");
    let config = AgentConfig {
        robot_id: "stall-1".into(),
        ..AgentConfig::default()
    };
    let watchdog = Duration::from_millis(config.robot.limits.watchdog_ms);
    assert!(STALL > 2 * watchdog, "the stall must outlast the watchdog");
    let states = session
        .declare_subscriber("msmr/robot/stall-1/state")
        .wait()
        .expect("subscriber");
    let next_state = || -> RobotState {
        let sample = states
            .recv_timeout(PATIENCE)
            .expect("the subscriber")
            .expect("a state in time");
        RobotState::from_json(&sample.payload().to_bytes()).expect("a valid state")
    };

    // The agent's runtime: one thread, which the test then blocks.
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let shutdown = CancellationToken::new();
    let agent = {
        let (session, config, shutdown) = (session.clone(), config.clone(), shutdown.clone());
        let handle = runtime.handle().clone();
        let plant = plant::build(PlantKind::Dynamic, &config.robot, 0.0);
        let drive = Box::new(LivePlant::new(plant));
        std::thread::spawn(move || {
            runtime.block_on(robot_agent::agent::run_on(
                &session, &config, drive, shutdown,
            ))
        });
        handle
    };
    let first = next_state();
    assert!(!moving(&first), "{first:?}");

    // Stall the link, and put a command while it is stalled.
    let (blocking, blocked) = mpsc::channel();
    agent.spawn(async move {
        let _ = blocking.send(Instant::now());
        std::thread::sleep(STALL);
    });
    let stalled_at = blocked.recv_timeout(PATIENCE).expect("the stall began");
    session
        .put("msmr/robot/stall-1/cmd", r#"{"v": 0.1, "omega": 0.0}"#)
        .wait()
        .expect("put");
    let put_at = Instant::now();
    assert!(
        put_at < stalled_at + STALL - 2 * watchdog,
        "the command must come early in the stall"
    );

    // Once the link runs again, the command it finds is older than the watchdog time: no state
    // may show the robot driving by it. (States published before the stall are skipped.)
    let after = stalled_at + STALL;
    let mut seen_after = 0;
    while seen_after < 25 {
        let s = next_state();
        if Instant::now() < after {
            continue;
        }
        seen_after += 1;
        assert!(
            !moving(&s),
            "a command that waited {:?} in the inbox drives: {s:?}",
            Instant::now().duration_since(put_at)
        );
    }
    shutdown.cancel();
}
