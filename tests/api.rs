//! The HTTP API over real loopback HTTP, against `bedside run --serve` on the simulator in real
//! time: missions complete in order along the right routes, cancels stop the robot, and bad
//! input is refused with the right status and changes nothing.

mod common;

use common::runtime::{Runtime, TOKEN, call};
use serde_json::{Value, json};
use std::time::Duration;

const LONG: Duration = Duration::from_secs(180);

fn fetch(item: &str, from: &str) -> Value {
    json!({ "mission": { "kind": "fetch", "item": item, "from": from } })
}

fn state(record: &Value) -> &str {
    record["state"]["state"].as_str().unwrap_or("?")
}

fn database() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

#[test]
fn three_fetches_and_a_home_complete_in_order_along_their_routes() {
    let dir = database();
    let robot = Runtime::start("", &dir.path().join("missions.db"));
    let (status, _) = robot.post(
        "/queue/pause",
        Some(json!({ "reason": "loading the queue" })),
    );
    assert_eq!(status, 200);
    let submitted = [
        fetch("water", "fridge"),
        fetch("book", "shelf"),
        fetch("glasses", "door"),
        json!({ "mission": { "kind": "home" } }),
    ];
    let mut ids = Vec::new();
    for body in submitted {
        let (status, record) = robot.post("/missions", Some(body));
        assert_eq!(status, 201, "{record}");
        assert_eq!(state(&record), "queued");
        ids.push(record["id"].as_u64().unwrap());
    }
    assert_eq!(ids, vec![1, 2, 3, 4]);
    assert_eq!(robot.post("/queue/resume", None).0, 200);

    let list = robot.wait_for("/missions", LONG, |list| {
        list.as_array().is_some_and(|l| {
            l.len() == 4
                && l.iter()
                    .all(|r| state(r) != "queued" && state(r) != "active")
        })
    });
    let records = list.as_array().unwrap();
    assert!(records.iter().all(|r| state(r) == "done"), "{list:#}");
    // Each started after the one before had finished.
    for pair in records.windows(2) {
        assert!(
            pair[0]["finished_ms"].as_u64() <= pair[1]["started_ms"].as_u64(),
            "{list:#}"
        );
    }

    let out = robot.output();
    let routes: Vec<&str> = out
        .iter()
        .filter_map(|l| l.trim().strip_prefix("route: "))
        .collect();
    assert_eq!(
        routes,
        vec![
            "home → fridge",
            "fridge → hall → bedside",
            "bedside → hall → shelf",
            "shelf → hall → bedside",
            "bedside → door",
            "door → bedside",
            "bedside → hall → home",
        ],
        "{out:#?}"
    );
    let finished: Vec<&String> = out.iter().filter(|l| l.ends_with(": done")).collect();
    assert_eq!(finished.len(), 4, "{out:#?}");
    assert!(finished[0].starts_with("mission #1 fetch water from fridge"));
    assert!(finished[3].starts_with("mission #4 home"));

    // Back home within the error the report accepts.
    let status = robot.get("/status").1;
    assert!(
        (status["pose"]["x_mm"].as_f64().unwrap() - 700.0).abs() < 15.0,
        "{status:#}"
    );
    assert!(
        (status["pose"]["y_mm"].as_f64().unwrap() - 700.0).abs() < 15.0,
        "{status:#}"
    );
    assert_eq!(robot.stop(), Some(130));
}

#[test]
fn cancelling_a_queued_mission_and_the_active_one_stops_the_robot() {
    let dir = database();
    // Loads are confirmed only by a call, so a fetch waits where it is told to.
    let robot = Runtime::start("[missions]\nconfirm = \"call\"\n", &dir.path().join("m.db"));
    for item in ["water", "book", "pills"] {
        let from = if item == "book" { "shelf" } else { "fridge" };
        assert_eq!(robot.post("/missions", Some(fetch(item, from))).0, 201);
    }
    // #2 is queued: cancelling it takes it out of the queue.
    let (status, record) = robot.post("/missions/2/cancel", None);
    assert_eq!(status, 200, "{record}");
    assert_eq!(state(&record), "cancelled");

    // #1 is driving: cancel it mid-drive.
    robot.wait_for("/status", LONG, |s| {
        s["active"]["id"] == 1
            && s["motion"]["state"] == "running"
            && s["wheel_speed_mm_s"]["left"].as_f64().unwrap_or(0.0).abs() > 50.0
    });
    let (status, record) = robot.post("/missions/1/cancel", None);
    assert_eq!(status, 200, "{record}");
    assert_eq!(state(&record), "cancelled");
    // Cancelling it again is a conflict, not a second stop.
    assert_eq!(robot.post("/missions/1/cancel", None).0, 409);

    // The queue carries on with #3, which drives to the fridge and waits for its load there.
    let status = robot.wait_for("/status", LONG, |s| {
        s["active"]["id"] == 3 && s["active"]["state"]["step"] == 1
    });
    assert_eq!(status["motion"]["state"], "idle", "{status:#}");
    assert_eq!(status["mode"], "working", "{status:#}");
    // Confirming the wrong thing is refused; the right one moves it on.
    assert_eq!(
        robot
            .post("/missions/3/confirm", Some(json!({ "what": "unload" })))
            .0,
        409
    );
    let (code, answer) = robot.post("/missions/3/confirm", Some(json!({ "what": "load" })));
    assert_eq!(
        (code, &answer["confirmed"]),
        (200, &json!("load")),
        "{answer}"
    );
    robot.wait_for("/status", LONG, |s| s["active"]["state"]["step"] == 2);
    // Cancel it while it drives to the bedside: it stops there, wheels still.
    robot.wait_for("/status", LONG, |s| s["motion"]["state"] == "running");
    assert_eq!(robot.post("/missions/3/cancel", None).0, 200);
    let status = robot.get("/status").1;
    assert_eq!(status["motion"]["state"], "idle", "{status:#}");
    assert_eq!(
        status["command"],
        json!({ "left": 0.0, "right": 0.0 }),
        "{status:#}"
    );
    assert!(status["active"].is_null(), "{status:#}");
    let stopped = robot.wait_for("/status", Duration::from_secs(10), |s| {
        s["wheel_speed_mm_s"]["left"] == 0.0 && s["wheel_speed_mm_s"]["right"] == 0.0
    });
    assert_eq!(stopped["queued"], 0);
    let states: Vec<String> = robot
        .get("/missions")
        .1
        .as_array()
        .unwrap()
        .iter()
        .map(|r| state(r).to_string())
        .collect();
    assert_eq!(states, vec!["cancelled"; 3]);
    assert_eq!(robot.stop(), Some(130));
}

#[test]
fn bad_input_gets_the_right_error_and_changes_nothing() {
    let dir = database();
    let robot = Runtime::start("[missions]\nconfirm = \"call\"\n", &dir.path().join("m.db"));
    // One accepted mission, held at the fridge, so there is a queue to leave unchanged.
    assert_eq!(
        robot.post("/missions", Some(fetch("water", "fridge"))).0,
        201
    );
    let before = robot.wait_for("/missions", LONG, |l| l[0]["state"]["step"] == 1);

    let big = format!(
        r#"{{"mission":{{"kind":"fetch","item":"{}","from":"fridge"}}}}"#,
        "w".repeat(40_000)
    );
    // (what, body, token, expected status, part of the error message)
    type Case<'a> = (&'a str, Vec<u8>, Option<&'a str>, u16, &'a str);
    let cases: Vec<Case> = vec![
        (
            "unknown place",
            fetch("water", "kitchen").to_string().into_bytes(),
            Some(TOKEN),
            422,
            "unknown place `kitchen`",
        ),
        (
            "malformed JSON",
            br#"{"mission": {"kind": "fetch", "#.to_vec(),
            Some(TOKEN),
            400,
            "malformed JSON",
        ),
        (
            "wrong shape",
            br#"{"mission": {"kind": "fly"}}"#.to_vec(),
            Some(TOKEN),
            422,
            "invalid request",
        ),
        (
            "a number for the priority",
            br#"{"mission": {"kind": "home"}, "priority": 1}"#.to_vec(),
            Some(TOKEN),
            422,
            "`priority`",
        ),
        (
            "empty body",
            Vec::new(),
            Some(TOKEN),
            400,
            "a JSON body is required",
        ),
        (
            "oversized body",
            big.into_bytes(),
            Some(TOKEN),
            413,
            "length limit",
        ),
        (
            "wrong token",
            fetch("tea", "fridge").to_string().into_bytes(),
            Some("guess"),
            401,
            "bearer token",
        ),
        (
            "no token",
            fetch("tea", "fridge").to_string().into_bytes(),
            None,
            401,
            "bearer token",
        ),
    ];
    for (what, body, token, code, message) in cases {
        let (status, answer) = robot.post_raw("/missions", &body, token);
        assert_eq!(status, code, "{what}: {answer}");
        let error = answer["error"]
            .as_str()
            .unwrap_or_else(|| panic!("{what}: not a JSON error: {answer}"));
        assert!(error.contains(message), "{what}: {error}");
    }
    let get = |path: &str, token| call(&robot.base, "GET", path, None, token);
    assert_eq!(get("/missions/99", Some(TOKEN)).0, 404);
    assert_eq!(get("/missions/abc", Some(TOKEN)).0, 400);
    assert_eq!(get("/nowhere", Some(TOKEN)).0, 404);
    assert_eq!(get("/status", Some("guess")).0, 401);
    assert_eq!(
        robot.post("/pose/confirm", Some(json!({ "x_mm": 1.0 }))).0,
        422
    );
    let bad_pose = robot.post_raw(
        "/pose/confirm",
        br#"{"x_mm": 1e999, "y_mm": 0, "heading_deg": 0}"#,
        Some(TOKEN),
    );
    assert!(matches!(bad_pose.0, 400 | 422), "{bad_pose:?}");

    // Nothing changed: the same one mission, still waiting for its load; nothing was stopped.
    let after = robot.get("/missions").1;
    assert_eq!(after, before);
    let status = robot.get("/status").1;
    assert!(status["fault"].is_null(), "{status:#}");
    assert!(status["stops"]["estop"].is_null(), "{status:#}");
    assert_eq!(status["queue"]["queue"], "running");
    assert_eq!(robot.stop(), Some(130));
}

#[test]
fn every_documented_endpoint_is_served_and_the_stream_speaks_sse() {
    let dir = database();
    let robot = Runtime::start("", &dir.path().join("m.db"));
    let (status, doc) = robot.get("/openapi.json");
    assert_eq!(status, 200);
    let paths = doc["paths"].as_object().expect("paths");
    assert!(paths.len() >= 12, "{paths:?}");
    // The status has every key the document requires, down to the control loop's timing.
    let live = robot.get("/status").1;
    let schemas = &doc["components"]["schemas"];
    for (schema, value) in [
        ("Status", &live),
        ("Timing", &live["timing"]),
        ("Percentiles", &live["timing"]["lateness"]),
    ] {
        for key in schemas[schema]["required"]
            .as_array()
            .expect("required keys")
        {
            let key = key.as_str().expect("a key name");
            assert!(
                value.get(key).is_some(),
                "{schema}.{key} is documented but not served: {value}"
            );
        }
    }
    assert!(live["timing"]["cycles"].as_u64() > Some(0), "{live}");
    for (path, methods) in paths {
        if path == "/status/stream" {
            continue; // an endless stream, checked below
        }
        let path = path.replace("{id}", "1");
        for method in methods.as_object().unwrap().keys() {
            let method = method.to_uppercase();
            // A malformed body: endpoints that take one refuse it before doing anything.
            let (code, answer) = call(&robot.base, &method, &path, Some(b"{"), Some(TOKEN));
            let unrouted = code == 405
                || (code == 404
                    && answer["error"]
                        .as_str()
                        .is_some_and(|e| e.contains("no such endpoint")));
            assert!(
                !unrouted,
                "{method} {path} is documented but not served: {code} {answer}"
            );
        }
    }

    let agent: ureq::Agent = ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(20)))
        .build()
        .into();
    let mut response = agent
        .get(format!("{}/status/stream", robot.base))
        .header("Authorization", format!("Bearer {TOKEN}"))
        .call()
        .expect("stream opens");
    assert_eq!(response.status().as_u16(), 200);
    let content_type = response
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    assert!(
        content_type.starts_with("text/event-stream"),
        "{content_type}"
    );
    let reader = std::io::BufReader::new(response.body_mut().as_reader());
    let mut lines = std::io::BufRead::lines(reader);
    let first = lines.next().expect("an event").expect("utf-8");
    assert_eq!(first, "event: status");
    let data = lines.next().expect("data").expect("utf-8");
    let status: Value =
        serde_json::from_str(data.strip_prefix("data: ").expect("data line")).unwrap();
    assert!(status["pose"]["x_mm"].is_number(), "{status}");
    drop(lines);
    assert_eq!(robot.stop(), Some(130));
}
