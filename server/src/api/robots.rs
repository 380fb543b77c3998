//! Fleet reads: the robot list and each robot's newest state.

use crate::auth::{Caller, Role};
use crate::error::{ApiError, ErrorBody};
use crate::fleet::Fleet;
use axum::Json;
use axum::extract::{Path, State};
use proto::RobotState;
use serde::Serialize;

/// Who holds a robot's control lease.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct LeaseView {
    /// The holder's name.
    pub holder: String,
    /// `teleop` or `api`.
    pub source: String,
    /// When the lease lapses without further commands, ns since the Unix epoch.
    pub expires_ns: u64,
    /// Whether it holds until released whatever `expires_ns` says (an admin's override).
    pub until_released: bool,
}

impl LeaseView {
    /// The view of a lease.
    pub fn of(lease: &crate::lease::Lease) -> Self {
        Self {
            holder: lease.holder.name.to_string(),
            source: lease.holder.source.as_str().to_owned(),
            expires_ns: lease.expires_ns,
            until_released: lease.until_released(),
        }
    }
}

/// The server's e-stop latch of a robot.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct EstopView {
    /// Whether the server holds the robot e-stopped (until `estop/release`).
    pub latched: bool,
    /// Who engaged it (a token name), when latched.
    pub by: Option<String>,
    /// Advances with every e-stop of the robot the server learns of (engaged through it, put
    /// on the robot's `estop` key, or reported in its state); 0 before the first. Passed to
    /// `estop/release?epoch=`, a release ends only the e-stop its caller saw.
    pub epoch: u64,
}

/// One robot in `GET /api/robots`.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct RobotSummary {
    /// Robot id.
    pub id: String,
    /// Whether its liveliness token is present.
    pub online: bool,
    /// Mode of its newest state (`idle`, `teleop`, `api`, `watchdog`, `estop`, `fault`), or
    /// `null` before the first state.
    #[schema(value_type = Option<String>)]
    pub mode: Option<proto::Mode>,
    /// The control lease, or `null` when nobody holds it.
    pub lease: Option<LeaseView>,
    /// The server's e-stop latch.
    pub estop: EstopView,
    /// Agent processes heard publishing its states in the last 2 s (0 for an agent that does
    /// not attach its instance id). More than one: two agents claim this id, and the server
    /// refuses to drive it.
    pub publishers: usize,
    /// What is wrong with the robot, in words, or `null`.
    pub problem: Option<String>,
}

/// A robot the fleet has seen, or 404.
pub(super) fn known_robot(
    state: &crate::api::AppState,
    robot: &str,
) -> Result<proto::RobotId, ApiError> {
    proto::RobotId::new(robot)
        .ok()
        .filter(|id| state.fleet.contains(id))
        .ok_or_else(|| ApiError::UnknownRobot(robot.to_owned()))
}

/// Every robot seen since start-up, ordered by id.
#[utoipa::path(
    get,
    path = "/api/robots",
    tag = "fleet",
    security(("bearer" = [])),
    responses(
        (status = 200, description = "every robot", body = [RobotSummary]),
        (status = 401, description = "no or bad token", body = ErrorBody),
    )
)]
pub(super) async fn list_robots(
    caller: Caller,
    State(state): State<crate::api::AppState>,
) -> Result<Json<Vec<RobotSummary>>, ApiError> {
    caller.require(Role::Viewer)?;
    let robots = state
        .fleet
        .list()
        .into_iter()
        .map(|(robot_id, entry)| RobotSummary {
            lease: state
                .commander
                .leases
                .current(&robot_id)
                .as_ref()
                .map(LeaseView::of),
            estop: EstopView {
                latched: entry.latch.is_some(),
                by: entry.latch.as_ref().map(|l| l.by.to_string()),
                epoch: entry.estop_epoch,
            },
            problem: (entry.publishers() > 1).then(|| {
                format!(
                    "{} agents publish states as `{robot_id}`: stop all but one, or give the \
                     others their own --id; driving is refused meanwhile",
                    entry.publishers()
                )
            }),
            publishers: entry.publishers(),
            id: robot_id.to_string(),
            online: entry.online,
            mode: entry.mode(),
        })
        .collect();
    Ok(Json(robots))
}

/// A robot's newest `RobotState` (see the interface document for its fields).
#[utoipa::path(
    get,
    path = "/api/robots/{id}/state",
    tag = "fleet",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "robot id")),
    responses(
        (status = 200, description = "the newest RobotState", body = Object),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 404, description = "unknown robot, or no state yet", body = ErrorBody),
    )
)]
pub(super) async fn robot_state(
    caller: Caller,
    State(fleet): State<Fleet>,
    Path(robot_id): Path<String>,
) -> Result<Json<RobotState>, ApiError> {
    caller.require(Role::Viewer)?;
    let entry = fleet
        .get(&robot_id)
        .ok_or_else(|| ApiError::UnknownRobot(robot_id.clone()))?;
    entry.state.map(Json).ok_or(ApiError::NoState(robot_id))
}

/// A robot's description (`RobotInfo`: geometry, gains in force, limits, rates), as it last
/// answered its `info` query.
#[utoipa::path(
    get,
    path = "/api/robots/{id}/info",
    tag = "fleet",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "robot id")),
    responses(
        (status = 200, description = "the robot's RobotInfo", body = Object),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 404, description = "unknown robot", body = ErrorBody),
        (status = 503, description = "the robot has not described itself, and does not answer now", body = ErrorBody),
    )
)]
pub(super) async fn robot_info(
    caller: Caller,
    State(state): State<crate::api::AppState>,
    Path(robot_id): Path<String>,
) -> Result<Json<proto::RobotInfo>, ApiError> {
    caller.require(Role::Viewer)?;
    let id = known_robot(&state, &robot_id)?;
    let entry = state.fleet.get(&robot_id);
    // Ask again when online: the gains in force change with every PUT gains. (Callers at
    // once share one query.)
    if entry.as_ref().is_some_and(|e| e.online) {
        match state.commander.relay.info_shared(&id).await {
            Ok(info) => {
                state.fleet.set_info(info.clone());
                return Ok(Json(info));
            }
            Err(e) => tracing::warn!("fleet: {e}"),
        }
    }
    entry
        .and_then(|e| e.info)
        .map(|info| Json((*info).clone()))
        .ok_or_else(|| {
            ApiError::Unavailable(format!(
                "robot `{robot_id}` has not described itself yet and does not answer now; \
                 check that its agent runs"
            ))
        })
}

/// The answer of `GET /api/health`.
#[derive(Debug, Clone, Copy, Serialize, utoipa::ToSchema)]
pub struct Health {
    /// Always `true`: the server answers.
    pub ok: bool,
}

/// Whether the server answers (no token needed; served even at the connection limit).
#[utoipa::path(
    get,
    path = "/api/health",
    tag = "fleet",
    responses((status = 200, description = "the server answers", body = Health))
)]
pub(super) async fn health() -> Json<Health> {
    Json(Health { ok: true })
}

/// Who the caller's token says it is.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct Whoami {
    /// The token's name, e.g. `operator-1` (lease holders are named so).
    pub name: String,
    /// `viewer`, `operator` or `admin`.
    pub role: String,
}

/// The caller's token name and role (a page shows only the controls its role may use).
#[utoipa::path(
    get,
    path = "/api/whoami",
    tag = "fleet",
    security(("bearer" = [])),
    responses(
        (status = 200, description = "the caller", body = Whoami),
        (status = 401, description = "no or bad token", body = ErrorBody),
    )
)]
pub(super) async fn whoami(caller: Caller) -> Json<Whoami> {
    Json(Whoami {
        name: caller.name.to_string(),
        role: caller.role.as_str().to_owned(),
    })
}

/// What the server has done since start-up.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct ServerStats {
    /// The telemetry fan-out.
    pub telemetry: crate::fanout::FanoutStats,
    /// WebSockets (teleop and telemetry) open now, counted until each has finished closing
    /// (a teleop socket's stop included).
    pub sockets: usize,
    /// The session recorder.
    pub recorder: RecorderView,
}

/// The session recorder's state: whether every robot online is being recorded, and what it
/// lost or refused since start-up.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct RecorderView {
    /// `"ok"`, or `"failing"` while some robot's messages cannot be written (a full or
    /// unwritable data directory; driving is not affected).
    pub status: &'static str,
    /// One line for people: what is wrong and what to do, or that all is well.
    pub line: String,
    /// The robots not being recorded now.
    pub failures: Vec<RobotRecordingFailure>,
    /// Session files being written now.
    pub recording: usize,
    /// Messages dropped because the writer was behind.
    pub dropped: u64,
    /// Payloads refused (not decodable, or naming another robot than their key).
    pub bad_payloads: u64,
    /// Files that could not be created, written or finished.
    pub write_errors: u64,
}

/// One robot whose recording is failing.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct RobotRecordingFailure {
    /// The robot.
    pub robot: String,
    /// Since when, and why.
    #[serde(flatten)]
    pub failure: crate::recorder::RecordingFailure,
}

impl RecorderView {
    fn of(sessions: &crate::recorder::Sessions) -> Self {
        use std::sync::atomic::Ordering::Relaxed;
        let stats = sessions.stats();
        let failures: Vec<RobotRecordingFailure> = stats
            .failures()
            .into_iter()
            .map(|(robot, failure)| RobotRecordingFailure {
                robot: robot.to_string(),
                failure,
            })
            .collect();
        let recording = sessions.list().iter().filter(|s| s.recording()).count();
        let line = match failures.first() {
            None => format!("recording: {recording} session files open"),
            Some(first) => format!(
                "recording FAILING for {} robot(s) ({}: {}); driving is not affected. Free \
                 space in the data directory or fix its permissions",
                failures.len(),
                first.robot,
                first.failure.error
            ),
        };
        Self {
            status: if failures.is_empty() { "ok" } else { "failing" },
            line,
            failures,
            recording,
            dropped: stats.dropped.load(Relaxed),
            bad_payloads: stats.bad_payloads.load(Relaxed),
            write_errors: stats.write_errors.load(Relaxed),
        }
    }
}

/// Counters of the server: telemetry viewers, frames delivered and frames slow viewers lost,
/// and the WebSockets open.
#[utoipa::path(
    get,
    path = "/api/stats",
    tag = "fleet",
    security(("bearer" = [])),
    responses(
        (status = 200, description = "the counters", body = ServerStats),
        (status = 401, description = "no or bad token", body = ErrorBody),
    )
)]
pub(super) async fn stats(
    caller: Caller,
    State(state): State<crate::api::AppState>,
) -> Result<Json<ServerStats>, ApiError> {
    caller.require(Role::Viewer)?;
    Ok(Json(ServerStats {
        telemetry: state.fanout.stats(),
        sockets: state.sockets.len(),
        recorder: RecorderView::of(&state.sessions),
    }))
}
