//! The request trace layer: a `request` span per HTTP request with its method and path, and a
//! debug event when it is answered, with the status and the time taken. Never the query string
//! or a header: the page's URL and the API's `Authorization` header carry tokens. See them with
//! `RUST_LOG=server::api::trace=debug`; server errors (5xx) are logged at `error` always.
//!
//! The span is at debug level (tower-http's own default), so that it costs nothing unless
//! asked for: an enabled span (made, its fields formatted, entered at every poll) was about
//! 3 us of the server's CPU per request, a twentieth of an HTTP command
//! (`cargo bench -p msmr-tests --bench http_api`). Without it, a line logged while a request
//! is served (a 5xx included) does not name the request's path.

use axum::body::Body;
use axum::http::{Request, Response};
use std::time::Duration;
use tower_http::classify::{ServerErrorsAsFailures, SharedClassifier};
use tower_http::trace::TraceLayer;
use tracing::Span;

/// The span of one request.
fn span(request: &Request<Body>) -> Span {
    tracing::debug_span!(
        "request",
        method = %request.method(),
        path = %request.uri().path(),
    )
}

/// The event of its answer.
fn answered(response: &Response<Body>, latency: Duration, _span: &Span) {
    tracing::debug!(
        status = response.status().as_u16(),
        latency_us = latency.as_micros() as u64,
        "answered"
    );
}

/// The request trace layer's type.
pub type RequestTrace = TraceLayer<
    SharedClassifier<ServerErrorsAsFailures>,
    fn(&Request<Body>) -> Span,
    (),
    fn(&Response<Body>, Duration, &Span),
>;

/// The layer ([`span`] and [`answered`]; failures as `tower_http` logs them).
pub fn layer() -> RequestTrace {
    TraceLayer::new_for_http()
        .make_span_with(span as fn(&Request<Body>) -> Span)
        .on_request(())
        .on_response(answered as fn(&Response<Body>, Duration, &Span))
}
