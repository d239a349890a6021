//! VDA 5050 end to end: a real `bedside run --serve` on the simulator (real time, the quick
//! room), a real mosquitto, and a test master that validates every message the robot publishes
//! against the official schemas and checks headerIds grow per topic. Each test has its own
//! broker, robot and database.

mod common;
#[path = "common/vda5050.rs"]
mod vda;

use common::runtime::Runtime;
use serde_json::{Value, json};
use std::time::Duration;
use vda::{Broker, Master, action_status, error_types, have_mosquitto, order_body, robot_profile};

const WAIT: Duration = Duration::from_secs(60);

struct World {
    broker: Broker,
    master: Master,
    robot: Option<Runtime>,
    dir: tempfile::TempDir,
    serial: String,
}

impl World {
    fn start(serial: &str) -> World {
        let broker = Broker::start();
        let master = Master::connect(&broker, serial);
        let dir = tempfile::tempdir().expect("temp dir");
        let mut world = World {
            broker,
            master,
            robot: None,
            dir,
            serial: serial.to_string(),
        };
        world.start_robot();
        world
    }

    fn start_robot(&mut self) {
        let mark = self.master.mark();
        let robot = Runtime::start(
            &robot_profile(&self.broker, &self.serial),
            &self.dir.path().join("missions.sqlite"),
        );
        self.master.new_robot_process();
        self.master.wait_after(mark, "connection", WAIT, |m| {
            m["connectionState"] == "ONLINE"
        });
        self.robot = Some(robot);
    }

    fn robot(&self) -> &Runtime {
        self.robot.as_ref().expect("a robot runs")
    }

    /// The first state after `mark` for which `pred` holds.
    fn state_after(&self, mark: usize, pred: impl Fn(&Value) -> bool) -> Value {
        self.master.wait_after(mark, "state", WAIT, pred)
    }
}

fn idle_at(state: &Value, node: &str) -> bool {
    state["lastNodeId"] == node
        && state["driving"] == false
        && state["nodeStates"].as_array().is_some_and(|n| n.is_empty())
}

#[test]
fn an_order_with_pick_and_drop_completes_through_the_mission_queue() {
    if !have_mosquitto() {
        return;
    }
    let mut w = World::start("pick-drop");
    let factsheet = w.master.wait_for("factsheet", WAIT, |_| true);
    assert_eq!(factsheet["typeSpecification"]["agvKinematic"], "DIFF");
    let mark = w.master.mark();
    w.master.order(order_body(
        "fetch-1",
        0,
        0,
        &[
            ("home", None),
            ("shelf", Some("pick")),
            ("bedside", Some("drop")),
        ],
        3,
    ));
    // Accepted: the order's nodes are reported, the actions wait.
    let accepted = w.state_after(mark, |s| s["orderId"] == "fetch-1");
    assert_eq!(accepted["lastNodeId"], "home");
    assert_eq!(
        action_status(&accepted, "fetch-1-pick-2").as_deref(),
        Some("WAITING")
    );
    w.state_after(mark, |s| s["driving"] == true);
    let picking = w.state_after(mark, |s| {
        action_status(s, "fetch-1-pick-2").as_deref() == Some("RUNNING")
    });
    assert_eq!(picking["lastNodeId"], "shelf");
    assert_eq!(picking["driving"], false);
    let done = w.state_after(mark, |s| {
        action_status(s, "fetch-1-drop-4").as_deref() == Some("FINISHED")
    });
    assert_eq!(
        action_status(&done, "fetch-1-pick-2").as_deref(),
        Some("FINISHED")
    );
    assert!(idle_at(&done, "bedside"), "{done:#}");
    assert_eq!(done["lastNodeSequenceId"], 4);
    let pos = &done["agvPosition"];
    assert!((pos["x"].as_f64().unwrap() - 1.7).abs() < 0.05, "{pos}");
    assert!((pos["y"].as_f64().unwrap() - 0.7).abs() < 0.05, "{pos}");
    assert_eq!(pos["positionInitialized"], true);
    // The queue carried it out: one fetch mission, done.
    let (_, missions) = w.robot().get("/missions");
    let fetches: Vec<&Value> = missions
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m["mission"]["kind"] == "fetch")
        .collect();
    assert_eq!(fetches.len(), 1, "{missions:#}");
    assert_eq!(fetches[0]["state"]["state"], "done");
    // A stateRequest answers at once; SIGTERM says OFFLINE.
    let mark = w.master.mark();
    w.master.instant(
        json!([{"actionType": "stateRequest", "actionId": "sr-1", "blockingType": "NONE"}]),
    );
    w.state_after(mark, |s| {
        action_status(s, "sr-1").as_deref() == Some("FINISHED")
    });
    let mark = w.master.mark();
    assert_eq!(w.robot.take().unwrap().stop(), Some(130));
    w.master.wait_after(mark, "connection", WAIT, |m| {
        m["connectionState"] == "OFFLINE"
    });
    assert!(w.master.all("visualization").len() > 3);
    let checked = w.master.assert_clean();
    assert!(checked > 20, "only {checked} messages");
}

#[test]
fn an_order_update_extends_the_running_order_from_its_decision_point() {
    if !have_mosquitto() {
        return;
    }
    let w = World::start("update");
    let mut master = w.master;
    let mark = master.mark();
    // Base home → shelf, horizon shelf → door.
    master.order(order_body(
        "ext",
        0,
        0,
        &[("home", None), ("shelf", None), ("door", None)],
        2,
    ));
    let first = master.wait_after(mark, "state", WAIT, |s| s["orderId"] == "ext");
    let horizon: Vec<(Value, Value)> = first["nodeStates"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| (n["nodeId"].clone(), n["released"].clone()))
        .collect();
    assert_eq!(
        horizon,
        [(json!("shelf"), json!(true)), (json!("door"), json!(false))]
    );
    master.wait_after(mark, "state", WAIT, |s| s["driving"] == true);
    // While it drives: release the horizon, stitching on shelf (sequenceId 2).
    master.order(order_body(
        "ext",
        1,
        2,
        &[("shelf", None), ("door", None)],
        2,
    ));
    let done = master.wait_after(mark, "state", WAIT, |s| {
        s["orderUpdateId"] == 1 && idle_at(s, "door")
    });
    assert_eq!(done["lastNodeSequenceId"], 4);
    assert!(error_types(&done).is_empty(), "{done:#}");
    // An update that does not continue from the last node is refused; nothing moves.
    let mark = master.mark();
    master.order(order_body(
        "ext",
        2,
        0,
        &[("home", None), ("shelf", None)],
        2,
    ));
    let refused = master.wait_after(mark, "state", WAIT, |s| {
        error_types(s).contains(&"orderUpdateError".to_string())
    });
    assert_eq!(refused["orderUpdateId"], 1);
    assert_eq!(refused["driving"], false);
    master.assert_clean();
    drop(w.robot);
}

#[test]
fn cancel_order_mid_drive_stops_the_robot_and_clears_the_order() {
    if !have_mosquitto() {
        return;
    }
    let mut w = World::start("cancel");
    let mark = w.master.mark();
    w.master.order(order_body(
        "far",
        0,
        0,
        &[("home", None), ("door", None)],
        2,
    ));
    w.state_after(mark, |s| s["driving"] == true);
    w.master
        .instant(json!([{"actionType": "cancelOrder", "actionId": "c-1", "blockingType": "HARD"}]));
    let cancelled = w.state_after(mark, |s| {
        action_status(s, "c-1").as_deref() == Some("FINISHED")
    });
    assert_eq!(cancelled["orderId"], "far", "orderId is kept");
    assert!(cancelled["nodeStates"].as_array().unwrap().is_empty());
    assert_eq!(cancelled["lastNodeId"], "home", "door was never reached");
    let stopped = w.state_after(mark, |s| {
        action_status(s, "c-1").as_deref() == Some("FINISHED") && s["driving"] == false
    });
    let at = |s: &Value| {
        (
            s["agvPosition"]["x"].as_f64().unwrap(),
            s["agvPosition"]["y"].as_f64().unwrap(),
        )
    };
    // It stays where it stopped.
    let later = w.state_after(w.master.mark(), |_| true);
    let (a, b) = (at(&stopped), at(&later));
    assert!(
        (a.0 - b.0).hypot(a.1 - b.1) < 0.005,
        "moved after the cancel: {a:?} → {b:?}"
    );
    let (_, missions) = w.robot().get("/missions");
    assert_eq!(missions[0]["state"]["state"], "cancelled", "{missions:#}");
    // A second cancel has no order to cancel.
    let mark = w.master.mark();
    w.master
        .instant(json!([{"actionType": "cancelOrder", "actionId": "c-2", "blockingType": "HARD"}]));
    let warned = w.state_after(mark, |s| {
        action_status(s, "c-2").as_deref() == Some("FAILED")
    });
    assert!(
        error_types(&warned).contains(&"noOrderToCancel".to_string()),
        "{warned:#}"
    );
    w.master.assert_clean();
}

#[test]
/// Issue 25 item 3: `startPause` is "no more AGV driving movements — reaching the next node is not
/// necessary": the robot brakes where it is (between home and the fridge), the action finishes
/// once it stands, and `stopPause` goes on with the same order from there.
fn start_pause_stops_between_nodes_and_stop_pause_resumes_the_order() {
    if !have_mosquitto() {
        return;
    }
    let mut w = World::start("pause");
    let mark = w.master.mark();
    w.master.order(order_body(
        "two",
        0,
        0,
        &[("home", None), ("fridge", None), ("shelf", None)],
        3,
    ));
    w.state_after(mark, |s| s["driving"] == true);
    w.master
        .instant(json!([{"actionType": "startPause", "actionId": "p-1", "blockingType": "HARD"}]));
    let paused = w.state_after(mark, |s| {
        action_status(s, "p-1").as_deref() == Some("FINISHED")
    });
    assert_eq!(paused["paused"], true);
    assert_eq!(paused["driving"], false);
    // Stopped on the edge to the fridge, not at the fridge.
    assert_eq!(paused["lastNodeId"], "home", "{paused:#}");
    let held = w.state_after(w.master.mark(), |s| s["paused"] == true);
    assert_eq!(held["lastNodeId"], "home");
    assert_eq!(held["driving"], false);
    w.master
        .instant(json!([{"actionType": "stopPause", "actionId": "p-2", "blockingType": "HARD"}]));
    let resumed = w.state_after(mark, |s| {
        action_status(s, "p-2").as_deref() == Some("FINISHED")
    });
    assert_eq!(resumed["paused"], false);
    w.state_after(mark, |s| idle_at(s, "shelf"));
    w.master.assert_clean();
}

#[test]
fn invalid_orders_and_actions_are_refused_with_errors_and_the_robot_does_not_move() {
    if !have_mosquitto() {
        return;
    }
    let mut w = World::start("invalid");
    let mark = w.master.mark();
    // The first node is not where the robot is.
    w.master.order(order_body(
        "away",
        0,
        0,
        &[("bedside", None), ("shelf", None)],
        2,
    ));
    let refused = w.state_after(mark, |s| !error_types(s).is_empty());
    assert_eq!(error_types(&refused), ["orderError"], "{refused:#}");
    assert_eq!(refused["orderId"], "", "no order was taken");
    // A node that is no place; an action it cannot do; not JSON at all.
    w.master.order(order_body(
        "nowhere",
        0,
        0,
        &[("home", None), ("attic", None)],
        2,
    ));
    w.master.order(order_body(
        "fork",
        0,
        0,
        &[("home", None), ("shelf", Some("liftFork"))],
        2,
    ));
    w.master.raw_order(b"{\"orderId\": 7");
    w.master
        .instant(json!([{"actionType": "liftFork", "actionId": "x-1", "blockingType": "HARD"}]));
    let all = w.state_after(mark, |s| {
        let e = error_types(s);
        e.iter().filter(|t| *t == "orderError").count() == 3
            && e.contains(&"validationError".to_string())
            && e.contains(&"unsupportedInstantAction".to_string())
    });
    assert_eq!(action_status(&all, "x-1").as_deref(), Some("FAILED"));
    // Nothing moved: no state ever said driving, and the queue holds no mission.
    assert!(
        w.master
            .all("state")
            .iter()
            .all(|m| m.json["driving"] == false)
    );
    let (_, missions) = w.robot().get("/missions");
    assert_eq!(missions, json!([]));
    // A valid order is then taken, and clears the order errors.
    let mark = w.master.mark();
    w.master.order(order_body(
        "ok",
        0,
        0,
        &[("home", None), ("fridge", None)],
        2,
    ));
    let taken = w.state_after(mark, |s| s["orderId"] == "ok");
    assert!(
        !error_types(&taken).iter().any(|e| e.starts_with("order")),
        "{taken:#}"
    );
    w.state_after(mark, |s| idle_at(s, "fridge"));
    w.master.assert_clean();
    let _ = w.robot.take();
}

#[test]
fn a_latched_fault_shows_in_errors_and_safety_state() {
    if !have_mosquitto() {
        return;
    }
    let w = World::start("fault");
    let mark = w.master.mark();
    let (status, _) = w.robot().post("/estop", Some(json!({"reason": "test"})));
    assert!(status < 300, "estop answered {status}");
    let faulted = w.state_after(mark, |s| s["safetyState"]["eStop"] != "NONE");
    assert_eq!(faulted["safetyState"]["eStop"], "REMOTE");
    let error = faulted["errors"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["errorType"] == "emergencyStop")
        .unwrap_or_else(|| panic!("no emergencyStop error: {faulted:#}"));
    assert_eq!(error["errorLevel"], "FATAL");
    // The reset clears both.
    let mark = w.master.mark();
    let (status, body) = w.robot().post("/faults/reset", None);
    assert!(status < 300, "reset answered {status} {body}");
    let clear = w.state_after(mark, |s| s["safetyState"]["eStop"] == "NONE");
    assert!(!error_types(&clear).contains(&"emergencyStop".to_string()));
    w.master.assert_clean();
}

#[test]
fn bad_vda5050_settings_are_refused_naming_each_key() {
    common::cli::assert_refused_naming(
        "[vda5050]\nenabled = true\nbroker = \"tcp://x\"\nserial_number = \"room/12\"\nstate_interval_ms = 60000\n",
        &[
            "vda5050.broker",
            "vda5050.serial_number",
            "vda5050.state_interval_ms",
        ],
    );
    common::cli::assert_refused_naming(
        "[vda5050]\nbroker = \"mqtts://broker\"\n",
        &["vda5050.ca_file"],
    );
    common::cli::assert_refused_naming("[vda5050]\nbrokr = \"mqtt://x\"\n", &["brokr"]);
}

#[test]
fn run_fast_refuses_the_client_which_needs_real_time() {
    let profile = common::cli::profile("[vda5050]\nenabled = true\n");
    let path = profile.path().to_str().unwrap();
    let out = common::cli::bedside(&["run", "--fast", "--config", path]);
    let text = common::cli::text(&out);
    assert_eq!(out.status.code(), Some(2), "{text}");
    assert!(text.contains("[vda5050]"), "{text}");
}

/// Issue 25 item 4: an order accepted while an e-stop is latched is queued and reported as
/// waiting (`paused: true`, its actions `WAITING`, not driving); the nurse's reset starts nothing;
/// the master's `stopPause` does.
#[test]
fn an_order_taken_under_an_e_stop_waits_and_only_stop_pause_starts_it() {
    if !have_mosquitto() {
        return;
    }
    let mut w = World::start("estop");
    let (code, answer) = w.robot().post("/estop", Some(json!({ "reason": "nurse" })));
    assert_eq!(code, 200, "{answer}");
    let mark = w.master.mark();
    w.master.order(order_body(
        "held",
        0,
        0,
        &[
            ("home", None),
            ("shelf", Some("pick")),
            ("bedside", Some("drop")),
        ],
        3,
    ));
    let accepted = w.state_after(mark, |s| s["orderId"] == "held");
    assert_eq!(accepted["paused"], true, "{accepted:#}");
    assert_eq!(accepted["driving"], false, "{accepted:#}");
    assert_eq!(accepted["safetyState"]["eStop"], "REMOTE", "{accepted:#}");
    assert_eq!(
        action_status(&accepted, "held-pick-2").as_deref(),
        Some("WAITING")
    );
    let (code, answer) = w.robot().post("/faults/reset", None);
    assert_eq!(code, 200, "{answer}");
    let after_reset = w.state_after(w.master.mark(), |s| s["safetyState"]["eStop"] == "NONE");
    assert_eq!(
        after_reset["paused"], true,
        "the reset starts nothing: {after_reset:#}"
    );
    std::thread::sleep(Duration::from_secs(1));
    let still = w.state_after(w.master.mark(), |_| true);
    assert_eq!(still["driving"], false, "{still:#}");
    assert_eq!(still["lastNodeId"], "home", "{still:#}");
    let mark = w.master.mark();
    w.master
        .instant(json!([{"actionType": "stopPause", "actionId": "go", "blockingType": "HARD"}]));
    w.state_after(mark, |s| s["driving"] == true && s["paused"] == false);
    w.state_after(mark, |s| {
        action_status(s, "held-pick-2").as_deref() == Some("FINISHED")
    });
    w.master.assert_clean();
}
