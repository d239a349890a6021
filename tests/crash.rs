//! A crash: `bedside run --serve` is killed with SIGKILL while a mission drives and others wait.
//! A new process on the same database has every accepted mission in order, the active one
//! interrupted, every stop held before, and does not move until the pose is confirmed and a
//! person resumes.

mod common;

use common::runtime::Runtime;
use serde_json::{Value, json};
use std::time::{Duration, Instant};

const LONG: Duration = Duration::from_secs(120);

fn summary(list: &Value) -> Vec<(u64, String)> {
    list.as_array()
        .expect("a list")
        .iter()
        .map(|r| {
            (
                r["id"].as_u64().unwrap(),
                r["state"]["state"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

#[test]
fn after_sigkill_the_queue_comes_back_in_order_and_waits_for_the_pose() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("missions.db");
    let first = Runtime::start("", &db);
    let missions = [
        json!({ "kind": "fetch", "item": "water", "from": "fridge" }),
        json!({ "kind": "go-to", "place": "shelf" }),
        json!({ "kind": "fetch", "item": "book", "from": "shelf", "to": "door" }),
        json!({ "kind": "home" }),
    ];
    for m in &missions {
        assert_eq!(
            first.post("/missions", Some(json!({ "mission": m }))).0,
            201
        );
    }
    // Mission #1 is on its way; the others are accepted and waiting.
    first.wait_for("/status", LONG, |s| {
        s["active"]["id"] == 1 && s["motion"]["state"] == "running"
    });
    first.kill_hard();

    let second = Runtime::start("", &db);
    let out = second.output();
    assert!(
        out.iter()
            .any(|l| l == "restored 4 mission(s) from the database"),
        "{out:#?}"
    );
    assert!(
        out.iter()
            .any(|l| l.contains("mission #1 was active when the runtime stopped")),
        "{out:#?}"
    );
    let list = second.get("/missions").1;
    assert_eq!(
        summary(&list),
        vec![
            (1, "interrupted".to_string()),
            (2, "queued".to_string()),
            (3, "queued".to_string()),
            (4, "queued".to_string()),
        ]
    );
    let kinds: Vec<&Value> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|r| &r["mission"])
        .collect();
    assert_eq!(
        kinds,
        missions.iter().collect::<Vec<_>>(),
        "the missions themselves survived"
    );
    assert!(
        list[0]["state"]["during"]
            .as_str()
            .unwrap()
            .contains("fridge"),
        "{list:#}"
    );

    // Held with the reason, and nothing moves for as long as we watch.
    let status = second.get("/status").1;
    assert!(
        status["queue"]["reason"]
            .as_str()
            .unwrap()
            .contains("position unknown"),
        "{status:#}"
    );
    assert_eq!(status["mode"], "lost", "{status:#}");
    let watched = Instant::now();
    while watched.elapsed() < Duration::from_secs(2) {
        let s = second.get("/status").1;
        assert_eq!(s["motion"]["state"], "idle", "{s:#}");
        assert!(s["active"].is_null(), "{s:#}");
        assert_eq!(s["pose"], status["pose"], "odometry moved: {s:#}");
        std::thread::sleep(Duration::from_millis(100));
    }
    // Resuming is refused while the position is unknown; confirming it starts nothing (issue
    // 25 item 4); a person's resume then does.
    let (code, answer) = second.post("/queue/resume", None);
    assert_eq!(code, 409, "{answer}");
    assert!(
        answer["error"]
            .as_str()
            .unwrap()
            .contains("position unknown")
    );
    let (code, answer) = second.post(
        "/pose/confirm",
        Some(json!({ "x_mm": 700.0, "y_mm": 700.0, "heading_deg": 180.0 })),
    );
    assert_eq!(code, 200, "{answer}");
    stays_still(&second, Duration::from_secs(1));
    let (code, answer) = second.post("/queue/resume", None);
    assert_eq!(code, 200, "{answer}");
    second.wait_for("/status", LONG, |s| {
        s["active"]["id"] == 2 && s["motion"]["state"] == "running"
    });
    assert_eq!(second.stop(), Some(130));
}

/// Watches the robot for `how_long`: no mission active, nothing driving.
fn stays_still(runtime: &Runtime, how_long: Duration) {
    let watched = Instant::now();
    while watched.elapsed() < how_long {
        let s = runtime.get("/status").1;
        assert!(s["active"].is_null(), "something started: {s:#}");
        assert_eq!(s["motion"]["state"], "idle", "{s:#}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `POST path` with a JSON body and extra headers; any status is an answer.
fn post_with(base: &str, path: &str, body: &Value, headers: &[(&str, &str)]) -> (u16, Value) {
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(20)))
        .build()
        .into();
    let mut request = agent
        .post(format!("{base}{path}"))
        .header("Content-Type", "application/json")
        .header(
            "Authorization",
            format!("Bearer {}", common::runtime::TOKEN),
        );
    for (name, value) in headers {
        request = request.header(*name, *value);
    }
    let mut response = request
        .send(body.to_string().as_bytes())
        .unwrap_or_else(|e| panic!("POST {path}: {e}"));
    let status = response.status().as_u16();
    let text = response.body_mut().read_to_string().unwrap_or_default();
    (
        status,
        serde_json::from_str(&text).unwrap_or(Value::String(text)),
    )
}

/// Runs one mission to its end, so the robot has moved on this database (a restart then
/// pauses with the position unknown).
fn move_once(runtime: &Runtime) {
    let (code, record) = runtime.post(
        "/missions",
        Some(json!({ "mission": { "kind": "go-to", "place": "bedside" } })),
    );
    assert_eq!(code, 201, "{record}");
    let id = record["id"].clone();
    runtime.wait_for(&format!("/missions/{id}"), LONG, |r| {
        r["state"]["state"] == "done"
    });
}

fn conditions(status: &Value) -> Vec<String> {
    status["conditions"]
        .as_array()
        .expect("a list of conditions")
        .iter()
        .map(|c| c["condition"].as_str().unwrap().to_string())
        .collect()
}

/// Issue 14 item 2: a latched e-stop is there after `kill -9`, and confirming the pose does not
/// lift it; a reset does, and then it stays lifted across the next crash.
#[test]
fn an_e_stop_survives_sigkill_and_a_pose_confirmation() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("missions.db");
    let first = Runtime::start("", &db);
    move_once(&first);
    let (code, answer) = first.post("/estop", Some(json!({ "reason": "nurse call" })));
    assert_eq!(code, 200, "{answer}");
    first.kill_hard();

    let second = Runtime::start("", &db);
    let status = second.get("/status").1;
    assert_eq!(
        status["stops"]["estop"]["reason"], "nurse call",
        "{status:#}"
    );
    assert_eq!(status["mode"], "faulted", "{status:#}");
    assert!(
        conditions(&status).contains(&"e-stopped".to_string()),
        "{status:#}"
    );
    let (code, answer) = second.post(
        "/pose/confirm",
        Some(json!({ "x_mm": 1700.0, "y_mm": 700.0, "heading_deg": 0.0 })),
    );
    assert_eq!(code, 200, "{answer}");
    let (code, record) = second.post(
        "/missions",
        Some(json!({ "mission": { "kind": "go-to", "place": "shelf" } })),
    );
    assert_eq!(code, 201, "{record}");
    let watched = Instant::now();
    while watched.elapsed() < Duration::from_secs(2) {
        let s = second.get("/status").1;
        assert_eq!(s["stops"]["estop"]["reason"], "nurse call", "{s:#}");
        assert_eq!(s["motion"]["state"], "idle", "{s:#}");
        std::thread::sleep(Duration::from_millis(100));
    }
    let (code, answer) = second.post("/queue/resume", None);
    assert_eq!(code, 409, "an e-stop needs its reset first: {answer}");
    let (code, answer) = second.post("/faults/reset", None);
    assert_eq!(code, 200, "{answer}");
    stays_still(&second, Duration::from_secs(1));
    let (code, answer) = second.post("/queue/resume", None);
    assert_eq!(code, 200, "{answer}");
    second.wait_for("/status", LONG, |s| s["active"]["id"] == record["id"]);
    second.kill_hard();

    let third = Runtime::start("", &db);
    let status = third.get("/status").1;
    assert!(
        status["stops"]["estop"].is_null(),
        "the reset was stored: {status:#}"
    );
}

/// Issue 14 item 2: "patient asleep, do not move" holds after `kill -9`; confirming the pose
/// lifts only the restart's pause, and the operator's stays until resumed.
#[test]
fn an_operator_pause_survives_sigkill_and_a_pose_confirmation() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("missions.db");
    let first = Runtime::start("", &db);
    move_once(&first);
    let (code, answer) = first.post(
        "/queue/pause",
        Some(json!({ "reason": "patient asleep, do not move" })),
    );
    assert_eq!(code, 200, "{answer}");
    let (code, queued) = first.post(
        "/missions",
        Some(json!({ "mission": { "kind": "go-to", "place": "fridge" } })),
    );
    assert_eq!(code, 201, "{queued}");
    first.kill_hard();

    let second = Runtime::start("", &db);
    let status = second.get("/status").1;
    let reason = status["queue"]["reason"].as_str().unwrap();
    assert!(reason.contains("patient asleep"), "{status:#}");
    let listed = conditions(&status);
    assert!(
        listed.contains(&"paused".to_string()) && listed.contains(&"lost".to_string()),
        "{status:#}"
    );
    assert_eq!(status["position"]["state"], "unknown", "{status:#}");
    assert_ne!(status["control"]["mode"], "autonomous", "{status:#}");
    let (code, answer) = second.post(
        "/pose/confirm",
        Some(json!({ "x_mm": 1700.0, "y_mm": 700.0, "heading_deg": 0.0 })),
    );
    assert_eq!(code, 200, "{answer}");
    let watched = Instant::now();
    while watched.elapsed() < Duration::from_secs(2) {
        let s = second.get("/status").1;
        assert!(
            s["active"].is_null(),
            "the operator's pause was lifted: {s:#}"
        );
        assert!(
            s["queue"]["reason"]
                .as_str()
                .is_some_and(|r| r.contains("patient asleep")),
            "{s:#}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(second.get("/status").1["position"]["state"], "confirmed");
    let (code, answer) = second.post("/queue/resume", None);
    assert_eq!(code, 200, "{answer}");
    second.wait_for("/status", LONG, |s| s["active"]["id"] == queued["id"]);
    assert_eq!(second.stop(), Some(130));
}

/// Issue 14 item 2, issue 25 items 5 and 8: a protective stop (a bumper against a box the map
/// does not know) is latched again after `kill -9`, with its text; the mission it held is
/// interrupted by the crash, the rest stay queued, and nothing moves until the stop is reset, the
/// pose confirmed and a person resumes.
#[test]
fn a_protective_stop_survives_sigkill() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("missions.db");
    // Across the straight line from home (700, 700) to the fridge (700, 1700).
    let boxed = "[[sim.boxes]]\nname = \"trolley\"\nx_min_mm = 300.0\ny_min_mm = 1250.0\nx_max_mm = 1100.0\ny_max_mm = 1400.0\n";
    let first = Runtime::start(boxed, &db);
    let (code, record) = first.post(
        "/missions",
        Some(json!({ "mission": { "kind": "go-to", "place": "fridge" } })),
    );
    assert_eq!(code, 201, "{record}");
    let faulted = first.wait_for("/status", LONG, |s| s["fault"]["fault"] == "bumper");
    let held = first.wait_for(&format!("/missions/{}", record["id"]), LONG, |r| {
        r["held"]["reason"]
            .as_str()
            .is_some_and(|r| r.contains("bumper"))
    });
    assert_eq!(
        held["state"]["state"], "queued",
        "held, not failed: {held:#}"
    );
    println!("before: {faulted:#}");
    first.kill_hard();

    // Restarted without the box, as if it had been moved away meanwhile.
    let second = Runtime::start("", &db);
    let status = second.get("/status").1;
    let text = status["stops"]["protective"]["reason"].as_str().unwrap();
    assert!(text.contains("bumper"), "{status:#}");
    assert_eq!(status["mode"], "faulted", "{status:#}");
    let listed = conditions(&status);
    assert!(listed.contains(&"faulted".to_string()), "{status:#}");
    // The reset clears the restored stop (its cause is gone); nothing moves until a resume.
    let (code, answer) = second.post("/faults/reset", None);
    assert_eq!(code, 200, "{answer}");
    let (code, _) = second.post(
        "/pose/confirm",
        Some(json!({ "x_mm": 700.0, "y_mm": 700.0, "heading_deg": 180.0 })),
    );
    assert_eq!(code, 200);
    stays_still(&second, Duration::from_secs(1));
    let status = second.get("/status").1;
    assert!(status["stops"]["protective"].is_null(), "{status:#}");
    assert!(!status["stops"]["waiting"].is_null(), "{status:#}");
    let (code, answer) = second.post("/queue/resume", None);
    assert_eq!(code, 200, "{answer}");
}

/// Issue 14 item 10: the same `Idempotency-Key` twice is one mission, also after `kill -9`.
#[test]
fn a_retried_submission_is_one_mission_across_sigkill() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("missions.db");
    let first = Runtime::start("", &db);
    first.post("/queue/pause", Some(json!({ "reason": "hold" })));
    let body = json!({ "mission": { "kind": "go-to", "place": "shelf" } });
    let key = [("Idempotency-Key", "7c0c9d1e-retry")];
    let (code, created) = post_with(&first.base, "/missions", &body, &key);
    assert_eq!(code, 201, "{created}");
    let (code, again) = post_with(&first.base, "/missions", &body, &key);
    assert_eq!(
        (code, &again),
        (200, &created),
        "the first mission, not a second"
    );
    let other = json!({ "mission": { "kind": "go-to", "place": "door" } });
    let (code, refused) = post_with(&first.base, "/missions", &other, &key);
    assert_eq!(code, 422, "{refused}");
    assert!(
        refused["error"]
            .as_str()
            .unwrap()
            .contains("Idempotency-Key"),
        "{refused}"
    );
    for bad in ["", "tab\there", &"k".repeat(256)] {
        let (code, answer) =
            post_with(&first.base, "/missions", &body, &[("Idempotency-Key", bad)]);
        assert_eq!(code, 422, "{bad:?}: {answer}");
    }
    first.kill_hard();

    let second = Runtime::start("", &db);
    let (code, after) = post_with(&second.base, "/missions", &body, &key);
    assert_eq!(code, 200, "{after}");
    assert_eq!(after["id"], created["id"]);
    let list = second.get("/missions").1;
    assert_eq!(list.as_array().unwrap().len(), 1, "{list:#}");
}

/// Runs `bedside run` (without `--serve`: it ends when its startup missions are done) on
/// `database` with `args`; returns the exit code and everything printed.
fn run_on(database: &std::path::Path, args: &[&str]) -> (Option<i32>, String) {
    let profile = common::cli::profile(common::runtime::PROFILE);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_bedside"))
        .args(["run", "--config"])
        .arg(profile.path())
        .args(args)
        .env_remove("RUST_LOG")
        .env("BEDSIDE__MISSIONS__DATABASE", database)
        .output()
        .expect("bedside runs");
    (out.status.code(), common::cli::text(&out))
}

/// Issue 14 item 7: a 0-byte file is not a fresh database (unless `--init-database`), and a
/// file that is not SQLite is never taken; both are named.
#[test]
fn an_empty_or_foreign_database_file_is_refused_with_its_path() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.db");
    std::fs::write(&empty, b"").unwrap();
    let (code, out) = run_on(&empty, &[]);
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains(&empty.display().to_string()), "{out}");
    assert!(out.contains("0-byte"), "{out}");
    assert!(!out.contains("api: listening"), "{out}");
    assert_eq!(std::fs::metadata(&empty).unwrap().len(), 0);

    let (code, out) = run_on(&empty, &["--init-database"]);
    assert_eq!(code, Some(0), "{out}");
    let header = std::fs::read(&empty).unwrap();
    assert!(header.starts_with(b"SQLite format 3\0"), "initialised");

    let foreign = dir.path().join("notes.db");
    std::fs::write(&foreign, b"not a database at all, but someone's notes\n").unwrap();
    for args in [&[][..], &["--init-database"][..]] {
        let (code, out) = run_on(&foreign, args);
        assert_eq!(code, Some(1), "{args:?}: {out}");
        assert!(out.contains(&foreign.display().to_string()), "{out}");
        assert!(out.contains("not an SQLite database"), "{out}");
    }
    assert_eq!(
        std::fs::read(&foreign).unwrap(),
        b"not a database at all, but someone's notes\n"
    );
}
