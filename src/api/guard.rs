//! The gate in front of every endpoint: no web page the robot's user happens to open may drive
//! the robot or read its status, token or not.
//!
//! A browser sends a "simple" cross-site request (a `text/plain` or form-encoded POST, or a POST
//! with no body) without asking first, and the server acts on it whatever its answer says; so
//! the refusal has to happen here, before the handler, not in CORS response headers. Three
//! checks, in order:
//!
//! 1. **`Host`** (and the request line's authority, when a client sends one) must be a name the
//!    API is reached by: the listen address, `localhost`/`127.0.0.1`/`[::1]` for a loopback
//!    listen, the address the connection arrived at, or one of `api.allowed_hosts`; the port is
//!    not compared (an SSH tunnel changes it). This defeats DNS rebinding, where the attacker's
//!    own name resolves to the robot: checked on every request, GETs included, since a rebound
//!    page could otherwise read the status. A request without `Host` (HTTP/1.0) passes: every
//!    browser sends one, so it cannot be a web page's.
//! 2. **`Origin`**, when present, must be the API's own origin (`http://` + the `Host` the
//!    request came with: what the web app served on this port sends) or one of
//!    `api.allowed_origins`; a CORS preflight is answered (204) only for those.
//! 3. **Content type** on every state-changing request (any method but GET, HEAD and OPTIONS): a
//!    body must be `application/json` (415 otherwise); an empty one must say
//!    `Content-Type: application/json` or carry [`CLIENT_HEADER`]. A page on another site can
//!    send neither without a preflight, which step 2 refuses.

use super::error::ApiError;
use axum::body::HttpBody;
use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, Uri, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;

/// The header that marks a bodiless POST as coming from a program, not a web page: browsers
/// do not send a custom header to another site without a preflight. The CLI sends it on every
/// POST; its value is not read.
pub const CLIENT_HEADER: &str = "x-bedside-client";

/// The request headers a cross-origin caller may send (the preflight's answer).
const ALLOWED_HEADERS: &str = "authorization, content-type, idempotency-key, x-bedside-client";
/// The methods the API takes.
const ALLOWED_METHODS: &str = "GET, POST";
/// How long a browser may cache a preflight's answer, in seconds.
const PREFLIGHT_MAX_AGE: &str = "600";

/// The address a connection arrived at, put on each request by the server (`serve.rs`): a
/// `Host` naming it is the robot itself, whatever `api.listen` says (`0.0.0.0` listens on all).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LocalAddr(pub SocketAddr);

/// Who may call: the host names and the foreign origins allowed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Gate {
    /// Host names without a port, lowercase, IPv6 addresses in brackets.
    hosts: Vec<String>,
    /// `scheme://host[:port]`, lowercase.
    origins: Vec<String>,
}

/// What the gate decided about one request.
#[derive(Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Serve it; `cors` is the allowed foreign origin to name in the answer.
    Pass {
        cors: Option<HeaderValue>,
    },
    /// A CORS preflight from an allowed origin: answer it here.
    Preflight {
        origin: HeaderValue,
    },
    Refuse(ApiError),
}

/// The form a host name is compared in: an IPv6 address in brackets, anything else as written.
fn host_of_ip(ip: IpAddr) -> String {
    match ip {
        IpAddr::V4(v4) => v4.to_string(),
        IpAddr::V6(v6) => format!("[{v6}]"),
    }
}

/// The host part of a `Host` value or URI authority (`name`, `name:port`, `[v6]:port`),
/// lowercase and without a trailing dot; `None` if it is not of that form.
pub fn host_name(authority: &str) -> Option<String> {
    let authority = authority.trim();
    let (host, port) = if authority.starts_with('[') {
        let (host, rest) = authority.split_at(authority.find(']')? + 1);
        (
            host,
            rest.strip_prefix(':').or(rest.is_empty().then_some(""))?,
        )
    } else {
        authority.split_once(':').unwrap_or((authority, ""))
    };
    if !(port.is_empty() || port.parse::<u16>().is_ok()) {
        return None;
    }
    let host = host.trim_end_matches('.');
    let valid = match host.strip_prefix('[').and_then(|h| h.strip_suffix(']')) {
        Some(v6) => v6.parse::<std::net::Ipv6Addr>().is_ok(),
        None => {
            !host.is_empty()
                && host
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '.' | '_'))
        }
    };
    valid.then(|| host.to_ascii_lowercase())
}

/// An origin as compared: lowercase, without a trailing slash.
fn normal_origin(origin: &str) -> String {
    origin.trim().trim_end_matches('/').to_ascii_lowercase()
}

/// The media type of a `Content-Type` value, without parameters, lowercase.
fn media_type(value: &HeaderValue) -> String {
    let text = String::from_utf8_lossy(value.as_bytes());
    text.split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase()
}

/// Shows a header value in an error message: as text, cut short, control characters escaped.
fn shown(value: &HeaderValue) -> String {
    shown_text(&String::from_utf8_lossy(value.as_bytes()))
}

/// [`shown`] for text.
fn shown_text(text: &str) -> String {
    let mut out: String = text.chars().take(80).flat_map(char::escape_debug).collect();
    if text.chars().count() > 80 {
        out.push('…');
    }
    out
}

fn forbidden(message: String) -> Verdict {
    Verdict::Refuse(ApiError::new(StatusCode::FORBIDDEN, message))
}

impl Gate {
    /// The gate for an API listening on `listen`, with the configured extra hosts and origins.
    pub fn new(listen: Option<SocketAddr>, allowed_hosts: &[String], origins: &[String]) -> Gate {
        let mut hosts = Vec::new();
        if let Some(addr) = listen {
            if addr.ip().is_loopback() {
                hosts.extend(["localhost", "127.0.0.1", "[::1]"].map(String::from));
            }
            if !addr.ip().is_unspecified() {
                hosts.push(host_of_ip(addr.ip()));
            }
        }
        hosts.extend(allowed_hosts.iter().filter_map(|h| host_name(h)));
        hosts.sort();
        hosts.dedup();
        Gate {
            hosts,
            origins: origins.iter().map(|o| normal_origin(o)).collect(),
        }
    }

    fn host_allowed(&self, host: &str, local: Option<SocketAddr>) -> bool {
        // A dual-stack listener sees an IPv4 peer's connection arrive at `::ffff:a.b.c.d`.
        self.hosts.iter().any(|h| h == host)
            || local.is_some_and(|l| host_of_ip(l.ip().to_canonical()) == host)
    }

    fn check_host(&self, what: &str, value: &str, local: Option<SocketAddr>) -> Option<Verdict> {
        let allowed = host_name(value).is_some_and(|host| self.host_allowed(&host, local));
        (!allowed).then(|| {
            forbidden(format!(
                "{what} `{}` is not a name this robot's API is reached by (allowed: {}; add others to api.allowed_hosts)",
                shown_text(value),
                self.hosts.join(", ")
            ))
        })
    }

    /// Decides about a request from its method, URI, headers and whether its body is empty.
    pub fn judge(
        &self,
        method: &Method,
        uri: &Uri,
        headers: &HeaderMap,
        body_empty: bool,
        local: Option<SocketAddr>,
    ) -> Verdict {
        // 1. Host, and the request line's authority (absolute-form, which browsers never send).
        let host = headers.get(header::HOST);
        if let Some(host) = host {
            let Ok(text) = host.to_str() else {
                return forbidden(format!("Host `{}` is not a host name", shown(host)));
            };
            if let Some(refusal) = self.check_host("Host", text, local) {
                return refusal;
            }
        }
        if let Some(authority) = uri.authority()
            && let Some(refusal) =
                self.check_host("the request's authority", authority.as_str(), local)
        {
            return refusal;
        }

        // 2. Origin.
        let mut cors = None;
        if let Some(origin) = headers.get(header::ORIGIN) {
            let given = normal_origin(&String::from_utf8_lossy(origin.as_bytes()));
            let own = host
                .and_then(|h| h.to_str().ok())
                .is_some_and(|h| given == normal_origin(&format!("http://{h}")));
            let listed = self.origins.contains(&given);
            if !own && !listed {
                return forbidden(format!(
                    "Origin `{}` may not use this API (allowed: the API's own origin{}; add others to api.allowed_origins)",
                    shown(origin),
                    self.origins
                        .iter()
                        .map(|o| format!(", {o}"))
                        .collect::<String>()
                ));
            }
            if method == Method::OPTIONS
                && headers.contains_key(header::ACCESS_CONTROL_REQUEST_METHOD)
            {
                return Verdict::Preflight {
                    origin: origin.clone(),
                };
            }
            if listed && !own {
                cors = Some(origin.clone());
            }
        }

        // 3. The content type of anything that changes state.
        if matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS) {
            return Verdict::Pass { cors };
        }
        match headers.get(header::CONTENT_TYPE) {
            Some(ct) if media_type(ct) == "application/json" => Verdict::Pass { cors },
            Some(ct) => Verdict::Refuse(ApiError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                format!(
                    "Content-Type `{}` is not accepted: send Content-Type: application/json",
                    shown(ct)
                ),
            )),
            None if !body_empty => Verdict::Refuse(ApiError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "a request body needs Content-Type: application/json",
            )),
            None if headers.contains_key(CLIENT_HEADER) => Verdict::Pass { cors },
            None => forbidden(format!(
                "a {method} without a body needs Content-Type: application/json or an X-Bedside-Client header (a web page on another site can send neither)"
            )),
        }
    }
}

/// The answer to an allowed origin's preflight.
fn preflight(origin: HeaderValue) -> Response {
    let mut response = StatusCode::NO_CONTENT.into_response();
    let h = response.headers_mut();
    h.insert(header::ACCESS_CONTROL_ALLOW_ORIGIN, origin);
    h.insert(
        header::ACCESS_CONTROL_ALLOW_METHODS,
        HeaderValue::from_static(ALLOWED_METHODS),
    );
    h.insert(
        header::ACCESS_CONTROL_ALLOW_HEADERS,
        HeaderValue::from_static(ALLOWED_HEADERS),
    );
    h.insert(
        header::ACCESS_CONTROL_MAX_AGE,
        HeaderValue::from_static(PREFLIGHT_MAX_AGE),
    );
    h.insert(header::VARY, HeaderValue::from_static("origin"));
    response
}

/// Middleware: the gate's verdict on every request, before the token check and the handler.
pub async fn gate(State(gate): State<Arc<Gate>>, request: Request, next: Next) -> Response {
    let local = request.extensions().get::<LocalAddr>().map(|l| l.0);
    let body_empty = request.body().size_hint().exact() == Some(0);
    match gate.judge(
        request.method(),
        request.uri(),
        request.headers(),
        body_empty,
        local,
    ) {
        Verdict::Refuse(error) => error.into_response(),
        Verdict::Preflight { origin } => preflight(origin),
        Verdict::Pass { cors } => {
            let mut response = next.run(request).await;
            if let Some(origin) = cors {
                let h = response.headers_mut();
                h.insert(header::ACCESS_CONTROL_ALLOW_ORIGIN, origin);
                h.insert(header::VARY, HeaderValue::from_static("origin"));
            }
            response
        }
    }
}

/// Why an `api.allowed_hosts` entry is not usable, if it is not.
pub fn host_refusal(entry: &str) -> Option<&'static str> {
    match host_name(entry) {
        Some(h) if h == entry.trim().trim_end_matches('.').to_ascii_lowercase() => None,
        Some(_) => Some("a host name or IP address without a port, e.g. \"robot.local\""),
        None => Some("a host name or IP address, e.g. \"robot.local\" or \"192.168.1.20\""),
    }
}

/// Why an `api.allowed_origins` entry is not usable, if it is not.
pub fn origin_refusal(entry: &str) -> Option<&'static str> {
    if entry.trim() == "*" {
        return Some("a listed origin: a wildcard would let every web page drive the robot");
    }
    let rest = entry
        .strip_prefix("http://")
        .or_else(|| entry.strip_prefix("https://"));
    match rest {
        Some(authority) if host_name(authority).is_some() && !authority.is_empty() => None,
        _ => Some("an origin, `http://host[:port]` or `https://host[:port]`, with no path"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderName;

    fn loopback() -> Gate {
        Gate::new(
            Some("127.0.0.1:7477".parse().unwrap()),
            &["robot.local".into()],
            &["http://tablet.local:8080".into()],
        )
    }

    fn headers(pairs: &[(&str, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.append(
                HeaderName::from_bytes(k.as_bytes()).unwrap(),
                HeaderValue::from_str(v).unwrap(),
            );
        }
        h
    }

    fn judge(method: Method, pairs: &[(&str, &str)], body_empty: bool) -> Verdict {
        loopback().judge(
            &method,
            &Uri::from_static("/missions"),
            &headers(pairs),
            body_empty,
            None,
        )
    }

    fn status(v: &Verdict) -> Option<StatusCode> {
        match v {
            Verdict::Refuse(e) => Some(e.status),
            _ => None,
        }
    }

    #[test]
    fn host_names_are_taken_with_or_without_a_port() {
        assert_eq!(host_name("LocalHost:7477").as_deref(), Some("localhost"));
        assert_eq!(host_name("[::1]:80").as_deref(), Some("[::1]"));
        assert_eq!(host_name("[::1]").as_deref(), Some("[::1]"));
        assert_eq!(host_name("robot.local.").as_deref(), Some("robot.local"));
        assert_eq!(host_name("a:b:c"), None);
        assert_eq!(host_name("robot:99999"), None);
        assert_eq!(host_name(""), None);
    }

    #[test]
    fn a_foreign_host_is_refused_on_reads_too() {
        let v = judge(Method::GET, &[("host", "attacker.example:7477")], true);
        assert_eq!(status(&v), Some(StatusCode::FORBIDDEN));
        let Verdict::Refuse(e) = v else {
            unreachable!()
        };
        assert!(e.message.contains("attacker.example"), "{}", e.message);
        for host in ["localhost:7477", "127.0.0.1", "[::1]:7477", "robot.local"] {
            assert_eq!(
                judge(Method::GET, &[("host", host)], true),
                Verdict::Pass { cors: None },
                "{host}"
            );
        }
        // The address the connection came in on is the robot itself.
        let any = Gate::new(Some("0.0.0.0:7477".parse().unwrap()), &[], &[]);
        let local = Some("192.168.1.20:7477".parse().unwrap());
        let h = headers(&[("host", "192.168.1.20:7477")]);
        let uri = Uri::from_static("/status");
        assert_eq!(
            any.judge(&Method::GET, &uri, &h, true, local),
            Verdict::Pass { cors: None }
        );
        let h = headers(&[("host", "attacker.example")]);
        assert!(matches!(
            any.judge(&Method::GET, &uri, &h, true, local),
            Verdict::Refuse(_)
        ));
    }

    #[test]
    fn an_absolute_request_line_is_held_to_the_same_hosts() {
        let uri = Uri::from_static("http://attacker.example/status");
        let h = headers(&[("host", "localhost")]);
        let v = loopback().judge(&Method::GET, &uri, &h, true, None);
        assert_eq!(status(&v), Some(StatusCode::FORBIDDEN));
    }

    #[test]
    fn simple_cross_site_posts_are_refused() {
        let attacker = ("origin", "http://attacker.example");
        let host = ("host", "127.0.0.1:7477");
        for (ct, code) in [
            ("text/plain", StatusCode::FORBIDDEN),
            ("application/x-www-form-urlencoded", StatusCode::FORBIDDEN),
        ] {
            let v = judge(Method::POST, &[host, attacker, ("content-type", ct)], false);
            assert_eq!(status(&v), Some(code), "{ct}");
        }
        // Without an Origin (an old browser, a form from a file) the content type still refuses.
        let v = judge(Method::POST, &[host, ("content-type", "text/plain")], false);
        assert_eq!(status(&v), Some(StatusCode::UNSUPPORTED_MEDIA_TYPE));
        let v = judge(Method::POST, &[host], false);
        assert_eq!(status(&v), Some(StatusCode::UNSUPPORTED_MEDIA_TYPE));
        // An empty POST needs the JSON type or the client header.
        let v = judge(Method::POST, &[host], true);
        assert_eq!(status(&v), Some(StatusCode::FORBIDDEN));
        let ok = Verdict::Pass { cors: None };
        assert_eq!(
            judge(Method::POST, &[host, ("x-bedside-client", "cli")], true),
            ok
        );
        assert_eq!(
            judge(
                Method::POST,
                &[host, ("content-type", "Application/JSON; charset=utf-8")],
                false
            ),
            ok
        );
    }

    #[test]
    fn the_own_origin_and_listed_ones_pass_and_only_listed_ones_get_cors_headers() {
        let json = ("content-type", "application/json");
        let own = judge(
            Method::POST,
            &[
                ("host", "localhost:7477"),
                ("origin", "http://localhost:7477"),
                json,
            ],
            false,
        );
        assert_eq!(own, Verdict::Pass { cors: None });
        // Same host, another port: another origin (another web server on the machine).
        let other_port = judge(
            Method::POST,
            &[
                ("host", "localhost:7477"),
                ("origin", "http://localhost:3000"),
                json,
            ],
            false,
        );
        assert_eq!(status(&other_port), Some(StatusCode::FORBIDDEN));
        let listed = judge(
            Method::POST,
            &[
                ("host", "localhost:7477"),
                ("origin", "http://Tablet.local:8080"),
                json,
            ],
            false,
        );
        assert!(
            matches!(listed, Verdict::Pass { cors: Some(_) }),
            "{listed:?}"
        );
        assert_eq!(
            status(&judge(Method::GET, &[("origin", "null")], true)),
            Some(StatusCode::FORBIDDEN)
        );
    }

    #[test]
    fn preflights_are_answered_only_for_allowed_origins() {
        let ask = ("access-control-request-method", "POST");
        let v = judge(
            Method::OPTIONS,
            &[("origin", "http://tablet.local:8080"), ask],
            true,
        );
        assert!(matches!(v, Verdict::Preflight { .. }), "{v:?}");
        let v = judge(
            Method::OPTIONS,
            &[("origin", "http://attacker.example"), ask],
            true,
        );
        assert_eq!(status(&v), Some(StatusCode::FORBIDDEN));
    }

    #[test]
    fn configured_entries_are_checked() {
        assert_eq!(host_refusal("robot.local"), None);
        assert_eq!(host_refusal("192.168.1.20"), None);
        assert!(host_refusal("robot.local:7477").is_some());
        assert!(host_refusal("http://robot.local").is_some());
        assert_eq!(origin_refusal("http://tablet.local:8080"), None);
        assert!(origin_refusal("*").unwrap().contains("wildcard"));
        assert!(origin_refusal("tablet.local").is_some());
        assert!(origin_refusal("http://tablet.local/app").is_some());
    }
}
