//! Session logs over HTTP: the list (`GET /api/sessions`) and each file, streamed from disk
//! (`GET /api/sessions/{id}/mcap`), also while it is being recorded.
//!
//! A download needs the `Authorization` header, or a signed link from
//! `POST /api/sessions/{id}/link`: the URL carries no token, only the session, an expiry a
//! minute away and an HMAC-SHA256 of both under a key the server draws at start-up, so a link
//! that leaks into a log or a history opens that one file, briefly, and nothing else.

use crate::auth::{Caller, Role};
use crate::error::{ApiError, ErrorBody};
use crate::recorder::{SessionInfo, Sessions, is_session_id};
use axum::Json;
use axum::body::Body;
use axum::extract::{Path, Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use proto::log::Visit;
use serde::Serialize;
use tokio::io::{AsyncReadExt, AsyncSeekExt};

/// Media type of a session download. MCAP has no registered type; `octet-stream` makes every
/// client treat it as a file to save.
pub const MCAP_CONTENT_TYPE: &str = "application/octet-stream";
/// Read size of a download, bytes.
const DOWNLOAD_CHUNK_BYTES: usize = 64 * 1024;
/// How long a request in the first moments after start-up waits for the data directory's
/// sessions to be indexed.
const INDEX_PATIENCE: std::time::Duration = std::time::Duration::from_secs(5);

/// How long a signed download link works.
pub const LINK_LIFETIME: std::time::Duration = std::time::Duration::from_secs(60);

/// The server's key for download links, drawn at start-up (links die with the server).
#[derive(Clone)]
pub struct LinkKey(std::sync::Arc<ring::hmac::Key>);

impl std::fmt::Debug for LinkKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LinkKey(..)")
    }
}

impl LinkKey {
    /// A fresh random key.
    pub fn generate() -> Result<Self, crate::config::ConfigError> {
        let rng = ring::rand::SystemRandom::new();
        ring::hmac::Key::generate(ring::hmac::HMAC_SHA256, &rng)
            .map(|k| Self(std::sync::Arc::new(k)))
            .map_err(|_| {
                crate::config::ConfigError::Random("no randomness for the link key".into())
            })
    }

    fn message(session: &str, expires: u64) -> String {
        format!("{session}\n{expires}")
    }

    /// The signature of a link to `session` that works until `expires` (s since the epoch).
    pub fn sign(&self, session: &str, expires: u64) -> String {
        hex::encode(ring::hmac::sign(
            &self.0,
            Self::message(session, expires).as_bytes(),
        ))
    }

    /// Whether `sig` signs `session` until `expires`, and `expires` is still ahead of `now`.
    pub fn verify(&self, session: &str, expires: u64, sig: &str, now: u64) -> bool {
        let Ok(sig) = hex::decode(sig) else {
            return false;
        };
        expires >= now
            && expires <= now + LINK_LIFETIME.as_secs()
            && ring::hmac::verify(&self.0, Self::message(session, expires).as_bytes(), &sig).is_ok()
    }
}

/// A signed link's query.
#[derive(Debug, serde::Deserialize)]
pub(super) struct Signed {
    expires: Option<u64>,
    sig: Option<String>,
}

/// The answer of `POST /api/sessions/{id}/link`.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct DownloadLink {
    /// The download's path and query, to open as is (no token needed).
    pub url: String,
    /// Until when it works, ns since the Unix epoch.
    pub expires_ns: u64,
}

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
    /// The mission it belongs to (`POST /api/robots/{id}/mission`), or `null`.
    pub mission: Option<String>,
    /// Its place in its chain, from 1: a session split by size or duration, or cut by the robot
    /// going offline during a mission, goes on in the next part.
    pub part: u32,
    /// The session it continues (the previous part), or `null` for the first.
    pub previous: Option<String>,
    /// Whether the file, cut off by a crash before this start-up, is being rewritten into a
    /// finished one; until then `bytes` and `messages` are what it holds as it is.
    pub recovering: bool,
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
            mission: info.mission,
            part: info.part,
            previous: info.previous,
            recovering: info.recovering,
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

/// A session's MCAP file, with the `Authorization` header or by a signed link. While the
/// session is recording, the file up to its last flush (at most a second old); a file cut off
/// by a crash, up to its last complete record: complete records, readable by any MCAP reader
/// that reads without a summary.
#[utoipa::path(
    get,
    path = "/api/sessions/{id}/mcap",
    tag = "sessions",
    security(("bearer" = [])),
    params(
        ("id" = String, Path, description = "session id, from GET /api/sessions"),
        ("expires" = Option<u64>, Query, description = "of a signed link (POST /api/sessions/{id}/link): until when, s since the epoch"),
        ("sig" = Option<String>, Query, description = "of a signed link: its signature"),
    ),
    responses(
        (status = 200, description = "the MCAP file", content_type = "application/octet-stream"),
        (status = 206, description = "one byte range of it (`Range: bytes=a-b`)", content_type = "application/octet-stream"),
        (status = 416, description = "a range beyond the file", body = ErrorBody),
        (status = 400, description = "a malformed query parameter", body = ErrorBody),
        (status = 401, description = "no or bad token, or a bad or expired signed link", body = ErrorBody),
        (status = 404, description = "unknown session", body = ErrorBody),
        (status = 503, description = "the file cannot be read", body = ErrorBody),
    )
)]
pub(super) async fn session_mcap(
    caller: Result<Caller, ApiError>,
    State(state): State<crate::api::AppState>,
    Path(session_id): Path<String>,
    Query(signed): Query<Signed>,
    headers: axum::http::HeaderMap,
) -> Result<Response, ApiError> {
    let range = headers
        .get(header::RANGE)
        .and_then(|v| v.to_str().ok())
        .map(str::to_owned);
    let sessions = &state.sessions;
    match (caller, signed.expires, signed.sig) {
        (Ok(caller), _, _) => caller.require(Role::Viewer)?,
        (Err(_), Some(expires), Some(sig))
            if state.link_key.verify(&session_id, expires, &sig, now_s()) => {}
        (Err(_), Some(_), Some(_)) => {
            return Err(ApiError::Unauthorized);
        }
        (Err(e), _, _) => return Err(e),
    }
    sessions.wait_indexed(INDEX_PATIENCE).await;
    // Only ids in the index lead to a file; the check first keeps odd strings out of the
    // lookup and the error message.
    // Opened with its entry, so that `bytes` describes this very file even if a recovery
    // replaces it meanwhile (a local open; the reads are async).
    let (info, opened) = is_session_id(&session_id)
        .then(|| sessions.open(&session_id))
        .flatten()
        .ok_or_else(|| ApiError::UnknownSession(shown(&session_id)))?;
    let file = opened.map(tokio::fs::File::from_std).map_err(|e| {
        tracing::warn!(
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
    // One byte range, for readers that seek by the file's index (206); several ranges are
    // answered whole (200), as RFC 9110 allows; an unsatisfiable one is 416.
    let range = match range.as_deref().map(|r| byte_range(r, bytes)) {
        None | Some(Ok(None)) => None,
        Some(Ok(Some(range))) => Some(range),
        Some(Err(())) => {
            return Ok((
                axum::http::StatusCode::RANGE_NOT_SATISFIABLE,
                [
                    (header::CONTENT_RANGE, format!("bytes */{bytes}")),
                    (header::CONTENT_TYPE, "application/json".to_owned()),
                    (header::ACCEPT_RANGES, "bytes".to_owned()),
                ],
                format!(r#"{{"error": "range not satisfiable: the file has {bytes} bytes now"}}"#),
            )
                .into_response());
        }
    };
    let disposition = format!("attachment; filename=\"{}.mcap\"", info.id);
    let mut file = file;
    let (status, start, length) = match &range {
        Some(r) => (
            axum::http::StatusCode::PARTIAL_CONTENT,
            *r.start(),
            r.end() - r.start() + 1,
        ),
        None => (axum::http::StatusCode::OK, 0, bytes),
    };
    if start > 0 {
        file.seek(std::io::SeekFrom::Start(start))
            .await
            .map_err(|e| ApiError::Unavailable(format!("cannot read {}: {e}", info.id)))?;
    }
    let stream =
        tokio_util::io::ReaderStream::with_capacity(file.take(length), DOWNLOAD_CHUNK_BYTES);
    let mut response = (
        status,
        [
            (header::CONTENT_TYPE, MCAP_CONTENT_TYPE.to_owned()),
            (header::CONTENT_LENGTH, length.to_string()),
            (header::ACCEPT_RANGES, "bytes".to_owned()),
            (header::CONTENT_DISPOSITION, disposition),
        ],
        Body::from_stream(stream),
    )
        .into_response();
    if let Some(r) = range
        && let Ok(value) = format!("bytes {}-{}/{bytes}", r.start(), r.end()).parse()
    {
        response.headers_mut().insert(header::CONTENT_RANGE, value);
    }
    Ok(response)
}

/// The one byte range a `Range` header asks of a file of `len` bytes: `Ok(None)` to answer
/// whole (several ranges, or a header that is not a byte range), `Err` when unsatisfiable.
/// A suffix longer than the file is the whole file (RFC 9110, 14.1.2).
fn byte_range(header: &str, len: u64) -> Result<Option<std::ops::RangeInclusive<u64>>, ()> {
    use http_range_header::StartPosition;
    let Ok(mut parsed) = http_range_header::parse_range_header(header) else {
        return Ok(None);
    };
    let [one] = parsed.ranges.as_mut_slice() else {
        return Ok(None);
    };
    // No byte of an empty file is a range of it (RFC 9110: unsatisfiable).
    if len == 0 {
        return Err(());
    }
    if let StartPosition::FromLast(n) = one.start
        && n > len
        && len > 0
    {
        one.start = StartPosition::Index(0);
    }
    let ranges = parsed.validate(len).map_err(|_| ())?;
    Ok(ranges.first().cloned())
}

/// The session's file, if the id is indexed (404 otherwise).
async fn session_file(
    sessions: &Sessions,
    session_id: &str,
) -> Result<crate::recorder::SessionInfo, ApiError> {
    sessions.wait_indexed(INDEX_PATIENCE).await;
    is_session_id(session_id)
        .then(|| sessions.get(session_id))
        .flatten()
        .ok_or_else(|| ApiError::UnknownSession(shown(session_id)))
}

/// Review reads of whole files running at once; more wait their turn. Tokio's blocking pool
/// also carries the e-stop puts (`relay.rs`), so the reads must never fill it, and each read
/// holds a window of a session in memory.
const REVIEW_READS: usize = 4;
static READING: tokio::sync::Semaphore = tokio::sync::Semaphore::const_new(REVIEW_READS);

/// Runs a file read off the async runtime, at most [`REVIEW_READS`] at once. The read holds
/// its turn itself: a client that goes away drops this future, not the read, which runs on
/// to its end.
async fn off_runtime<T: Send + 'static>(
    read: impl FnOnce() -> Result<T, String> + Send + 'static,
) -> Result<T, ApiError> {
    let turn = READING
        .acquire()
        .await
        .map_err(|e| ApiError::Unavailable(format!("the session reader is closed: {e}")))?;
    tokio::task::spawn_blocking(move || {
        let _turn = turn;
        read()
    })
    .await
    .map_err(|e| ApiError::Unavailable(format!("the session reader failed: {e}")))?
    .map_err(ApiError::Unavailable)
}

/// `GET /api/sessions/{id}/summary`'s answer: [`crate::logtool::Summary`] with the session.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct SessionReview {
    /// The session id.
    pub id: String,
    /// Whether it is still being recorded (the figures are up to its last flush).
    pub recording: bool,
    /// The figures, as `msmr-server log summary` prints them.
    #[serde(flatten)]
    pub summary: crate::logtool::Summary,
}

/// The session's figures: duration, distance, modes, joints, the rear's cross-track error
/// while moving, commands by source, events by kind; the same numbers as
/// `msmr-server log summary`, from one implementation. Finished sessions are read once.
#[utoipa::path(
    get,
    path = "/api/sessions/{id}/summary",
    tag = "sessions",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "session id, from GET /api/sessions")),
    responses(
        (status = 200, description = "the figures", body = SessionReview),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 404, description = "unknown session", body = ErrorBody),
        (status = 503, description = "the file cannot be read", body = ErrorBody),
    )
)]
pub(super) async fn session_summary(
    caller: Caller,
    State(state): State<crate::api::AppState>,
    Path(session_id): Path<String>,
) -> Result<axum::Json<SessionReview>, ApiError> {
    caller.require(Role::Viewer)?;
    let info = session_file(&state.sessions, &session_id).await?;
    let recording = info.recording();
    if !recording && let Some(cached) = state.summaries.get(&info.id, info.bytes) {
        return Ok(axum::Json(cached));
    }
    let path = info.path.clone();
    let summary = if recording {
        // Read on from where the last summary of this recording stopped, up to its last flush.
        let mut growing = state.growing.get(&info.id);
        let end = info.bytes;
        let (summary, growing) = off_runtime(move || {
            growing
                .read_on(&path, end)
                .map(|summary| (summary, growing))
                .map_err(|e| e.to_string())
        })
        .await
        .inspect_err(|_| state.growing.forget(&info.id))?;
        state.growing.keep(&info.id, growing);
        summary
    } else {
        state.growing.forget(&info.id);
        off_runtime(move || crate::logtool::summarize(&path).map_err(|e| e.to_string())).await?
    };
    let review = SessionReview {
        id: info.id.clone(),
        recording,
        summary,
    };
    if !recording {
        state.summaries.put(&info.id, info.bytes, review.clone());
    }
    Ok(axum::Json(review))
}

/// A track window's query.
#[derive(Debug, serde::Deserialize)]
pub(super) struct Window {
    from_ns: Option<u64>,
    to_ns: Option<u64>,
    max_points: Option<usize>,
}

/// The session's states as columns over a time window, decimated to `max_points` rows by
/// min/max buckets (poses stay real samples; every other column keeps each bucket's minimum and
/// maximum, so no spike disappears).
#[utoipa::path(
    get,
    path = "/api/sessions/{id}/track",
    tag = "sessions",
    security(("bearer" = [])),
    params(
        ("id" = String, Path, description = "session id, from GET /api/sessions"),
        ("from_ns" = Option<u64>, Query, description = "window start, log time ns (default: the session's start)"),
        ("to_ns" = Option<u64>, Query, description = "window end, log time ns (default: its end)"),
        ("max_points" = Option<usize>, Query, description = "most rows (default 2000, at most 20000)"),
    ),
    responses(
        (status = 200, description = "the columns", body = crate::review::Track),
        (status = 400, description = "a malformed query parameter", body = ErrorBody),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 404, description = "unknown session", body = ErrorBody),
        (status = 503, description = "the file cannot be read", body = ErrorBody),
    )
)]
pub(super) async fn session_track(
    caller: Caller,
    State(state): State<crate::api::AppState>,
    Path(session_id): Path<String>,
    Query(window): Query<Window>,
) -> Result<axum::Json<crate::review::Track>, ApiError> {
    caller.require(Role::Viewer)?;
    let info = session_file(&state.sessions, &session_id).await?;
    let points = window.max_points.unwrap_or(crate::review::DEFAULT_POINTS);
    // The overview of a finished session (what the review page opens with) is read once.
    let overview = !info.recording()
        && window.from_ns.is_none()
        && window.to_ns.is_none()
        && points == crate::review::DEFAULT_POINTS;
    if overview && let Some(track) = state.overviews.get(&info.id, info.bytes) {
        return Ok(axum::Json((*track).clone()));
    }
    let path = info.path.clone();
    // The tail of a recording is read on from where an earlier read of it stopped.
    let end = info.bytes;
    let mark = window
        .from_ns
        .filter(|_| info.recording())
        .and_then(|from| Some((from, state.growing.mark_before(&info.id, end, from)?)));
    let track = off_runtime(move || {
        match &mark {
            Some((from, mark)) => {
                crate::review::track_on(&path, mark, end, *from, window.to_ns, points)
            }
            _ => crate::review::track(&path, window.from_ns, window.to_ns, points),
        }
        .map_err(|e| e.to_string())
    })
    .await?;
    if overview {
        state
            .overviews
            .put(&info.id, info.bytes, std::sync::Arc::new(track.clone()));
    }
    Ok(axum::Json(track))
}

/// Every event and mark of the session, on the track's time axis.
#[utoipa::path(
    get,
    path = "/api/sessions/{id}/events",
    tag = "sessions",
    security(("bearer" = [])),
    params(
        ("id" = String, Path, description = "session id, from GET /api/sessions"),
        ("offset" = Option<u64>, Query, description = "events to leave out from the start (default 0), of those `kinds` and the window select: a page that holds a recording session's first N events asks for the rest with offset=N"),
        ("kinds" = Option<String>, Query, description = "only these kinds, comma-separated (e.g. `mark,estop`; default, or naming none, every kind)"),
        ("from_ns" = Option<u64>, Query, description = "only events at or after this log time, ns (default: the session's start)"),
        ("to_ns" = Option<u64>, Query, description = "only events at or before this log time, ns (default: its end; before from_ns, none)"),
    ),
    responses(
        (status = 200, description = "the events, in order", body = [crate::review::EventRow]),
        (status = 400, description = "a malformed query parameter", body = ErrorBody),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 404, description = "unknown session", body = ErrorBody),
        (status = 503, description = "the file cannot be read", body = ErrorBody),
    )
)]
pub(super) async fn session_events(
    caller: Caller,
    State(state): State<crate::api::AppState>,
    Path(session_id): Path<String>,
    Query(query): Query<EventsQuery>,
) -> Result<Response, ApiError> {
    caller.require(Role::Viewer)?;
    let info = session_file(&state.sessions, &session_id).await?;
    let path = info.path.clone();
    let kinds = query.kinds();
    let offset = query.offset.unwrap_or(0);
    // A window that ends before it begins holds nothing, as a track's does.
    let window = (query.from_ns.unwrap_or(0), query.to_ns.unwrap_or(u64::MAX));
    // A recording's events after those a reader holds are read on from where an earlier read
    // of it stopped, up to its last flush.
    let end = info.bytes;
    let mark = info
        .recording()
        .then(|| {
            state
                .growing
                .events_mark(&info.id, end, window, kinds.as_ref(), offset)
        })
        .flatten();
    let body = json_array_streamed(move |emit| {
        let mut skip = mark.as_ref().map_or(offset, |(_, left_out)| *left_out);
        let mut take = |row: crate::review::EventRow| {
            if kinds.as_ref().is_some_and(|k| !k.contains(&row.kind)) {
                return Visit::More;
            }
            // A file only grows, in log-time order: the first N are the N a reader holds.
            if skip == 0 {
                emit(&row)
            } else {
                skip -= 1;
                Visit::More
            }
        };
        match &mark {
            Some((mark, _)) => crate::review::visit_events_on(&path, mark, end, window, &mut take),
            None => crate::review::visit_events(&path, window, &mut take),
        }
        .map_err(|e| e.to_string())
    })
    .await?;
    Ok(([(header::CONTENT_TYPE, "application/json")], body).into_response())
}

/// An events read's query.
#[derive(Debug, serde::Deserialize)]
pub(super) struct EventsQuery {
    offset: Option<u64>,
    kinds: Option<String>,
    from_ns: Option<u64>,
    to_ns: Option<u64>,
}

impl EventsQuery {
    /// The kinds asked for (`None`: every kind, also for a list with no name in it). The URI
    /// limit bounds the list.
    fn kinds(&self) -> Option<std::collections::BTreeSet<String>> {
        let kinds: std::collections::BTreeSet<String> = self
            .kinds
            .as_deref()?
            .split(',')
            .map(str::trim)
            .filter(|k| !k.is_empty())
            .map(str::to_owned)
            .collect();
        (!kinds.is_empty()).then_some(kinds)
    }
}

/// Bytes of JSON gathered before a piece of a streamed answer goes out.
const PIECE_BYTES: usize = 64 * 1024;
/// Pieces that may wait for the client; then the read waits.
const PIECES_WAITING: usize = 4;
/// How long a streamed read waits for a client that takes nothing, before it gives up (and
/// frees its turn among the review reads).
const CLIENT_PATIENCE: std::time::Duration = std::time::Duration::from_secs(30);

/// A piece of a streamed answer; the last one says so, so that an answer cut short (a read
/// error midway, a client too slow) ends the body with an error, never as a shorter valid
/// array.
enum Piece {
    More(axum::body::Bytes),
    Last(axum::body::Bytes),
    Failed(String),
}

/// The reading side of a streamed answer: hands pieces to the client's side, waiting at most
/// [`CLIENT_PATIENCE`] for room.
struct PieceSender {
    pieces: tokio::sync::mpsc::Sender<Piece>,
    runtime: tokio::runtime::Handle,
    /// The client went away or stopped taking pieces: read no further.
    gone: bool,
}

impl PieceSender {
    fn send(&mut self, piece: Piece) {
        let sent = self.runtime.block_on(tokio::time::timeout(
            CLIENT_PATIENCE,
            self.pieces.send(piece),
        ));
        self.gone = !matches!(sent, Ok(Ok(())));
    }
}

/// Runs `read` off the runtime with a review read's turn (as [`off_runtime`]) and answers what
/// it emits as one JSON array, sent in pieces as it is read: neither the rows nor the answer
/// are ever held whole. An error before the first piece is the answer (503); a later one, or
/// a client that takes nothing for [`CLIENT_PATIENCE`], cuts the body off with an error. Once
/// the client is gone (or the body is cut off), `emit` answers [`Visit::Done`]: `read` must
/// then stop, so that the turn is free for others.
async fn json_array_streamed<T: Serialize>(
    read: impl FnOnce(&mut dyn FnMut(&T) -> Visit) -> Result<(), String> + Send + 'static,
) -> Result<Body, ApiError> {
    let turn = READING
        .acquire()
        .await
        .map_err(|e| ApiError::Unavailable(format!("the session reader is closed: {e}")))?;
    let (pieces, mut received) = tokio::sync::mpsc::channel(PIECES_WAITING);
    let mut sender = PieceSender {
        pieces,
        runtime: tokio::runtime::Handle::current(),
        gone: false,
    };
    tokio::task::spawn_blocking(move || {
        let _turn = turn;
        let mut piece = Vec::with_capacity(PIECE_BYTES + 1024);
        piece.push(b'[');
        let mut rows = 0u64;
        let read = read(&mut |row: &T| {
            if sender.gone {
                return Visit::Done;
            }
            if rows > 0 {
                piece.push(b',');
            }
            rows += 1;
            // Our own rows: to a `Vec`, serde_json fails only on maps with non-string keys.
            if let Err(e) = serde_json::to_writer(&mut piece, row) {
                sender.send(Piece::Failed(e.to_string()));
                sender.gone = true;
            } else if piece.len() >= PIECE_BYTES {
                let full = std::mem::replace(&mut piece, Vec::with_capacity(PIECE_BYTES + 1024));
                sender.send(Piece::More(full.into()));
            }
            if sender.gone {
                Visit::Done
            } else {
                Visit::More
            }
        });
        if !sender.gone {
            match read {
                Ok(()) => {
                    piece.push(b']');
                    sender.send(Piece::Last(piece.into()));
                }
                Err(e) => sender.send(Piece::Failed(e)),
            }
        }
    });
    let first = match received.recv().await {
        Some(Piece::Failed(e)) => return Err(ApiError::Unavailable(e)),
        Some(piece) => piece,
        None => return Err(ApiError::Unavailable("the session reader failed".into())),
    };
    let stream = futures_util::stream::unfold(Some((Some(first), received)), |state| async {
        let (next, mut received) = state?;
        let piece = match next {
            Some(piece) => piece,
            None => received
                .recv()
                .await
                .unwrap_or_else(|| Piece::Failed("the session reader stopped early".into())),
        };
        Some(match piece {
            Piece::More(bytes) => (Ok(bytes), Some((None, received))),
            Piece::Last(bytes) => (Ok(bytes), None),
            Piece::Failed(e) => (Err(std::io::Error::other(e)), None),
        })
    });
    Ok(Body::from_stream(stream))
}

/// The Foxglove layout for the session's robot (`docs/foxglove/msmr-layout.json` renamed for
/// it): open the downloaded file in Foxglove, then import this layout, for the chain in the 3D
/// panel, the joint and command plots and the event log.
#[utoipa::path(
    get,
    path = "/api/sessions/{id}/foxglove-layout",
    tag = "sessions",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "session id, from GET /api/sessions")),
    responses(
        (status = 200, description = "a Foxglove layout (JSON), as a download", content_type = "application/json"),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 404, description = "unknown session", body = ErrorBody),
        (status = 503, description = "the file cannot be read", body = ErrorBody),
    )
)]
pub(super) async fn session_foxglove_layout(
    caller: Caller,
    State(state): State<crate::api::AppState>,
    Path(session_id): Path<String>,
) -> Result<Response, ApiError> {
    caller.require(Role::Viewer)?;
    let info = session_file(&state.sessions, &session_id).await?;
    let layout = crate::review::layout::for_robot(&info.robot)
        .map_err(|e| ApiError::Unavailable(format!("the layout file is broken: {e}")))?;
    let disposition = format!("attachment; filename=\"{}-foxglove-layout.json\"", info.id);
    Ok((
        [
            (header::CONTENT_TYPE, "application/json".to_owned()),
            (header::CONTENT_DISPOSITION, disposition),
        ],
        layout.to_string(),
    )
        .into_response())
}

/// Answers about finished sessions, kept once computed (a finished file does not change; the
/// file's size is part of the key, so a file rewritten by recovery is read again).
#[derive(Debug, Clone)]
pub struct ReviewCache<T> {
    entries: std::sync::Arc<std::sync::Mutex<std::collections::HashMap<(String, u64), T>>>,
    capacity: usize,
}

impl<T: Clone> ReviewCache<T> {
    /// A cache of at most `capacity` answers (beyond it, it starts over).
    pub fn new(capacity: usize) -> Self {
        Self {
            entries: Default::default(),
            capacity,
        }
    }

    fn get(&self, id: &str, bytes: u64) -> Option<T> {
        let entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        entries.get(&(id.to_owned(), bytes)).cloned()
    }

    fn put(&self, id: &str, bytes: u64, value: T) {
        let mut entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        if entries.len() >= self.capacity {
            entries.clear();
        }
        entries.insert((id.to_owned(), bytes), value);
    }
}

/// Summaries of finished sessions.
pub type SummaryCache = ReviewCache<SessionReview>;

/// What is kept of each session still recording between its reads, so that the next read
/// costs what the file grew by: its summary as far as it was read
/// ([`crate::logtool::GrowingSummary`]), and the marks where those reads stopped, to read its
/// track and its events on from ([`crate::review::track_on`],
/// [`crate::review::visit_events_on`]). At most `capacity` sessions (beyond it, it
/// starts over), each forgotten once it is read finished.
#[derive(Debug, Clone)]
pub struct GrowingReads {
    entries: std::sync::Arc<std::sync::Mutex<std::collections::HashMap<String, Growing>>>,
    capacity: usize,
}

/// Marks kept per recording; beyond, every other older one goes (the newest stay, since a
/// review page asks for the states after those it holds).
const TRACK_MARKS: usize = 64;

/// A recording's reads so far: the summary, and what its track needs of the records read.
#[derive(Debug, Clone, Default)]
struct GrowingRead {
    summary: crate::logtool::GrowingSummary,
    track: crate::review::TrackFollower,
}

impl GrowingRead {
    /// Reads `file` on up to byte `end` (a record boundary); the summary up to there.
    fn read_on(
        &mut self,
        file: &std::path::Path,
        end: u64,
    ) -> Result<crate::logtool::Summary, crate::logtool::LogToolError> {
        let track = &mut self.track;
        self.summary.read_on(file, end, |record| track.see(record))
    }
}

#[derive(Debug, Default)]
struct Growing {
    read: GrowingRead,
    /// Oldest first, each further into the file than the one before.
    marks: Vec<crate::review::ReadMark>,
}

impl GrowingReads {
    /// A cache of at most `capacity` recording sessions' reads.
    pub fn new(capacity: usize) -> Self {
        Self {
            entries: Default::default(),
            capacity,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, std::collections::HashMap<String, Growing>> {
        self.entries.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The reads of `id` so far (a copy: two readers at once each go on from them), or none.
    fn get(&self, id: &str) -> GrowingRead {
        self.lock()
            .get(id)
            .map(|g| g.read.clone())
            .unwrap_or_default()
    }

    /// Keeps `read` for the next read, and the mark where it stopped, unless another read got
    /// further meanwhile.
    fn keep(&self, id: &str, read: GrowingRead) {
        let mut entries = self.lock();
        if entries
            .get(id)
            .is_some_and(|kept| kept.read.summary.bytes_read() > read.summary.bytes_read())
        {
            return;
        }
        if entries.len() >= self.capacity && !entries.contains_key(id) {
            entries.clear();
        }
        let growing = entries.entry(id.to_owned()).or_default();
        let mark = read.track.mark(read.summary.point(), read.summary.events());
        if growing
            .marks
            .last()
            .is_none_or(|last| last.offset() < mark.offset())
        {
            growing.marks.push(mark);
        }
        if growing.marks.len() > TRACK_MARKS {
            let newest = growing.marks.len() - 1;
            let mut i = 0;
            growing.marks.retain(|_| {
                i += 1;
                i % 2 == 0 || i - 1 == newest
            });
        }
        growing.read = read;
    }

    /// The newest mark of `id` within its first `end` bytes (see [`Self::events_mark`]) whose
    /// messages all came before log time `from_ns`, to read its track on from.
    fn mark_before(&self, id: &str, end: u64, from_ns: u64) -> Option<crate::review::ReadMark> {
        let entries = self.lock();
        let marks = &entries.get(id)?.marks;
        // Marks are kept in file order, so their last log times are in order too.
        let before = marks.partition_point(|m| m.last_log_ns() < from_ns && m.offset() <= end);
        before.checked_sub(1).map(|i| marks[i].clone())
    }

    /// The newest mark of `id` within its first `end` bytes (a read stops there: another
    /// read may have got further meanwhile) that an events read (`kinds` in `window`, leaving
    /// out the first `offset`) can read on from, and how many of the events after it that read
    /// leaves out ([`crate::review::ReadMark::events_left_out`]).
    fn events_mark(
        &self,
        id: &str,
        end: u64,
        window: (u64, u64),
        kinds: Option<&std::collections::BTreeSet<String>>,
        offset: u64,
    ) -> Option<(crate::review::ReadMark, u64)> {
        let entries = self.lock();
        entries
            .get(id)?
            .marks
            .iter()
            .rev()
            .filter(|mark| mark.offset() <= end)
            .find_map(|mark| {
                let left_out = mark.events_left_out(window, kinds, offset)?;
                Some((mark.clone(), left_out))
            })
    }

    fn forget(&self, id: &str) {
        self.lock().remove(id);
    }
}

/// Overview tracks (whole session, default size) of finished sessions, shared as they are.
pub type OverviewCache = ReviewCache<std::sync::Arc<crate::review::Track>>;

/// Seconds since the Unix epoch, now.
fn now_s() -> u64 {
    crate::command::now_ns() / 1_000_000_000
}

/// A short-lived link to download the session without a token (for a browser's download, which
/// cannot carry the `Authorization` header): see the module docs.
#[utoipa::path(
    post,
    path = "/api/sessions/{id}/link",
    tag = "sessions",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "session id, from GET /api/sessions")),
    responses(
        (status = 200, description = "the link, good for a minute", body = DownloadLink),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 404, description = "unknown session", body = ErrorBody),
    )
)]
pub(super) async fn session_link(
    caller: Caller,
    State(state): State<crate::api::AppState>,
    Path(session_id): Path<String>,
) -> Result<axum::Json<DownloadLink>, ApiError> {
    caller.require(Role::Viewer)?;
    state.sessions.wait_indexed(INDEX_PATIENCE).await;
    if !(is_session_id(&session_id) && state.sessions.contains(&session_id)) {
        return Err(ApiError::UnknownSession(shown(&session_id)));
    }
    let expires = now_s() + LINK_LIFETIME.as_secs();
    let sig = state.link_key.sign(&session_id, expires);
    Ok(axum::Json(DownloadLink {
        url: format!("/api/sessions/{session_id}/mcap?expires={expires}&sig={sig}"),
        expires_ns: expires.saturating_mul(1_000_000_000),
    }))
}

/// A caller's id as it may appear in an error: only safe characters, at most 100 of them.
fn shown(session_id: &str) -> String {
    session_id
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == '_')
        .take(crate::recorder::index::SESSION_ID_MAX_LEN)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Condvar, Mutex};

    #[test]
    fn byte_ranges_as_rfc_9110_reads_them() {
        assert_eq!(byte_range("bytes=8-99", 1000), Ok(Some(8..=99)));
        assert_eq!(byte_range("bytes=-8", 1000), Ok(Some(992..=999)));
        assert_eq!(
            byte_range("bytes=-5000", 1000),
            Ok(Some(0..=999)),
            "the whole file"
        );
        assert_eq!(byte_range("bytes=990-", 1000), Ok(Some(990..=999)));
        assert_eq!(byte_range("bytes=2000-", 1000), Err(()));
        assert_eq!(
            byte_range("bytes=0-9,5-20", 1000),
            Ok(None),
            "several: whole"
        );
        assert_eq!(byte_range("pages=1-2", 1000), Ok(None), "not bytes: whole");
        // Nothing of an empty file is a range of it.
        for range in ["bytes=0-", "bytes=-5", "bytes=0-0"] {
            assert_eq!(byte_range(range, 0), Err(()), "{range}");
        }
    }

    #[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
    struct Row {
        n: u64,
        text: String,
    }

    fn rows(count: u64) -> impl Iterator<Item = Row> {
        (0..count).map(|n| Row {
            n,
            text: format!("row {n}, \"quoted\""),
        })
    }

    #[test]
    fn a_mark_past_what_a_read_may_take_is_passed_over_for_an_older_one() {
        use proto::log::SessionWriter;
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("r.mcap");
        let robot = proto::RobotId::new("r").expect("id");
        let mut log = SessionWriter::new(
            std::io::BufWriter::new(std::fs::File::create(&path).expect("create")),
            &robot,
            &std::collections::BTreeMap::new(),
        )
        .expect("header");
        // Two flushes, an event before each; a summary read at each leaves a mark there.
        let (t1, t2) = (1_000_000_000, 2_000_000_000);
        let mut flushed = Vec::new();
        for t in [t1, t2] {
            let event =
                proto::Event::new(robot.clone(), t, proto::EventKind::Fault, "f".to_owned());
            log.write_event(&event, t, t).expect("event");
            log.flush().expect("flush");
            flushed.push(std::fs::metadata(&path).expect("size").len());
        }
        let reads = GrowingReads::new(4);
        for &end in &flushed {
            let mut read = reads.get("s");
            read.read_on(&path, end).expect("summary");
            reads.keep("s", read);
        }
        let everything = (0, u64::MAX);
        // A read that may go up to the second flush: the newest mark that serves it.
        let (mark, left_out) = reads
            .events_mark("s", flushed[1], everything, None, 2)
            .expect("a mark");
        assert_eq!((mark.offset(), left_out), (flushed[1], 0));
        // One that may go only up to the first (another read got further since it began): the
        // older mark, not none.
        let (mark, left_out) = reads
            .events_mark("s", flushed[0], everything, None, 2)
            .expect("the older mark");
        assert_eq!((mark.offset(), left_out), (flushed[0], 1));
        // The same for the track's marks.
        let mark = reads
            .mark_before("s", flushed[0], u64::MAX)
            .expect("a mark");
        assert_eq!(mark.offset(), flushed[0]);
        let mark = reads
            .mark_before("s", flushed[1], u64::MAX)
            .expect("a mark");
        assert_eq!(mark.offset(), flushed[1]);
        assert!(reads.mark_before("s", flushed[1], t1).is_none());
        // Dropping the writer would finish the file: it stays a recording.
        std::mem::forget(log);
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn a_streamed_array_comes_in_pieces_and_reads_back_whole() {
        // About 40 bytes a row: 40,000 rows are some 25 pieces.
        let body = json_array_streamed(|emit| {
            rows(40_000).for_each(|r| {
                emit(&r);
            });
            Ok(())
        })
        .await
        .expect("answered");
        let mut pieces = 0;
        let mut all = Vec::new();
        let mut stream = body.into_data_stream();
        while let Some(piece) = futures_util::StreamExt::next(&mut stream).await {
            let piece = piece.expect("no error");
            assert!(piece.len() < PIECE_BYTES + 1024, "{} bytes", piece.len());
            all.extend_from_slice(&piece);
            pieces += 1;
        }
        assert!(pieces > 10, "{pieces} pieces");
        let read: Vec<Row> = serde_json::from_slice(&all).expect("one JSON array");
        assert_eq!(read, rows(40_000).collect::<Vec<_>>());
        let empty = json_array_streamed(|_: &mut dyn FnMut(&Row) -> Visit| Ok(()))
            .await
            .expect("answered");
        let bytes = axum::body::to_bytes(empty, 1024).await.expect("whole");
        assert_eq!(&bytes[..], b"[]");
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn a_read_is_told_to_stop_once_its_client_is_gone() {
        // Some 40 MB of rows, of which the client takes the first piece and goes.
        const ROWS: u64 = 1_000_000;
        let (ended, end) = std::sync::mpsc::channel();
        let body = json_array_streamed(move |emit| {
            let mut visited = 0u64;
            for r in rows(ROWS) {
                visited += 1;
                if emit(&r) == Visit::Done {
                    break;
                }
            }
            let _ = ended.send(visited);
            Ok(())
        })
        .await
        .expect("answered");
        let mut stream = body.into_data_stream();
        let first = futures_util::StreamExt::next(&mut stream).await;
        assert!(first.is_some_and(|piece| piece.is_ok()));
        drop(stream);
        let visited = tokio::task::spawn_blocking(move || {
            end.recv_timeout(std::time::Duration::from_secs(60))
        })
        .await
        .expect("joined")
        .expect("the read ended");
        // What was read before the client went: the pieces that could wait, and one more.
        assert!(
            visited < ROWS / 10,
            "{visited} of {ROWS} rows read for a client gone"
        );
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn a_read_that_fails_is_a_503_before_the_first_piece_and_a_broken_body_after() {
        let early = json_array_streamed(|emit| {
            rows(10).for_each(|r| {
                emit(&r);
            });
            Err("damaged".into())
        })
        .await;
        assert!(matches!(early, Err(ApiError::Unavailable(e)) if e == "damaged"));
        let late = json_array_streamed(|emit| {
            rows(40_000).for_each(|r| {
                emit(&r);
            });
            Err("damaged".into())
        })
        .await
        .expect("the first pieces went out");
        // Never a shorter array that parses: the body ends in an error.
        assert!(axum::body::to_bytes(late, usize::MAX).await.is_err());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn review_reads_beyond_their_share_wait_for_a_turn() {
        // A gate that holds the reads until the test opens it, or until the test ends (a
        // failed assertion must not leave reads blocked, or the runtime never shuts down).
        struct Gate(Arc<(Mutex<bool>, Condvar)>);
        impl Gate {
            fn open(&self) {
                let (open, changed) = &*self.0;
                *open.lock().unwrap_or_else(|e| e.into_inner()) = true;
                changed.notify_all();
            }
        }
        impl Drop for Gate {
            fn drop(&mut self) {
                self.open();
            }
        }
        let gate = Arc::new((Mutex::new(false), Condvar::new()));
        let opener = Gate(gate.clone());
        let held = |gate: Arc<(Mutex<bool>, Condvar)>| {
            move || {
                let (open, changed) = &*gate;
                let mut open = open.lock().map_err(|e| e.to_string())?;
                while !*open {
                    open = changed.wait(open).map_err(|e| e.to_string())?;
                }
                Ok(())
            }
        };
        let mut reads = tokio::task::JoinSet::new();
        for _ in 0..REVIEW_READS {
            reads.spawn(off_runtime(held(gate.clone())));
        }
        let until = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while READING.available_permits() > 0 {
            assert!(
                std::time::Instant::now() < until,
                "the reads never took their turns"
            );
            tokio::task::yield_now().await;
        }
        // Their clients go away: the requests end, the reads run on, and keep their turns.
        reads.abort_all();
        while reads.join_next().await.is_some() {}
        assert_eq!(
            READING.available_permits(),
            0,
            "turns freed by reads still running"
        );
        // One more: it waits for a turn, and its read has not started.
        let started = Arc::new(AtomicBool::new(false));
        let flag = started.clone();
        let mut extra = Box::pin(off_runtime(move || {
            flag.store(true, Ordering::SeqCst);
            Ok(())
        }));
        assert!(futures_util::poll!(&mut extra).is_pending());
        assert!(!started.load(Ordering::SeqCst), "a fifth read ran at once");
        // The gate opens: every read ends, and the waiting one takes a turn.
        opener.open();
        assert!(extra.await.is_ok());
        assert!(started.load(Ordering::SeqCst));
    }
}
