//! A property test of the API's request handling: arbitrary methods, paths, header combinations
//! and bodies (bytes, any JSON, mission-shaped JSON with fields changed) into the whole router
//! (gate, token, body, handlers) of a robot on the simulator, without sockets (tower's
//! `oneshot`), on tokio's paused clock. Whatever comes in: no panic, no 5xx but 503 (the store or
//! the watchdog busy), and every error is JSON `{"error": "..."}`.
//!
//! It runs `FUZZ_CASES` cases per property (2000 unless the environment says otherwise), about
//! a second with `cargo test --workspace`; for a longer run:
//! `FUZZ_CASES=200000 cargo test --release --test api_fuzz`.

mod common;

use axum::body::Body;
use axum::http::{HeaderName, HeaderValue, Method, Request};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use serde_json::{Value, json};
use tower::ServiceExt;

const TOKEN: &str = "fuzz-token";

/// The documented paths, `{id}` to be filled in.
const PATHS: &[&str] = &[
    "/openapi.json",
    "/status",
    "/status/stream",
    "/missions",
    "/missions/{id}",
    "/missions/{id}/cancel",
    "/missions/{id}/confirm",
    "/queue/pause",
    "/queue/resume",
    "/queue/clear-finished",
    "/pose/confirm",
    "/estop",
    "/faults/reset",
    "/home/arrived",
    "/manual/release",
];

fn cases() -> u32 {
    std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(2000)
}

fn method() -> impl Strategy<Value = Method> {
    prop_oneof![
        4 => Just(Method::POST),
        3 => Just(Method::GET),
        1 => prop::sample::select(vec![
            Method::PUT,
            Method::DELETE,
            Method::OPTIONS,
            Method::HEAD,
            Method::PATCH,
        ]),
        1 => "[A-Z]{1,10}".prop_map(|m| Method::from_bytes(m.as_bytes()).unwrap()),
    ]
}

fn id() -> impl Strategy<Value = String> {
    prop_oneof![
        (0u64..6).prop_map(|n| n.to_string()),
        any::<u64>().prop_map(|n| format!("%23{n}")),
        Just("18446744073709551616".to_string()),
        "[a-z0-9%#.-]{0,12}",
        Just("%FF%FE".to_string()),
    ]
}

fn path() -> impl Strategy<Value = String> {
    prop_oneof![
        6 => (prop::sample::select(PATHS), id()).prop_map(|(p, id)| p.replace("{id}", &id)),
        1 => "/[a-z0-9/%._-]{0,30}",
        1 => (prop::sample::select(PATHS), "[?][a-z=&%0-9]{0,20}").prop_map(|(p, q)| format!("{p}{q}")),
    ]
}

/// Headers: mostly the ones that get a request past the gate, in any combination, with
/// arbitrary values mixed in.
fn headers() -> impl Strategy<Value = Vec<(String, String)>> {
    let host = prop_oneof![
        4 => Just("localhost:7477".to_string()),
        1 => prop::sample::select(vec!["127.0.0.1", "[::1]:7477", "attacker.example", "", "a:b:c", "LOCALHOST."]).prop_map(str::to_string),
        1 => "[ -~]{0,24}",
    ];
    let content_type = prop_oneof![
        4 => Just("application/json".to_string()),
        1 => prop::sample::select(vec!["text/plain", "application/x-www-form-urlencoded", "multipart/form-data; boundary=x", "application/json; charset=utf-8", "APPLICATION/JSON", ""]).prop_map(str::to_string),
        1 => "[ -~]{0,24}",
    ];
    let authorization = prop_oneof![
        4 => Just(format!("Bearer {TOKEN}")),
        1 => prop::sample::select(vec![format!("bearer {TOKEN}"), "Bearer".into(), "Bearer wrong".into(), "Basic abc".into(), String::new()]),
        1 => "[ -~]{0,24}",
    ];
    let origin = prop_oneof![
        Just("http://localhost:7477".to_string()),
        Just("http://attacker.example".to_string()),
        Just("null".to_string()),
        "[ -~]{0,24}",
    ];
    let extra = (
        prop::sample::select(vec![
            "x-bedside-client",
            "access-control-request-method",
            "content-length",
            "transfer-encoding",
            "connection",
            "host",
            "origin",
        ]),
        "[ -~]{0,16}",
    )
        .prop_map(|(n, v)| (n.to_string(), v));
    (
        prop::option::weighted(0.9, host),
        prop::option::weighted(0.8, content_type),
        prop::option::weighted(0.9, authorization),
        prop::option::weighted(0.2, origin),
        prop::collection::vec(extra, 0..3),
    )
        .prop_map(|(host, ct, auth, origin, extra)| {
            let mut h = Vec::new();
            h.extend(host.map(|v| ("host".to_string(), v)));
            h.extend(ct.map(|v| ("content-type".to_string(), v)));
            h.extend(auth.map(|v| ("authorization".to_string(), v)));
            h.extend(origin.map(|v| ("origin".to_string(), v)));
            h.extend(extra);
            h
        })
}

fn json_value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::from),
        any::<i64>().prop_map(Value::from),
        any::<f64>()
            .prop_map(|f| serde_json::Number::from_f64(f).map_or(Value::Null, Value::Number)),
        "[ -~]{0,12}".prop_map(Value::from),
        prop::sample::select(vec![
            "fetch", "go-to", "home", "urgent", "normal", "load", "unload", "shelf", "fridge"
        ])
        .prop_map(Value::from),
    ];
    leaf.prop_recursive(3, 24, 4, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..4).prop_map(Value::from),
            prop::collection::btree_map(
                prop::sample::select(vec![
                    "mission",
                    "kind",
                    "item",
                    "from",
                    "to",
                    "place",
                    "pose",
                    "priority",
                    "reason",
                    "what",
                    "x_mm",
                    "y_mm",
                    "heading_deg",
                    "extra"
                ])
                .prop_map(str::to_string),
                inner,
                0..4
            )
            .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

/// Mission-shaped bodies with one field replaced by anything.
fn mission_body() -> impl Strategy<Value = Value> {
    let base = prop::sample::select(vec![
        json!({ "mission": { "kind": "fetch", "item": "water", "from": "fridge" } }),
        json!({ "mission": { "kind": "go-to", "place": "shelf" }, "priority": "urgent" }),
        json!({ "mission": { "kind": "go-to", "pose": { "x_mm": 1000.0, "y_mm": 1000.0, "heading_deg": 0.0 } } }),
        json!({ "mission": { "kind": "home" } }),
        json!({ "x_mm": 700.0, "y_mm": 700.0, "heading_deg": 180.0 }),
        json!({ "what": "load" }),
        json!({ "reason": "test" }),
    ]);
    let field = prop::sample::select(vec![
        "/mission/kind",
        "/mission/item",
        "/mission/from",
        "/mission/place",
        "/mission/pose/x_mm",
        "/priority",
        "/x_mm",
        "/what",
        "/reason",
    ]);
    (base, field, json_value()).prop_map(|(mut body, field, value)| {
        if let Some(slot) = body.pointer_mut(field) {
            *slot = value;
        }
        body
    })
}

fn body() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        1 => Just(Vec::new()),
        2 => prop::collection::vec(any::<u8>(), 0..200),
        3 => json_value().prop_map(|v| v.to_string().into_bytes()),
        4 => mission_body().prop_map(|v| v.to_string().into_bytes()),
    ]
}

#[test]
fn no_request_panics_or_answers_anything_but_json_errors_and_no_5xx_but_503() {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .unwrap();
    let mut config = common::config();
    config.api.token = Some(TOKEN.into());
    config.api.max_body_bytes = 1024;
    let (robot, _sim) = runtime.block_on(common::start(&config));
    let router = runtime.block_on(async {
        bedside::api::router(
            bedside::api::ApiState::new(&robot, config.platform.mm_per_pulse),
            &config.api,
        )
    });
    let mut runner = TestRunner::new(Config {
        cases: cases(),
        failure_persistence: None,
        ..Config::default()
    });
    let strategy = (method(), path(), headers(), body());
    // The cases that got past the gate and the token to an answer of success: the generators
    // must reach the handlers, not only the refusals.
    let served = std::sync::atomic::AtomicU32::new(0);
    let outcome = runner.run(&strategy, |(method, path, headers, body)| {
        let mut request = Request::builder().method(method.clone()).uri(path.as_str());
        for (name, value) in &headers {
            let (Ok(name), Ok(value)) = (
                HeaderName::from_bytes(name.as_bytes()),
                HeaderValue::from_str(value),
            ) else {
                continue;
            };
            request = request.header(name, value);
        }
        // A URI no client could send (hyper refuses it before the router) is not a case.
        let Ok(request) = request.body(Body::from(body.clone())) else {
            return Ok(());
        };
        let (status, content_type, text) = runtime.block_on(async {
            let response = router.clone().oneshot(request).await.unwrap();
            let status = response.status();
            let content_type = response
                .headers()
                .get("content-type")
                .map(|v| v.to_str().unwrap_or("").to_string());
            // A stream's body never ends; the others are read whole.
            let text = if content_type.as_deref() == Some("text/event-stream") {
                Vec::new()
            } else {
                axum::body::to_bytes(response.into_body(), 1 << 20)
                    .await
                    .unwrap()
                    .to_vec()
            };
            (status, content_type, text)
        });
        prop_assert!(
            !status.is_server_error() || status.as_u16() == 503,
            "{method} {path} {headers:?} {:?} -> {status} {}",
            String::from_utf8_lossy(&body),
            String::from_utf8_lossy(&text)
        );
        if status.is_success() {
            served.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        if (status.is_client_error() || status.is_server_error()) && method != Method::HEAD {
            prop_assert_eq!(
                content_type.as_deref(),
                Some("application/json"),
                "{} {} -> {}",
                method,
                path,
                status
            );
            let error: Value = serde_json::from_slice(&text).unwrap_or(Value::Null);
            prop_assert!(
                error["error"].is_string(),
                "{method} {path} -> {status}: not a JSON error: {}",
                String::from_utf8_lossy(&text)
            );
        }
        Ok(())
    });
    runtime.block_on(robot.shutdown());
    if let Err(e) = outcome {
        panic!("{e}");
    }
    let served = served.into_inner();
    assert!(
        served >= cases() / 50,
        "only {served} of {} cases were served: the generators do not reach the handlers",
        cases()
    );
}
