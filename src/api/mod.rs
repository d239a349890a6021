//! The local HTTP/JSON API (axum, on the runtime's tokio): missions, the queue, the pose, safety
//! and a status stream, all through the actors' handles — the API holds no state of its own.
//!
//! It listens on 127.0.0.1 by default. Any other address needs a bearer token (`api.token`, or
//! `BEDSIDE__API__TOKEN` in the environment); without one the configuration is refused and the
//! runtime does not start. A configured token is required on every request, loopback included.
//! Bodies are limited to `api.max_body_bytes`; every error is JSON `{"error": "..."}`. The shape
//! is documented in `openapi.json` (served at `GET /openapi.json`), kept by hand and tested
//! against the server (`tests/api.rs`).

mod auth;
mod error;
mod missions;
pub mod status;

pub use auth::bind_refusal;
pub use error::ApiError;

use crate::Robot;
use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;
use axum::routing::{get, post};
use bedside_mission::MissionHandle;
use bedside_runtime::WheelPair;
use bedside_runtime::actors::mode_switch::ModeHandle;
use bedside_runtime::actors::motion::MotionHandle;
use bedside_runtime::actors::odometer::OdometerHandle;
use bedside_runtime::actors::watchdog::WatchdogHandle;
use bedside_runtime::settings::Checker;
use bedside_runtime::timing::LoopMetrics;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::sync::Arc;
use tokio::net::TcpListener;
use tokio::sync::watch;

/// The API's shape, kept by hand next to the handlers.
pub const OPENAPI: &str = include_str!("openapi.json");

/// `[api]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ApiSettings {
    /// Address and port to listen on (`bedside run --serve`); port 0 picks a free one.
    pub listen: String,
    /// Bearer token; required for a non-loopback `listen`. Never written out in full (`config
    /// check` prints the configuration).
    #[serde(skip_serializing_if = "Option::is_none", serialize_with = "redacted")]
    pub token: Option<String>,
    /// Largest request body accepted.
    pub max_body_bytes: usize,
}

fn redacted<S: serde::Serializer>(token: &Option<String>, s: S) -> Result<S::Ok, S::Error> {
    match token {
        Some(_) => s.serialize_str("(set, not shown)"),
        None => s.serialize_none(),
    }
}

impl Default for ApiSettings {
    fn default() -> Self {
        ApiSettings {
            listen: "127.0.0.1:7477".into(),
            token: None,
            max_body_bytes: 16 * 1024,
        }
    }
}

impl ApiSettings {
    pub fn listen_addr(&self) -> Option<SocketAddr> {
        self.listen.parse().ok()
    }

    /// The token if one is set (a blank one counts as none).
    pub fn token(&self) -> Option<&str> {
        self.token.as_deref().filter(|t| !t.trim().is_empty())
    }

    pub fn check(&self, c: &mut Checker) {
        match self.listen_addr() {
            None => c.invalid(
                "api.listen",
                format!("\"{}\"", self.listen),
                "an IP address and port, e.g. \"127.0.0.1:7477\"",
            ),
            Some(addr) => {
                if let Some(why) = bind_refusal(addr, self.token()) {
                    c.invalid("api.listen", format!("\"{}\"", self.listen), why);
                }
            }
        }
        if !(64..=1024 * 1024).contains(&self.max_body_bytes) {
            c.invalid(
                "api.max_body_bytes",
                self.max_body_bytes,
                "from 64 to 1048576 bytes",
            );
        }
    }
}

/// The handles the handlers use.
#[derive(Clone)]
pub struct ApiState {
    pub missions: MissionHandle,
    pub watchdog: WatchdogHandle,
    pub motion: MotionHandle,
    pub odometer: OdometerHandle,
    pub modes: ModeHandle,
    pub speeds: watch::Receiver<WheelPair<f64>>,
    /// The control loop's timing statistics.
    pub timing: LoopMetrics,
}

impl ApiState {
    pub fn new(robot: &Robot, mm_per_pulse: f64) -> Self {
        ApiState {
            missions: robot.missions.clone(),
            watchdog: robot.watchdog.clone(),
            motion: robot.motion.clone(),
            odometer: robot.odometer.clone(),
            modes: robot.modes.clone(),
            speeds: status::track_speeds(robot.sampler.subscribe(), mm_per_pulse),
            timing: robot.sampler.metrics().clone(),
        }
    }
}

async fn openapi() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "application/json")], OPENAPI)
}

async fn no_such_endpoint() -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "no such endpoint (see GET /openapi.json)",
    )
}

async fn wrong_method() -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "this endpoint does not take that method (see GET /openapi.json)",
    )
}

/// The whole API.
pub fn router(state: ApiState, settings: &ApiSettings) -> Router {
    let token: Option<Arc<str>> = settings.token().map(Arc::from);
    Router::new()
        .route("/openapi.json", get(openapi))
        .route("/status", get(status::status))
        .route("/status/stream", get(status::stream))
        .route("/missions", get(missions::list).post(missions::create))
        .route("/missions/{id}", get(missions::show))
        .route("/missions/{id}/cancel", post(missions::cancel))
        .route("/missions/{id}/confirm", post(missions::confirm))
        .route("/queue/pause", post(missions::pause))
        .route("/queue/resume", post(missions::resume))
        .route("/queue/clear-finished", post(missions::clear_finished))
        .route("/pose/confirm", post(missions::confirm_pose))
        .route("/estop", post(missions::estop))
        .route("/faults/reset", post(missions::reset_fault))
        .route("/home/arrived", post(missions::at_home))
        .route("/manual/release", post(missions::release_manual))
        .fallback(no_such_endpoint)
        .method_not_allowed_fallback(wrong_method)
        .with_state(state)
        .layer(DefaultBodyLimit::max(settings.max_body_bytes))
        .layer(axum::middleware::from_fn_with_state(
            token,
            auth::require_token,
        ))
}

/// Binds the listen address (before anything is announced, so a busy port is an error at start).
pub async fn bind(settings: &ApiSettings) -> std::io::Result<TcpListener> {
    let addr = settings.listen_addr().ok_or_else(|| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("api.listen = {:?} is not an address", settings.listen),
        )
    })?;
    TcpListener::bind(addr).await
}

/// Serves until `shutdown` resolves.
pub async fn serve(
    listener: TcpListener,
    router: Router,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    axum::serve(listener, router)
        .with_graceful_shutdown(shutdown)
        .await
}
