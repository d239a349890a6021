//! `POST /manual/drive` and `POST /manual/drive/stop`: the web app's on-screen joystick, with a
//! dead-man that holds over the network.
//!
//! A page cannot hold a button down on the robot: its tab can close, its phone can leave the
//! Wi-Fi, its connection can stall. So each drive command holds for a short *lease*
//! ([`DRIVE_LEASE`]) that the page renews at about 20 Hz while the stick is held; when no
//! renewal comes in time — released, tab closed, connection lost — the motion authority lets go
//! of the dead-man, exactly as the gamepad's button being released. The lease is the authority's
//! and exclusive: each page names itself (`client`, an id it makes when it loads), a second page
//! is told "driving from another device" and drives only if it asks to take over
//! (`take_over: true`), which the first then hears on its next command. The deflection is
//! mapped with the gamepad's own [`StickMapping`], so there is one path to the motors and one
//! speed limit, never a second writer of motion.

use super::ApiState;
use super::error::{ApiError, Body, OptionalBody};
use super::stops::refused;
use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use bedside_runtime::authority::Owner;
use bedside_runtime::manual::StickMapping;
use serde::Deserialize;
use serde_json::{Value, json};
use std::time::Duration;

/// How long one drive command holds. With the control loop's 50 ms period the motors stop at
/// most this plus one period after the last renewal: within the 200 ms the issue asks of a
/// released or lost stick. The page renews every 50 ms, so two renewals may be lost or late
/// before the robot stops.
pub const DRIVE_LEASE: Duration = Duration::from_millis(150);

/// The longest page id taken.
const MAX_CLIENT_CHARS: usize = 64;

/// `POST /manual/drive` body: the stick's deflection, and who drives.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveBody {
    /// −1 (full reverse) to 1 (full forward).
    pub forward: f64,
    /// −1 (full right, clockwise) to 1 (full left).
    pub turn: f64,
    /// The page's id (made when it loaded); none: one shared "api" client.
    #[serde(default)]
    pub client: Option<String>,
    /// Take the lease from another page that holds it.
    #[serde(default)]
    pub take_over: bool,
}

/// `POST /manual/drive/stop` body.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StopBody {
    #[serde(default)]
    pub client: Option<String>,
}

/// The lease's owner a request names: printable ASCII, at most [`MAX_CLIENT_CHARS`].
fn owner(client: Option<String>) -> Result<Owner, ApiError> {
    let id = client.unwrap_or_else(|| "api".into());
    if id.is_empty() || id.len() > MAX_CLIENT_CHARS || !id.bytes().all(|b| b.is_ascii_graphic()) {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!(
                "invalid `client`: 1 to {MAX_CLIENT_CHARS} printable ASCII characters without spaces"
            ),
        ));
    }
    Ok(Owner::Screen(id))
}

fn mapping(api: &ApiState) -> Result<StickMapping, ApiError> {
    api.web
        .as_ref()
        .map(|w| w.mapping)
        .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, "no on-screen joystick here"))
}

/// Drives for [`DRIVE_LEASE`] at the deflection given; renew it to keep driving.
pub async fn drive(
    State(api): State<ApiState>,
    Body(body): Body<DriveBody>,
) -> Result<Json<Value>, ApiError> {
    for (field, value) in [("forward", body.forward), ("turn", body.turn)] {
        if !(value.is_finite() && (-1.0..=1.0).contains(&value)) {
            return Err(ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!("{field} must be a number from -1 to 1, not {value}"),
            ));
        }
    }
    let speeds = mapping(&api)?.wheel_speeds(body.forward, body.turn);
    let owner = owner(body.client)?;
    api.authority
        .drive(
            owner,
            speeds.left,
            speeds.right,
            body.take_over,
            Some(DRIVE_LEASE),
        )
        .await
        .map_err(refused)?;
    let view = api.authority.view();
    Ok(Json(json!({
        "lease_ms": DRIVE_LEASE.as_millis() as u64,
        "control": view.control,
        "mover": view.permit.mover,
    })))
}

/// Lets go of the on-screen dead-man now (the robot stops). Refused (409) for a page that does
/// not hold the lease: its stop must not stop the page that took over.
pub async fn stop(
    State(api): State<ApiState>,
    OptionalBody(body): OptionalBody<StopBody>,
) -> Result<Json<Value>, ApiError> {
    mapping(&api)?;
    let owner = owner(body.and_then(|b| b.client))?;
    api.authority.let_go(owner).await.map_err(refused)?;
    Ok(Json(json!({ "control": api.authority.mode() })))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_page_id_is_printable_ascii_of_bounded_length() {
        assert_eq!(owner(None).unwrap(), Owner::Screen("api".into()));
        assert_eq!(
            owner(Some("tab-4f2a".into())).unwrap(),
            Owner::Screen("tab-4f2a".into())
        );
        for bad in ["", "with space", "caf\u{e9}", &"x".repeat(65)] {
            assert!(owner(Some(bad.into())).is_err(), "{bad:?}");
        }
    }
}
