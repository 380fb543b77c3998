//! Commands over HTTP, for autonomy computers and scripts: drive, e-stop and its release, live
//! gains, and giving up the lease.

use crate::api::AppState;
use crate::api::body::{JsonBody, OptionalJsonBody};
use crate::api::robots::known_robot;
use crate::auth::{Caller, Operator, Role};
use crate::command::{Arming, CommandError};
use crate::error::{ApiError, ErrorBody};
use crate::lease::Claimant;
use axum::Json;
use axum::extract::{Path, Query, State};
use proto::{
    CmdRequest, DriveCommand, Event, EventKind, EventPose, Gains, MarkRequest, RobotId, Source,
};
use serde::{Deserialize, Serialize};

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
    /// With `duration_ms`: until when the server holds the command (then it stops the robot),
    /// ns since the Unix epoch. Absent for a command sent once.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub until_ns: Option<u64>,
}

/// The answer to an e-stop engage or release.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct EstopAnswer {
    /// The robot.
    pub robot: String,
    /// `true` once engaged, `false` once released.
    pub estop: bool,
    /// A release only: whether the robot reported that it left the e-stop before the answer
    /// (within [`RELEASE_CONFIRMATION`]); until it does, commands are still refused.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub confirmed: Option<bool>,
}

/// How long a release waits for the robot to report that it left the e-stop (it publishes its
/// state at 50 Hz: about 20 ms).
pub const RELEASE_CONFIRMATION: std::time::Duration = std::time::Duration::from_secs(1);

/// The answer to accepted gains.
#[derive(Debug, Clone, Copy, Serialize, utoipa::ToSchema)]
pub struct GainsAccepted {
    /// Always `true`.
    pub accepted: bool,
    /// The gains sent.
    #[schema(value_type = Object)]
    pub gains: Gains,
}

/// The answer to a mark: where it was made.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct MarkMade {
    /// The robot.
    pub robot: String,
    /// When, ns since the Unix epoch (the server's clock).
    pub stamp_ns: u64,
    /// The front module's centre, m (world frame, as in its newest state).
    pub x: f64,
    /// See `x`.
    pub y: f64,
    /// The front module's heading, rad.
    pub theta: f64,
    /// The note.
    pub note: String,
}

/// The answer to a lease release.
#[derive(Debug, Clone, Copy, Serialize, utoipa::ToSchema)]
pub struct LeaseReleased {
    /// Whether the caller held the lease (and now does not).
    pub released: bool,
}

/// Drives the robot: `DriveCommand` in, the clamped command out. Takes or renews the control
/// lease (see the interface for the rules). With `duration_ms` (at most 10 000) the server
/// holds the command that long, re-sending it within the robot's watchdog time, and then
/// stops the robot; a newer command, a stop, an e-stop or the lease going ends it at once.
/// Without it, the command is sent once and the robot's watchdog stops the robot unless
/// another follows.
#[utoipa::path(
    post,
    path = "/api/robots/{id}/cmd",
    tag = "command",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "robot id")),
    request_body(content = Object, description = "DriveCommand: v, omega required; seq, source (api|teleop), sent_ns optional; duration_ms optional (1 to 10000)"),
    responses(
        (status = 200, description = "relayed", body = CmdAccepted),
        (status = 400, description = "not a JSON object", body = ErrorBody),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low", body = ErrorBody),
        (status = 404, description = "unknown robot", body = ErrorBody),
        (status = 409, description = "another holder has the lease, or the robot is e-stopped", body = ErrorBody),
        (status = 413, description = "body too large", body = ErrorBody),
        (status = 415, description = "the body is not declared as application/json", body = ErrorBody),
        (status = 422, description = "wrong fields or values", body = ErrorBody),
        (status = 503, description = "robot offline", body = ErrorBody),
    )
)]
pub(super) async fn post_cmd(
    Operator(caller): Operator,
    State(state): State<AppState>,
    Path(robot): Path<String>,
    JsonBody(request): JsonBody<CmdRequest>,
) -> Result<Json<CmdAccepted>, ApiError> {
    let who = http_claimant(caller);
    let (sent, until_ns) = match request.duration_ms {
        None => {
            let sent = state
                .commander
                .drive(&who, &robot, &request.cmd, Arming::PerCommand)
                .await?;
            (sent, None)
        }
        Some(ms) => {
            let duration = std::time::Duration::from_millis(ms);
            let (sent, until) = state
                .commander
                .drive_for(&who, &robot, &request.cmd, duration)
                .await?;
            (sent, Some(until))
        }
    };
    Ok(Json(CmdAccepted {
        accepted: true,
        until_ns,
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
        (status = 503, description = "latched, but Zenoh did not take the put within 1 s: it goes on; the e-stop may be sent again", body = ErrorBody),
    )
)]
pub(super) async fn post_estop(
    caller: Caller,
    State(state): State<AppState>,
    Path(robot): Path<String>,
) -> Result<Json<EstopAnswer>, ApiError> {
    caller.require(Role::Operator)?;
    let id = RobotId::new(&robot).map_err(|_| ApiError::UnknownRobot(robot.clone()))?;
    state.commander.estop(&id, &caller.name).await?;
    Ok(Json(EstopAnswer {
        robot,
        estop: true,
        confirmed: None,
    }))
}

/// The query of an e-stop release.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub(super) struct ReleaseQuery {
    /// The robot's e-stop epoch the caller saw (`estop.epoch` of `GET /api/robots`): the
    /// release ends only that e-stop, and is refused (409) if the robot's epoch is another.
    epoch: Option<u64>,
}

/// Releases the e-stop latch; only who engaged it (the same token) or an admin may. The robot
/// stays still until a client re-arms: a new HTTP command, or a teleop socket's arm frame. It
/// answers once the robot reports that it left the e-stop (`confirmed`), or after
/// [`RELEASE_CONFIRMATION`] without that (`confirmed: false`: commands stay refused until it
/// does).
#[utoipa::path(
    post,
    path = "/api/robots/{id}/estop/release",
    tag = "command",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "robot id"), ReleaseQuery),
    responses(
        (status = 200, description = "released; `confirmed` says whether the robot reported it within 1 s", body = EstopAnswer),
        (status = 400, description = "a query that is not `epoch` as a whole number", body = ErrorBody),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low, or engaged by another token (only it or an admin may release)", body = ErrorBody),
        (status = 404, description = "unknown robot", body = ErrorBody),
        (status = 409, description = "a newer e-stop came while the release waited, or since the `epoch` the caller saw; it stands", body = ErrorBody),
        (status = 503, description = "robot offline (the latch holds, and is re-asserted when it comes back)", body = ErrorBody),
    )
)]
pub(super) async fn post_estop_release(
    caller: Caller,
    State(state): State<AppState>,
    Path(robot): Path<String>,
    Query(query): Query<ReleaseQuery>,
) -> Result<Json<EstopAnswer>, ApiError> {
    caller.require(Role::Operator)?;
    let id = known_robot(&state, &robot)?;
    let entry = state.commander.fleet.get(&robot);
    // The latch holds while the robot is away, and is re-asserted when it comes back.
    if !entry.as_ref().is_some_and(|e| e.online) {
        return Err(CommandError::Offline(id).into());
    }
    // The e-stop this release is for: the one its caller saw, or else the robot's newest now.
    let epoch = query
        .epoch
        .unwrap_or_else(|| entry.as_ref().map_or(0, |e| e.estop_epoch));
    if let Some(latch) = entry.and_then(|e| e.latch)
        && caller.role < Role::Admin
        && latch.by != caller.name
    {
        return Err(ApiError::NotYours(format!(
            "the e-stop of `{robot}` was engaged by {}; only they or an admin may release it",
            latch.by
        )));
    }
    // The latch goes first, under the robot's e-stop gate, so that no re-assertion of it can
    // follow this release onto the robot. Should the put fail, the robot still reports its
    // e-stop, commands stay refused, and the release can be sent again. An e-stop that came
    // while this release waited for the gate is newer than it, and stands.
    let gate = state.commander.fleet.estop_gate(&id);
    let held = gate.lock().await;
    if let Err((by, newest)) = state.commander.fleet.release_estop_at(&id, epoch) {
        return Err(ApiError::Conflict(match query.epoch {
            Some(seen) if seen > newest => format!(
                "`{robot}` has had no e-stop epoch {seen}: its newest is {newest} (by {by}); \
                 nothing was released"
            ),
            Some(seen) => format!(
                "a newer e-stop of `{robot}` (epoch {newest}, by {by}) came after epoch {seen}, \
                 the one this release names; it stands: look, then release again to end it"
            ),
            None => format!(
                "a newer e-stop of `{robot}` (by {by}) came while this release waited; it \
                 stands: release again to end it"
            ),
        }));
    }
    state
        .commander
        .relay
        .estop(&id, false, &caller.name)
        .await
        .map_err(CommandError::from)?;
    drop(held);
    // Answered once the robot says it is out, so that a command sent next is not refused.
    let confirmed = state
        .commander
        .fleet
        .until_out_of_estop(&id, RELEASE_CONFIRMATION)
        .await;
    Ok(Json(EstopAnswer {
        robot,
        estop: false,
        confirmed: Some(confirmed),
    }))
}

/// Live tuning: new follower gains, applied by the robot without a restart. Only while nobody
/// else drives it: the lease must be free or held by the caller's token, or the caller an
/// admin. Each change is an event in the robot's session log.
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
        (status = 413, description = "body over 16 KiB", body = ErrorBody),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low", body = ErrorBody),
        (status = 404, description = "unknown robot", body = ErrorBody),
        (status = 409, description = "another token holds the control lease", body = ErrorBody),
        (status = 415, description = "the body is not declared as application/json", body = ErrorBody),
        (status = 422, description = "negative, non-finite, over 1000 or missing gains, or unknown fields", body = ErrorBody),
        (status = 503, description = "robot offline", body = ErrorBody),
    )
)]
pub(super) async fn put_gains(
    Operator(caller): Operator,
    State(state): State<AppState>,
    Path(robot): Path<String>,
    JsonBody(gains): JsonBody<Gains>,
) -> Result<Json<GainsAccepted>, ApiError> {
    let id = known_robot(&state, &robot)?;
    if !state.commander.fleet.get(&robot).is_some_and(|e| e.online) {
        return Err(CommandError::Offline(id).into());
    }
    if let Some(lease) = state.commander.leases.current(&id)
        && caller.role < Role::Admin
        && lease.holder.name != caller.name
    {
        return Err(ApiError::Conflict(format!(
            "{} holds the control lease of `{robot}`; gains change only while nobody else \
             drives it (or by an admin)",
            lease.holder.name
        )));
    }
    state
        .commander
        .relay
        .gains(&id, &gains)
        .await
        .map_err(CommandError::from)?;
    // A shared `info` answer asked for before now has the old gains.
    state.commander.relay.info_stale(&id);
    // No listener is fine: nothing records right now.
    let _ = state.server_events.send(Event {
        pose: None,
        robot: id,
        stamp_ns: crate::command::now_ns(),
        kind: EventKind::Gains,
        detail: format!(
            "set by {}: kp={} ki={} kd={}",
            caller.name, gains.kp, gains.ki, gains.kd
        ),
    });
    Ok(Json(GainsAccepted {
        accepted: true,
        gains,
    }))
}

/// The claimant of an HTTP command: the transport sets the source, and HTTP is a program's
/// (`api`), whatever the body says.
fn http_claimant(caller: Caller) -> Claimant {
    Claimant {
        name: caller.name,
        role: caller.role,
        source: Source::Api,
        connection: None,
    }
}

/// Stops the robot now: one zero command, under the same lease rules as a command (the lease
/// is taken or kept, so the caller goes on driving after it). Ends a held command. For an
/// emergency, or a robot someone else drives, use the e-stop.
#[utoipa::path(
    post,
    path = "/api/robots/{id}/stop",
    tag = "command",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "robot id")),
    responses(
        (status = 200, description = "stopped (the zero command as sent)", body = CmdAccepted),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low", body = ErrorBody),
        (status = 404, description = "unknown robot", body = ErrorBody),
        (status = 409, description = "another holder has the lease (use the e-stop), or the robot is e-stopped", body = ErrorBody),
        (status = 503, description = "robot offline", body = ErrorBody),
    )
)]
pub(super) async fn post_stop(
    Operator(caller): Operator,
    State(state): State<AppState>,
    Path(robot): Path<String>,
) -> Result<Json<CmdAccepted>, ApiError> {
    let who = http_claimant(caller);
    let mut zero = DriveCommand::new(0.0, 0.0, Source::Api);
    zero.sent_ns = Some(crate::command::now_ns());
    let sent = state
        .commander
        .drive(&who, &robot, &zero, Arming::PerCommand)
        .await?;
    Ok(Json(CmdAccepted {
        accepted: true,
        until_ns: None,
        cmd: ClampedCmd {
            v: sent.v,
            omega: sent.omega,
        },
    }))
}

/// Marks the place where the robot's front module is now ("weld crack here"), so the
/// inspection team finds it again: an event of kind `mark` in the robot's session log, with
/// the pose, the note and who made it.
#[utoipa::path(
    post,
    path = "/api/robots/{id}/mark",
    tag = "command",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "robot id")),
    request_body(content = Option<Object>, description = "MarkRequest: note (optional, one line, at most 500 characters); the body may be left out"),
    responses(
        (status = 200, description = "marked", body = MarkMade),
        (status = 400, description = "not a JSON object", body = ErrorBody),
        (status = 413, description = "body over 16 KiB", body = ErrorBody),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low", body = ErrorBody),
        (status = 404, description = "unknown robot, or no state yet (no pose to mark)", body = ErrorBody),
        (status = 415, description = "the body is not declared as application/json", body = ErrorBody),
        (status = 422, description = "a note too long or with control characters, or unknown fields", body = ErrorBody),
    )
)]
pub(super) async fn post_mark(
    Operator(caller): Operator,
    State(state): State<AppState>,
    Path(robot): Path<String>,
    OptionalJsonBody(mark): OptionalJsonBody<MarkRequest>,
) -> Result<Json<MarkMade>, ApiError> {
    let id = known_robot(&state, &robot)?;
    let front = state
        .commander
        .fleet
        .get(&robot)
        .and_then(|e| e.state)
        .and_then(|s| s.modules.first().copied())
        .ok_or_else(|| ApiError::NoState(robot.clone()))?;
    let stamp_ns = crate::command::now_ns();
    let detail = if mark.note.is_empty() {
        format!("mark by {}", caller.name)
    } else {
        format!("{} (mark by {})", mark.note, caller.name)
    };
    let event = Event {
        pose: Some(EventPose {
            x: front.x,
            y: front.y,
            theta: front.theta,
        }),
        ..Event::new(id, stamp_ns, EventKind::Mark, detail)
    };
    // No listener is fine: nothing records right now (the answer still says where).
    let _ = state.server_events.send(event);
    Ok(Json(MarkMade {
        robot,
        stamp_ns,
        x: front.x,
        y: front.y,
        theta: front.theta,
        note: mark.note,
    }))
}

/// Every module's path under a held command (see [`preview`]).
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct Preview {
    /// The robot.
    pub robot: String,
    /// The command imagined, after clamping to the robot's limits.
    pub cmd: ClampedCmd,
    /// How far ahead, s.
    pub horizon_s: f64,
    /// Time between samples, s.
    pub sample_s: f64,
    /// One path per module, front first: its centre at the start and every sample after.
    #[schema(value_type = Vec<Vec<Object>>)]
    pub modules: Vec<Vec<PreviewPoint>>,
}

/// A module's centre in a preview, m (world frame).
#[derive(Debug, Clone, Copy, Serialize, utoipa::ToSchema)]
pub struct PreviewPoint {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
}

/// The time between a preview's samples, s.
const PREVIEW_SAMPLE_S: f64 = 0.1;

/// Where every module of the chain will go over the next seconds (3 by default) if the command
/// is held, from the robot's newest state, with the agent's default control law and command
/// shaping on the simulator's kinematic plant: for the operator page's faint preview while a
/// control is held. Moves nothing.
#[utoipa::path(
    post,
    path = "/api/robots/{id}/preview",
    tag = "command",
    security(("bearer" = [])),
    params(("id" = String, Path, description = "robot id")),
    request_body(content = Object, description = "PreviewRequest: v, omega (required), horizon_s (optional, <= 10)"),
    responses(
        (status = 200, description = "the paths", body = Preview),
        (status = 400, description = "not a JSON object", body = ErrorBody),
        (status = 413, description = "body over 16 KiB", body = ErrorBody),
        (status = 401, description = "no or bad token", body = ErrorBody),
        (status = 403, description = "role too low", body = ErrorBody),
        (status = 404, description = "unknown robot, or no state yet", body = ErrorBody),
        (status = 415, description = "the body is not declared as application/json", body = ErrorBody),
        (status = 422, description = "non-finite speeds, a bad horizon, or unknown fields", body = ErrorBody),
        (status = 503, description = "the robot has not described itself", body = ErrorBody),
    )
)]
pub(super) async fn post_preview(
    _operator: Operator,
    State(state): State<AppState>,
    Path(robot): Path<String>,
    JsonBody(ask): JsonBody<proto::PreviewRequest>,
) -> Result<Json<Preview>, ApiError> {
    let id = known_robot(&state, &robot)?;
    let entry = state
        .commander
        .fleet
        .get(&robot)
        .ok_or_else(|| ApiError::UnknownRobot(robot.clone()))?;
    let robot_state = entry
        .state
        .ok_or_else(|| ApiError::NoState(robot.clone()))?;
    let info = match entry.info {
        Some(info) => info,
        None => std::sync::Arc::new(
            state
                .commander
                .relay
                .info(&id)
                .await
                .map_err(CommandError::from)?,
        ),
    };
    let asked = DriveCommand::new(ask.v, ask.omega, Source::Api);
    let cmd = crate::command::clamp(&asked, &info, state.commander.v_cap);
    let horizon_s = ask.horizon_s.unwrap_or(proto::PreviewRequest::HORIZON_S);
    let start: Vec<control::preview::ModulePose> = robot_state
        .modules
        .iter()
        .map(|m| control::preview::ModulePose {
            x: m.x,
            y: m.y,
            theta: m.theta,
        })
        .collect();
    let v_now = robot_state.modules.first().map_or(0.0, |m| m.v);
    let params = crate::command::params_of(&info).map_err(|why| {
        ApiError::Unprocessable(format!(
            "cannot preview `{robot}`: its description is outside what the preview models: {why}"
        ))
    })?;
    let paths = control::preview::preview(
        &params,
        crate::command::default_strategy(),
        &start,
        v_now,
        control::kinematics::Twist::new(cmd.v, cmd.omega),
        horizon_s,
        PREVIEW_SAMPLE_S,
    )
    .map_err(|e| ApiError::Unprocessable(format!("cannot preview `{robot}`: {e}")))?;
    Ok(Json(Preview {
        robot,
        cmd: ClampedCmd {
            v: cmd.v,
            omega: cmd.omega,
        },
        horizon_s,
        sample_s: control::preview::sample_period_s(&params, horizon_s, PREVIEW_SAMPLE_S),
        modules: paths
            .into_iter()
            .map(|path| {
                path.into_iter()
                    .map(|(x, y)| PreviewPoint { x, y })
                    .collect()
            })
            .collect(),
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
    // Any claim of the caller's token: HTTP commands, or a teleop socket opened with it. A
    // held command of theirs ends with its zero.
    let released = state.commander.give_up_lease(&id, &caller.name).await;
    Ok(Json(LeaseReleased { released }))
}
