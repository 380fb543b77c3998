//! `GET /api/robots/{id}/teleop`: a person drives one robot over a WebSocket.
//!
//! The client sends `DriveCommand` JSON text frames; each is relayed (source `teleop`) through
//! the same path as the HTTP API ([`crate::command::Commander`]), and `{"type": "arm"}` to arm
//! again after an e-stop. The server sends:
//! - `{"type": "lease", "robot", "lease": {"holder", "source", "expires_ns", "until_released"}
//!   | null, "you", "change"}` on connecting and on every change of the robot's lease (`you`:
//!   whether this socket holds it);
//! - `{"type": "arm", "armed", "why"}` on connecting and whenever that changes: an e-stop
//!   disarms the socket, and nothing it sends moves the robot until the operator re-arms
//!   (after the release);
//! - `{"type": "error", "error", "seq"}` for each refused frame (malformed JSON, bad values,
//!   another holder, e-stop, disarmed, offline), after which the socket keeps working; `seq`
//!   echoes the frame's own when it has one, even if the rest of it is refused.
//!
//! Load: frames beyond [`FRAME_RATE`] a second (bursts of [`FRAME_BURST`]) are not relayed one
//! by one. Commands coalesce: the newest waits for the next free slot and replaces any older
//! one still waiting (only the newest matters to a robot), other frames over the limit are
//! dropped, and once a second an error frame says how many were. Relaying never blocks on the
//! robot (see [`crate::relay`]).
//!
//! Each socket is its own lease claimant, even when two are opened with the same token: the
//! second one cannot drive while the first holds the lease, and closing it stops nothing.
//!
//! Safety: when the socket closes, breaks, or no valid command has come for [`SILENCE`], the
//! server sends the robot one zero command (waiting out congestion) and releases the lease, if
//! this socket holds it, or if it drove last and the lease has lapsed meanwhile (a lease time
//! shorter than the silence). An admin's socket falling silent stops the robot but keeps its
//! override until it closes. The agent's watchdog is the second line of defence.

use crate::api::AppState;
use crate::api::robots::LeaseView;
use crate::api::socket::{Upgrade, close_for, known_robot, upgrade};
use crate::auth::{Caller, Role, check_origin};
use crate::command::{Arming, Commander};
use crate::error::{ApiError, ErrorBody};
use crate::fleet::EstopNotice;
use crate::lease::{ChangeKind, Claimant, Lease, LeaseChange};
use axum::extract::ws::{Message, WebSocket};
use axum::extract::{Path, State};
use axum::http::HeaderMap;
use axum::response::Response;
use governor::{DefaultDirectRateLimiter, Quota};
use proto::{DriveCommand, RobotId, Source};
use serde::Serialize;
use std::num::NonZeroU32;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use tokio::sync::broadcast;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

/// Silence from the client after which the robot is stopped and the lease released.
pub const SILENCE: Duration = Duration::from_millis(500);

/// Frames a second a teleop socket may send, sustained (a joystick needs 20-50).
pub const FRAME_RATE: u32 = 100;
/// Frames a teleop socket may send at once above the sustained rate.
pub const FRAME_BURST: u32 = 20;
/// How often at most a socket over its rate is told how many frames were not relayed.
const LIMIT_NOTICE_PERIOD: Duration = Duration::from_secs(1);

/// Numbers the teleop sockets of this server, so that each is its own lease claimant.
static CONNECTIONS: AtomicU64 = AtomicU64::new(1);

/// Largest frame a teleop client may send, bytes.
const TELEOP_FRAME_LIMIT: usize = 4096;

/// What the server says on a teleop socket.
#[derive(Debug, Serialize)]
#[serde(tag = "type", rename_all = "lowercase")]
enum ServerFrame<'a> {
    Lease {
        robot: &'a str,
        lease: Option<LeaseView>,
        you: bool,
        change: &'static str,
    },
    Arm {
        armed: bool,
        why: String,
    },
    Error {
        error: String,
        seq: Option<u64>,
    },
}

fn change_name(kind: &ChangeKind) -> &'static str {
    match kind {
        ChangeKind::Granted => "granted",
        ChangeKind::TakenFrom(_) => "taken",
        ChangeKind::SourceChanged => "source",
        ChangeKind::Released => "released",
        ChangeKind::Expired => "expired",
        ChangeKind::Estop => "estop",
    }
}

/// Drive one robot live.
#[utoipa::path(
    get,
    path = "/api/robots/{id}/teleop",
    tag = "command",
    security(("bearer" = [])),
    params(
        ("id" = String, Path, description = "robot id"),
        ("token" = Option<String>, Query, description = "the token, for browsers (they cannot set headers on WebSockets)"),
    ),
    responses(
        (status = 101, description = "WebSocket: DriveCommand and arm frames in; lease, arm and error frames out"),
        (status = 400, description = "not a WebSocket request", body = ErrorBody),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low, or page of another site (Origin)", body = ErrorBody),
        (status = 404, description = "unknown robot", body = ErrorBody),
        (status = 503, description = "too many WebSockets open", body = ErrorBody),
    )
)]
pub(super) async fn teleop(
    caller: Caller,
    State(state): State<AppState>,
    Path(robot): Path<String>,
    headers: HeaderMap,
    ws: Upgrade,
) -> Result<Response, ApiError> {
    caller.require(Role::Operator)?;
    check_origin(&headers, &state.allowed_origins)?;
    let robot = known_robot(&state, &robot)?;
    let who = Claimant {
        name: caller.name,
        role: caller.role,
        source: Source::Teleop,
        connection: Some(CONNECTIONS.fetch_add(1, Ordering::Relaxed)),
    };
    let session = Teleop::new(who, robot, &state.commander);
    let stop = state.stop.clone();
    upgrade(
        &state,
        ws,
        super::socket::SocketKind::Teleop,
        TELEOP_FRAME_LIMIT,
        move |socket| session.serve(socket, stop),
    )
}

/// What a client frame came to.
enum Outcome {
    /// A valid command: relayed, or waiting for its slot.
    Command,
    /// Nothing to say (a frame over the rate, dropped and counted).
    Nothing,
    /// Something to answer (an arm frame's answer).
    Reply(ServerFrame<'static>),
}

/// A client frame that is not a command: `{"type": "arm"}`.
#[derive(serde::Deserialize)]
struct Control {
    #[serde(rename = "type")]
    kind: Option<String>,
}

/// One teleop socket.
struct Teleop {
    who: Claimant,
    /// Whether a command of this socket is the newest one it relayed and no stop followed.
    drove_last: bool,
    /// The e-stop epoch this socket is armed for; `None` while disarmed.
    armed: Option<u64>,
    robot: RobotId,
    commander: Commander,
    changes: broadcast::Receiver<LeaseChange>,
    estops: broadcast::Receiver<EstopNotice>,
    limiter: DefaultDirectRateLimiter,
    /// The newest command over the rate, waiting for the next free slot.
    pending: Option<DriveCommand>,
    /// Frames over the rate not relayed since the last notice.
    not_relayed: u64,
    last_notice: Option<Instant>,
}

impl Teleop {
    fn new(who: Claimant, robot: RobotId, commander: &Commander) -> Self {
        // Constants, so neither fails; the fallbacks are never taken.
        let rate = NonZeroU32::new(FRAME_RATE).unwrap_or(NonZeroU32::MIN);
        let burst = NonZeroU32::new(FRAME_BURST).unwrap_or(NonZeroU32::MIN);
        Self {
            who,
            drove_last: false,
            armed: commander.arm(&robot).ok(),
            changes: commander.leases.subscribe(),
            estops: commander.fleet.estop_notices(),
            commander: commander.clone(),
            robot,
            limiter: DefaultDirectRateLimiter::direct(Quota::per_second(rate).allow_burst(burst)),
            pending: None,
            not_relayed: 0,
            last_notice: None,
        }
    }

    async fn serve(mut self, mut socket: WebSocket, stop: CancellationToken) {
        let current = self.commander.leases.current(&self.robot);
        let hello = self.lease_frame(current.as_ref(), "current");
        let arm = self.arm_frame(match self.armed {
            Some(_) => "armed on connecting".to_owned(),
            None => "the robot is e-stopped: release it, then send {\"type\": \"arm\"}".to_owned(),
        });
        if send(&mut socket, &hello).await.is_err() || send(&mut socket, &arm).await.is_err() {
            return;
        }
        // When the robot is stopped for silence; `None` while no command is in force.
        let mut silence_at: Option<Instant> = None;
        // When the pending command may go out.
        let mut pending_at: Option<Instant> = None;
        // When to say how many frames were not relayed, while some were dropped.
        let mut notice_at: Option<Instant> = None;
        let mut live = super::socket::Liveness::new();
        loop {
            tokio::select! {
                () = stop.cancelled() => {
                    let _ = tokio::time::timeout(STUCK_CLIENT, socket.send(Message::Close(None))).await;
                    break;
                }
                ping = live.tick() => {
                    let Some(ping) = ping else {
                        tracing::info!(robot = %self.robot, "teleop: the client of {} said nothing for {:?}: closing its socket", self.robot, super::socket::SILENT_CLIENT);
                        break;
                    };
                    if !matches!(tokio::time::timeout(STUCK_CLIENT, socket.send(ping)).await, Ok(Ok(()))) {
                        break;
                    }
                }
                incoming = socket.recv() => match incoming.inspect(|m| if m.is_ok() { live.heard() }) {
                    None | Some(Ok(Message::Close(_))) => break,
                    Some(Err(e)) => {
                        close_for(&mut socket, e).await;
                        break;
                    }
                    Some(Ok(Message::Text(text))) => {
                        let reply = match self.frame(text.as_bytes(), &mut pending_at).await {
                            Ok(Outcome::Command) => {
                                silence_at = Some(Instant::now() + SILENCE);
                                None
                            }
                            Ok(Outcome::Nothing) => None,
                            Ok(Outcome::Reply(frame)) | Err(frame) => Some(frame),
                        };
                        if self.not_relayed > 0 && notice_at.is_none() {
                            notice_at = Some(self.notice_due());
                        }
                        if let Some(frame) = reply
                            && send(&mut socket, &frame).await.is_err()
                        {
                            break;
                        }
                    }
                    Some(Ok(Message::Binary(_))) => {
                        // Counted against the rate as any frame: over it, dropped unanswered.
                        if self.pending.is_some() || self.limiter.check().is_err() {
                            self.not_relayed += 1;
                            if notice_at.is_none() {
                                notice_at = Some(self.notice_due());
                            }
                            continue;
                        }
                        let frame = ServerFrame::Error {
                            error: "send DriveCommand JSON as text frames".into(),
                            seq: None,
                        };
                        if send(&mut socket, &frame).await.is_err() {
                            break;
                        }
                    }
                    // Pings are answered by the socket itself.
                    Some(Ok(_)) => {}
                },
                () = sleep_until(pending_at) => {
                    pending_at = self.next_slot();
                    if pending_at.is_none()
                        && let Some(cmd) = self.pending.take()
                        && let Err(frame) = self.relay(&cmd).await
                        && send(&mut socket, &frame).await.is_err()
                    {
                        break;
                    }
                    if let Some(frame) = self.limit_notice()
                        && send(&mut socket, &frame).await.is_err()
                    {
                        break;
                    }
                }
                () = sleep_until(notice_at) => {
                    notice_at = None;
                    if let Some(frame) = self.limit_notice()
                        && send(&mut socket, &frame).await.is_err()
                    {
                        break;
                    }
                }
                () = sleep_until(silence_at) => {
                    silence_at = None;
                    self.stop_for_silence().await;
                }
                notice = self.estops.recv() => {
                    let ours = match notice {
                        Ok(n) => (n.robot == self.robot).then_some(Some(n.by)),
                        // Missed some: whether one was ours shows in the epoch.
                        Err(broadcast::error::RecvError::Lagged(_)) => Some(None),
                        Err(broadcast::error::RecvError::Closed) => None,
                    };
                    if let Some(by) = ours
                        && let Some(frame) = self.disarm_if_stopped(by)
                        && send(&mut socket, &frame).await.is_err()
                    {
                        break;
                    }
                }
                change = self.changes.recv() => match change {
                    Ok(change) if change.robot == self.robot => {
                        let frame = self.lease_frame(change.lease.as_ref(), change_name(&change.kind));
                        if send(&mut socket, &frame).await.is_err() {
                            break;
                        }
                    }
                    Ok(_) => {}
                    // Missed changes: say where things stand now.
                    Err(broadcast::error::RecvError::Lagged(_)) => {
                        let current = self.commander.leases.current(&self.robot);
                        let frame = self.lease_frame(current.as_ref(), "current");
                        if send(&mut socket, &frame).await.is_err() {
                            break;
                        }
                    }
                    Err(broadcast::error::RecvError::Closed) => break,
                },
            }
        }
        self.stop_if_holding(true).await;
    }

    /// Handles one client frame: an arm frame, or a command relayed now, or kept as the
    /// pending one when over the rate (then `pending_at` says when it goes).
    async fn frame(
        &mut self,
        text: &[u8],
        pending_at: &mut Option<Instant>,
    ) -> Result<Outcome, ServerFrame<'static>> {
        let kind = serde_json::from_slice::<Control>(text)
            .ok()
            .and_then(|c| c.kind);
        // An arm frame relays nothing and is always answered: a client that re-arms right
        // after driving must not have it dropped for the rate of its commands.
        if kind.as_deref() == Some("arm") {
            return self.arm().map(Outcome::Reply);
        }
        let within_rate = self.pending.is_none() && self.limiter.check().is_ok();
        if let Some(kind) = kind {
            if !within_rate {
                self.not_relayed += 1;
                return Ok(Outcome::Nothing);
            }
            return Err(ServerFrame::Error {
                error: format!(
                    "unknown frame type `{}`: send DriveCommand frames or {{\"type\": \"arm\"}}",
                    kind.chars().take(40).collect::<String>()
                ),
                seq: frame_seq(text),
            });
        }
        let cmd: DriveCommand = match crate::api::body::decode(text) {
            Ok(cmd) => cmd,
            // Over the rate, a bad frame is dropped like any other (counted, and said once a
            // second), not answered: a flood of them must not become a flood of answers.
            Err(_) if !within_rate => {
                self.not_relayed += 1;
                return Ok(Outcome::Nothing);
            }
            Err(e) => {
                return Err(ServerFrame::Error {
                    error: e.to_string(),
                    seq: frame_seq(text),
                });
            }
        };
        if within_rate {
            self.relay(&cmd).await?;
            return Ok(Outcome::Command);
        }
        // Over the rate: this command waits for the next slot, replacing an older one.
        if self.pending.replace(cmd).is_some() {
            self.not_relayed += 1;
        }
        if pending_at.is_none() {
            *pending_at = self.next_slot().or_else(|| Some(Instant::now()));
        }
        Ok(Outcome::Command)
    }

    /// `None` when a frame may go now (the slot is taken), else when to try again.
    fn next_slot(&self) -> Option<Instant> {
        use governor::clock::Clock;
        match self.limiter.check() {
            Ok(()) => None,
            Err(not_until) => {
                let wait = not_until.wait_time_from(governor::clock::DefaultClock::default().now());
                Some(Instant::now() + wait)
            }
        }
    }

    /// Relays one command; the error frame to answer when refused.
    async fn relay(&mut self, cmd: &DriveCommand) -> Result<(), ServerFrame<'static>> {
        let arming = match self.armed {
            Some(epoch) => Arming::Epoch(epoch),
            // Never armed (connected while e-stopped): every epoch is behind the next one.
            None => Arming::Epoch(u64::MAX),
        };
        match self
            .commander
            .drive(&self.who, self.robot.as_str(), cmd, arming)
            .await
        {
            Ok(_) => {
                self.drove_last = true;
                Ok(())
            }
            Err(e) => Err(ServerFrame::Error {
                error: e.to_string(),
                seq: cmd.seq,
            }),
        }
    }

    /// Arms the socket for the robot's current epoch, unless it is e-stopped.
    fn arm(&mut self) -> Result<ServerFrame<'static>, ServerFrame<'static>> {
        match self.commander.arm(&self.robot) {
            Ok(epoch) => {
                self.armed = Some(epoch);
                Ok(self.arm_frame("armed by the operator".into()))
            }
            Err(e) => Err(ServerFrame::Error {
                error: format!("cannot arm: {e}"),
                seq: None,
            }),
        }
    }

    /// Disarms the socket if the robot's epoch has moved past the one it is armed for; the
    /// frame that says so.
    fn disarm_if_stopped(
        &mut self,
        by: Option<std::sync::Arc<str>>,
    ) -> Option<ServerFrame<'static>> {
        let epoch = self.commander.fleet.command_view(&self.robot)?.estop_epoch;
        let armed = self.armed?;
        if armed == epoch {
            return None;
        }
        self.armed = None;
        self.pending = None;
        // The e-stop stopped the robot and ended the lease: nothing of this socket's to stop.
        self.drove_last = false;
        let who = by.map_or_else(|| "an e-stop".to_owned(), |by| format!("an e-stop by {by}"));
        Some(self.arm_frame(format!(
            "disarmed by {who}: once it is released, send {{\"type\": \"arm\"}} to drive again"
        )))
    }

    fn arm_frame(&self, why: String) -> ServerFrame<'static> {
        ServerFrame::Arm {
            armed: self.armed.is_some(),
            why,
        }
    }

    /// The once-a-second word on frames over the rate, if any were not relayed.
    /// When the next rate-limit notice may go: a period after the last one.
    fn notice_due(&self) -> Instant {
        self.last_notice
            .map_or_else(Instant::now, |at| at + LIMIT_NOTICE_PERIOD)
    }

    fn limit_notice(&mut self) -> Option<ServerFrame<'static>> {
        let now = Instant::now();
        let due = self
            .last_notice
            .is_none_or(|at| now.duration_since(at) >= LIMIT_NOTICE_PERIOD);
        if self.not_relayed == 0 || !due {
            return None;
        }
        let n = std::mem::take(&mut self.not_relayed);
        self.last_notice = Some(now);
        Some(ServerFrame::Error {
            error: format!(
                "rate limit: {n} frames were not relayed (only the newest command is); a socket \
                 may send {FRAME_RATE} frames a second, and 20-50 are plenty for driving"
            ),
            seq: None,
        })
    }

    /// Silence: the robot stopped; the lease given back, except an admin's override, which
    /// holds while its socket is open.
    async fn stop_for_silence(&mut self) {
        let keep = self.who.role == Role::Admin;
        self.stop_if_holding(!keep).await;
    }

    /// One zero command, and the lease given back if `release`, if this socket holds it; the
    /// zero command alone if it drove last and the lease has lapsed since. A lease someone
    /// else has taken is left alone: they are driving now.
    async fn stop_if_holding(&mut self, release: bool) {
        self.pending = None;
        let lease = self.commander.leases.current(&self.robot);
        let holding = lease.as_ref().is_some_and(|l| l.holder.is(&self.who));
        if !(holding || (lease.is_none() && self.drove_last)) {
            return;
        }
        self.drove_last = false;
        if let Err(e) = self.commander.zero(&self.robot, Source::Teleop).await {
            tracing::warn!(
                "teleop: cannot send {} its stop ({e}); its watchdog stops it within its watchdog time",
                self.robot
            );
        }
        if release {
            let me = &self.who;
            self.commander
                .leases
                .release(&self.robot, |holder| holder.is(me));
        }
    }

    fn lease_frame(&self, lease: Option<&Lease>, change: &'static str) -> ServerFrame<'_> {
        ServerFrame::Lease {
            robot: self.robot.as_str(),
            you: lease.is_some_and(|l| l.holder.is(&self.who)),
            lease: lease.map(LeaseView::of),
            change,
        }
    }
}

/// The `seq` of a frame that is refused as a command, if it has a valid one.
fn frame_seq(text: &[u8]) -> Option<u64> {
    #[derive(serde::Deserialize)]
    struct Seq {
        // `17.0` is 17, as in every message.
        #[serde(default, deserialize_with = "proto::message::whole_u64")]
        seq: Option<u64>,
    }
    serde_json::from_slice::<Seq>(text).ok()?.seq
}

/// Sleeps until `at`, or forever when there is no deadline.
async fn sleep_until(at: Option<Instant>) {
    match at {
        Some(at) => tokio::time::sleep_until(at).await,
        None => std::future::pending().await,
    }
}

/// How long one frame may wait for a client that does not read its socket before the socket
/// is closed (and the robot it drove stopped): a stuck send must not hold up the socket's
/// silence stop, lease and e-stop notices.
const STUCK_CLIENT: Duration = Duration::from_secs(1);

async fn send(socket: &mut WebSocket, frame: &ServerFrame<'_>) -> Result<(), axum::Error> {
    // Serialising these plain structs cannot fail; an empty object would still be valid JSON.
    let text = serde_json::to_string(frame).unwrap_or_else(|_| "{}".into());
    match tokio::time::timeout(STUCK_CLIENT, socket.send(Message::Text(text.into()))).await {
        Ok(sent) => sent,
        Err(_) => Err(axum::Error::new(format!(
            "the client read nothing for {} ms",
            STUCK_CLIENT.as_millis()
        ))),
    }
}
