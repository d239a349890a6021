//! Mission, queue, pose and safety endpoints: each parses its input, asks the mission queue or
//! the watchdog, and turns the answer into JSON.

use super::ApiState;
use super::error::{ApiError, Body, OptionalBody};
use axum::Json;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::IntoResponse;
use bedside_mission::{Confirmation, Mission, MissionId, MissionRecord, Priority};
use bedside_runtime::settings::PlaceSettings;
use serde::Deserialize;
use serde_json::{Value, json};

/// `POST /missions` body.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewMission {
    pub mission: Mission,
    #[serde(default)]
    pub priority: Priority,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfirmBody {
    pub what: Option<Confirmation>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReasonBody {
    pub reason: Option<String>,
}

fn mission_id(raw: &str) -> Result<MissionId, ApiError> {
    raw.trim_start_matches('#')
        .parse::<u64>()
        .map(MissionId)
        .map_err(|_| {
            ApiError::new(
                StatusCode::BAD_REQUEST,
                format!("`{raw}` is not a mission id (a whole number)"),
            )
        })
}

pub async fn create(
    State(api): State<ApiState>,
    Body(new): Body<NewMission>,
) -> Result<impl IntoResponse, ApiError> {
    let record = api.missions.submit_with(new.mission, new.priority).await?;
    Ok((StatusCode::CREATED, Json(record)))
}

pub async fn list(State(api): State<ApiState>) -> Result<Json<Vec<MissionRecord>>, ApiError> {
    Ok(Json(api.missions.list().await?))
}

pub async fn show(
    State(api): State<ApiState>,
    Path(id): Path<String>,
) -> Result<Json<MissionRecord>, ApiError> {
    Ok(Json(api.missions.get(mission_id(&id)?).await?))
}

pub async fn cancel(
    State(api): State<ApiState>,
    Path(id): Path<String>,
) -> Result<Json<MissionRecord>, ApiError> {
    Ok(Json(api.missions.cancel(mission_id(&id)?).await?))
}

pub async fn confirm(
    State(api): State<ApiState>,
    Path(id): Path<String>,
    OptionalBody(body): OptionalBody<ConfirmBody>,
) -> Result<Json<Value>, ApiError> {
    let id = mission_id(&id)?;
    let what = api.missions.confirm(id, body.and_then(|b| b.what)).await?;
    Ok(Json(json!({ "id": id, "confirmed": what })))
}

pub async fn pause(
    State(api): State<ApiState>,
    OptionalBody(body): OptionalBody<ReasonBody>,
) -> Result<Json<Value>, ApiError> {
    let reason = body
        .and_then(|b| b.reason)
        .unwrap_or_else(|| "paused by request".into());
    bedside_runtime::text::check_text(&reason, bedside_runtime::text::MAX_TEXT_CHARS).map_err(
        |e| {
            ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!("invalid `reason`: it {e}"),
            )
        },
    )?;
    api.missions.pause(reason).await?;
    Ok(Json(json!(api.missions.state())))
}

pub async fn resume(State(api): State<ApiState>) -> Result<Json<Value>, ApiError> {
    api.missions.resume().await?;
    Ok(Json(json!(api.missions.state())))
}

pub async fn clear_finished(State(api): State<ApiState>) -> Result<Json<Value>, ApiError> {
    let cleared = api.missions.clear_finished().await?;
    Ok(Json(json!({ "cleared": cleared })))
}

pub async fn confirm_pose(
    State(api): State<ApiState>,
    OptionalBody(pose): OptionalBody<PlaceSettings>,
) -> Result<Json<Value>, ApiError> {
    if let Some(p) = &pose
        && !(p.x_mm.is_finite() && p.y_mm.is_finite() && p.heading_deg.is_finite())
    {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "x_mm, y_mm and heading_deg must be finite numbers",
        ));
    }
    let pose = api.missions.confirm_pose(pose.map(|p| p.pose())).await?;
    Ok(Json(json!({ "pose": super::status::PoseView::from(pose) })))
}

pub async fn estop(
    State(api): State<ApiState>,
    OptionalBody(body): OptionalBody<ReasonBody>,
) -> Result<Json<Value>, ApiError> {
    let reason = body
        .and_then(|b| b.reason)
        .unwrap_or_else(|| "API request".into());
    api.watchdog.emergency_stop(reason);
    // The latch goes through the watchdog's inbox; the stop is in effect once it shows.
    let mut safety = api.watchdog.subscribe();
    let latched = tokio::time::timeout(
        std::time::Duration::from_secs(1),
        safety.wait_for(|s| s.fault().is_some()),
    )
    .await;
    match latched {
        Ok(Ok(s)) => Ok(Json(json!({ "fault": s.fault() }))),
        _ => Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "the watchdog did not confirm the emergency stop",
        )),
    }
}

/// "At home now": the robot re-localises against the home corner; the outcome shows in the
/// status's `control` (autonomous on success, lost on failure).
pub async fn at_home(State(api): State<ApiState>) -> Result<(StatusCode, Json<Value>), ApiError> {
    api.modes
        .at_home()
        .await
        .map_err(|e| ApiError::new(StatusCode::CONFLICT, e.to_string()))?;
    Ok((
        StatusCode::ACCEPTED,
        Json(json!({ "control": api.modes.mode() })),
    ))
}

/// Gives manual control back to the missions (refused while the pose is not trusted).
pub async fn release_manual(State(api): State<ApiState>) -> Result<Json<Value>, ApiError> {
    api.modes
        .release()
        .await
        .map_err(|e| ApiError::new(StatusCode::CONFLICT, e.to_string()))?;
    Ok(Json(json!({ "control": api.modes.mode() })))
}

pub async fn reset_fault(State(api): State<ApiState>) -> Result<Json<Value>, ApiError> {
    api.watchdog
        .reset()
        .await
        .map_err(|e| ApiError::new(StatusCode::CONFLICT, e.to_string()))?;
    Ok(Json(json!({ "fault": null })))
}
