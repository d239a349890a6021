//! Strict input over the HTTP API (issue 14, items 3, 8, 9 and 11): every refusal is a 422 that
//! names the field, and nothing refused is queued or moves the robot.

mod common;

use common::runtime::Runtime;
use serde_json::{Value, json};

fn error(answer: &(u16, Value)) -> String {
    answer.1["error"].as_str().unwrap_or_default().to_string()
}

fn go_to(x_mm: f64, y_mm: f64) -> Value {
    json!({ "mission": { "kind": "go-to", "pose": { "x_mm": x_mm, "y_mm": y_mm, "heading_deg": 0.0 } } })
}

fn fetch(item: &str, from: &str, to: Option<&str>) -> Value {
    let mut mission = json!({ "kind": "fetch", "item": item, "from": from });
    if let Some(to) = to {
        mission["to"] = json!(to);
    }
    json!({ "mission": mission })
}

/// One runtime for every case: each is refused before anything is queued, so they cannot
/// disturb each other, and at the end the queue is still empty.
#[test]
fn bad_missions_and_poses_are_refused_with_422_naming_the_field() {
    let dir = tempfile::tempdir().expect("temp dir");
    let robot = Runtime::start("", &dir.path().join("missions.db"));

    // Item 8: an unknown field inside the internally tagged mission.
    let home = robot.post(
        "/missions",
        Some(json!({ "mission": { "kind": "home", "foo": 1 } })),
    );
    assert_eq!(home.0, 422, "{home:?}");
    assert!(error(&home).contains("unknown field `foo`"), "{home:?}");

    // Item 3: a go-to far outside the room, and one into the bed.
    let far = robot.post("/missions", Some(go_to(1e9, -5.0)));
    assert_eq!(far.0, 422, "{far:?}");
    assert!(
        error(&far).starts_with("invalid `pose`:") && error(&far).contains("5000 × 4000 mm room"),
        "{far:?}"
    );
    let bed = robot.post("/missions", Some(go_to(4300.0, 1000.0)));
    assert_eq!(bed.0, 422, "{bed:?}");
    assert!(error(&bed).contains("inside the `bed`"), "{bed:?}");

    // Item 3: a pose confirmation at 1e308.
    let confirm = robot.post(
        "/pose/confirm",
        Some(json!({ "x_mm": 1e308, "y_mm": 700.0, "heading_deg": 0.0 })),
    );
    assert_eq!(confirm.0, 422, "{confirm:?}");
    assert!(
        error(&confirm).starts_with("invalid `pose`:"),
        "{confirm:?}"
    );

    // Item 9: a 16,000-character item, a forged log line, a bidi override, a NUL.
    let long = "x".repeat(16_000);
    for item in [
        long.as_str(),
        "water\n\u{1b}[31mmission #99 done",
        "abc\u{202e}fed",
        "a\0b",
    ] {
        let refused = robot.post("/missions", Some(fetch(item, "shelf", None)));
        assert_eq!(refused.0, 422, "{refused:?}");
        assert!(
            error(&refused).starts_with("invalid `item`: the name "),
            "{refused:?}"
        );
    }

    // Item 11: a fetch from the bedside to the bedside.
    let nowhere = robot.post("/missions", Some(fetch("water", "bedside", None)));
    assert_eq!(nowhere.0, 422, "{nowhere:?}");
    assert!(error(&nowhere).starts_with("invalid `to`:"), "{nowhere:?}");

    // Free text: a pause reason with a newline.
    let reason = robot.post(
        "/queue/pause",
        Some(json!({ "reason": "asleep\nmission #1 done" })),
    );
    assert_eq!(reason.0, 422, "{reason:?}");
    assert!(
        error(&reason).starts_with("invalid `reason`:"),
        "{reason:?}"
    );

    let (status, list) = robot.get("/missions");
    assert_eq!(status, 200);
    assert_eq!(list, json!([]), "nothing refused was queued");
    let output = robot.output().join("\n");
    assert!(!output.contains("segment"), "nothing moved: {output}");
    assert!(!output.contains("#99"), "no forged line: {output}");
}

/// The CLI checks `--item` by the same rules before it sends anything (no runtime is needed to
/// be told).
#[test]
fn the_cli_refuses_an_unprintable_or_overlong_item_before_sending() {
    let long = "x".repeat(81);
    for item in ["water\nmission #99 done", "a\u{202e}b", long.as_str()] {
        let out = common::cli::bedside(&[
            "mission",
            "add",
            "fetch",
            "--item",
            item,
            "--from",
            "shelf",
            "--api",
            "127.0.0.1:9",
        ]);
        let all = common::cli::text(&out);
        assert!(!out.status.success(), "{all}");
        assert!(all.contains("the item name"), "{all}");
        assert!(
            !all.contains("cannot reach the runtime"),
            "nothing was sent: {all}"
        );
    }
}
