//! The agent's Zenoh side: publishes state and events, declares the liveliness token, answers
//! the `info` queryable, and turns `cmd`, `estop` and `gains` puts into control-loop inputs.
//!
//! Everything runs in one task that selects over the subscribers, the queryable, the state
//! timer and the shutdown token, so it owns the loop handle outright (no locks). Every payload
//! is decoded with a size limit and validated by `proto`; a bad one is dropped, counted, and
//! reported on the `event` key, and changes nothing. Events go out through [`event_out`], so
//! that a congested network neither loses them nor holds up this task.

pub mod event_out;

use crate::runtime::{Input, LoopEvent, LoopHandle, Mode, Snapshot, now_ns};
use bus::inbox::drop_oldest;
use event_out::EventOut;
use proto::keys::{KeySpace, RobotId};
use proto::state::{CmdInForce, JointState, LastCmd, ModuleState, PidTerms, WheelSpeeds};
use proto::{DriveCommand, EstopRequest, Event, Message as _, RobotInfo, RobotState};
use std::time::Duration;
use tokio_util::sync::CancellationToken;
use zenoh::Session;

/// A failure of the Zenoh side.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The session could not be configured or opened.
    #[error(transparent)]
    Bus(#[from] bus::BusError),
    /// Zenoh failed to declare or put.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The control loop's thread has ended (it panicked): nothing drives the robot any more,
    /// so the link ends too and the robot's liveliness token goes with it.
    #[error("the control loop has stopped")]
    LoopStopped,
}

/// Commands a burst may queue before the oldest are dropped (only the newest matters).
const CMD_INBOX: usize = 16;
/// E-stop requests queued; they have an inbox of their own, so commands never crowd them out.
const ESTOP_INBOX: usize = 64;
/// Gains updates queued.
const GAINS_INBOX: usize = 8;
/// `info` queries queued.
const INFO_INBOX: usize = 32;

fn zerr(e: impl std::fmt::Display) -> LinkError {
    LinkError::Zenoh(e.to_string())
}

/// Counters of the link, for the logs and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// States published.
    pub states: u64,
    /// Commands handed to the loop.
    pub commands: u64,
    /// Payloads dropped as malformed, invalid or oversized.
    pub bad_inputs: u64,
    /// Events not published because the outbox's queue was full (a flood of bad input).
    pub events_dropped: u64,
    /// E-stop requests lost to a full inbox (each loss engages the e-stop: it fails safe).
    pub estops_lost: u64,
}

/// The contract's `ModuleState` for a module's pose, twist, measured and commanded wheels.
pub fn module_state(
    pose: &nalgebra::Isometry2<f64>,
    twist: crate::control::kinematics::Twist,
    wheel: crate::control::kinematics::WheelPair,
    wheel_cmd: crate::control::kinematics::WheelPair,
) -> ModuleState {
    ModuleState {
        x: pose.translation.x,
        y: pose.translation.y,
        theta: pose.rotation.angle(),
        v: twist.v_m_s,
        omega: twist.omega_rad_s,
        wheel: WheelSpeeds {
            right: wheel.right,
            left: wheel.left,
        },
        wheel_cmd: Some(WheelSpeeds {
            right: wheel_cmd.right,
            left: wheel_cmd.left,
        }),
    }
}

/// The contract's `JointState` for a joint's measured angle, target and PID terms.
pub fn joint_state(
    angle_rad: f64,
    desired_rad: f64,
    t: &crate::control::pid::PidTerms,
) -> JointState {
    JointState {
        angle: angle_rad,
        desired: desired_rad,
        error: angle_rad - desired_rad,
        terms: Some(PidTerms {
            p: t.p,
            i: t.i,
            d: t.d,
            output: t.output,
        }),
    }
}

/// The contract's `RobotState` for a loop snapshot.
pub fn robot_state(robot: &RobotId, s: &Snapshot) -> RobotState {
    let n = s.modules;
    RobotState {
        robot: robot.clone(),
        seq: s.seq,
        stamp_ns: s.stamp_ns,
        mode: s.mode,
        modules: (0..n)
            .map(|k| {
                module_state(
                    &s.poses[k],
                    s.twists[k],
                    s.wheel_rad_s[k],
                    s.wheel_cmd_rad_s[k],
                )
            })
            .collect(),
        joints: s.joints[..n.saturating_sub(1)]
            .iter()
            .map(|j| joint_state(j.angle_rad, j.desired_rad, &j.terms))
            .collect(),
        cmd: CmdInForce {
            v: s.cmd.v_m_s,
            omega: s.cmd.omega_rad_s,
        },
        last_cmd: s.last_cmd.map(|c| LastCmd {
            seq: c.seq,
            source: c.source,
            sent_ns: c.sent_ns,
            received_ns: c.received_ns,
            applied_ns: c.applied_ns,
        }),
        estop_input: s.estop_input,
    }
}

fn mode_name(mode: Mode) -> &'static str {
    mode.as_str()
}

/// Hands an e-stop request to the loop: it must never be lost to a full channel, so this
/// retries until it is taken (or the loop has stopped). (`&mut`: a shared borrow held across
/// the wait would need the handle to be `Sync`.)
async fn hand_estop(control: &mut LoopHandle, order: u64, engage: bool) -> Result<(), LinkError> {
    while !control.offer_at(order, Input::Estop(engage)) {
        if !control.is_running() {
            return Err(LinkError::LoopStopped);
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    Ok(())
}

/// The `Event` for a loop event.
fn loop_event(robot: &RobotId, e: LoopEvent) -> Event {
    let (kind, stamp_ns, detail) = match e {
        LoopEvent::Mode { from, to, stamp_ns } => {
            let kind = match to {
                Mode::Watchdog => "watchdog",
                Mode::Estop => "estop",
                Mode::Fault => "fault",
                _ => "mode",
            };
            (
                kind,
                stamp_ns,
                format!("{} -> {}", mode_name(from), mode_name(to)),
            )
        }
        LoopEvent::Fault { reason, stamp_ns } => ("fault", stamp_ns, reason.describe().to_string()),
        LoopEvent::EstopInput { change, stamp_ns } => {
            ("estop", stamp_ns, change.describe().to_string())
        }
        LoopEvent::Gains { gains, stamp_ns } => (
            "gains",
            stamp_ns,
            format!("kp={} ki={} kd={}", gains.kp, gains.ki, gains.kd),
        ),
    };
    Event {
        pose: None,
        robot: robot.clone(),
        stamp_ns,
        kind: proto::event::EventKind::from_name(kind),
        detail,
    }
}

/// When a command came, stamped in Zenoh's callback: the system clock's ns since the Unix
/// epoch, and the monotonic clock's (the watchdog's).
#[derive(Debug, Clone, Copy)]
struct Arrival {
    received_ns: u64,
    received_monotonic_ns: u64,
}

impl Arrival {
    fn now() -> Self {
        Self {
            received_ns: now_ns(),
            received_monotonic_ns: proto::clock::monotonic_ns(),
        }
    }
}

/// Answers `info` queries with the newest description until `stop` fires. Each reply goes out
/// on the blocking pool: it waits out congestion on its way back (as a query asks by default),
/// and a runtime worker must not wait with it.
async fn answer_info(
    mut queries: zenoh::query::Queryable<bus::inbox::Inbox<zenoh::query::Query>>,
    info: tokio::sync::watch::Receiver<Vec<u8>>,
    stop: CancellationToken,
) {
    loop {
        let query = tokio::select! {
            () = stop.cancelled() => break,
            query = queries.recv() => match query {
                Some(query) => query,
                None => break,
            },
        };
        let json = info.borrow().clone();
        let replied = tokio::task::spawn_blocking(move || {
            use zenoh::Wait;
            query.reply(query.key_expr().clone(), json).wait()
        });
        match replied.await {
            Ok(Ok(())) => {}
            Ok(Err(e)) => tracing::warn!("cannot answer info query: {e}"),
            Err(e) => tracing::warn!("the info reply failed: {e}"),
        }
    }
}

/// Serves one robot on `session` until `shutdown` fires: the loop's state at `state_hz`, its
/// events, the liveliness token, the `info` queryable, and the three input keys.
pub async fn serve(
    session: &Session,
    keys: &KeySpace,
    robot: &RobotId,
    mut control: LoopHandle,
    mut info: RobotInfo,
    state_hz: f64,
    shutdown: CancellationToken,
) -> Result<LinkStats, LinkError> {
    let state_pub = session
        .declare_publisher(keys.state(robot))
        .await
        .map_err(zerr)?;
    // Attached to every state, so that a second agent claiming this robot's id is noticed.
    let instance = proto::keys::instance_id();
    let mut events = EventOut::declare(session, keys.event(robot)).await?;
    // Each input key has its own inbox: a flood of commands can neither block whoever puts
    // them nor crowd out an e-stop (see [`bus::inbox`]).
    // Commands and e-stops are numbered as they arrive, in Zenoh's callbacks: read from two
    // inboxes below in either order, they still reach the loop in the order they came (a
    // command that came before a release must not drive after it). Commands are also stamped
    // there: the watchdog counts from when a command came, not from when this task got to it
    // (after a stall of this task, what waited in the inbox is that much older).
    let (cmd_in, mut cmd_sub) = drop_oldest::<(u64, Arrival, zenoh::sample::Sample)>(CMD_INBOX);
    let (estop_in, mut estop_sub) = drop_oldest::<(u64, zenoh::sample::Sample)>(ESTOP_INBOX);
    let arrivals = control.arrivals();
    let _cmd_subscriber = session
        .declare_subscriber(keys.cmd(robot))
        .callback({
            let arrivals = arrivals.clone();
            move |sample| cmd_in.call((arrivals.next(), Arrival::now(), sample))
        })
        .await
        .map_err(zerr)?;
    let _estop_subscriber = session
        .declare_subscriber(keys.estop(robot))
        .callback(move |sample| estop_in.call((arrivals.next(), sample)))
        .await
        .map_err(zerr)?;
    let mut gains_sub = session
        .declare_subscriber(keys.gains(robot))
        .with(drop_oldest(GAINS_INBOX))
        .await
        .map_err(zerr)?;
    let info_q = session
        .declare_queryable(keys.info(robot))
        .with(drop_oldest(INFO_INBOX))
        .await
        .map_err(zerr)?;
    let token = session
        .liveliness()
        .declare_token(keys.alive(robot))
        .await
        .map_err(zerr)?;
    // `info` is answered apart from this loop: a reply waits out congestion on its way back,
    // and must not hold up commands and e-stops meanwhile.
    let (info_now, info_seen) = tokio::sync::watch::channel(info.to_json().map_err(zerr)?);
    // (It ends with this function, however it ends: the queryable goes with it.)
    let info_stop = shutdown.child_token();
    let _info_stop = info_stop.clone().drop_guard();
    tokio::spawn(answer_info(info_q, info_seen, info_stop));
    tracing::info!(
        key = %keys.state(robot),
        state_hz,
        "link up: {robot} publishes its state at {state_hz} Hz and is alive on Zenoh"
    );
    let mut timer = tokio::time::interval(Duration::from_secs_f64(1.0 / state_hz));
    timer.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut stats = LinkStats::default();
    let mut buf = Vec::with_capacity(4096);
    // The control tick of the newest published state: a tick is published at most once.
    let mut published_tick = 0;
    // E-stop requests lost since the last one handed over.
    let mut lost_estops = 0;
    let bad_input = |key: &str, reason: String| Event {
        pose: None,
        robot: robot.clone(),
        stamp_ns: now_ns(),
        kind: proto::event::EventKind::BadInput,
        detail: format!("{key}: {reason}"),
    };
    loop {
        tokio::select! {
            // E-stops first: of two inputs waiting, the e-stop (which came first, or at once)
            // is handed over first.
            biased;
            () = shutdown.cancelled() => break,
            sample = estop_sub.recv_or_lost() => {
                let (order, sample) = match sample {
                    None => break,
                    Some(Ok(next)) => next,
                    Some(Err(lost)) => {
                        // Requests lost while this task was held up may have held an engage:
                        // fail safe, engage before the ones that remain (newer than the lost).
                        stats.estops_lost += lost;
                        lost_estops += lost;
                        continue;
                    }
                };
                if lost_estops > 0 {
                    hand_estop(&mut control, order, true).await?;
                    events.send(&Event { pose: None, robot: robot.clone(), stamp_ns: now_ns(), kind: proto::event::EventKind::Estop,
                        detail: format!("engaged: {lost_estops} e-stop requests were lost while the link was held up (fail-safe)") });
                    lost_estops = 0;
                }
                match proto::parse_json::<EstopRequest>(&sample.payload().to_bytes(), proto::MAX_PAYLOAD_BYTES) {
                    Ok(req) => {
                        hand_estop(&mut control, order, req.engage).await?;
                        let verb = if req.engage { "engaged" } else { "released" };
                        events.send(&Event { pose: None, robot: robot.clone(), stamp_ns: now_ns(), kind: proto::event::EventKind::Estop,
                            detail: format!("{verb} by {}", if req.source.is_empty() { "unknown" } else { &req.source }) });
                    }
                    Err(e) => { stats.bad_inputs += 1; events.send(&bad_input("estop", e.to_string())); }
                }
            }
            sample = cmd_sub.recv() => {
                let Some((order, arrival, sample)) = sample else { break };
                let Arrival { received_ns, received_monotonic_ns } = arrival;
                match proto::parse_json::<DriveCommand>(&sample.payload().to_bytes(), proto::MAX_PAYLOAD_BYTES) {
                    Ok(cmd) => {
                        let source = cmd.source;
                        let input = Input::Command {
                            cmd: crate::control::kinematics::Twist::new(cmd.v, cmd.omega),
                            source, seq: cmd.seq, sent_ns: cmd.sent_ns, received_ns, received_monotonic_ns,
                        };
                        if control.send_at(order, input) { stats.commands += 1; }
                    }
                    Err(e) => { stats.bad_inputs += 1; events.send(&bad_input("cmd", e.to_string())); }
                }
            }
            sample = gains_sub.recv() => {
                let Some(sample) = sample else { break };
                match proto::parse_json::<proto::Gains>(&sample.payload().to_bytes(), proto::MAX_PAYLOAD_BYTES) {
                    Ok(g) => {
                        // Applied gains come back as a `gains` event; refused ones must say so.
                        if !control.send(Input::Gains(crate::params::Gains { kp: g.kp, ki: g.ki, kd: g.kd })) {
                            events.send(&bad_input("gains", "not applied: the control loop's input queue is full (a flood of commands?); put them again".into()));
                        }
                    }
                    Err(e) => { stats.bad_inputs += 1; events.send(&bad_input("gains", e.to_string())); }
                }
            }
            _ = timer.tick() => {
                if !control.is_running() {
                    return Err(LinkError::LoopStopped);
                }
                let snapshot = *control.snapshots.read();
                if snapshot.seq > published_tick {
                    published_tick = snapshot.seq;
                    let mut state = robot_state(robot, &snapshot);
                    // `seq` counts published states, so that a gap is a lost state.
                    state.seq = stats.states + 1;
                    buf.clear();
                    match state.to_json_into(&mut buf) {
                        Ok(()) => match state_pub.put(buf.clone()).attachment(instance.to_vec()).await {
                            Ok(()) => stats.states += 1,
                            Err(e) => tracing::warn!("cannot publish state: {e}"),
                        },
                        Err(e) => tracing::error!("cannot encode state: {e}"),
                    }
                }
                let happened: Vec<LoopEvent> = control.events.try_iter().collect();
                for e in happened {
                    if let LoopEvent::Gains { gains, .. } = e {
                        // The info queryable reports the gains in force.
                        info.gains = proto::Gains { kp: gains.kp, ki: gains.ki, kd: gains.kd };
                        info_now.send_replace(info.to_json().map_err(zerr)?);
                    }
                    events.send(&loop_event(robot, e));
                }
            }
        }
    }
    // Zero wheels first, then leave the network: the loop commands zero on its way out.
    control.shutdown();
    events.send(&Event {
        pose: None,
        robot: robot.clone(),
        stamp_ns: now_ns(),
        kind: proto::event::EventKind::Shutdown,
        detail: "agent stopped; wheels commanded to zero".into(),
    });
    stats.events_dropped = events.dropped();
    if !events.close().await {
        tracing::warn!("the last events were still waiting for the network at shutdown");
    }
    token.undeclare().await.map_err(zerr)?;
    Ok(stats)
}
