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
    /// A request that must get through ([`Client::post_until_through`]) did not, in its time.
    #[error("{what} did not get through: tried {tries} times over {:.1} s; the last try: {last}", .over.as_secs_f64())]
    GaveUp {
        what: String,
        tries: u32,
        over: Duration,
        last: Box<ClientError>,
    },
}

/// How [`Client::post_until_through`] keeps trying: every failure that may pass by itself (see
/// [`ClientError::may_pass`]) is tried again after a pause that doubles from `first_pause` up to
/// `longest_pause`, until `within` has passed since the first try. A try under way when `within`
/// runs out is let finish (the client's own timeout bounds it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Persistence {
    pub within: Duration,
    pub first_pause: Duration,
    pub longest_pause: Duration,
}

impl Persistence {
    /// For the emergency stop: three seconds of tries, 50 ms apart at first, never more than
    /// 400 ms. Long enough to ride out a server shedding load (its header timeout frees a slot
    /// within seconds; a connection that cannot be served is refused at once, so a try costs
    /// milliseconds), short enough that a person who pressed STOP hears within seconds that it
    /// did not get through, and presses the robot's own button.
    pub const EMERGENCY_STOP: Persistence = Persistence {
        within: Duration::from_secs(3),
        first_pause: Duration::from_millis(50),
        longest_pause: Duration::from_millis(400),
    };
}

/// A request that got through, and how many tries it took.
#[derive(Debug, Clone, PartialEq)]
pub struct Through {
    pub answer: Value,
    pub tries: u32,
    /// From the first try to the answer.
    pub took: Duration,
}

/// Runs `attempt` as `persistence` says, on the clock and the sleep given (real ones in
/// [`Client::post_until_through`], a test's own in the tests).
fn keep_trying(
    what: &str,
    persistence: Persistence,
    mut elapsed: impl FnMut() -> Duration,
    mut pause: impl FnMut(Duration),
    mut attempt: impl FnMut() -> Result<Value, ClientError>,
) -> Result<Through, ClientError> {
    let mut tries = 0;
    let mut wait = persistence.first_pause;
    loop {
        tries += 1;
        let error = match attempt() {
            Ok(answer) => {
                return Ok(Through {
                    answer,
                    tries,
                    took: elapsed(),
                });
            }
            Err(e) if e.may_pass() => e,
            Err(e) => return Err(e),
        };
        let over = elapsed();
        if over + wait > persistence.within {
            return Err(ClientError::GaveUp {
                what: what.to_string(),
                tries,
                over,
                last: Box::new(error),
            });
        }
        pause(wait);
        wait = (wait * 2).min(persistence.longest_pause);
    }
}

/// What the CLI says it is in `X-Bedside-Client` (the server reads only that the header is there).
const CLIENT_NAME: &str = concat!("bedside-cli/", env!("CARGO_PKG_VERSION"));

impl ClientError {
    /// The failure may pass by itself, so the same request may be sent again: the connection
    /// could not be made or broke (refused, reset, a broken pipe: a server restarting or at its
    /// connection cap), or the server said 503 (busy, or the store slow to confirm). Any other
    /// answer is the server's word on the request and stands.
    pub fn may_pass(&self) -> bool {
        match self {
            ClientError::Unreachable { .. } | ClientError::Unreadable(_) => true,
            ClientError::Refused { status, .. } => *status == 503,
            ClientError::BadAnswer(_) | ClientError::GaveUp { .. } => false,
        }
    }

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

    /// [`Client::post`] again and again as `persistence` says, until it is answered or the time
    /// is up (then the error says that `what` did not get through, and how long it was tried).
    /// Only for a request that may be sent twice with the effect of once (the emergency stop: a
    /// second one while latched answers with the latched fault).
    pub fn post_until_through(
        &self,
        what: &str,
        path: &str,
        body: Option<&Value>,
        persistence: Persistence,
    ) -> Result<Through, ClientError> {
        let start = std::time::Instant::now();
        keep_trying(
            what,
            persistence,
            || start.elapsed(),
            std::thread::sleep,
            || self.post(path, body),
        )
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    fn broken_pipe() -> ClientError {
        ClientError::Unreachable {
            url: "http://127.0.0.1:7477/estop".into(),
            source: ureq::Error::Io(std::io::ErrorKind::BrokenPipe.into()),
        }
    }

    fn refused(status: u16) -> ClientError {
        ClientError::Refused {
            status,
            message: "no".into(),
        }
    }

    /// Runs [`keep_trying`] on a clock that advances only by its pauses plus `per_try` a try;
    /// `answer(n)` is the answer to try `n` (from 1). Returns the pauses too.
    fn tried(
        answer: impl Fn(u32) -> Result<Value, ClientError>,
        per_try: Duration,
    ) -> (Result<Through, ClientError>, Vec<Duration>) {
        let clock = Cell::new(Duration::ZERO);
        let tries = Cell::new(0);
        let mut pauses = Vec::new();
        let result = keep_trying(
            "the emergency stop",
            Persistence::EMERGENCY_STOP,
            || clock.get(),
            |d| {
                pauses.push(d);
                clock.set(clock.get() + d);
            },
            || {
                clock.set(clock.get() + per_try);
                tries.set(tries.get() + 1);
                answer(tries.get())
            },
        );
        (result, pauses)
    }

    #[test]
    fn a_broken_pipe_and_a_busy_server_are_tried_again_until_answered() {
        let ok = serde_json::json!({ "fault": {} });
        let (result, pauses) = tried(
            |n| match n {
                1 => Err(broken_pipe()),
                2 => Err(refused(503)),
                _ => Ok(ok.clone()),
            },
            Duration::from_millis(1),
        );
        let through = result.expect("answered on the third try");
        assert_eq!(through.tries, 3);
        assert_eq!(through.answer, ok);
        assert_eq!(
            pauses,
            [Duration::from_millis(50), Duration::from_millis(100)]
        );
    }

    #[test]
    fn the_servers_own_refusal_is_not_tried_again() {
        let (result, pauses) = tried(|_| Err(refused(403)), Duration::from_millis(1));
        assert!(matches!(
            result,
            Err(ClientError::Refused { status: 403, .. })
        ));
        assert!(pauses.is_empty());
    }

    #[test]
    fn it_gives_up_within_its_time_and_says_how_long_it_tried() {
        let (result, pauses) = tried(|_| Err(broken_pipe()), Duration::from_millis(1));
        let Err(error @ ClientError::GaveUp { tries, over, .. }) = result else {
            panic!("must give up: {result:?}")
        };
        assert!(over <= Persistence::EMERGENCY_STOP.within, "{over:?}");
        assert_eq!(tries as usize, pauses.len() + 1);
        // 50, 100, 200, then 400 ms apart.
        assert_eq!(pauses[..4], [50, 100, 200, 400].map(Duration::from_millis));
        assert!(pauses[4..].iter().all(|p| *p == Duration::from_millis(400)));
        let text = error.to_string();
        assert!(
            text.starts_with(&format!(
                "the emergency stop did not get through: tried {tries} times over "
            )),
            "{text}"
        );
        assert!(
            text.contains("Broken pipe") || text.contains("broken pipe"),
            "{text}"
        );
    }
}
