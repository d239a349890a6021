//! The API's gate against web pages, over real loopback HTTP against `bedside run --serve` with
//! no token (the defence must not depend on one): the exact requests a page on another site can
//! make a browser send — `text/plain` and form-encoded POSTs, bodiless POSTs, a rebound `Host` —
//! are refused with 403 or 415 and change nothing, and what the CLI, the API's own web app and
//! an allowed origin send still works.

mod common;

use common::raw_http::{self, Answer};
use common::runtime::{self, PROFILE, Runtime, TOKEN};
use serde_json::{Value, json};
use std::time::Duration;

const LONG: Duration = Duration::from_secs(180);
const ATTACKER: &str = "http://attacker.example";
const TABLET: &str = "http://tablet.local:8080";

/// The test profile, with no token, a tablet's web app allowed, loads confirmed by a call.
fn without_token(db: &std::path::Path) -> Runtime {
    let profile = runtime::merge(
        PROFILE,
        &format!("[api]\nallowed_origins = [\"{TABLET}\"]\n[missions]\nconfirm = \"call\"\n"),
    );
    Runtime::start_with(&profile, db, None)
}

/// The `Host` a browser sends for the robot's own address.
fn own_host(robot: &Runtime) -> String {
    robot.base.trim_start_matches("http://").to_string()
}

fn send(robot: &Runtime, method: &str, path: &str, headers: &[(&str, &str)], body: &str) -> Answer {
    raw_http::send(
        &robot.base,
        &raw_http::request(method, path, headers, body.as_bytes()),
    )
}

fn home_mission() -> String {
    json!({ "mission": { "kind": "fetch", "item": "water", "from": "fridge" } }).to_string()
}

#[test]
fn a_page_on_another_site_cannot_queue_stop_or_reset() {
    let dir = tempfile::tempdir().unwrap();
    let robot = without_token(&dir.path().join("m.db"));
    let host = own_host(&robot);
    let host = host.as_str();
    let mission = home_mission();
    // (what, method, path, headers, body, status, part of the error)
    type Case<'a> = (
        &'a str,
        &'a str,
        &'a str,
        Vec<(&'a str, &'a str)>,
        &'a str,
        u16,
        &'a str,
    );
    let cases: Vec<Case> = vec![
        (
            "text/plain POST from a foreign origin",
            "POST",
            "/missions",
            vec![
                ("Host", host),
                ("Origin", ATTACKER),
                ("Content-Type", "text/plain;charset=UTF-8"),
            ],
            &mission,
            403,
            "attacker.example",
        ),
        (
            "form-encoded POST from a foreign origin",
            "POST",
            "/missions",
            vec![
                ("Host", host),
                ("Origin", ATTACKER),
                ("Content-Type", "application/x-www-form-urlencoded"),
            ],
            "mission=home",
            403,
            "Origin",
        ),
        (
            "text/plain POST with no Origin",
            "POST",
            "/missions",
            vec![("Host", host), ("Content-Type", "text/plain")],
            &mission,
            415,
            "text/plain",
        ),
        (
            "a body with no content type",
            "POST",
            "/missions",
            vec![("Host", host)],
            &mission,
            415,
            "application/json",
        ),
        (
            "bodiless e-stop from a foreign origin",
            "POST",
            "/estop",
            vec![("Host", host), ("Origin", ATTACKER)],
            "",
            403,
            "Origin",
        ),
        (
            "bodiless e-stop, no content type",
            "POST",
            "/estop",
            vec![("Host", host)],
            "",
            403,
            "X-Bedside-Client",
        ),
        (
            "bodiless fault reset, no content type",
            "POST",
            "/faults/reset",
            vec![("Host", host)],
            "",
            403,
            "X-Bedside-Client",
        ),
        (
            "a rebound Host reading the status",
            "GET",
            "/status",
            vec![("Host", "attacker.example")],
            "",
            403,
            "Host `attacker.example`",
        ),
        (
            "a rebound Host posting JSON",
            "POST",
            "/missions",
            vec![
                ("Host", "attacker.example:7477"),
                ("Content-Type", "application/json"),
            ],
            &mission,
            403,
            "attacker.example",
        ),
        (
            "a preflight from a foreign origin",
            "OPTIONS",
            "/missions",
            vec![
                ("Host", host),
                ("Origin", ATTACKER),
                ("Access-Control-Request-Method", "POST"),
                ("Access-Control-Request-Headers", "content-type"),
            ],
            "",
            403,
            "Origin",
        ),
    ];
    for (what, method, path, headers, body, status, message) in cases {
        let answer = send(&robot, method, path, &headers, body);
        assert_eq!(answer.status, status, "{what}: {answer:?}");
        assert!(
            answer.error().contains(message),
            "{what}: {}",
            answer.error()
        );
        assert_eq!(answer.header("access-control-allow-origin"), None, "{what}");
    }
    // Nothing happened: no mission stored, no e-stop latched.
    let (_, missions) = robot.get("/missions");
    assert_eq!(missions, json!([]));
    let (_, status) = robot.get("/status");
    assert!(status["fault"].is_null(), "{status:#}");
    assert!(
        status["stops"]["estop"].is_null(),
        "no e-stop latched: {status:#}"
    );

    // What the API's own web app sends (same origin), JSON on every POST, works.
    let own_origin = robot.base.clone();
    let json = ("Content-Type", "application/json");
    let answer = send(
        &robot,
        "POST",
        "/queue/pause",
        &[("Host", host), ("Origin", &own_origin), json],
        r#"{"reason": "loading"}"#,
    );
    assert_eq!(answer.status, 200, "{answer:?}");
    for name in ["localhost", "127.0.0.1"] {
        let port = host.rsplit(':').next().unwrap();
        let answer = send(
            &robot,
            "GET",
            "/status",
            &[("Host", &format!("{name}:{port}"))],
            "",
        );
        assert_eq!(answer.status, 200, "{name}: {answer:?}");
    }
    // An allowed origin: its preflight is answered, its requests carry the CORS header.
    let answer = send(
        &robot,
        "OPTIONS",
        "/missions",
        &[
            ("Host", host),
            ("Origin", TABLET),
            ("Access-Control-Request-Method", "POST"),
            ("Access-Control-Request-Headers", "content-type"),
        ],
        "",
    );
    assert_eq!(answer.status, 204, "{answer:?}");
    assert_eq!(answer.header("access-control-allow-origin"), Some(TABLET));
    let allowed = answer.header("access-control-allow-headers").unwrap_or("");
    assert!(allowed.contains("content-type"), "{answer:?}");
    let answer = send(
        &robot,
        "POST",
        "/missions",
        &[("Host", host), ("Origin", TABLET), json],
        &mission,
    );
    assert_eq!(answer.status, 201, "{answer:?}");
    assert_eq!(answer.header("access-control-allow-origin"), Some(TABLET));
    // The CLI's bodiless POST: the client header instead of a content type.
    let answer = send(
        &robot,
        "POST",
        "/queue/resume",
        &[("Host", host), ("X-Bedside-Client", "test")],
        "",
    );
    assert_eq!(answer.status, 200, "{answer:?}");
    assert_eq!(robot.stop(), Some(130));
}

#[test]
fn after_a_crash_a_page_cannot_confirm_the_pose_and_start_the_robot() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("m.db");
    let first = without_token(&db);
    for _ in 0..2 {
        assert_eq!(
            first
                .post(
                    "/missions",
                    Some(serde_json::from_str(&home_mission()).unwrap())
                )
                .0,
            201
        );
    }
    first.wait_for("/status", LONG, |s| s["motion"]["state"] == "running");
    first.kill_hard();

    let robot = without_token(&db);
    let paused = robot.get("/status").1;
    assert_eq!(paused["queue"]["queue"], "paused", "{paused:#}");
    let missions_before = robot.get("/missions").1;
    let host = own_host(&robot);
    for headers in [
        vec![("Host", host.as_str()), ("Origin", ATTACKER)],
        vec![("Host", host.as_str())],
        vec![("Host", host.as_str()), ("Content-Type", "text/plain")],
    ] {
        let answer = send(&robot, "POST", "/pose/confirm", &headers, "");
        assert!(
            matches!(answer.status, 403 | 415),
            "{headers:?}: {answer:?}"
        );
    }
    // Still paused, nothing started, nothing moving.
    let status = robot.get("/status").1;
    assert_eq!(status["queue"], paused["queue"], "{status:#}");
    assert_eq!(status["motion"]["state"], "idle", "{status:#}");
    assert!(status["active"].is_null(), "{status:#}");
    assert_eq!(robot.get("/missions").1, missions_before);
    // The operator's own confirmation (what `bedside pose confirm` sends) is taken.
    let (code, answer) = robot.post("/pose/confirm", None);
    assert_eq!(code, 200, "{answer}");
    assert_eq!(robot.stop(), Some(130));
}

#[test]
fn the_bearer_scheme_is_case_insensitive() {
    let dir = tempfile::tempdir().unwrap();
    let robot = Runtime::start("", &dir.path().join("m.db"));
    let host = own_host(&robot);
    for scheme in ["Bearer", "bearer", "BEARER"] {
        let auth = format!("{scheme} {TOKEN}");
        let answer = send(
            &robot,
            "GET",
            "/status",
            &[("Host", &host), ("Authorization", &auth)],
            "",
        );
        assert_eq!(answer.status, 200, "{scheme}: {answer:?}");
    }
    let answer = send(
        &robot,
        "GET",
        "/status",
        &[("Host", &host), ("Authorization", "Basic x")],
        "",
    );
    assert_eq!(answer.status, 401, "{answer:?}");
    assert!(matches!(answer.body, Value::Object(_)), "{answer:?}");
    assert_eq!(robot.stop(), Some(130));
}

/// Every client command goes through the gate unchanged for the user: each POST the CLI makes
/// (with a body and without) is accepted, against a robot with a token.
#[test]
fn every_client_command_still_works_through_the_gate() {
    use common::cli::{bedside_with_env, text};
    let dir = tempfile::tempdir().unwrap();
    let robot = Runtime::start("[missions]\nconfirm = \"call\"\n", &dir.path().join("m.db"));
    let api = own_host(&robot);
    let env = [("BEDSIDE__API__TOKEN", TOKEN)];
    let run = |args: &[&str]| {
        let mut all = args.to_vec();
        all.extend(["--api", &api]);
        let out = bedside_with_env(&all, &env);
        assert!(out.status.success(), "{args:?}: {}", text(&out));
        text(&out)
    };
    run(&["queue", "pause", "--reason", "testing the CLI"]);
    run(&[
        "mission", "add", "fetch", "--item", "water", "--from", "fridge",
    ]);
    run(&["mission", "add", "home", "--urgent"]);
    run(&["mission", "list"]);
    run(&["mission", "show", "1"]);
    run(&["mission", "cancel", "2"]);
    run(&["mission", "clear"]);
    run(&["queue", "resume"]);
    robot.wait_for("/status", LONG, |s| s["active"]["state"]["step"] == 1);
    run(&["mission", "confirm", "1"]);
    run(&["status"]);
    run(&["estop", "--reason", "testing the CLI"]);
    let status = robot.get("/status").1;
    assert!(status["stops"]["estop"].is_object(), "{status:#}");
    run(&["reset"]);
    run(&["pose", "confirm"]);
    // These two may be refused for the robot's state (409), never by the gate.
    for args in [["at-home", "--api", &api], ["release", "--api", &api]] {
        let said = text(&bedside_with_env(&args, &env));
        assert!(
            !said.contains("403") && !said.contains("415"),
            "{args:?}: {said}"
        );
    }
    let status = robot.get("/status").1;
    assert!(status["stops"]["estop"].is_null(), "{status:#}");
    assert_eq!(robot.stop(), Some(130));
}

/// Issue 25 (1): the sign-in screen's STOP sent nothing, since without the token the API would
/// refuse it. `POST /estop` needs no token — anyone in the room may press an emergency stop —
/// but the gate still holds it to the same rules as every POST, so a page on another site cannot
/// send it; and every other endpoint, the reset among them, still needs the token.
#[test]
fn the_estop_needs_no_token_but_still_passes_the_gate() {
    let dir = tempfile::tempdir().unwrap();
    let robot = Runtime::start("", &dir.path().join("m.db"));
    let host = own_host(&robot);
    let host = host.as_str();
    let own_origin = robot.base.clone();
    let reason = json!({ "reason": "STOP on the sign-in screen" }).to_string();
    let unlatched = |what: &str| {
        let status = robot.get("/status").1;
        assert!(
            status["fault"].is_null() && status["stops"]["estop"].is_null(),
            "{what} latched: {status:#}"
        );
    };
    // (what, headers, body, status): what a page on another site can make a browser send.
    type Refused<'a> = (&'a str, Vec<(&'a str, &'a str)>, &'a str, u16);
    let refused: [Refused; 4] = [
        (
            "text/plain from a foreign origin",
            vec![
                ("Host", host),
                ("Origin", ATTACKER),
                ("Content-Type", "text/plain"),
            ],
            &reason,
            403,
        ),
        (
            "text/plain without an origin",
            vec![("Host", host), ("Content-Type", "text/plain")],
            &reason,
            415,
        ),
        (
            "a bodiless POST without the JSON type or the client header",
            vec![("Host", host)],
            "",
            403,
        ),
        (
            "JSON from a rebound host name",
            vec![
                ("Host", "attacker.example:7477"),
                ("Content-Type", "application/json"),
            ],
            &reason,
            403,
        ),
    ];
    for (what, headers, body, code) in refused {
        let answer = send(&robot, "POST", "/estop", &headers, body);
        assert_eq!(answer.status, code, "{what}: {answer:?}");
        assert!(
            matches!(answer.body, Value::Object(_)),
            "{what}: {answer:?}"
        );
        unlatched(what);
    }
    // Every other endpoint still needs the token.
    for (method, path) in [
        ("GET", "/status"),
        ("GET", "/missions"),
        ("POST", "/missions"),
        ("POST", "/faults/reset"),
        ("POST", "/queue/resume"),
        ("POST", "/pose/confirm"),
    ] {
        let mut headers = vec![("Host", host)];
        if method == "POST" {
            headers.push(("Content-Type", "application/json"));
        }
        let answer = send(&robot, method, path, &headers, "");
        assert_eq!(answer.status, 401, "{method} {path}: {answer:?}");
    }
    unlatched("a refused request");

    // The web app's own page, not signed in: its STOP latches the emergency stop.
    let answer = send(
        &robot,
        "POST",
        "/estop",
        &[
            ("Host", host),
            ("Origin", &own_origin),
            ("Content-Type", "application/json"),
        ],
        &reason,
    );
    assert_eq!(answer.status, 200, "{answer:?}");
    let status = robot.get("/status").1;
    assert!(status["stops"]["estop"].is_object(), "{status:#}");
    assert!(
        status["stops"]["estop"]
            .to_string()
            .contains("STOP on the sign-in screen"),
        "{status:#}"
    );
    // Stopping needs no token; starting again does.
    let answer = send(
        &robot,
        "POST",
        "/faults/reset",
        &[("Host", host), ("Content-Type", "application/json")],
        "",
    );
    assert_eq!(answer.status, 401, "{answer:?}");
    assert!(robot.get("/status").1["stops"]["estop"].is_object());
    assert_eq!(robot.stop(), Some(130));
}
