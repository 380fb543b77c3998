//! The HTTP API: the router and the OpenAPI description generated from its handlers.
//!
//! - [`robots`]: fleet reads (`GET /api/robots`, `GET /api/robots/{id}/state`, `GET /api/stats`).
//! - [`command`]: commands over HTTP (drive, e-stop and release, gains, lease release).
//! - [`telemetry`] and [`teleop`]: the two WebSockets, over what [`socket`] gives both.
//! - [`body`]: strict JSON bodies with one error per kind of mistake.
//! - [`guard`]: what every request must pass first (host, sizes, origin).
//! - [`sessions`]: the session logs (`GET /api/sessions`, `GET /api/sessions/{id}/mcap`).
//! - [`mission`]: missions, named stretches of a robot's recording.
//! - [`openapi`]: the description as served, with the contract's schemas for the bodies.

pub mod body;
mod command;
pub mod guard;
mod mission;
pub mod openapi;
mod robots;
mod sessions;
mod socket;
mod telemetry;
pub mod teleop;
pub mod trace;

pub use command::{
    ClampedCmd, CmdAccepted, EstopAnswer, GainsAccepted, LeaseReleased, MarkMade, Preview,
    PreviewPoint,
};
pub use robots::{EstopView, LeaseView, RecorderView, RobotSummary, Whoami};
pub use sessions::{
    DownloadLink, GrowingReads, LinkKey, OverviewCache, ReviewCache, SessionReview, SessionSummary,
    SummaryCache,
};

use crate::auth::TokenTable;
use crate::command::Commander;
use crate::error::ErrorBody;
use crate::fanout::Fanout;
use crate::fleet::Fleet;
use axum::Router;
use axum::extract::{DefaultBodyLimit, FromRef};
use axum::response::Response;
use std::sync::Arc;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use utoipa::OpenApi;
use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityScheme};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// What every handler can reach: a handle on the one [`Shared`], so that the copy axum makes
/// for every request's extractors is one reference count, not one per part.
#[derive(Debug, Clone)]
pub struct AppState(Arc<Shared>);

impl AppState {
    /// The state of a server built from its parts.
    pub fn new(shared: Shared) -> Self {
        Self(Arc::new(shared))
    }
}

impl std::ops::Deref for AppState {
    type Target = Shared;

    fn deref(&self) -> &Shared {
        &self.0
    }
}

/// The parts of [`AppState`].
#[derive(Debug)]
pub struct Shared {
    /// Accepted tokens.
    pub tokens: Arc<TokenTable>,
    /// The fleet registry.
    pub fleet: Fleet,
    /// The command path (relay, fleet, leases).
    pub commander: Commander,
    /// The telemetry hub.
    pub fanout: Fanout,
    /// Origins allowed to open WebSockets besides the server's own.
    pub allowed_origins: Arc<[String]>,
    /// Fires at shutdown; sockets close on it.
    pub stop: CancellationToken,
    /// Every open WebSocket, so shutdown can wait for them to stop their robots.
    pub sockets: TaskTracker,
    /// How many WebSockets may be open at once.
    pub max_sockets: usize,
    /// The checks every request passes first.
    pub guard: guard::Guard,
    /// How long a request's body may take to arrive.
    pub body_timeout: std::time::Duration,
    /// The key of signed download links.
    pub link_key: sessions::LinkKey,
    /// Summaries of finished sessions, once read.
    pub summaries: sessions::SummaryCache,
    /// Overview tracks of finished sessions, once read.
    pub overviews: sessions::OverviewCache,
    /// Summaries of sessions still recording, as far as each was read.
    pub growing: sessions::GrowingReads,
    /// Events the server itself makes (lease changes), for the session logs.
    pub server_events: tokio::sync::broadcast::Sender<proto::Event>,
    /// The session logs' index.
    pub sessions: crate::recorder::Sessions,
    /// The recorder's missions.
    pub missions: crate::recorder::Missions,
}

impl FromRef<AppState> for Arc<TokenTable> {
    fn from_ref(state: &AppState) -> Self {
        state.tokens.clone()
    }
}

impl FromRef<AppState> for Fleet {
    fn from_ref(state: &AppState) -> Self {
        state.fleet.clone()
    }
}

impl FromRef<AppState> for crate::recorder::Sessions {
    fn from_ref(state: &AppState) -> Self {
        state.sessions.clone()
    }
}

struct BearerScheme;

impl utoipa::Modify for BearerScheme {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        openapi
            .components
            .get_or_insert_with(Default::default)
            .add_security_scheme(
                "bearer",
                SecurityScheme::Http(Http::new(HttpAuthScheme::Bearer)),
            );
    }
}

#[derive(OpenApi)]
#[openapi(
    info(title = "MSMR server", description = "Fleet, teleoperation and session logs of MSMR crawler robots."),
    modifiers(&BearerScheme)
)]
struct ApiDoc;

/// The router and the OpenAPI description of its endpoints.
pub fn app_and_openapi(state: AppState) -> (Router, utoipa::openapi::OpenApi) {
    let (router, openapi) = OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(robots::list_robots))
        .routes(routes!(robots::robot_state))
        .routes(routes!(robots::robot_info))
        .routes(routes!(robots::whoami))
        .routes(routes!(robots::health))
        .routes(routes!(robots::stats))
        .routes(routes!(command::post_cmd))
        .routes(routes!(command::post_stop))
        .routes(routes!(command::post_estop))
        .routes(routes!(command::post_estop_release))
        .routes(routes!(command::put_gains))
        .routes(routes!(command::delete_lease))
        .routes(routes!(command::post_mark))
        .routes(routes!(command::post_preview))
        .routes(routes!(mission::post_mission, mission::delete_mission))
        .routes(routes!(telemetry::telemetry))
        .routes(routes!(teleop::teleop))
        .routes(routes!(sessions::list_sessions))
        .routes(routes!(sessions::session_mcap))
        .routes(routes!(sessions::session_link))
        .routes(routes!(sessions::session_summary))
        .routes(routes!(sessions::session_track))
        .routes(routes!(sessions::session_events))
        .routes(routes!(sessions::session_foxglove_layout))
        .split_for_parts();
    // Swagger UI at /docs, reading the description it also serves at /openapi.json, under a
    // Content-Security-Policy of its own (its files are not the operator page's).
    let docs = Router::from(
        utoipa_swagger_ui::SwaggerUi::new("/docs")
            .external_url_unchecked("/openapi.json", openapi::described(&openapi)),
    )
    .layer(axum::middleware::map_response(crate::web::protect_docs));
    let router = finish(router.merge(docs).fallback(no_endpoint), state);
    (router, openapi)
}

/// The layers every router of the server has, innermost first: the body limit and timeout,
/// JSON errors, the guard, and the request trace ([`trace`]).
fn finish(router: Router<AppState>, state: AppState) -> Router {
    router
        .layer(DefaultBodyLimit::max(body::BODY_LIMIT_BYTES))
        .layer(tower_http::timeout::RequestBodyTimeoutLayer::new(
            state.body_timeout,
        ))
        .layer(axum::middleware::map_response(json_errors))
        .layer(axum::middleware::from_fn_with_state(
            state.guard.clone(),
            guard::check,
        ))
        .layer(trace::layer())
        .with_state(state)
}

/// What a connection over the caps is served ([`crate::http`]): the e-stop and the health
/// check; everything else answers 503.
pub fn reserve_app(state: AppState) -> Router {
    let router = Router::new()
        .route(
            "/api/robots/{id}/estop",
            axum::routing::post(command::post_estop),
        )
        .route("/api/health", axum::routing::get(robots::health))
        .fallback(at_capacity);
    finish(router, state)
}

/// Everything but the e-stop on a reserve connection.
async fn at_capacity() -> crate::error::ApiError {
    crate::error::ApiError::Unavailable(
        "server at its connection limit: only e-stops and /api/health are served on this \
         connection; try again shortly"
            .into(),
    )
}

/// The longest plain-text error of axum's own kept as the message, bytes (they are one line).
const PLAIN_ERROR_LIMIT: usize = 1024;

/// Failures axum answers itself (a path that is not UTF-8, a method the route does not have)
/// come as plain text or an empty body: they get the API's JSON error body too, with the same
/// status and headers.
async fn json_errors(response: Response) -> Response {
    let status = response.status();
    let is_json = response
        .headers()
        .get(axum::http::header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return response;
    }
    let (mut parts, body) = response.into_parts();
    let text = axum::body::to_bytes(body, PLAIN_ERROR_LIMIT)
        .await
        .ok()
        .map(|b| String::from_utf8_lossy(&b).trim().to_owned())
        .filter(|t| !t.is_empty())
        .unwrap_or_else(|| status.canonical_reason().unwrap_or("error").to_lowercase());
    let json = serde_json::to_vec(&ErrorBody { error: text }).unwrap_or_default();
    parts.headers.insert(
        axum::http::header::CONTENT_TYPE,
        axum::http::HeaderValue::from_static("application/json"),
    );
    parts.headers.remove(axum::http::header::CONTENT_LENGTH);
    Response::from_parts(parts, axum::body::Body::from(json))
}

/// Paths outside the API are the operator page's ([`crate::web`]); every other unknown path
/// answers a JSON 404.
async fn no_endpoint(method: axum::http::Method, uri: axum::http::Uri) -> Response {
    use axum::response::IntoResponse;
    let page = matches!(method, axum::http::Method::GET | axum::http::Method::HEAD)
        .then(|| crate::web::serve(&uri))
        .flatten();
    page.unwrap_or_else(|| {
        crate::error::ApiError::NoEndpoint(format!("{method} {}", uri.path())).into_response()
    })
}

/// The whole HTTP API.
pub fn app(state: AppState) -> Router {
    app_and_openapi(state).0
}
