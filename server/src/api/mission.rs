//! Missions over HTTP: `POST /api/robots/{id}/mission` starts a named stretch of the robot's
//! recording in a file of its own, `DELETE` ends it (see [`crate::recorder::mission`]).

use crate::api::AppState;
use crate::api::body::JsonBody;
use crate::api::robots::known_robot;
use crate::auth::Operator;
use crate::error::{ApiError, ErrorBody};
use crate::recorder::{MissionAnswer, MissionChange, MissionError};
use axum::Json;
use axum::extract::{Path, State};
use proto::MissionStart;

impl From<MissionError> for ApiError {
    fn from(e: MissionError) -> Self {
        let said = e.to_string();
        match e {
            MissionError::NoMission(_) => ApiError::Conflict(said),
            MissionError::Busy => ApiError::TooMany(said),
            MissionError::Unwritable(_) | MissionError::Stopped => ApiError::Unavailable(format!(
                "{said}; the robot can still be driven, but this is not being recorded \
                 (GET /api/stats shows the recorder's state)"
            )),
        }
    }
}

/// The robot, known and online: a mission cuts files of a robot being recorded.
fn online_robot(state: &AppState, robot: &str) -> Result<proto::RobotId, ApiError> {
    let id = known_robot(state, robot)?;
    if !state.fleet.get(robot).is_some_and(|e| e.online) {
        return Err(ApiError::Conflict(format!(
            "robot `{robot}` is offline; start a mission while it is online"
        )));
    }
    Ok(id)
}

/// Starts a mission: finishes the robot's current session file and goes on in a new one named
/// after the mission (its name in the file's metadata and in `GET /api/sessions`). A mission
/// already running ends first. Files of one mission (split by size or duration, or cut by the
/// robot going offline) link up through `part` and `previous`.
#[utoipa::path(
    post,
    path = "/api/robots/{id}/mission",
    tag = "sessions",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "robot id")),
    request_body(content = Object, description = "MissionStart: name (one line, 1 to 80 characters)"),
    responses(
        (status = 200, description = "the mission runs; the file that records it", body = MissionAnswer),
        (status = 400, description = "not a JSON object", body = ErrorBody),
        (status = 413, description = "body over 16 KiB", body = ErrorBody),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low", body = ErrorBody),
        (status = 404, description = "unknown robot", body = ErrorBody),
        (status = 409, description = "the robot is offline", body = ErrorBody),
        (status = 415, description = "the body is not declared as application/json", body = ErrorBody),
        (status = 422, description = "a blank, too long or multi-line name, or unknown fields", body = ErrorBody),
        (status = 429, description = "too many mission requests wait at once", body = ErrorBody),
        (status = 503, description = "the recorder cannot open the mission's file (full or unwritable data directory)", body = ErrorBody),
    )
)]
pub(super) async fn post_mission(
    Operator(caller): Operator,
    State(state): State<AppState>,
    Path(robot): Path<String>,
    JsonBody(start): JsonBody<MissionStart>,
) -> Result<Json<MissionAnswer>, ApiError> {
    let id = online_robot(&state, &robot)?;
    let change = MissionChange::Start {
        name: start.trimmed().to_owned(),
    };
    let answer = state
        .missions
        .change(id, change, &caller.name, crate::command::now_ns())
        .await?;
    Ok(Json(answer))
}

/// Ends the robot's mission: finishes its file and goes on in a plain session file.
#[utoipa::path(
    delete,
    path = "/api/robots/{id}/mission",
    tag = "sessions",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "robot id")),
    responses(
        (status = 200, description = "the mission ended; the file that records the robot now", body = MissionAnswer),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low", body = ErrorBody),
        (status = 404, description = "unknown robot", body = ErrorBody),
        (status = 409, description = "no mission is running", body = ErrorBody),
        (status = 429, description = "too many mission requests wait at once", body = ErrorBody),
        (status = 503, description = "the recorder cannot open the next file", body = ErrorBody),
    )
)]
pub(super) async fn delete_mission(
    Operator(caller): Operator,
    State(state): State<AppState>,
    Path(robot): Path<String>,
) -> Result<Json<MissionAnswer>, ApiError> {
    let id = known_robot(&state, &robot)?;
    let answer = state
        .missions
        .change(
            id,
            MissionChange::End,
            &caller.name,
            crate::command::now_ns(),
        )
        .await?;
    Ok(Json(answer))
}
