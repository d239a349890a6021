//! The web app: its assets (embedded in the binary, so the robot's board serves it with no
//! internet), the page's view of the configuration (`GET /web/config`) and the on-screen
//! joystick's lease (`../manual.rs`).
//!
//! The page is plain HTML, CSS and JavaScript in `web/` at the repository's root, compiled in
//! with `include_bytes!`: no framework and no build step, so what is in the repository is what
//! the robot serves (the book's "The web app" page says why and how big it is).

mod assets;

pub use assets::{ASSETS, Asset, asset_for};

use crate::BedsideSettings;
use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde_json::{Value, json};

use super::ApiState;
use super::error::ApiError;

/// What the web app's endpoints need beyond the API's handles.
#[derive(Debug)]
pub struct WebApp {
    /// `GET /web/config`'s answer, built once: the configuration does not change while running.
    page_config: Value,
    /// How the on-screen joystick's deflection becomes wheel speeds: the gamepad's own mapping
    /// (`[joystick]`'s dead zone, speed and turn limits).
    pub(super) mapping: bedside_runtime::manual::StickMapping,
}

impl WebApp {
    pub fn new(config: &BedsideSettings) -> Self {
        WebApp {
            page_config: page_config(config),
            mapping: config.joystick.mapping(config.platform.wheel_base_mm),
        }
    }
}

/// The configuration as the page draws and words it: the room, its furniture, the places and
/// route graph, the home corner, the footprint, the items and the patient view's words.
pub fn page_config(config: &BedsideSettings) -> Value {
    let items: Vec<Value> = config
        .items
        .iter()
        .map(|item| {
            json!({
                "name": item.name,
                "from": item.from,
                "to": item.to.as_deref().unwrap_or(&config.web.patient_place),
                "label": item.label,
                "icon": item.icon,
            })
        })
        .collect();
    let sim_boxes: Vec<Value> = config
        .sim
        .as_ref()
        .map(|s| s.boxes.iter().map(|b| json!(b)).collect())
        .unwrap_or_default();
    json!({
        "text": config.web.text(),
        "patient_place": config.web.patient_place,
        "items": items,
        "room": config.room,
        "sim_boxes": sim_boxes,
        "places": config.places,
        "routes": config.routes,
        "home_corner": config.home.corner,
        "body_radius_mm": config.platform.body_radius_mm,
        "max_speed_mm_s": config.controller.max_speed_mm_s,
        "joystick": {
            "max_speed_mm_s": config.joystick.max_speed_mm_s,
            "max_turn_deg_s": config.joystick.max_turn_deg_s,
            "lease_ms": super::manual::DRIVE_LEASE.as_millis() as u64,
        },
        "period_ms": config.sampler.period_ms,
    })
}

/// `GET /web/config`.
pub async fn config(State(api): State<ApiState>) -> Result<axum::Json<Value>, ApiError> {
    let web = api
        .web
        .as_ref()
        .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, "no web app here"))?;
    Ok(axum::Json(web.page_config.clone()))
}

/// What every asset answer carries: the page may only load from the robot itself and may not be
/// framed by another site (a frame could trick a tap onto STOP or the joystick), and the
/// browser must take the content type as given.
fn protect(h: &mut HeaderMap) {
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(
            "default-src 'self'; img-src 'self' data:; base-uri 'none'; form-action 'self'; frame-ancestors 'none'",
        ),
    );
    h.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
}

/// `GET` of a page or asset: the embedded bytes, revalidated on every load (`no-cache` with an
/// ETag: a 304 costs a few bytes, and a new binary's page shows at once).
pub async fn serve_asset(request: Request) -> Response {
    let Some(asset) = asset_for(request.uri().path()) else {
        return ApiError::new(StatusCode::NOT_FOUND, "no such page").into_response();
    };
    let etag = asset.etag();
    let fresh = request
        .headers()
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|tag| tag.trim() == etag));
    let mut response = if fresh {
        StatusCode::NOT_MODIFIED.into_response()
    } else {
        (
            [(
                header::CONTENT_TYPE,
                HeaderValue::from_static(asset.content_type),
            )],
            asset.bytes,
        )
            .into_response()
    };
    let h = response.headers_mut();
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    if let Ok(tag) = HeaderValue::from_str(&etag) {
        h.insert(header::ETAG, tag);
    }
    protect(h);
    response
}

/// Whether `path` is one of the web app's pages or assets: served without the token (the page
/// itself holds nothing secret; it asks for the token before it shows anything of the robot).
pub fn is_public_asset(path: &str) -> bool {
    asset_for(path).is_some()
}
