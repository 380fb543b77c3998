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
                .map(|l| LeaseView {
                    holder: l.holder.name.to_string(),
                    source: l.holder.source.as_str().to_owned(),
                    expires_ns: l.expires_ns,
                }),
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

/// What the server has done since start-up.
#[derive(Debug, Clone, Copy, Serialize, utoipa::ToSchema)]
pub struct ServerStats {
    /// The telemetry fan-out.
    pub telemetry: crate::fanout::FanoutStats,
    /// WebSockets (teleop and telemetry) open now, counted until each has finished closing
    /// (a teleop socket's stop included).
    pub sockets: usize,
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
    }))
}
