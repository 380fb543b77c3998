//! Commands over HTTP, for autonomy computers and scripts: drive, e-stop and its release, live
//! gains, and giving up the lease.

use crate::api::AppState;
use crate::api::body::JsonBody;
use crate::api::robots::known_robot;
use crate::auth::{Caller, Operator, Role};
use crate::command::CommandError;
use crate::error::{ApiError, ErrorBody};
use crate::lease::Claimant;
use axum::Json;
use axum::extract::{Path, State};
use proto::{DriveCommand, Gains, RobotId};
use serde::Serialize;

/// The command in force after clamping.
#[derive(Debug, Clone, Copy, Serialize, utoipa::ToSchema)]
pub struct ClampedCmd {
    /// Forward speed, m/s.
    pub v: f64,
    /// Turn rate, rad/s.
    pub omega: f64,
}

/// The answer to an accepted drive command.
#[derive(Debug, Clone, Copy, Serialize, utoipa::ToSchema)]
pub struct CmdAccepted {
    /// Always `true`.
    pub accepted: bool,
    /// What was sent, after clamping to the robot's limits.
    pub cmd: ClampedCmd,
}

/// The answer to an e-stop engage or release.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct EstopAnswer {
    /// The robot.
    pub robot: String,
    /// `true` once engaged, `false` once released.
    pub estop: bool,
}

/// The answer to accepted gains.
#[derive(Debug, Clone, Copy, Serialize, utoipa::ToSchema)]
pub struct GainsAccepted {
    /// Always `true`.
    pub accepted: bool,
    /// The gains sent.
    #[schema(value_type = Object)]
    pub gains: Gains,
}

/// The answer to a lease release.
#[derive(Debug, Clone, Copy, Serialize, utoipa::ToSchema)]
pub struct LeaseReleased {
    /// Whether the caller held the lease (and now does not).
    pub released: bool,
}

/// Drives the robot: `DriveCommand` in, the clamped command out. Takes or renews the control
/// lease (see the interface for the rules).
#[utoipa::path(
    post,
    path = "/api/robots/{id}/cmd",
    tag = "command",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "robot id")),
    request_body(content = Object, description = "DriveCommand: v, omega required; seq, source (api|teleop), sent_ns optional"),
    responses(
        (status = 200, description = "relayed", body = CmdAccepted),
        (status = 400, description = "not a JSON object", body = ErrorBody),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low", body = ErrorBody),
        (status = 404, description = "unknown robot", body = ErrorBody),
        (status = 409, description = "another holder has the lease, or the robot is e-stopped", body = ErrorBody),
        (status = 413, description = "body too large", body = ErrorBody),
        (status = 422, description = "wrong fields or values", body = ErrorBody),
        (status = 503, description = "robot offline", body = ErrorBody),
    )
)]
pub(super) async fn post_cmd(
    Operator(caller): Operator,
    State(state): State<AppState>,
    Path(robot): Path<String>,
    JsonBody(cmd): JsonBody<DriveCommand>,
) -> Result<Json<CmdAccepted>, ApiError> {
    let who = Claimant {
        name: caller.name,
        role: caller.role,
        source: cmd.source,
        connection: None,
    };
    let sent = state.commander.drive(&who, &robot, &cmd).await?;
    Ok(Json(CmdAccepted {
        accepted: true,
        cmd: ClampedCmd {
            v: sent.v,
            omega: sent.omega,
        },
    }))
}

/// Stops the robot at once, whoever holds the lease; it stays stopped (mode `estop`) until
/// `POST /api/robots/{id}/estop/release`. Sent even when the robot looks offline, or has not
/// been seen by this server at all (it may be on the network unnoticed): any valid robot id is
/// stopped and latched, and then listed.
#[utoipa::path(
    post,
    path = "/api/robots/{id}/estop",
    tag = "command",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "robot id")),
    responses(
        (status = 200, description = "engaged", body = EstopAnswer),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low", body = ErrorBody),
        (status = 404, description = "not a valid robot id", body = ErrorBody),
    )
)]
pub(super) async fn post_estop(
    caller: Caller,
    State(state): State<AppState>,
    Path(robot): Path<String>,
) -> Result<Json<EstopAnswer>, ApiError> {
    caller.require(Role::Operator)?;
    let id = RobotId::new(&robot).map_err(|_| ApiError::UnknownRobot(robot.clone()))?;
    // Latch first: from here on no command of this server reaches the robot.
    state.commander.fleet.set_estop_latched(id.clone(), true);
    state
        .commander
        .relay
        .estop(&id, true, &caller.name)
        .await
        .map_err(CommandError::from)?;
    Ok(Json(EstopAnswer { robot, estop: true }))
}

/// Releases the e-stop latch; the robot stays still until the next command.
#[utoipa::path(
    post,
    path = "/api/robots/{id}/estop/release",
    tag = "command",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "robot id")),
    responses(
        (status = 200, description = "released", body = EstopAnswer),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low", body = ErrorBody),
        (status = 404, description = "unknown robot", body = ErrorBody),
        (status = 503, description = "robot offline", body = ErrorBody),
    )
)]
pub(super) async fn post_estop_release(
    caller: Caller,
    State(state): State<AppState>,
    Path(robot): Path<String>,
) -> Result<Json<EstopAnswer>, ApiError> {
    caller.require(Role::Operator)?;
    let id = known_robot(&state, &robot)?;
    state
        .commander
        .relay
        .estop(&id, false, &caller.name)
        .await
        .map_err(CommandError::from)?;
    state.commander.fleet.set_estop_latched(id, false);
    Ok(Json(EstopAnswer {
        robot,
        estop: false,
    }))
}

/// Live tuning: new follower gains, applied by the robot without a restart.
#[utoipa::path(
    put,
    path = "/api/robots/{id}/gains",
    tag = "command",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "robot id")),
    request_body(content = Object, description = "Gains: kp, ki, kd, finite, >= 0 and <= 1000"),
    responses(
        (status = 200, description = "sent", body = GainsAccepted),
        (status = 400, description = "not a JSON object", body = ErrorBody),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low", body = ErrorBody),
        (status = 404, description = "unknown robot", body = ErrorBody),
        (status = 422, description = "negative, non-finite, over 1000 or missing gains, or unknown fields", body = ErrorBody),
        (status = 503, description = "robot offline", body = ErrorBody),
    )
)]
pub(super) async fn put_gains(
    _operator: Operator,
    State(state): State<AppState>,
    Path(robot): Path<String>,
    JsonBody(gains): JsonBody<Gains>,
) -> Result<Json<GainsAccepted>, ApiError> {
    let id = known_robot(&state, &robot)?;
    if !state.commander.fleet.get(&robot).is_some_and(|e| e.online) {
        return Err(CommandError::Offline(id).into());
    }
    state
        .commander
        .relay
        .gains(&id, &gains)
        .await
        .map_err(CommandError::from)?;
    Ok(Json(GainsAccepted {
        accepted: true,
        gains,
    }))
}

/// Gives up the caller's control lease on the robot at once (otherwise it lapses 2 s after the
/// last command).
#[utoipa::path(
    delete,
    path = "/api/robots/{id}/lease",
    tag = "command",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "robot id")),
    responses(
        (status = 200, description = "done; `released` says whether the caller held it", body = LeaseReleased),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low", body = ErrorBody),
        (status = 404, description = "unknown robot", body = ErrorBody),
    )
)]
pub(super) async fn delete_lease(
    caller: Caller,
    State(state): State<AppState>,
    Path(robot): Path<String>,
) -> Result<Json<LeaseReleased>, ApiError> {
    caller.require(Role::Operator)?;
    let id = known_robot(&state, &robot)?;
    // Any claim of the caller's token: HTTP commands, or a teleop socket opened with it.
    let released = state
        .commander
        .leases
        .release(&id, |holder| holder.name == caller.name);
    Ok(Json(LeaseReleased { released }))
}
