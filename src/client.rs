//! The CLI's side of the API: a small blocking HTTP client (ureq, no TLS — the API is local) for
//! `bedside mission …`, `bedside status`, `bedside estop` and friends.
//!
//! Every POST says `Content-Type: application/json` and carries the `X-Bedside-Client` header:
//! the API's gate refuses state-changing requests without them, since a web page could send
//! those to the robot from another site (`src/api/guard.rs`).

use serde_json::Value;
use std::time::Duration;

/// Why a command did not get its answer.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("cannot reach the runtime at {url}: {source} (is `bedside run --serve` running?)")]
    Unreachable {
        url: String,
        #[source]
        source: ureq::Error,
    },
    #[error("{status}: {message}")]
    Refused { status: u16, message: String },
    #[error("the runtime's answer could not be read: {0}")]
    Unreadable(#[source] ureq::Error),
    /// The answer's text (not an error of another type: what came back is the news).
    #[error("the runtime answered something that is not JSON: {0}")]
    BadAnswer(String),
}

/// What the CLI says it is in `X-Bedside-Client` (the server reads only that the header is there).
const CLIENT_NAME: &str = concat!("bedside-cli/", env!("CARGO_PKG_VERSION"));

impl ClientError {
    /// The request cannot have reached the runtime: nothing listens there, or the name does not
    /// resolve. A retry of a submission is pointless then (nothing can have been stored), and
    /// "the connection dropped" would not be true.
    pub fn never_sent(&self) -> bool {
        match self {
            ClientError::Unreachable { source, .. } => match source {
                ureq::Error::HostNotFound | ureq::Error::ConnectionFailed => true,
                ureq::Error::Io(e) => matches!(
                    e.kind(),
                    std::io::ErrorKind::ConnectionRefused | std::io::ErrorKind::AddrNotAvailable
                ),
                _ => false,
            },
            _ => false,
        }
    }
}

pub struct Client {
    agent: ureq::Agent,
    base: String,
    token: Option<String>,
}

impl Client {
    /// `base`: `http://host:port` or `host:port`.
    pub fn new(base: &str, token: Option<String>) -> Self {
        let base = if base.starts_with("http://") || base.starts_with("https://") {
            base.trim_end_matches('/').to_string()
        } else {
            format!("http://{}", base.trim_end_matches('/'))
        };
        let agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(Duration::from_secs(10)))
            .build()
            .into();
        Client { agent, base, token }
    }

    pub fn get(&self, path: &str) -> Result<Value, ClientError> {
        let url = format!("{}{path}", self.base);
        let mut request = self.agent.get(&url);
        if let Some(t) = &self.token {
            request = request.header("Authorization", format!("Bearer {t}"));
        }
        Self::answer(&url, request.call())
    }

    pub fn post(&self, path: &str, body: Option<&Value>) -> Result<Value, ClientError> {
        self.post_with_headers(path, body, &[])
    }

    /// As [`Client::post`], with extra headers (`Idempotency-Key` for a mission submission).
    pub fn post_with_headers(
        &self,
        path: &str,
        body: Option<&Value>,
        headers: &[(&str, &str)],
    ) -> Result<Value, ClientError> {
        let url = format!("{}{path}", self.base);
        let mut request = self
            .agent
            .post(&url)
            .header("Content-Type", "application/json")
            .header(crate::api::CLIENT_HEADER, CLIENT_NAME);
        for (name, value) in headers {
            request = request.header(*name, *value);
        }
        if let Some(t) = &self.token {
            request = request.header("Authorization", format!("Bearer {t}"));
        }
        let sent = match body {
            Some(body) => request.send_json(body),
            None => request.send_empty(),
        };
        Self::answer(&url, sent)
    }

    fn answer(
        url: &str,
        sent: Result<ureq::http::Response<ureq::Body>, ureq::Error>,
    ) -> Result<Value, ClientError> {
        let mut response = sent.map_err(|source| ClientError::Unreachable {
            url: url.to_string(),
            source,
        })?;
        let status = response.status().as_u16();
        let text = response
            .body_mut()
            .read_to_string()
            .map_err(ClientError::Unreadable)?;
        let value: Value =
            serde_json::from_str(&text).map_err(|_| ClientError::BadAnswer(text.clone()))?;
        if (200..300).contains(&status) {
            Ok(value)
        } else {
            let message = value
                .get("error")
                .and_then(Value::as_str)
                .map_or_else(|| text.clone(), str::to_string);
            Err(ClientError::Refused { status, message })
        }
    }
}
