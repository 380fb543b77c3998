//! What both WebSockets share: the upgrade, with a JSON error when the request is not one, a
//! frame size limit, and tracking, so that shutdown waits for every socket to say goodbye.

use crate::api::AppState;
use crate::error::ApiError;
use axum::extract::FromRequestParts;
use axum::extract::ws::{WebSocket, WebSocketUpgrade};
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

/// Accepts the upgrade and runs `serve` on the socket as a tracked task; frames (and messages)
/// over `frame_limit` bytes close the socket.
pub(super) fn upgrade<F, Fut>(
    state: &AppState,
    ws: Upgrade,
    frame_limit: usize,
    serve: F,
) -> Response
where
    F: FnOnce(WebSocket) -> Fut + Send + 'static,
    Fut: Future<Output = ()> + Send + 'static,
{
    let sockets = state.sockets.clone();
    ws.0.max_message_size(frame_limit)
        .max_frame_size(frame_limit)
        .on_upgrade(move |socket| sockets.track_future(serve(socket)))
}
