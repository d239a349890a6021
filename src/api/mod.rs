//! The local HTTP/JSON API (axum's router, served by hyper on a tokio runtime of its own):
//! missions, the queue, the pose, safety and a status stream, all through the actors' handles —
//! the API holds no state of its own.
//!
//! It listens on 127.0.0.1 by default. Any other address needs a bearer token (`api.token`, or
//! `BEDSIDE__API__TOKEN` in the environment); without one the configuration is refused and the
//! runtime does not start. A configured token is required on every request, loopback included.
//! In front of the token, the gate (`guard.rs`) refuses what a web page could send: a foreign
//! `Host` or `Origin`, a state-changing request that is not JSON. Bodies are read whole within
//! `api.max_body_bytes` and `api.body_read_timeout_ms` (`read_body.rs`); connections are capped
//! and their headers timed (`serve.rs`); every error is JSON `{"error": "..."}`. The shape is
//! documented in `openapi.json` (served at `GET /openapi.json`), kept by hand and tested against
//! the server (`tests/api.rs`).
//!
//! The layers a request passes, outermost first: gate, token, body, JSON errors, router.

mod auth;
mod error;
mod guard;
mod manual;
mod missions;
mod read_body;
mod serve;
mod session;
mod slots;
pub mod status;
pub mod stops;
pub mod voice;
pub mod web;

pub use auth::bind_refusal;
pub use error::ApiError;
pub use guard::CLIENT_HEADER;

use crate::Robot;
use axum::Router;
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;
use axum::routing::{get, post};
use bedside_mission::MissionHandle;
use bedside_runtime::WheelPair;
use bedside_runtime::actors::authority::AuthorityHandle;
use bedside_runtime::actors::motion::MotionHandle;
use bedside_runtime::actors::odometer::OdometerHandle;
use bedside_runtime::actors::watchdog::WatchdogHandle;
use bedside_runtime::settings::Checker;
use bedside_runtime::timing::LoopMetrics;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::sync::{Semaphore, watch};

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
    /// Host names (without a port) the API is reached by besides the listen address (and, for
    /// a loopback listen, `localhost`, `127.0.0.1`, `[::1]`): e.g. the robot's `robot.local`.
    /// Any other `Host` is refused (DNS rebinding).
    pub allowed_hosts: Vec<String>,
    /// Origins (`http://host[:port]`) of web pages served elsewhere that may call the API;
    /// the API's own origin always may. Empty: no other page may.
    pub allowed_origins: Vec<String>,
    /// Connections served at once. At the cap a new connection takes the slot of the oldest one
    /// holding no request (`slots.rs`); only when every one holds a request does it get 503.
    pub max_connections: usize,
    /// Status streams (`GET /status/stream`) open at once; past it 503.
    pub max_status_streams: usize,
    /// A request's headers must arrive within this, and a kept-alive connection is closed after
    /// this long without a request.
    pub header_read_timeout_ms: u64,
    /// A request's body must arrive within this once its headers are in.
    pub body_read_timeout_ms: u64,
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
            allowed_hosts: Vec::new(),
            allowed_origins: Vec::new(),
            // A board has a few hundred descriptors to spare at most, and the API's callers are
            // an operator's CLI, a dashboard or two and a web app: 64 leaves room for all of them
            // with their keep-alive connections, and bounds what a flood can take.
            max_connections: 64,
            // Each stream sends a status on every change; a handful of dashboards is plenty.
            max_status_streams: 8,
            // Far above what a local client on loopback or a LAN needs; short enough that idle
            // or half-sent connections give their slot back within seconds.
            header_read_timeout_ms: 5_000,
            body_read_timeout_ms: 5_000,
        }
    }
}

/// The bounds on one value of `[api]`: (key, value, least, most, unit).
type Bound = (&'static str, u64, u64, u64, &'static str);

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
        let bounds: [Bound; 5] = [
            (
                "api.max_body_bytes",
                self.max_body_bytes as u64,
                64,
                1024 * 1024,
                "bytes",
            ),
            // The CLI, a dashboard's stream and its requests need a few; more than the
            // descriptors a board has to spare would defeat the cap.
            (
                "api.max_connections",
                self.max_connections as u64,
                4,
                4096,
                "connections",
            ),
            (
                "api.max_status_streams",
                self.max_status_streams as u64,
                1,
                256,
                "streams",
            ),
            (
                "api.header_read_timeout_ms",
                self.header_read_timeout_ms,
                100,
                600_000,
                "ms",
            ),
            (
                "api.body_read_timeout_ms",
                self.body_read_timeout_ms,
                100,
                600_000,
                "ms",
            ),
        ];
        for (key, value, lo, hi, unit) in bounds {
            if !(lo..=hi).contains(&value) {
                c.invalid(
                    key,
                    value,
                    format!("a whole number from {lo} to {hi} {unit}"),
                );
            }
        }
        if self.max_status_streams >= self.max_connections {
            c.invalid(
                "api.max_status_streams",
                self.max_status_streams,
                format!(
                    "fewer than api.max_connections ({}), or open streams would leave no connection for a request",
                    self.max_connections
                ),
            );
        }
        for (i, host) in self.allowed_hosts.iter().enumerate() {
            if let Some(why) = guard::host_refusal(host) {
                c.invalid(format!("api.allowed_hosts[{i}]"), format!("{host:?}"), why);
            }
        }
        for (i, origin) in self.allowed_origins.iter().enumerate() {
            if let Some(why) = guard::origin_refusal(origin) {
                c.invalid(
                    format!("api.allowed_origins[{i}]"),
                    format!("{origin:?}"),
                    why,
                );
            }
        }
    }

    /// The connection bounds `serve` applies.
    fn connection_limits(&self) -> serve::ConnectionLimits {
        serve::ConnectionLimits {
            max_connections: self.max_connections,
            header_read_timeout: Duration::from_millis(self.header_read_timeout_ms),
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
    /// Who may move the robot: every stop, pause, resume, reset and the on-screen joystick.
    pub authority: AuthorityHandle,
    pub speeds: watch::Receiver<WheelPair<f64>>,
    /// The control loop's timing statistics.
    pub timing: LoopMetrics,
    /// One permit per status stream that may be open (`api.max_status_streams`; the router
    /// sets the number).
    pub status_streams: Arc<Semaphore>,
    /// The web app and its on-screen joystick ([`ApiState::with_web`]); without it neither is
    /// served (the in-process tests' API).
    pub web: Option<Arc<web::WebApp>>,
    /// The status the streams woken by one sample share (`status.rs`).
    pub shared_status: Arc<status::SharedStatus>,
    /// What `bedside listen` last heard (`POST /voice/heard`, shown in `GET /status`).
    pub voice: voice::VoiceBoard,
}

impl ApiState {
    pub fn new(robot: &Robot, mm_per_pulse: f64) -> Self {
        ApiState {
            missions: robot.missions.clone(),
            watchdog: robot.watchdog.clone(),
            motion: robot.motion.clone(),
            odometer: robot.odometer.clone(),
            authority: robot.authority.clone(),
            speeds: status::track_speeds(robot.sampler.subscribe(), mm_per_pulse),
            timing: robot.sampler.metrics().clone(),
            status_streams: Arc::new(Semaphore::new(ApiSettings::default().max_status_streams)),
            web: None,
            shared_status: Arc::default(),
            voice: voice::VoiceBoard::default(),
        }
    }

    /// With the web app (its pages, `GET /web/config`, the on-screen joystick). Call it on the
    /// robot's runtime: the joystick's lease keeps its timer there.
    pub fn with_web(mut self, config: &crate::BedsideSettings) -> Self {
        self.web = Some(Arc::new(web::WebApp::new(config)));
        self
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
pub fn router(mut state: ApiState, settings: &ApiSettings) -> Router {
    let token: Option<Arc<str>> = settings.token().map(Arc::from);
    let gate = Arc::new(guard::Gate::new(
        settings.listen_addr(),
        &settings.allowed_hosts,
        &settings.allowed_origins,
    ));
    let body_limits = read_body::BodyLimits {
        max_bytes: settings.max_body_bytes,
        timeout: Duration::from_millis(settings.body_read_timeout_ms),
    };
    state.status_streams = Arc::new(Semaphore::new(settings.max_status_streams));
    let mut routes = Router::new();
    if state.web.is_some() {
        let login_token = token.clone();
        routes = routes
            .route("/", get(web::serve_asset))
            .route("/care", get(web::serve_asset))
            .route("/app.js", get(web::serve_asset))
            .route("/map.js", get(web::serve_asset))
            .route("/style.css", get(web::serve_asset))
            .route("/icon.svg", get(web::serve_asset))
            .route("/web/config", get(web::config))
            .route(
                "/login",
                post(move |body| session::login(login_token.clone(), body)),
            )
            .route("/logout", post(session::logout))
            .route("/manual/drive", post(manual::drive))
            .route("/manual/drive/stop", post(manual::stop));
    }
    routes
        .route("/openapi.json", get(openapi))
        .route("/status", get(status::status))
        .route("/status/stream", get(status::stream))
        .route("/missions", get(missions::list).post(missions::create))
        .route("/missions/{id}", get(missions::show))
        .route("/missions/{id}/cancel", post(missions::cancel))
        .route("/missions/{id}/confirm", post(missions::confirm))
        .route("/queue/pause", post(stops::pause))
        .route("/queue/resume", post(stops::resume))
        .route("/queue/clear-finished", post(missions::clear_finished))
        .route("/pose/confirm", post(missions::confirm_pose))
        .route(auth::ESTOP_PATH, post(stops::estop))
        .route("/voice/heard", post(voice::heard))
        .route("/faults/reset", post(stops::reset))
        .route("/home/arrived", post(stops::at_home))
        .route("/manual/release", post(stops::give_back))
        .fallback(no_such_endpoint)
        .method_not_allowed_fallback(wrong_method)
        .with_state(state)
        .layer(axum::middleware::from_fn(error::json_errors))
        .layer(axum::middleware::from_fn_with_state(
            body_limits,
            read_body::read_body,
        ))
        .layer(axum::middleware::from_fn_with_state(
            token,
            auth::require_token,
        ))
        .layer(axum::middleware::from_fn_with_state(gate, guard::gate))
}

/// Connections the kernel queues for `accept`: a burst past it has its SYNs dropped and
/// retried a second later by the peer. Queued connections cost no descriptor, and the server
/// answers the ones past `api.max_connections` at once, so the queue can be deep.
const LISTEN_BACKLOG: u32 = 1024;

/// Binds the listen address (before anything is announced, so a busy port is an error at start).
pub async fn bind(settings: &ApiSettings) -> std::io::Result<TcpListener> {
    let addr = settings.listen_addr().ok_or_else(|| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("api.listen = {:?} is not an address", settings.listen),
        )
    })?;
    let socket = if addr.is_ipv4() {
        tokio::net::TcpSocket::new_v4()?
    } else {
        tokio::net::TcpSocket::new_v6()?
    };
    // As `TcpListener::bind` does: a restart may bind while the last run's sockets linger.
    socket.set_reuseaddr(true)?;
    socket.bind(addr)?;
    socket.listen(LISTEN_BACKLOG)
}

/// Serves until `shutdown` resolves, within the connection bounds of `settings`, on a thread and
/// runtime of its own so that no flood of connections can delay the control loop (`serve.rs`).
pub fn serve(
    listener: TcpListener,
    router: Router,
    settings: &ApiSettings,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> impl std::future::Future<Output = std::io::Result<()>> + Send + 'static {
    serve::serve_apart(listener, router, settings.connection_limits(), shutdown)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn problems(settings: &ApiSettings) -> Vec<String> {
        let mut c = Checker::new();
        settings.check(&mut c);
        c.issues().iter().map(|i| i.key.clone()).collect()
    }

    #[test]
    fn the_defaults_pass_and_each_bound_names_its_key() {
        assert_eq!(problems(&ApiSettings::default()), Vec::<String>::new());
        let bad = ApiSettings {
            max_connections: 2,
            max_status_streams: 0,
            header_read_timeout_ms: 0,
            body_read_timeout_ms: 10_000_000,
            allowed_hosts: vec!["robot.local:7477".into()],
            allowed_origins: vec!["*".into()],
            ..ApiSettings::default()
        };
        assert_eq!(
            problems(&bad),
            [
                "api.max_connections",
                "api.max_status_streams",
                "api.header_read_timeout_ms",
                "api.body_read_timeout_ms",
                "api.allowed_hosts[0]",
                "api.allowed_origins[0]",
            ]
        );
        let streams_fill_the_cap = ApiSettings {
            max_connections: 8,
            max_status_streams: 8,
            ..ApiSettings::default()
        };
        assert_eq!(problems(&streams_fill_the_cap), ["api.max_status_streams"]);
    }
}
