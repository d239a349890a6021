//! Spoken commands in the API's terms, and what was last heard.
//!
//! [`action`] is the one mapping from a recognised command to the API request it stands for;
//! `bedside listen` sends that request over HTTP, and the listener `bedside run` starts with
//! `[voice] listen` hands it to the same handlers in-process ([`perform`]): the same body
//! parsing and validation, the same mission queue, no cross-origin gate (nothing crosses one).
//!
//! Each utterance taken for a command is reported (`POST /voice/heard`, or [`record`]
//! in-process), and `GET /status` carries the last one (`voice`), so the web app's patient view
//! shows "Last heard: robot bring me the water". Kept in memory only: it is news, not state.

use super::ApiState;
use super::error::{ApiError, Body};
use super::missions::NewMission;
use super::stops::ReasonBody;
use axum::Json;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use bedside_runtime::text::check_text;
use bedside_voice::Command;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use std::sync::{Arc, Mutex};

/// The longest text taken for each field: a spoken command is a few words.
pub const MAX_VOICE_CHARS: usize = 200;

/// `POST /voice/heard` body.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeardBody {
    /// The words heard.
    pub heard: String,
    /// What was done with them ("queued mission #4", "ignored: not after the wake word").
    pub done: String,
}

/// The last report, as `GET /status` shows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VoiceReport {
    pub heard: String,
    pub done: String,
    /// Wall-clock milliseconds since the Unix epoch when it was reported.
    pub at_ms: u64,
}

/// Where the last report is kept (shared by the API's handlers).
pub type VoiceBoard = Arc<Mutex<Option<VoiceReport>>>;

/// `POST /voice/heard`.
pub async fn heard(
    State(api): State<ApiState>,
    Body(body): Body<HeardBody>,
) -> Result<Json<VoiceReport>, ApiError> {
    for (field, text) in [("heard", &body.heard), ("done", &body.done)] {
        check_text(text, MAX_VOICE_CHARS).map_err(|e| {
            ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, format!("{field}: {e}"))
        })?;
    }
    Ok(Json(record(&api.voice, body.heard, body.done)))
}

/// Keeps `heard` and `done` as the last report (`POST /voice/heard`, and the in-process
/// listener directly).
pub fn record(board: &VoiceBoard, heard: String, done: String) -> VoiceReport {
    let report = VoiceReport {
        heard,
        done,
        at_ms: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_millis() as u64),
    };
    *board.lock().unwrap_or_else(|p| p.into_inner()) = Some(report.clone());
    report
}

/// The last report, for the status.
pub fn last(api: &ApiState) -> Option<VoiceReport> {
    api.voice.lock().unwrap_or_else(|p| p.into_inner()).clone()
}

/// The e-stop's reason for a spoken "stop" (shown in `GET /status`'s fault).
pub const STOP_REASON: &str = "voice: stop";

/// What a spoken command asks of the robot, as API requests.
#[derive(Debug, Clone, PartialEq)]
pub enum VoiceAction {
    /// `POST /estop` with this body. An emergency stop (zero now), not a pause (braking at the
    /// configured deceleration): a patient who says "stop" may be in the robot's way.
    EStop(Value),
    /// `POST /missions` with this body, as the web app's buttons send it.
    Queue(Value),
    /// `POST /missions/{id}/cancel` for the active mission (found in `GET /status`).
    CancelActive,
    /// `GET /status`, said back in words ([`describe`]).
    Describe,
}

impl VoiceAction {
    /// The request line and body for the ones that are one request.
    pub fn request(&self) -> Option<(&'static str, &Value)> {
        match self {
            VoiceAction::EStop(body) => Some(("/estop", body)),
            VoiceAction::Queue(body) => Some(("/missions", body)),
            VoiceAction::CancelActive | VoiceAction::Describe => None,
        }
    }
}

/// The one mapping from a spoken command to what it asks of the API.
pub fn action(command: &Command) -> VoiceAction {
    let mission = |m: Value| VoiceAction::Queue(json!({ "mission": m, "priority": "normal" }));
    match command {
        Command::Stop => VoiceAction::EStop(json!({ "reason": STOP_REASON })),
        Command::Cancel => VoiceAction::CancelActive,
        Command::Status => VoiceAction::Describe,
        Command::Home => mission(json!({ "kind": "home" })),
        Command::GoTo { place } => mission(json!({ "kind": "go-to", "place": place })),
        Command::Fetch { item, from, to } => {
            let mut m = json!({ "kind": "fetch", "item": item, "from": from });
            if let Some(to) = to {
                m["to"] = json!(to);
            }
            mission(m)
        }
    }
}

/// What was done, in words, from the answer to an [`VoiceAction::request`]: "queued mission
/// #4" for a mission, "done" for a stop.
pub fn done_words(answer: &Value) -> String {
    match answer["id"].as_u64() {
        Some(id) => format!("queued mission #{id}"),
        None => "done".into(),
    }
}

/// What the robot is doing, in words for the patient, from `GET /status`.
pub fn describe(status: &Value) -> String {
    if !status["fault"].is_null() {
        return "I am stopped and need someone to look at me".into();
    }
    let mission = &status["active"]["mission"];
    let words = |v: &Value| v.as_str().unwrap_or("?").replace(['_', '-'], " ");
    match mission["kind"].as_str() {
        Some("fetch") => format!(
            "I am bringing the {} from the {}",
            words(&mission["item"]),
            words(&mission["from"])
        ),
        Some("go-to") => format!("I am going to the {}", words(&mission["place"])),
        Some("home") => "I am going home".into(),
        _ => "I am waiting for a request".into(),
    }
}

/// A request body as its handler's extractor reads it (the same type, the same refusals).
fn parse<T: serde::de::DeserializeOwned>(body: &Value) -> Result<T, ApiError> {
    T::deserialize(body).map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()))
}

/// Carries `action` out in-process, through the handlers `bedside listen`'s requests reach.
pub async fn perform(api: &ApiState, action: &VoiceAction) -> Result<String, ApiError> {
    let answer = match action {
        VoiceAction::EStop(body) => {
            let reason: ReasonBody = parse(body)?;
            let reason = reason.reason.unwrap_or_else(|| STOP_REASON.into());
            super::stops::estop_by(api, reason, "a spoken \"stop\"").await?
        }
        VoiceAction::Queue(body) => {
            let new: NewMission = parse(body)?;
            let (_, record) = super::missions::submit(api, new, None).await?;
            serde_json::to_value(record).unwrap_or_default()
        }
        VoiceAction::CancelActive => {
            let status = super::status::snapshot(api).await?;
            return match status.active {
                Some(active) => {
                    let id = active.id.0;
                    let _cancelled =
                        super::missions::cancel(State(api.clone()), Path(id.to_string())).await?;
                    Ok(format!("cancelled mission #{id}"))
                }
                None => Ok("no mission is active".into()),
            };
        }
        VoiceAction::Describe => {
            let status = super::status::snapshot(api).await?;
            return Ok(describe(&serde_json::to_value(status).unwrap_or_default()));
        }
    };
    Ok(done_words(&answer))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stop_is_an_emergency_stop_and_a_fetch_is_a_mission() {
        assert_eq!(
            action(&Command::Stop).request().map(|r| r.0),
            Some("/estop")
        );
        let fetch = action(&Command::Fetch {
            item: "water".into(),
            from: "shelf".into(),
            to: Some("bedside".into()),
        });
        let (path, body) = fetch.request().expect("one request");
        assert_eq!(path, "/missions");
        assert_eq!(
            body["mission"],
            json!({ "kind": "fetch", "item": "water", "from": "shelf", "to": "bedside" })
        );
        let new: NewMission = parse(body).expect("the handler's body type takes it");
        assert_eq!(new.mission.to_string(), "fetch water from shelf to bedside");
        assert_eq!(action(&Command::Cancel), VoiceAction::CancelActive);
    }

    #[test]
    fn the_status_is_told_in_words() {
        let status = json!({ "fault": null, "active": { "id": 3, "mission": { "kind": "fetch", "item": "juice_box", "from": "fridge" } } });
        assert_eq!(
            describe(&status),
            "I am bringing the juice box from the fridge"
        );
        assert_eq!(
            describe(&json!({ "fault": null, "active": null })),
            "I am waiting for a request"
        );
        assert!(describe(&json!({ "fault": { "kind": "bumper" } })).contains("stopped"));
    }

    #[test]
    fn a_mission_answer_names_its_id() {
        assert_eq!(done_words(&json!({ "id": 4 })), "queued mission #4");
        assert_eq!(done_words(&json!({ "fault": {} })), "done");
    }
}
