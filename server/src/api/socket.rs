//! What both WebSockets share: the upgrade, with a JSON error when the request is not one, a
//! cap on how many are open (the last ones kept for teleop, so that viewers cannot lock the
//! operators out), small buffers, a frame size limit (a frame over it closes the socket with
//! code 1009), and tracking, so that shutdown waits for every socket to say goodbye.

use crate::api::AppState;
use crate::error::ApiError;
use axum::extract::FromRequestParts;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade, close_code};
use axum::http::request::Parts;
use axum::response::Response;
use std::future::Future;

pub(super) use crate::api::robots::known_robot;

/// A WebSocket upgrade request; anything else is a 400 JSON error.
pub(super) struct Upgrade(WebSocketUpgrade);

impl<S: Send + Sync> FromRequestParts<S> for Upgrade {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        WebSocketUpgrade::from_request_parts(parts, state)
            .await
            .map(Upgrade)
            .map_err(|e| {
                ApiError::BadRequest(format!("this endpoint is a WebSocket: {}", e.body_text()))
            })
    }
}

/// A socket's read buffer, bytes (tungstenite's default is 128 KiB; client frames are small).
const READ_BUFFER: usize = 4 * 1024;
/// A socket's write buffer, bytes, and the most it may hold before sends wait: eight
/// telemetry states with room to spare, and at the most one state of the largest size a robot
/// may publish with its frame header (a frame that does not fit is an error, not a wait).
const WRITE_BUFFER: usize = 16 * 1024;
const MAX_WRITE_BUFFER: usize = proto::MAX_PAYLOAD_BYTES + WRITE_BUFFER;

/// What a socket is for: the cap keeps the last [`teleop_reserve`] sockets for teleop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum SocketKind {
    /// A telemetry viewer.
    Viewer,
    /// An operator's teleop socket.
    Teleop,
}

/// Most sockets kept for teleop out of `max_sockets`: a quarter, at most 32 (an operator
/// needs one per robot driven).
pub(super) fn teleop_reserve(max_sockets: usize) -> usize {
    (max_sockets / 4).min(32)
}

/// Accepts the upgrade and runs `serve` on the socket as a tracked task; frames (and messages)
/// over `frame_limit` bytes close the socket. 503 when [`AppState::max_sockets`] are open, or
/// for a viewer when only the teleop reserve is left.
pub(super) fn upgrade<F, Fut>(
    state: &AppState,
    ws: Upgrade,
    kind: SocketKind,
    frame_limit: usize,
    serve: F,
) -> Result<Response, ApiError>
where
    F: FnOnce(WebSocket) -> Fut + Send + 'static,
    Fut: Future<Output = ()> + Send + 'static,
{
    let cap = match kind {
        SocketKind::Teleop => state.max_sockets,
        SocketKind::Viewer => state.max_sockets - teleop_reserve(state.max_sockets),
    };
    // The socket counts from before its check until it closes, so upgrades on their way
    // (answered, not yet upgraded) count too, and concurrent ones cannot overshoot the cap:
    // each sees the others' tokens.
    let counted = state.sockets.token();
    if state.sockets.len() > cap {
        return Err(ApiError::Unavailable(format!(
            "too many WebSockets open ({} of {}; the last {} are kept for teleop): close some, \
             or raise http.max_websockets",
            state.sockets.len() - 1,
            state.max_sockets,
            teleop_reserve(state.max_sockets)
        )));
    }
    Ok(ws
        .0
        .read_buffer_size(READ_BUFFER)
        .write_buffer_size(WRITE_BUFFER)
        .max_write_buffer_size(MAX_WRITE_BUFFER)
        .max_message_size(frame_limit)
        .max_frame_size(frame_limit)
        .on_upgrade(move |socket| async move {
            serve(socket).await;
            drop(counted);
        }))
}

/// Ends a socket whose read failed: a frame over the limit gets the close code 1009 ("message
/// too big") before the connection goes, anything else just ends it.
pub(super) async fn close_for(socket: &mut WebSocket, error: axum::Error) {
    let too_big = error
        .into_inner()
        .downcast::<tungstenite::Error>()
        .is_ok_and(|e| matches!(*e, tungstenite::Error::Capacity(_)));
    if too_big {
        let frame = CloseFrame {
            code: close_code::SIZE,
            reason: "frame too large".into(),
        };
        // A client that takes nothing must not hold the socket's task (and its robot's stop)
        // with the close frame.
        let _ =
            tokio::time::timeout(CLOSE_PATIENCE, socket.send(Message::Close(Some(frame)))).await;
    }
}

/// How often the server pings a socket's client, and how long it may stay without a word (a
/// pong, any frame) before it is taken for gone and its socket closed: a client that vanished
/// (a laptop shut, a cable pulled) is noticed in seconds, not when TCP gives up minutes later,
/// and its socket lets go of what it held (a slot, a lease, an admin's above all).
pub(super) const PING_EVERY: std::time::Duration = std::time::Duration::from_secs(5);
/// See [`PING_EVERY`].
pub(super) const SILENT_CLIENT: std::time::Duration = std::time::Duration::from_secs(15);

/// When a socket's client was last heard from, and when to ping it next.
pub(super) struct Liveness {
    heard: tokio::time::Instant,
    ping: tokio::time::Interval,
}

impl Liveness {
    pub(super) fn new() -> Self {
        let now = tokio::time::Instant::now();
        let mut ping = tokio::time::interval_at(now + PING_EVERY, PING_EVERY);
        ping.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        Self { heard: now, ping }
    }

    /// The client said something (any message, a pong included).
    pub(super) fn heard(&mut self) {
        self.heard = tokio::time::Instant::now();
    }

    /// Waits for the next ping: the ping to send, or `None` when the client has been silent
    /// for [`SILENT_CLIENT`] (close its socket).
    pub(super) async fn tick(&mut self) -> Option<Message> {
        self.ping.tick().await;
        (self.heard.elapsed() < SILENT_CLIENT).then(|| Message::Ping(axum::body::Bytes::new()))
    }
}

/// How long a close frame may wait for a client that takes nothing.
pub(super) const CLOSE_PATIENCE: std::time::Duration = std::time::Duration::from_secs(1);
