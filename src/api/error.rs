//! Errors as JSON (`{"error": "..."}`) with the status that says whose fault it is, and the JSON
//! body extractor that produces them for bad input instead of axum's plain-text rejections.

use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use bedside_mission::MissionError;
use serde::de::DeserializeOwned;
use serde_json::json;

/// An error answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApiError {
    pub status: StatusCode,
    pub message: String,
}

impl ApiError {
    pub fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, axum::Json(json!({ "error": self.message }))).into_response()
    }
}

impl From<MissionError> for ApiError {
    fn from(e: MissionError) -> Self {
        let status = match &e {
            MissionError::UnknownPlace { .. }
            | MissionError::BadPose { .. }
            | MissionError::BadItem(_)
            | MissionError::FetchToItsSource(_)
            | MissionError::Unreachable { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            MissionError::NotFound(_) => StatusCode::NOT_FOUND,
            MissionError::AlreadyFinished(_)
            | MissionError::NotWaiting { .. }
            | MissionError::PositionUnknown(_) => StatusCode::CONFLICT,
            MissionError::Storage(_) | MissionError::Stopped => StatusCode::SERVICE_UNAVAILABLE,
        };
        ApiError::new(status, e.to_string())
    }
}

/// Parses a JSON body. Malformed JSON is 400, well-formed JSON of the wrong shape 422, a body over
/// the size limit 413 (from axum's body limit); an empty body is `None` for the endpoints whose
/// body is optional.
pub fn parse<T: DeserializeOwned>(body: &[u8]) -> Result<Option<T>, ApiError> {
    if body.iter().all(u8::is_ascii_whitespace) {
        return Ok(None);
    }
    serde_json::from_slice(body).map(Some).map_err(|e| {
        use serde_json::error::Category;
        match e.classify() {
            Category::Data => ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!("invalid request: {e}"),
            ),
            Category::Syntax | Category::Eof | Category::Io => {
                ApiError::new(StatusCode::BAD_REQUEST, format!("malformed JSON: {e}"))
            }
        }
    })
}

/// A JSON body that may be absent.
pub struct OptionalBody<T>(pub Option<T>);

/// A JSON body that must be there.
pub struct Body<T>(pub T);

async fn bytes<S: Send + Sync>(req: Request, state: &S) -> Result<Bytes, ApiError> {
    Bytes::from_request(req, state)
        .await
        .map_err(|rejection| ApiError::new(rejection.status(), rejection.body_text()))
}

impl<T: DeserializeOwned, S: Send + Sync> FromRequest<S> for OptionalBody<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let body = bytes(req, state).await?;
        parse(&body).map(OptionalBody)
    }
}

impl<T: DeserializeOwned, S: Send + Sync> FromRequest<S> for Body<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let body = bytes(req, state).await?;
        parse(&body)?
            .map(Body)
            .ok_or_else(|| ApiError::new(StatusCode::BAD_REQUEST, "a JSON body is required"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Thing {
        n: u32,
    }

    #[test]
    fn malformed_is_400_wrong_shape_is_422_empty_is_none() {
        assert_eq!(
            parse::<Thing>(b"{\"n\": ").unwrap_err().status,
            StatusCode::BAD_REQUEST
        );
        assert_eq!(
            parse::<Thing>(b"{\"n\": -1}").unwrap_err().status,
            StatusCode::UNPROCESSABLE_ENTITY
        );
        assert_eq!(
            parse::<Thing>(b"{\"m\": 1}").unwrap_err().status,
            StatusCode::UNPROCESSABLE_ENTITY
        );
        assert!(parse::<Thing>(b" \n").unwrap().is_none());
        assert!(parse::<Thing>(b"{\"n\": 3}").unwrap().is_some());
    }
}
