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
/// the size limit 413 (from `read_body.rs`); an empty body is `None` for the endpoints whose
/// body is optional.
///
/// In two steps, text to a JSON value (refusing a key given twice) and the value to `T`, because
/// serde_json reports some shape errors met while parsing text as syntax errors (a number where an enum is expected,
/// `"priority": 1`, is "expected value"): only the first step can be malformed JSON, and
/// everything the second refuses is the wrong shape.
pub fn parse<T: DeserializeOwned>(body: &[u8]) -> Result<Option<T>, ApiError> {
    if body.iter().all(u8::is_ascii_whitespace) {
        return Ok(None);
    }
    let UniqueKeys(value) =
        serde_json::from_slice::<UniqueKeys>(body).map_err(|e| match e.classify() {
            serde_json::error::Category::Data => ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!("invalid request: {e}"),
            ),
            _ => ApiError::new(StatusCode::BAD_REQUEST, format!("malformed JSON: {e}")),
        })?;
    serde_path_to_error::deserialize(value)
        .map(Some)
        .map_err(|e| {
            let field = e.path().to_string();
            let message = if field == "." {
                format!("invalid request: {}", e.inner())
            } else {
                format!("invalid request: `{field}`: {}", e.inner())
            };
            ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, message)
        })
}

/// A JSON document read into a `Value`, refusing an object that names a key twice.
/// `{"mission": a, "mission": b}` is well-formed JSON whose meaning depends on the parser
/// (RFC 8259 §4: "the behavior of software that receives such an object is unpredictable");
/// `Value`'s own reader silently keeps the last one, so this one is used instead, and the body is
/// still parsed only once.
struct UniqueKeys(serde_json::Value);

impl<'de> serde::Deserialize<'de> for UniqueKeys {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(UniqueKeysVisitor)
    }
}

struct UniqueKeysVisitor;

impl<'de> serde::de::Visitor<'de> for UniqueKeysVisitor {
    type Value = UniqueKeys;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("any JSON value")
    }

    fn visit_bool<E>(self, v: bool) -> Result<UniqueKeys, E> {
        Ok(UniqueKeys(v.into()))
    }
    fn visit_i64<E>(self, v: i64) -> Result<UniqueKeys, E> {
        Ok(UniqueKeys(v.into()))
    }
    fn visit_u64<E>(self, v: u64) -> Result<UniqueKeys, E> {
        Ok(UniqueKeys(v.into()))
    }
    fn visit_f64<E>(self, v: f64) -> Result<UniqueKeys, E> {
        // serde_json never hands a non-finite number to a visitor.
        Ok(UniqueKeys(v.into()))
    }
    fn visit_str<E>(self, v: &str) -> Result<UniqueKeys, E> {
        Ok(UniqueKeys(v.into()))
    }
    fn visit_string<E>(self, v: String) -> Result<UniqueKeys, E> {
        Ok(UniqueKeys(v.into()))
    }
    fn visit_unit<E>(self) -> Result<UniqueKeys, E> {
        Ok(UniqueKeys(serde_json::Value::Null))
    }

    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<UniqueKeys, A::Error> {
        let mut items = Vec::new();
        while let Some(UniqueKeys(item)) = seq.next_element()? {
            items.push(item);
        }
        Ok(UniqueKeys(items.into()))
    }

    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<UniqueKeys, A::Error> {
        let mut object = serde_json::Map::new();
        while let Some(key) = map.next_key::<String>()? {
            if object.contains_key(&key) {
                return Err(serde::de::Error::custom(format!(
                    "the key `{}` appears twice in one object",
                    bedside_runtime::text::Escaped(&key)
                )));
            }
            let UniqueKeys(value) = map.next_value()?;
            object.insert(key, value);
        }
        Ok(UniqueKeys(object.into()))
    }
}

/// Middleware, innermost: an error answer that is not JSON (a rejection axum produces before a
/// handler runs, such as a mission id that is not UTF-8 after percent-decoding) becomes
/// `{"error": "<its text>"}`, so every error a client sees has the one shape.
pub async fn json_errors(request: Request, next: axum::middleware::Next) -> Response {
    let response = next.run(request).await;
    let status = response.status();
    let is_json = response
        .headers()
        .get(axum::http::header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return response;
    }
    let text = axum::body::to_bytes(response.into_body(), 4096)
        .await
        .map(|b| String::from_utf8_lossy(&b).trim().to_string())
        .unwrap_or_default();
    let message = if text.is_empty() {
        status.canonical_reason().unwrap_or("error").to_string()
    } else {
        text
    };
    ApiError::new(status, message).into_response()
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

    #[derive(Debug, serde::Deserialize)]
    #[serde(rename_all = "kebab-case")]
    enum Level {
        Normal,
    }

    #[derive(Debug, serde::Deserialize)]
    #[allow(dead_code)]
    struct WithEnum {
        level: Level,
    }

    #[test]
    fn a_number_where_a_name_is_expected_is_the_wrong_shape_naming_the_field() {
        let e = parse::<WithEnum>(br#"{"level": 1}"#).unwrap_err();
        assert_eq!(e.status, StatusCode::UNPROCESSABLE_ENTITY, "{}", e.message);
        assert!(
            e.message.contains("invalid request: `level`"),
            "{}",
            e.message
        );
        assert!(
            parse::<WithEnum>(br#"{"level": "normal"}"#)
                .unwrap()
                .is_some()
        );
    }

    #[test]
    fn a_key_given_twice_is_refused_not_guessed() {
        let e = parse::<Thing>(br#"{"n": 1, "n": 2}"#).unwrap_err();
        assert_eq!(e.status, StatusCode::UNPROCESSABLE_ENTITY, "{}", e.message);
        assert!(e.message.contains("`n` appears twice"), "{}", e.message);
        let nested = parse::<serde_json::Value>(br#"{"a": [{"b": 1, "b": 1}]}"#).unwrap_err();
        assert_eq!(nested.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert!(parse::<serde_json::Value>(br#"{"a": {"b": 1}, "b": {"a": 1}}"#).is_ok());
        let bad = parse::<Thing>(br#"{"n": 1,"#).unwrap_err();
        assert_eq!(bad.status, StatusCode::BAD_REQUEST, "{}", bad.message);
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
