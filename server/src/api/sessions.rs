//! Session logs over HTTP: the list (`GET /api/sessions`) and each file, streamed from disk
//! (`GET /api/sessions/{id}/mcap`), also while it is being recorded.

use crate::auth::{Caller, Role};
use crate::error::{ApiError, ErrorBody};
use crate::recorder::{SessionInfo, Sessions, is_session_id};
use axum::Json;
use axum::body::Body;
use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use tokio::io::AsyncReadExt;

/// Media type of a session download. MCAP has no registered type; `octet-stream` makes every
/// client treat it as a file to save.
pub const MCAP_CONTENT_TYPE: &str = "application/octet-stream";
/// Read size of a download, bytes.
const DOWNLOAD_CHUNK_BYTES: usize = 64 * 1024;
/// How long a request in the first moments after start-up waits for the data directory's
/// sessions to be indexed.
const INDEX_PATIENCE: std::time::Duration = std::time::Duration::from_secs(5);

/// One session in `GET /api/sessions`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, utoipa::ToSchema)]
pub struct SessionSummary {
    /// Session id, e.g. `sim-1-20251214T081320Z`: the `{id}` of its download.
    pub id: String,
    /// The robot recorded.
    pub robot: String,
    /// When it opened, ns since the Unix epoch.
    pub start_ns: u64,
    /// When it closed, ns since the Unix epoch; `null` while recording.
    pub end_ns: Option<u64>,
    /// Size of the file a download gets now, bytes.
    pub bytes: u64,
    /// Messages in it, on every channel.
    pub messages: u64,
}

impl From<SessionInfo> for SessionSummary {
    fn from(info: SessionInfo) -> Self {
        Self {
            id: info.id,
            robot: info.robot.to_string(),
            start_ns: info.start_ns,
            end_ns: info.end_ns,
            bytes: info.bytes,
            messages: info.messages,
        }
    }
}

/// Every session recorded into the data directory (this run's and earlier ones'), oldest first.
#[utoipa::path(
    get,
    path = "/api/sessions",
    tag = "sessions",
    security(("bearer" = [])),
    responses(
        (status = 200, description = "every session", body = [SessionSummary]),
        (status = 401, description = "no or bad token", body = ErrorBody),
    )
)]
pub(super) async fn list_sessions(
    caller: Caller,
    State(sessions): State<Sessions>,
) -> Result<Json<Vec<SessionSummary>>, ApiError> {
    caller.require(Role::Viewer)?;
    sessions.wait_indexed(INDEX_PATIENCE).await;
    Ok(Json(
        sessions
            .list()
            .into_iter()
            .map(SessionSummary::from)
            .collect(),
    ))
}

/// A session's MCAP file. While the session is recording, the file up to its last flush (at
/// most a second old): complete records, readable by any MCAP reader that reads without a
/// summary.
#[utoipa::path(
    get,
    path = "/api/sessions/{id}/mcap",
    tag = "sessions",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "session id, from GET /api/sessions")),
    responses(
        (status = 200, description = "the MCAP file", content_type = "application/octet-stream"),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 404, description = "unknown session", body = ErrorBody),
    )
)]
pub(super) async fn session_mcap(
    caller: Caller,
    State(sessions): State<Sessions>,
    Path(session_id): Path<String>,
) -> Result<Response, ApiError> {
    caller.require(Role::Viewer)?;
    sessions.wait_indexed(INDEX_PATIENCE).await;
    // Only ids in the index lead to a file; the check first keeps odd strings out of the
    // lookup and the error message.
    let info = is_session_id(&session_id)
        .then(|| sessions.get(&session_id))
        .flatten()
        .ok_or_else(|| ApiError::UnknownSession(shown(&session_id)))?;
    let file = tokio::fs::File::open(&info.path).await.map_err(|e| {
        eprintln!(
            "sessions: {} is indexed but {} cannot be opened: {e}",
            info.id,
            info.path.display()
        );
        ApiError::UnknownSession(info.id.clone())
    })?;
    // The indexed size: while recording it ends at the last flush, so a reader never sees a
    // chunk being written. (Never more than the file holds, or the length header would lie.)
    let on_disk = file.metadata().await.map_or(0, |m| m.len());
    let bytes = info.bytes.min(on_disk);
    let stream =
        tokio_util::io::ReaderStream::with_capacity(file.take(bytes), DOWNLOAD_CHUNK_BYTES);
    Ok((
        [
            (header::CONTENT_TYPE, MCAP_CONTENT_TYPE.to_owned()),
            (header::CONTENT_LENGTH, bytes.to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{}.mcap\"", info.id),
            ),
        ],
        Body::from_stream(stream),
    )
        .into_response())
}

/// A caller's id as it may appear in an error: only safe characters, at most 100 of them.
fn shown(session_id: &str) -> String {
    session_id
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == '_')
        .take(crate::recorder::index::SESSION_ID_MAX_LEN)
        .collect()
}
