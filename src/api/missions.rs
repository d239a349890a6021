//! Mission and pose endpoints: each parses its input, asks the mission queue, and turns the
//! answer into JSON. (The stops, pauses and resumes are `stops.rs`'s.)

use super::ApiState;
use super::error::{ApiError, Body, OptionalBody};
use axum::Json;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::IntoResponse;
use bedside_mission::{Confirmation, Mission, MissionId, MissionRecord, Priority, Submitted};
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

/// The header that makes a retried `POST /missions` return the first mission (the IETF draft
/// "The Idempotency-Key HTTP Header Field").
pub const IDEMPOTENCY_KEY: &str = "idempotency-key";

/// The longest key taken: room for a UUID with a prefix, not for a body.
pub const IDEMPOTENCY_KEY_MAX: usize = 255;

/// The request's idempotency key, if it sent one: printable ASCII, 1 to
/// [`IDEMPOTENCY_KEY_MAX`] characters. The draft makes the value a structured-field string
/// (`"…"`); a bare token is taken too, and both name the same key.
pub fn idempotency_key(headers: &HeaderMap) -> Result<Option<String>, ApiError> {
    let mut values = headers.get_all(IDEMPOTENCY_KEY).iter();
    let Some(value) = values.next() else {
        return Ok(None);
    };
    let refuse = |why: &str| {
        ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!("header Idempotency-Key: {why}"),
        )
    };
    if values.next().is_some() {
        return Err(refuse("sent more than once"));
    }
    let raw = value
        .to_str()
        .map_err(|_| refuse("must be printable ASCII"))?;
    let key = raw
        .strip_prefix('"')
        .and_then(|k| k.strip_suffix('"'))
        .unwrap_or(raw);
    if key.is_empty() {
        return Err(refuse("must not be empty"));
    }
    if key.len() > IDEMPOTENCY_KEY_MAX {
        return Err(refuse(&format!(
            "{} characters, at most {IDEMPOTENCY_KEY_MAX}",
            key.len()
        )));
    }
    if !key.bytes().all(|b| (0x20..=0x7e).contains(&b)) || key.contains('"') {
        return Err(refuse(
            "must be printable ASCII (no control characters, no quotes inside)",
        ));
    }
    Ok(Some(key.to_string()))
}

/// `POST /missions`: 201 with the new record; with an `Idempotency-Key` seen before for the
/// same mission and priority, 200 with the first record (no second mission); with a key seen
/// for a different one, 422 (the draft's answer to a key reused with another payload).
pub async fn create(
    State(api): State<ApiState>,
    headers: HeaderMap,
    Body(new): Body<NewMission>,
) -> Result<impl IntoResponse, ApiError> {
    let key = idempotency_key(&headers)?;
    let (status, record) = submit(&api, new, key).await?;
    Ok((status, Json(record)))
}

/// The queueing behind `POST /missions` (the in-process voice listener's path too): the record
/// and 201 for a new mission, 200 for a replayed key.
pub async fn submit(
    api: &ApiState,
    new: NewMission,
    key: Option<String>,
) -> Result<(StatusCode, MissionRecord), ApiError> {
    match api
        .missions
        .submit_idempotent(new.mission, new.priority, key.clone())
        .await?
    {
        Submitted::New(record) => Ok((StatusCode::CREATED, record)),
        Submitted::Replayed(record) => Ok((StatusCode::OK, record)),
        Submitted::KeyReused(first) => Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!(
                "header Idempotency-Key: `{}` was already used for mission {} with a different mission or priority",
                key.unwrap_or_default(),
                first.id
            ),
        )),
    }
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

pub async fn clear_finished(State(api): State<ApiState>) -> Result<Json<Value>, ApiError> {
    let cleared = api.missions.clear_finished().await?;
    Ok(Json(json!({ "cleared": cleared })))
}

pub async fn confirm_pose(
    State(api): State<ApiState>,
    headers: HeaderMap,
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
    let by = super::stops::requester(&headers);
    let pose = api
        .missions
        .confirm_pose(pose.map(|p| p.pose()), by)
        .await?;
    Ok(Json(json!({ "pose": super::status::PoseView::from(pose) })))
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    fn headers(values: &[&[u8]]) -> HeaderMap {
        let mut map = HeaderMap::new();
        for v in values {
            map.append(IDEMPOTENCY_KEY, HeaderValue::from_bytes(v).unwrap());
        }
        map
    }

    #[test]
    fn a_key_is_taken_bare_or_quoted_and_names_the_same_key() {
        assert_eq!(idempotency_key(&headers(&[])).unwrap(), None);
        for raw in [&b"8e03978e-40d5"[..], &b"\"8e03978e-40d5\""[..]] {
            assert_eq!(
                idempotency_key(&headers(&[raw])).unwrap().as_deref(),
                Some("8e03978e-40d5")
            );
        }
    }

    #[test]
    fn a_malformed_key_is_refused_naming_the_header() {
        let long = "k".repeat(IDEMPOTENCY_KEY_MAX + 1);
        for bad in [
            &b""[..],
            &b"\"\""[..],
            &b"tab\there"[..],
            "caf\u{e9}".as_bytes(),
            long.as_bytes(),
            &b"in\"side"[..],
        ] {
            let err = idempotency_key(&headers(&[bad])).err().unwrap();
            assert_eq!(err.status, StatusCode::UNPROCESSABLE_ENTITY, "{bad:?}");
            assert!(
                err.message.contains("Idempotency-Key"),
                "{bad:?}: {}",
                err.message
            );
        }
        assert!(idempotency_key(&headers(&[b"a", b"b"])).is_err(), "twice");
    }
}
