//! Who may talk to the API: loopback only unless a token is configured, and the bearer check.

use super::error::ApiError;
use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::SocketAddr;
use std::sync::Arc;

/// Why a listen address is not allowed. A robot that can be driven from the network without a
/// token would be a hazard, so the runtime refuses to start rather than warn.
pub fn bind_refusal(listen: SocketAddr, token: Option<&str>) -> Option<String> {
    let has_token = token.is_some_and(|t| !t.trim().is_empty());
    if listen.ip().is_loopback() || has_token {
        None
    } else {
        Some(format!(
            "a non-loopback address needs api.token (or BEDSIDE__API__TOKEN): {} would let anyone on the network drive the robot",
            listen.ip()
        ))
    }
}

/// Compares without stopping at the first difference, so the time taken says nothing about how
/// much of a guess was right.
pub(super) fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Whether the request carries `Authorization: Bearer <token>`; the scheme's name is
/// case-insensitive (RFC 7235 §2.1), so `bearer` and `BEARER` count too.
pub fn authorised(headers: &HeaderMap, token: &str) -> bool {
    headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim_start().split_once(' '))
        .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
        .is_some_and(|(_, given)| same(given.trim().as_bytes(), token.as_bytes()))
}

/// The emergency stop's endpoint, the one state change that needs no token.
pub(super) const ESTOP_PATH: &str = "/estop";

/// Whether a request may go without the token: the web app's pages and assets (they hold
/// nothing of the robot's; the page asks for the token before it shows anything), signing in
/// and out, and `POST /estop`.
///
/// The emergency stop is open for the reason the red button on the robot is: anyone in the
/// room may press it, signed in or not (the sign-in screen's STOP, a visitor, a caregiver whose
/// tablet lost its session). It can only stop: the latch holds until `POST /faults/reset`,
/// which needs the token like every other state change. It is not open to web pages on other
/// sites: the gate (`guard.rs`), which runs before this check, still refuses a foreign `Host`
/// or `Origin` and anything but JSON (or the client header) on it.
fn open_to_all(method: &Method, path: &str) -> bool {
    super::web::is_public_asset(path)
        || matches!(path, "/login" | "/logout")
        || (method == Method::POST && path == ESTOP_PATH)
}

/// Middleware: every request needs the token when one is configured — as a bearer header, or
/// as the web app's session cookie on a request from the API's own page (`session.rs`).
pub async fn require_token(
    State(token): State<Option<Arc<str>>>,
    request: Request,
    next: Next,
) -> Response {
    match token {
        Some(token)
            if !open_to_all(request.method(), request.uri().path())
                && !authorised(request.headers(), &token)
                && !super::session::cookie_admits(request.method(), request.headers(), &token) =>
        {
            let mut response = ApiError::new(
                StatusCode::UNAUTHORIZED,
                "missing or wrong bearer token (Authorization: Bearer <api.token>)",
            )
            .into_response();
            response
                .headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            response
        }
        _ => next.run(request).await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_loopback_goes_without_a_token() {
        let lo: SocketAddr = "127.0.0.1:7477".parse().unwrap();
        let lo6: SocketAddr = "[::1]:7477".parse().unwrap();
        let any: SocketAddr = "0.0.0.0:7477".parse().unwrap();
        assert_eq!(bind_refusal(lo, None), None);
        assert_eq!(bind_refusal(lo6, None), None);
        assert!(bind_refusal(any, None).unwrap().contains("api.token"));
        assert!(
            bind_refusal(any, Some("  ")).is_some(),
            "a blank token is no token"
        );
        assert_eq!(bind_refusal(any, Some("s3cret")), None);
    }

    #[test]
    fn the_bearer_token_must_match_exactly() {
        let mut h = HeaderMap::new();
        assert!(!authorised(&h, "s3cret"));
        h.insert(header::AUTHORIZATION, "Bearer s3cret".parse().unwrap());
        assert!(authorised(&h, "s3cret"));
        assert!(!authorised(&h, "s3cre"));
        h.insert(header::AUTHORIZATION, "Basic s3cret".parse().unwrap());
        assert!(!authorised(&h, "s3cret"));
        h.insert(header::AUTHORIZATION, "Bearers3cret".parse().unwrap());
        assert!(!authorised(&h, "s3cret"));
    }

    #[test]
    fn only_a_post_to_the_estop_goes_without_a_token_among_the_state_changes() {
        assert!(open_to_all(&Method::POST, "/estop"));
        assert!(!open_to_all(&Method::GET, "/estop"));
        for path in [
            "/faults/reset",
            "/missions",
            "/queue/resume",
            "/estop/",
            "/estops",
        ] {
            assert!(!open_to_all(&Method::POST, path), "{path}");
        }
    }

    #[test]
    fn the_scheme_name_is_case_insensitive() {
        let mut h = HeaderMap::new();
        for scheme in ["bearer", "BEARER", "BeArEr"] {
            h.insert(
                header::AUTHORIZATION,
                format!("{scheme} s3cret").parse().unwrap(),
            );
            assert!(authorised(&h, "s3cret"), "{scheme}");
        }
    }
}
