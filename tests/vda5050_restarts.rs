//! VDA 5050 across the failures a ward sees: the robot killed (`kill -9`) — the broker tells the
//! master with the last will, and the restarted robot reports the interrupted order truly —
//! and the broker restarted mid-order — the robot reconnects and the order completes.

mod common;
#[path = "common/vda5050.rs"]
mod vda;

use common::runtime::Runtime;
use serde_json::{Value, json};
use std::path::Path;
use std::time::Duration;
use vda::{Broker, Master, action_status, error_types, have_mosquitto, order_body, robot_profile};

const WAIT: Duration = Duration::from_secs(60);

fn start_robot(broker: &Broker, master: &Master, serial: &str, db: &Path) -> Runtime {
    let mark = master.mark();
    let robot = Runtime::start(&robot_profile(broker, serial), db);
    master.new_robot_process();
    master.wait_after(mark, "connection", WAIT, |m| {
        m["connectionState"] == "ONLINE"
    });
    robot
}

#[test]
fn kill_9_brings_connection_broken_and_the_restart_reports_the_interrupted_order() {
    if !have_mosquitto() {
        return;
    }
    let broker = Broker::start();
    let mut master = Master::connect(&broker, "crash");
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("missions.sqlite");
    let robot = start_robot(&broker, &master, "crash", &db);
    let mark = master.mark();
    master.order(order_body(
        "far",
        0,
        0,
        &[("home", None), ("door", None)],
        2,
    ));
    master.wait_after(mark, "state", WAIT, |s| s["driving"] == true);
    let mark = master.mark();
    robot.kill_hard();
    let will = master.wait_after(mark, "connection", WAIT, |m| {
        m["connectionState"] == "CONNECTIONBROKEN"
    });
    assert_eq!(will["serialNumber"], "crash");

    // The restart: the order is the one it held, over, and why; the pose is not trusted.
    let mark = master.mark();
    let robot = start_robot(&broker, &master, "crash", &db);
    let state = master.wait_after(mark, "state", WAIT, |s| s["orderId"] == "far");
    assert_eq!(
        state["lastNodeId"], "home",
        "door was never reached: {state:#}"
    );
    assert!(
        state["nodeStates"].as_array().unwrap().is_empty(),
        "{state:#}"
    );
    let errors = error_types(&state);
    assert!(errors.contains(&"orderFailed".to_string()), "{state:#}");
    assert!(errors.contains(&"positionUnknown".to_string()), "{state:#}");
    let failed = state["errors"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["errorType"] == "orderFailed")
        .unwrap();
    assert!(
        failed["errorDescription"]
            .as_str()
            .unwrap()
            .contains("interrupted"),
        "{failed}"
    );
    assert_eq!(state["agvPosition"]["positionInitialized"], false);
    assert_eq!(state["agvPosition"]["localizationScore"], 0.0);
    assert_eq!(state["driving"], false);
    // The mission queue agrees.
    let (_, missions) = robot.get("/missions");
    assert_eq!(missions[0]["state"]["state"], "interrupted", "{missions:#}");

    // initPosition where it stands makes the pose trusted; an order from there is taken.
    let (x, y, theta) = (
        state["agvPosition"]["x"].as_f64().unwrap(),
        state["agvPosition"]["y"].as_f64().unwrap(),
        state["agvPosition"]["theta"].as_f64().unwrap(),
    );
    let mark = master.mark();
    master.instant(json!([{"actionType": "initPosition", "actionId": "init-1", "blockingType": "HARD",
        "actionParameters": [{"key": "x", "value": x}, {"key": "y", "value": y},
                             {"key": "theta", "value": theta}, {"key": "mapId", "value": "room"}]}]));
    let known = master.wait_after(mark, "state", WAIT, |s| {
        action_status(s, "init-1").as_deref() == Some("FINISHED")
    });
    assert_eq!(
        known["agvPosition"]["positionInitialized"], true,
        "{known:#}"
    );
    // Issue 25 item 4: the pose known, the robot still waits for the master's stopPause.
    assert_eq!(known["paused"], true, "{known:#}");
    let mark = master.mark();
    master
        .instant(json!([{"actionType": "stopPause", "actionId": "go-1", "blockingType": "HARD"}]));
    master.wait_after(mark, "state", WAIT, |s| {
        action_status(s, "go-1").as_deref() == Some("FINISHED") && s["paused"] == false
    });
    let mut back = order_body("back", 0, 0, &[("here", None), ("home", None)], 2);
    back["nodes"][0]["nodePosition"] =
        json!({"x": x, "y": y, "allowedDeviationXY": 0.05, "mapId": "room"});
    master.order(back);
    let home = master.wait_after(mark, "state", WAIT, |s: &Value| {
        s["orderId"] == "back" && s["lastNodeId"] == "home" && s["driving"] == false
    });
    assert!(
        !error_types(&home).contains(&"orderFailed".to_string()),
        "{home:#}"
    );
    master.assert_clean();
}

#[test]
fn after_a_broker_restart_mid_order_the_robot_reconnects_and_the_order_completes() {
    if !have_mosquitto() {
        return;
    }
    let mut broker = Broker::start();
    let mut master = Master::connect(&broker, "restart");
    let dir = tempfile::tempdir().unwrap();
    let _robot = start_robot(
        &broker,
        &master,
        "restart",
        &dir.path().join("missions.sqlite"),
    );
    let mark = master.mark();
    master.order(order_body(
        "long",
        0,
        0,
        &[("home", None), ("door", None), ("fridge", None)],
        3,
    ));
    master.wait_after(mark, "state", WAIT, |s| s["driving"] == true);
    let mark = master.mark();
    broker.restart();
    // The robot says ONLINE again on the new broker, and the order goes on to its end.
    master.wait_after(mark, "connection", WAIT, |m| {
        m["connectionState"] == "ONLINE"
    });
    let done = master.wait_after(mark, "state", WAIT, |s| {
        s["orderId"] == "long" && s["lastNodeId"] == "fridge" && s["driving"] == false
    });
    assert!(done["nodeStates"].as_array().unwrap().is_empty());
    assert!(error_types(&done).is_empty(), "{done:#}");
    master.assert_clean();
}
