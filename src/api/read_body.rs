//! Reads each request's body whole, within `api.body_read_timeout_ms` and `api.max_body_bytes`,
//! before any handler sees it.
//!
//! hyper bounds how long the headers may take (`serve.rs`) but not the body: a peer that
//! announces a body and sends it a byte a minute would hold a connection, and a handler,
//! forever. Buffering here bounds both the time and the memory; the handlers then parse a
//! complete body (`error.rs`).

use super::error::ApiError;
use axum::body::Body;
use axum::extract::{Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use futures_util::StreamExt;
use std::time::Duration;

/// The bounds on one request body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BodyLimits {
    pub max_bytes: usize,
    pub timeout: Duration,
}

/// Why a body was not read.
#[derive(Debug, PartialEq, Eq)]
enum Unread {
    TooLarge,
    Broken(String),
}

async fn collect(body: Body, max_bytes: usize) -> Result<Vec<u8>, Unread> {
    let mut chunks = body.into_data_stream();
    let mut whole = Vec::new();
    while let Some(chunk) = chunks.next().await {
        let chunk = chunk.map_err(|e| Unread::Broken(e.to_string()))?;
        if whole.len() + chunk.len() > max_bytes {
            return Err(Unread::TooLarge);
        }
        whole.extend_from_slice(&chunk);
    }
    Ok(whole)
}

/// An error after which the connection is not reused: the rest of the body may still be coming.
fn closing(error: ApiError) -> Response {
    let mut response = error.into_response();
    response
        .headers_mut()
        .insert(header::CONNECTION, HeaderValue::from_static("close"));
    response
}

/// Middleware: the body read whole (413 past the size limit, 408 past the time limit).
pub async fn read_body(State(limits): State<BodyLimits>, request: Request, next: Next) -> Response {
    let (parts, body) = request.into_parts();
    let too_large = || {
        closing(ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            format!(
                "request body over the length limit of {} bytes (api.max_body_bytes)",
                limits.max_bytes
            ),
        ))
    };
    let announced = parts
        .headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if announced.is_some_and(|n| n > limits.max_bytes as u64) {
        return too_large();
    }
    match tokio::time::timeout(limits.timeout, collect(body, limits.max_bytes)).await {
        Ok(Ok(bytes)) => {
            next.run(Request::from_parts(parts, Body::from(bytes)))
                .await
        }
        Ok(Err(Unread::TooLarge)) => too_large(),
        Ok(Err(Unread::Broken(why))) => closing(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("the request body could not be read: {why}"),
        )),
        Err(_) => closing(ApiError::new(
            StatusCode::REQUEST_TIMEOUT,
            format!(
                "the request body did not arrive within {} ms (api.body_read_timeout_ms)",
                limits.timeout.as_millis()
            ),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures_util::stream;

    #[tokio::test]
    async fn a_body_is_read_whole_up_to_the_limit() {
        let body = Body::from_stream(stream::iter(
            ["ab", "cd"].map(|s| Ok::<_, std::io::Error>(s.as_bytes().to_vec())),
        ));
        assert_eq!(collect(body, 4).await, Ok(b"abcd".to_vec()));
        let body = Body::from(vec![0u8; 5]);
        assert_eq!(collect(body, 4).await, Err(Unread::TooLarge));
    }
}
