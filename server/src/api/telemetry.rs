//! `GET /api/robots/{id}/telemetry`: a WebSocket that sends each `RobotState` of one robot as a
//! JSON text frame, from the fan-out hub. A viewer too slow for its socket loses its oldest
//! frames (counted in `GET /api/stats`); the others and the relay do not notice.

use crate::api::AppState;
use crate::api::socket::{Upgrade, close_for, known_robot, upgrade};
use crate::auth::{Caller, Role, check_origin};
use crate::error::{ApiError, ErrorBody};
use crate::fanout::Viewer;
use axum::extract::ws::{Message, WebSocket};
use axum::extract::{Path, State};
use axum::http::HeaderMap;
use axum::response::Response;
use tokio_util::sync::CancellationToken;

/// How long one frame may wait for a viewer's socket before the viewer is dropped.
const STUCK_VIEWER: std::time::Duration = std::time::Duration::from_secs(5);

/// Largest frame a viewer may send (viewers only listen; this bounds what is read).
const VIEWER_FRAME_LIMIT: usize = 1024;

/// Watch one robot's states live.
#[utoipa::path(
    get,
    path = "/api/robots/{id}/telemetry",
    tag = "fleet",
    security(("bearer" = [])),
    params(
        ("id" = String, Path, description = "robot id"),
        ("token" = Option<String>, Query, description = "the token, for browsers (they cannot set headers on WebSockets)"),
    ),
    responses(
        (status = 101, description = "WebSocket: one RobotState JSON text frame per state"),
        (status = 400, description = "not a WebSocket request", body = ErrorBody),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "page of another site (Origin)", body = ErrorBody),
        (status = 404, description = "unknown robot", body = ErrorBody),
        (status = 503, description = "too many WebSockets open", body = ErrorBody),
    )
)]
pub(super) async fn telemetry(
    caller: Caller,
    State(state): State<AppState>,
    Path(robot): Path<String>,
    headers: HeaderMap,
    ws: Upgrade,
) -> Result<Response, ApiError> {
    caller.require(Role::Viewer)?;
    check_origin(&headers, &state.allowed_origins)?;
    let id = known_robot(&state, &robot)?;
    let viewer = state.fanout.watch(&id);
    let stop = state.stop.clone();
    upgrade(
        &state,
        ws,
        super::socket::SocketKind::Viewer,
        VIEWER_FRAME_LIMIT,
        move |socket| watch(socket, viewer, stop),
    )
}

/// Forwards frames until the viewer leaves or the server stops.
async fn watch(mut socket: WebSocket, mut viewer: Viewer, stop: CancellationToken) {
    let mut live = super::socket::Liveness::new();
    loop {
        tokio::select! {
            ping = live.tick() => {
                // A viewer gone silent frees its slot (its robot may send nothing meanwhile).
                let Some(ping) = ping else { break };
                if !matches!(tokio::time::timeout(STUCK_VIEWER, socket.send(ping)).await, Ok(Ok(()))) {
                    break;
                }
            }
            () = stop.cancelled() => {
                // Best effort: the viewer may be gone already, or take nothing.
                let _ = tokio::time::timeout(
                    super::socket::CLOSE_PATIENCE,
                    socket.send(Message::Close(None)),
                )
                .await;
                break;
            }
            frame = viewer.next() => {
                let Some(frame) = frame else { break };
                // A viewer whose socket takes no data for this long is gone; it must not hold
                // its task (and shutdown) forever.
                match tokio::time::timeout(STUCK_VIEWER, socket.send(Message::Text(frame))).await {
                    Ok(Ok(())) => {}
                    Ok(Err(_)) => break,
                    Err(_) => {
                        viewer.abandon();
                        break;
                    }
                }
            }
            incoming = socket.recv() => match incoming.inspect(|m| if m.is_ok() { live.heard() }) {
                None | Some(Ok(Message::Close(_))) => break,
                Some(Err(e)) => {
                    close_for(&mut socket, e).await;
                    break;
                }
                // Viewers have nothing to say; pings are answered by the socket itself.
                Some(Ok(_)) => {}
            },
        }
    }
}
