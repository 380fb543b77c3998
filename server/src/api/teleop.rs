//! `GET /api/robots/{id}/teleop`: a person drives one robot over a WebSocket.
//!
//! The client sends `DriveCommand` JSON text frames; each is relayed at once (source `teleop`)
//! through the same path as the HTTP API ([`crate::command::Commander`]). The server sends:
//! - `{"type": "lease", "robot", "lease": {"holder", "source", "expires_ns"} | null, "you",
//!   "change"}` on connecting and on every change of the robot's lease (`you`: whether this
//!   socket holds it);
//! - `{"type": "error", "error", "seq"}` for each refused frame (malformed JSON, bad values,
//!   another holder, e-stop, offline), after which the socket keeps working; `seq` echoes the
//!   frame's own when it has one, even if the rest of it is refused.
//!
//! Each socket is its own lease claimant, even when two are opened with the same token: the
//! second one cannot drive while the first holds the lease, and closing it stops nothing.
//!
//! Safety: when the socket closes, breaks, or no valid command has come for [`SILENCE`], the
//! server sends the robot one zero command (waiting out congestion) and releases the lease, if
//! this socket holds it, or if it drove last and the lease has lapsed meanwhile (a lease time
//! shorter than the silence). The agent's watchdog is the second line of defence.

use crate::api::AppState;
use crate::api::robots::LeaseView;
use crate::api::socket::{Upgrade, known_robot, upgrade};
use crate::auth::{Caller, Role, check_origin};
use crate::command::Commander;
use crate::error::{ApiError, ErrorBody};
use crate::lease::{ChangeKind, Claimant, Lease, LeaseChange};
use axum::extract::ws::{Message, WebSocket};
use axum::extract::{Path, State};
use axum::http::HeaderMap;
use axum::response::Response;
use proto::{DriveCommand, RobotId, Source};
use serde::Serialize;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use tokio::sync::broadcast;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

/// Silence from the client after which the robot is stopped and the lease released.
pub const SILENCE: Duration = Duration::from_millis(500);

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
    Error {
        error: String,
        seq: Option<u64>,
    },
}

fn lease_view(lease: &Lease) -> LeaseView {
    LeaseView {
        holder: lease.holder.name.to_string(),
        source: lease.holder.source.as_str().to_owned(),
        expires_ns: lease.expires_ns,
    }
}

fn change_name(kind: &ChangeKind) -> &'static str {
    match kind {
        ChangeKind::Granted => "granted",
        ChangeKind::TakenFrom(_) => "taken",
        ChangeKind::SourceChanged => "source",
        ChangeKind::Released => "released",
        ChangeKind::Expired => "expired",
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
        (status = 101, description = "WebSocket: DriveCommand frames in; lease and error frames out"),
        (status = 400, description = "not a WebSocket request", body = ErrorBody),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low, or page of another site (Origin)", body = ErrorBody),
        (status = 404, description = "unknown robot", body = ErrorBody),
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
    let session = Teleop {
        who: Claimant {
            name: caller.name,
            role: caller.role,
            source: Source::Teleop,
            connection: Some(CONNECTIONS.fetch_add(1, Ordering::Relaxed)),
        },
        drove_last: false,
        changes: state.commander.leases.subscribe(),
        commander: state.commander.clone(),
        robot,
    };
    let stop = state.stop.clone();
    Ok(upgrade(&state, ws, TELEOP_FRAME_LIMIT, move |socket| {
        session.serve(socket, stop)
    }))
}

/// One teleop socket.
struct Teleop {
    who: Claimant,
    /// Whether a command of this socket is the newest one it relayed and no stop followed.
    drove_last: bool,
    robot: RobotId,
    commander: Commander,
    changes: broadcast::Receiver<LeaseChange>,
}

impl Teleop {
    async fn serve(mut self, mut socket: WebSocket, stop: CancellationToken) {
        let current = self.commander.leases.current(&self.robot);
        let hello = self.lease_frame(current.as_ref(), "current");
        if send(&mut socket, &hello).await.is_err() {
            return;
        }
        // When the robot is stopped for silence; `None` while no command is in force.
        let mut silence_at: Option<Instant> = None;
        loop {
            tokio::select! {
                () = stop.cancelled() => {
                    let _ = socket.send(Message::Close(None)).await;
                    break;
                }
                incoming = socket.recv() => match incoming {
                    None | Some(Err(_)) | Some(Ok(Message::Close(_))) => break,
                    Some(Ok(Message::Text(text))) => {
                        match self.command(text.as_bytes()).await {
                            Ok(()) => {
                                self.drove_last = true;
                                silence_at = Some(Instant::now() + SILENCE);
                            }
                            Err(frame) => {
                                if send(&mut socket, &frame).await.is_err() {
                                    break;
                                }
                            }
                        }
                    }
                    Some(Ok(Message::Binary(_))) => {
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
                () = sleep_until(silence_at) => {
                    silence_at = None;
                    self.stop_if_holding().await;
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
        self.stop_if_holding().await;
    }

    /// Relays one frame; the error frame to answer when refused.
    async fn command(&self, text: &[u8]) -> Result<(), ServerFrame<'static>> {
        let cmd: DriveCommand = crate::api::body::decode(text).map_err(|e| ServerFrame::Error {
            error: e.to_string(),
            seq: frame_seq(text),
        })?;
        self.commander
            .drive(&self.who, self.robot.as_str(), &cmd)
            .await
            .map(|_| ())
            .map_err(|e| ServerFrame::Error {
                error: e.to_string(),
                seq: cmd.seq,
            })
    }

    /// One zero command and the lease given back, if this socket holds it; the zero command
    /// alone if it drove last and the lease has lapsed since. A lease someone else has taken
    /// is left alone: they are driving now.
    async fn stop_if_holding(&mut self) {
        let lease = self.commander.leases.current(&self.robot);
        let holding = lease.as_ref().is_some_and(|l| l.holder.is(&self.who));
        if !(holding || (lease.is_none() && self.drove_last)) {
            return;
        }
        self.drove_last = false;
        if let Err(e) = self.commander.zero(&self.robot, Source::Teleop).await {
            eprintln!("teleop: cannot stop {}: {e}", self.robot);
        }
        let me = &self.who;
        self.commander
            .leases
            .release(&self.robot, |holder| holder.is(me));
    }

    fn lease_frame(&self, lease: Option<&Lease>, change: &'static str) -> ServerFrame<'_> {
        ServerFrame::Lease {
            robot: self.robot.as_str(),
            you: lease.is_some_and(|l| l.holder.is(&self.who)),
            lease: lease.map(lease_view),
            change,
        }
    }
}

/// The `seq` of a frame that is refused as a command, if it has a valid one.
fn frame_seq(text: &[u8]) -> Option<u64> {
    #[derive(serde::Deserialize)]
    struct Seq {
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

async fn send(socket: &mut WebSocket, frame: &ServerFrame<'_>) -> Result<(), axum::Error> {
    // Serialising these plain structs cannot fail; an empty object would still be valid JSON.
    let text = serde_json::to_string(frame).unwrap_or_else(|_| "{}".into());
    socket.send(Message::Text(text.into())).await
}
