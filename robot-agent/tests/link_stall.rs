//! The agent's link stalled while a command arrives (its runtime's one thread blocked, as a
//! reply waiting out congestion or a starved machine would block it): the watchdog counts
//! from when the command came, in Zenoh's callback, not from when the stalled link got to it.
//! A command that waited out the stall in the inbox for longer than the watchdog time must
//! never drive. And an e-stop must never be lost to the flood of requests that came after it
//! during the stall (its inbox holds 64). A real agent (`agent::run_on`, the live plant) on a
//! real Zenoh session, with the test's puts and subscriber on the same session.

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

/// A real agent whose runtime's one thread the test can block, and a subscriber to its states.
struct Rig {
    session: zenoh::Session,
    agent: tokio::runtime::Handle,
    shutdown: CancellationToken,
    states: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    watchdog: Duration,
    robot: &'static str,
}

impl Rig {
    fn start(robot: &'static str) -> Self {
        let settings = bus::ZenohSettings {
            multicast_scouting: Some(false),
            ..bus::ZenohSettings::default()
        };
        let session = zenoh::open(bus::zenoh_config(&settings).expect("config"))
            .wait()
            .expect("session");
        let config = AgentConfig {
            robot_id: robot.into(),
            ..AgentConfig::default()
        };
        let watchdog = Duration::from_millis(config.robot.limits.watchdog_ms);
        assert!(STALL > 2 * watchdog, "the stall must outlast the watchdog");
        let states = session
            .declare_subscriber(format!("msmr/robot/{robot}/state"))
            .wait()
            .expect("subscriber");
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
        Self {
            session,
            agent,
            shutdown,
            states,
            watchdog,
            robot,
        }
    }

    fn next_state(&self) -> RobotState {
        let sample = self
            .states
            .recv_timeout(PATIENCE)
            .expect("the subscriber")
            .expect("a state in time");
        RobotState::from_json(&sample.payload().to_bytes()).expect("a valid state")
    }

    fn put(&self, key: &str, payload: &str) {
        self.session
            .put(format!("msmr/robot/{}/{key}", self.robot), payload)
            .wait()
            .expect("put");
    }

    /// Blocks the agent's runtime for [`STALL`]; returns when the stall began.
    fn stall(&self) -> Instant {
        let (blocking, blocked) = mpsc::channel();
        self.agent.spawn(async move {
            let _ = blocking.send(Instant::now());
            std::thread::sleep(STALL);
        });
        blocked.recv_timeout(PATIENCE).expect("the stall began")
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.shutdown.cancel();
    }
}

#[test]
fn a_command_that_waited_out_a_stall_of_the_link_never_drives() {
    let rig = Rig::start("stall-1");
    let first = rig.next_state();
    assert!(!moving(&first), "{first:?}");

    // Stall the link, and put a command while it is stalled.
    let stalled_at = rig.stall();
    rig.put("cmd", r#"{"v": 0.1, "omega": 0.0}"#);
    let put_at = Instant::now();
    assert!(
        put_at < stalled_at + STALL - 2 * rig.watchdog,
        "the command must come early in the stall"
    );

    // Once the link runs again, the command it finds is older than the watchdog time: no state
    // may show the robot driving by it. (States published before the stall are skipped.)
    let after = stalled_at + STALL;
    let mut seen_after = 0;
    while seen_after < 25 {
        let s = rig.next_state();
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
}

#[test]
fn an_estop_followed_by_a_flood_during_a_stall_of_the_link_still_stops_the_robot() {
    let rig = Rig::start("stall-2");
    // Driven by fresh commands every 20 ms, before, through and after the stall.
    let driving = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let driver = {
        let (session, driving) = (rig.session.clone(), driving.clone());
        std::thread::spawn(move || {
            while driving.load(std::sync::atomic::Ordering::Relaxed) {
                let _ = session
                    .put("msmr/robot/stall-2/cmd", r#"{"v": 0.1, "omega": 0.0}"#)
                    .wait();
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };
    let deadline = Instant::now() + PATIENCE;
    while !moving(&rig.next_state()) {
        assert!(Instant::now() < deadline, "the robot never drove");
    }
    // While the link is stalled: an engage, then far more requests than the e-stop inbox
    // holds (a misconfigured client's, refused once read).
    let stalled_at = rig.stall();
    rig.put("estop", r#"{"engage": true, "source": "pendant"}"#);
    for _ in 0..200 {
        rig.put("estop", r#"{"estop": true}"#);
    }
    assert!(
        Instant::now() < stalled_at + STALL,
        "the flood must come within the stall"
    );
    // Once the link runs again, the robot is e-stopped, and stays so.
    let after = stalled_at + STALL;
    let mut estopped = 0;
    let mut seen_after = 0;
    while estopped < 25 {
        let s = rig.next_state();
        if Instant::now() < after {
            continue;
        }
        seen_after += 1;
        if s.mode == proto::state::Mode::Estop {
            estopped += 1;
        } else {
            assert!(estopped == 0, "out of the e-stop again: {s:?}");
            assert!(
                seen_after < 50,
                "the lost engage never stopped the robot: {s:?}"
            );
        }
    }
    driving.store(false, std::sync::atomic::Ordering::Relaxed);
    driver.join().expect("the driver thread");
}
