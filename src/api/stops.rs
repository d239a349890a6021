//! The stop contract over HTTP: `POST /estop`, `/queue/pause`, `/queue/resume`, `/faults/reset`,
//! `/home/arrived` and `/manual/release`. Each asks the motion authority (the one place that
//! decides who may move the robot) and answers once it has carried the request out — for a stop,
//! once the stop is on disk. Who asked is recorded with the stop (the client the request names).

use super::ApiState;
use super::error::{ApiError, OptionalBody};
use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode};
use bedside_runtime::actors::authority::{AtHomeError, AuthorityError};
use serde::Deserialize;
use serde_json::{Value, json};
use std::time::Duration;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReasonBody {
    pub reason: Option<String>,
}

/// Who asked, for the stop's record: the client the request says it is (`X-Bedside-Client`).
/// Only names this runtime's own clients; anything else is "the HTTP API".
pub fn requester(headers: &HeaderMap) -> &'static str {
    let client = headers
        .get(super::CLIENT_HEADER)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    match client {
        "web-patient" => "the patient's screen",
        "web-care" | "web" => "the caregiver's screen",
        c if c.starts_with("bedside-cli/") => "the command line",
        _ => "the HTTP API",
    }
}

/// The authority's refusals and failures as HTTP answers: a refusal is a conflict with the
/// state the robot is in (409, naming what to do), a stop that could not be stored a 503.
pub fn refused(e: AuthorityError) -> ApiError {
    let status = match e {
        AuthorityError::Refused(_) | AuthorityError::FixUnavailable(_) => StatusCode::CONFLICT,
        AuthorityError::NotStored(_) | AuthorityError::Stopped => StatusCode::SERVICE_UNAVAILABLE,
    };
    ApiError::new(status, e.to_string())
}

/// A reason from a body (checked as every text the API stores), or `default`.
fn reason_of(body: Option<ReasonBody>, default: &str) -> Result<String, ApiError> {
    let reason = body
        .and_then(|b| b.reason)
        .unwrap_or_else(|| default.into());
    bedside_runtime::text::check_text(&reason, bedside_runtime::text::MAX_TEXT_CHARS).map_err(
        |e| {
            ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!("invalid `reason`: it {e}"),
            )
        },
    )?;
    Ok(reason)
}

/// The stops as they stand after a request: what the page and the CLI show.
fn stops(api: &ApiState) -> Value {
    let view = api.authority.view();
    json!({
        "estop": view.estop,
        "protective": view.protective,
        "pause": view.pause,
        "waiting": view.waiting,
        "missions_held_by": view.missions_held_by,
        "control": view.control,
    })
}

/// An e-stop with `reason` from `by`: what `POST /estop` and a spoken "stop" do.
pub async fn estop_by(api: &ApiState, reason: String, by: &str) -> Result<Value, ApiError> {
    api.authority.estop(reason, by).await.map_err(refused)?;
    Ok(stops(api))
}

/// `POST /estop`: motors to zero now, latched until a reset; answered once it is on disk. Taken
/// without the token (`auth.rs`): anyone in the room may press an e-stop.
pub async fn estop(
    State(api): State<ApiState>,
    headers: HeaderMap,
    OptionalBody(body): OptionalBody<ReasonBody>,
) -> Result<Json<Value>, ApiError> {
    let by = requester(&headers);
    let reason = reason_of(body, &format!("STOP from {by}"))?;
    Ok(Json(estop_by(&api, reason, by).await?))
}

/// `POST /queue/pause`: the missions stop now, braking at the configured deceleration, and hold
/// until a resume (the patient asleep, say).
pub async fn pause(
    State(api): State<ApiState>,
    headers: HeaderMap,
    OptionalBody(body): OptionalBody<ReasonBody>,
) -> Result<Json<Value>, ApiError> {
    let reason = reason_of(body, "paused by request")?;
    api.authority
        .pause(reason, requester(&headers))
        .await
        .map_err(refused)?;
    Ok(Json(stops(&api)))
}

/// `POST /queue/resume`: a person's "go on" (refused under an e-stop: reset it first).
pub async fn resume(
    State(api): State<ApiState>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    api.authority
        .resume(requester(&headers))
        .await
        .map_err(refused)?;
    Ok(Json(stops(&api)))
}

/// `POST /faults/reset`: clears the e-stop and a protective stop whose cause is gone; nothing
/// moves until a resume.
pub async fn reset(
    State(api): State<ApiState>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    api.authority
        .reset(requester(&headers))
        .await
        .map_err(refused)?;
    Ok(Json(stops(&api)))
}

/// How long `POST /home/arrived` waits for the fix: a fix on the defaults takes about a second
/// (settling, five readings per sensor); this leaves room for a slow one with turns, and stays
/// under the CLI client's 10 s transport timeout, so `bedside at-home` hears the answer.
pub const AT_HOME_WAIT: Duration = Duration::from_secs(8);

/// "At home now": the robot re-localises against the home corner, and the answer waits for the
/// outcome — 200 with the fix, 422 with why it failed (the robot is lost), 504 if it has not
/// finished within [`AT_HOME_WAIT`] (it goes on; the status shows its outcome), 409 if refused.
pub async fn at_home(
    State(api): State<ApiState>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    match api
        .authority
        .at_home_and_wait(requester(&headers), AT_HOME_WAIT)
        .await
    {
        Ok(fix) => Ok(Json(json!({
            "fixed": {
                "before": super::status::PoseView::from(fix.before),
                "after": super::status::PoseView::from(fix.after),
                "observations": fix.observations,
                "max_residual_mm": fix.max_residual_mm,
            },
            "control": api.authority.mode(),
        }))),
        Err(AtHomeError::Refused(e)) => Err(refused(e)),
        Err(e @ AtHomeError::Failed(_)) => Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            e.to_string(),
        )),
        Err(e @ AtHomeError::TimedOut(_)) => {
            Err(ApiError::new(StatusCode::GATEWAY_TIMEOUT, e.to_string()))
        }
    }
}

/// `POST /manual/release`: gives manual control back to the missions (refused while the pose
/// is not trusted); the missions go on.
pub async fn give_back(
    State(api): State<ApiState>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    api.authority
        .give_back(requester(&headers))
        .await
        .map_err(refused)?;
    Ok(Json(json!({ "control": api.authority.mode() })))
}
