//! The HTTP API: the router and the OpenAPI description generated from its handlers.
//!
//! - [`robots`]: fleet reads (`GET /api/robots`, `GET /api/robots/{id}/state`).

mod robots;

pub use robots::{LeaseView, RobotSummary};

use crate::auth::TokenTable;
use crate::fleet::Fleet;
use axum::extract::FromRef;
use axum::routing::get;
use axum::{Json, Router};
use std::sync::Arc;
use utoipa::OpenApi;
use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityScheme};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// What every handler can reach.
#[derive(Debug, Clone)]
pub struct AppState {
    /// Accepted tokens.
    pub tokens: Arc<TokenTable>,
    /// The fleet registry.
    pub fleet: Fleet,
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
        .split_for_parts();
    let served = openapi.clone();
    let router = router
        .route("/openapi.json", get(move || async move { Json(served) }))
        .with_state(state);
    (router, openapi)
}

/// The whole HTTP API.
pub fn app(state: AppState) -> Router {
    app_and_openapi(state).0
}

