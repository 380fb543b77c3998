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
    State(fleet): State<Fleet>,
) -> Result<Json<Vec<RobotSummary>>, ApiError> {
    caller.require(Role::Viewer)?;
    let robots = fleet
        .list()
        .into_iter()
        .map(|(robot_id, entry)| RobotSummary {
            id: robot_id.to_string(),
            online: entry.online,
            mode: entry.mode(),
            // Leases are not granted yet, so nobody holds one.
            lease: None,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::api::{AppState, app};
    use crate::auth::TokenTable;
    use std::sync::Arc;
    use crate::config::TokenLists;
    use axum::body::Body;
    use axum::http::{Request, StatusCode};
    use tower::ServiceExt;

    fn state() -> AppState {
        let fleet = Fleet::default();
        fleet.set_online(proto::RobotId::new("r1").expect("id"), true);
        AppState {
            tokens: Arc::new(TokenTable::new(&TokenLists {
                viewer: vec!["v".into()],
                ..TokenLists::default()
            })),
            fleet,
        }
    }

    async fn get_json(uri: &str, token: Option<&str>) -> (StatusCode, serde_json::Value) {
        let mut req = Request::get(uri);
        if let Some(t) = token {
            req = req.header("authorization", format!("Bearer {t}"));
        }
        let response = app(state())
            .oneshot(req.body(Body::empty()).expect("request"))
            .await
            .expect("infallible");
        let status = response.status();
        let bytes = axum::body::to_bytes(response.into_body(), 1 << 20)
            .await
            .expect("body");
        (status, serde_json::from_slice(&bytes).expect("json"))
    }

    #[tokio::test]
    async fn robots_are_listed_with_no_mode_before_a_state() {
        let (status, body) = get_json("/api/robots", Some("v")).await;
        assert_eq!(status, StatusCode::OK);
        assert_eq!(
            body,
            serde_json::json!([{"id": "r1", "online": true, "mode": null, "lease": null}])
        );
    }

    #[tokio::test]
    async fn a_known_robot_without_state_is_404_and_no_token_is_401() {
        let (status, body) = get_json("/api/robots/r1/state", Some("v")).await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        assert!(body["error"].is_string());
        let (status, body) = get_json("/api/robots", None).await;
        assert_eq!(status, StatusCode::UNAUTHORIZED);
        assert!(body["error"].is_string());
    }
}
