//! The robot's side of the protocol as plain functions: the `state` message from a snapshot of
//! the runtime's status and the order book, the `visualization` message, and the factsheet
//! from the platform's configuration.

use crate::book::OrderBook;
use crate::messages::{
    ActionState, AgvPosition, BatteryState, EStop, Error, Header, OperatingMode, Reference,
    SafetyState, State, Velocity, Visualization,
};
use bedside_runtime::Pose;
use bedside_runtime::actors::Fault;
use bedside_runtime::authority::PoseTrust;
use bedside_runtime::mode::Mode;
use serde_json::{Value, json};

/// Odometry distance since the last absolute fix at which `localizationScore` has halved: a
/// proxy for the drift a differential drive gathers (UMBmark's few millimetres per metre).
pub const SCORE_HALF_DISTANCE_MM: f64 = 5_000.0;

/// What the runtime says about itself at one moment, gathered by the client.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotStatus {
    pub pose: Pose,
    pub distance_since_fix_mm: f64,
    /// Whether the motion authority trusts the pose (it does not after a restart on which the
    /// robot had moved, nor when a home fix failed).
    pub pose_trust: PoseTrust,
    /// Wheel speeds as commanded (mm/s), for `velocity`.
    pub wheel_speeds_mm_s: (f64, f64),
    pub wheel_base_mm: f64,
    pub driving: bool,
    /// The missions wait for a resume — a `startPause`, a stop, a restart — which `stopPause`
    /// gives (after a reset, for an e-stop).
    pub paused: bool,
    pub mode: Mode,
    /// The watchdog's latched fault.
    pub fault: Option<Fault>,
    /// An e-stop (the motion authority's), with its reason.
    pub estop: Option<String>,
    /// A protective stop that is not the watchdog's (a store that cannot write), with its reason.
    pub protective: Option<String>,
}

/// `localizationScore` in [0, 1]: 0 while the pose is unknown; otherwise 1 right after a fix or
/// a confirmation, halving every [`SCORE_HALF_DISTANCE_MM`] of odometry since.
pub fn localization_score(trusted: bool, distance_since_fix_mm: f64) -> f64 {
    if trusted {
        1.0 / (1.0 + distance_since_fix_mm.max(0.0) / SCORE_HALF_DISTANCE_MM)
    } else {
        0.0
    }
}

pub fn agv_position(status: &RobotStatus, map_id: &str) -> AgvPosition {
    let initialized = matches!(status.pose_trust, PoseTrust::Trusted { .. });
    AgvPosition {
        x: status.pose.x_mm / 1000.0,
        y: status.pose.y_mm / 1000.0,
        theta: status.pose.heading_rad,
        map_id: map_id.to_string(),
        position_initialized: initialized,
        localization_score: Some(localization_score(
            initialized,
            status.distance_since_fix_mm,
        )),
    }
}

/// Velocity in the robot's frame (m/s, rad/s) from the two wheel speeds.
pub fn velocity(status: &RobotStatus) -> Velocity {
    let (left, right) = status.wheel_speeds_mm_s;
    Velocity {
        vx: (left + right) / 2.0 / 1000.0,
        vy: 0.0,
        omega: (right - left) / status.wheel_base_mm,
    }
}

/// `operatingMode`: `MANUAL` while the joystick has control (the master is not in control);
/// `AUTOMATIC` otherwise (the missions run, or are held by a fault or a lost pose, which the
/// errors report).
pub fn operating_mode(mode: &Mode) -> OperatingMode {
    match mode {
        Mode::Manual { .. } => OperatingMode::Manual,
        _ => OperatingMode::Automatic,
    }
}

/// `safetyState`: an e-stop pressed anywhere (the web app, the CLI, a spoken "stop") is `REMOTE`
/// (acknowledged by a reset there); a closed bumper is an e-stop that clears itself once the
/// bumper is free (`AUTOACK`; the reset is then accepted); other latched faults are no e-stop but
/// errors.
pub fn safety_state(status: &RobotStatus) -> SafetyState {
    let e_stop = match (&status.estop, &status.fault) {
        (Some(_), _) => EStop::Remote,
        (None, Some(Fault::Bumper { .. })) => EStop::Autoack,
        _ => EStop::None,
    };
    SafetyState {
        e_stop,
        field_violation: false,
    }
}

/// A latched fault as a `FATAL` error (it holds the robot until someone resets it), with the
/// reference that says where it comes from.
pub fn fault_error(fault: &Fault) -> Error {
    let (kind, refs) = match fault {
        Fault::Bumper { switches } => (
            "bumperClosed",
            vec![Reference::new(
                "switches",
                format!("{:?}", switches.closed().collect::<Vec<_>>()),
            )],
        ),
        Fault::Backend(_) => ("backendError", vec![]),
        Fault::StaleSamples { age_ms, .. } => {
            ("staleSamples", vec![Reference::new("ageMs", age_ms)])
        }
        Fault::BlindTravel { gap_ms, .. } => ("blindTravel", vec![Reference::new("gapMs", gap_ms)]),
        Fault::EncoderStall { wheel, .. } => ("encoderStall", vec![Reference::new("wheel", wheel)]),
        Fault::CounterJump { wheel, .. } => ("counterJump", vec![Reference::new("wheel", wheel)]),
        Fault::Overrun { .. } => ("controlOverrun", vec![]),
    };
    let mut refs = refs;
    refs.insert(0, Reference::new("source", "watchdog"));
    Error::fatal(kind, fault.to_string(), refs)
}

/// The errors of the robot itself (beside the order book's): a latched fault, a lost pose,
/// a pose unknown after a restart.
pub fn robot_errors(status: &RobotStatus) -> Vec<Error> {
    let mut errors = Vec::new();
    if let Some(reason) = &status.estop {
        errors.push(Error::fatal(
            "emergencyStop",
            format!("an emergency stop is latched ({reason}): reset it, then stopPause"),
            vec![Reference::new("source", "motionAuthority")],
        ));
    }
    if let Some(fault) = &status.fault {
        errors.push(fault_error(fault));
    } else if let Some(reason) = &status.protective {
        errors.push(Error::fatal(
            "protectiveStop",
            format!("a protective stop is latched ({reason}): reset it once its cause is gone"),
            vec![Reference::new("source", "motionAuthority")],
        ));
    }
    match &status.pose_trust {
        PoseTrust::Unknown {
            reason,
            restarted: false,
        } => errors.push(Error::fatal(
            "localizationLost",
            format!("the pose is not trusted: {reason}; steer the robot home or send initPosition"),
            vec![],
        )),
        PoseTrust::Unknown {
            restarted: true, ..
        } => errors.push(Error::warning(
            "positionUnknown",
            "the robot restarted after moving: send initPosition (or confirm the pose), then stopPause",
            vec![],
        )),
        PoseTrust::Trusted { .. } => {}
    }
    errors
}

/// The whole `state` message. Without a battery sensor `batteryCharge` is reported as 100 and
/// never charging, and the `information` says it is not measured (see the book's fleet page).
pub fn build_state(
    header: Header,
    status: &RobotStatus,
    book: &OrderBook,
    instant: &[ActionState],
    map_id: &str,
) -> State {
    let (order_id, order_update_id, last_node_id, last_node_sequence_id) = match &book.current {
        Some(order) => {
            let (id, seq) = order.last_node();
            (
                order.order_id.clone(),
                order.order_update_id,
                id.to_string(),
                seq,
            )
        }
        None => (String::new(), 0, String::new(), 0),
    };
    let mut action_states = book
        .current
        .as_ref()
        .map(|o| o.action_states())
        .unwrap_or_default();
    action_states.extend(instant.iter().cloned());
    let mut errors = book.errors();
    errors.extend(robot_errors(status));
    State {
        header,
        order_id,
        order_update_id,
        last_node_id,
        last_node_sequence_id,
        node_states: book
            .current
            .as_ref()
            .map(|o| o.node_states())
            .unwrap_or_default(),
        edge_states: book
            .current
            .as_ref()
            .map(|o| o.edge_states())
            .unwrap_or_default(),
        agv_position: Some(agv_position(status, map_id)),
        velocity: Some(velocity(status)),
        driving: status.driving,
        paused: status.paused,
        action_states,
        battery_state: BatteryState {
            battery_charge: 100.0,
            charging: false,
        },
        operating_mode: operating_mode(&status.mode),
        errors,
        information: vec![crate::messages::Info {
            info_type: "batteryNotMeasured".into(),
            info_description: Some(
                "this robot has no battery sensor: batteryState is not a measurement".into(),
            ),
            info_level: crate::messages::InfoLevel::Info,
        }],
        safety_state: safety_state(status),
    }
}

pub fn build_visualization(header: Header, status: &RobotStatus, map_id: &str) -> Visualization {
    Visualization {
        header,
        agv_position: Some(agv_position(status, map_id)),
        velocity: Some(velocity(status)),
    }
}

/// What the factsheet is built from: the platform's geometry and speeds, in the runtime's units.
#[derive(Debug, Clone, PartialEq)]
pub struct FactsheetInput {
    pub series_name: String,
    pub wheel_base_mm: f64,
    pub wheel_diameter_mm: f64,
    pub body_radius_mm: f64,
    pub max_speed_mm_s: f64,
    pub accel_mm_s2: f64,
    pub state_interval_s: f64,
    pub visualization_interval_s: Option<f64>,
}

/// The factsheet (section 6.15): a round differential-drive carrier, its speeds, the actions
/// it supports, and the limits of what it accepts. `blockingTypes` is left out of the actions:
/// the official 2.1.0 schema puts its enum on the array itself, so no array passes it (the
/// field is optional).
pub fn build_factsheet(header: Header, input: &FactsheetInput) -> Value {
    let m = |mm: f64| mm / 1000.0;
    let wheel = |y_mm: f64| {
        json!({"type": "DRIVE", "isActiveDriven": true, "isActiveSteered": false,
               "position": {"x": 0.0, "y": m(y_mm), "theta": 0.0},
               "diameter": m(input.wheel_diameter_mm), "width": 0.03})
    };
    let circle: Vec<Value> = (0..16)
        .map(|i| {
            let a = f64::from(i) * std::f64::consts::TAU / 16.0;
            json!({"x": m(input.body_radius_mm) * a.cos(), "y": m(input.body_radius_mm) * a.sin()})
        })
        .collect();
    let instant = |action: &str, description: &str, params: Value| {
        json!({"actionType": action, "actionDescription": description,
               "actionScopes": ["INSTANT"], "actionParameters": params})
    };
    let mut timing = json!({"minOrderInterval": 0.1, "minStateInterval": 0.1,
                            "defaultStateInterval": input.state_interval_s});
    if let Some(v) = input.visualization_interval_s {
        timing["visualizationInterval"] = json!(v);
    }
    let mut sheet = json!({
        "version": crate::messages::PROTOCOL_VERSION,
        "typeSpecification": {
            "seriesName": input.series_name,
            "seriesDescription": "bedside: a differential-drive nursing-robot base (Borenstein & Koren 1985)",
            "agvKinematic": "DIFF",
            "agvClass": "CARRIER",
            "maxLoadMass": 5.0,
            "localizationTypes": ["DMC"],
            "navigationTypes": ["VIRTUAL_LINE_GUIDED"]
        },
        "physicalParameters": {
            "speedMin": 0.0,
            "speedMax": m(input.max_speed_mm_s),
            "accelerationMax": m(input.accel_mm_s2),
            "decelerationMax": m(input.accel_mm_s2),
            "heightMax": 1.0,
            "width": m(2.0 * input.body_radius_mm),
            "length": m(2.0 * input.body_radius_mm)
        },
        "protocolLimits": {
            "maxStringLens": {"idLen": crate::client::MAX_ID_CHARS},
            "maxArrayLens": {"node.actions": 1, "edge.actions": 0},
            "timing": timing
        },
        "protocolFeatures": {
            // Field by field, as masters check them (the vda5050-sdk master refuses to send a
            // parameter not listed). Not listed: trajectory (refused with an orderError), and
            // corridor, orientationType, rotationAllowed, zoneSetId (read past: the robot drives
            // its own legs between the places).
            "optionalParameters": [
                {"parameter": "order.nodes.nodePosition", "support": "SUPPORTED",
                 "description": "matched to a configured place within allowedDeviationXY"},
                {"parameter": "order.nodes.nodePosition.allowedDeviationXY", "support": "SUPPORTED"},
                {"parameter": "order.nodes.nodePosition.theta", "support": "SUPPORTED"},
                {"parameter": "order.nodes.nodePosition.allowedDeviationTheta", "support": "SUPPORTED"}
            ],
            "agvActions": [
                {"actionType": "pick", "actionScopes": ["NODE"],
                 "actionDescription": "wait at the node until the load is on (a fetch's load); the next node must carry its drop",
                 "actionParameters": [{"key": "loadId", "valueDataType": "STRING", "isOptional": true}]},
                {"actionType": "drop", "actionScopes": ["NODE"],
                 "actionDescription": "wait at the node until the load is taken (a fetch's hand-over)"},
                instant("cancelOrder", "stop and delete the order", json!([])),
                instant("startPause", "brake to a stop now (not at the next node) and hold the order until stopPause", json!([])),
                instant("stopPause", "resume the order", json!([])),
                instant("initPosition", "set the pose (metres, radians) and trust it",
                    json!([{"key": "x", "valueDataType": "FLOAT"}, {"key": "y", "valueDataType": "FLOAT"},
                           {"key": "theta", "valueDataType": "FLOAT"}, {"key": "mapId", "valueDataType": "STRING"},
                           {"key": "lastNodeId", "valueDataType": "STRING", "isOptional": true}])),
                instant("stateRequest", "publish the state now", json!([])),
                instant("factsheetRequest", "publish the factsheet now", json!([]))
            ]
        },
        "agvGeometry": {
            "wheelDefinitions": [wheel(input.wheel_base_mm / 2.0), wheel(-input.wheel_base_mm / 2.0)],
            "envelopes2d": [{"set": "body", "polygonPoints": circle}]
        },
        "loadSpecification": {"loadPositions": ["tray"]}
    });
    let header = serde_json::to_value(header).expect("a header serialises");
    if let (Value::Object(sheet), Value::Object(header)) = (&mut sheet, header) {
        sheet.extend(header);
    }
    sheet
}

#[cfg(test)]
mod tests {
    use super::*;
    use bedside_runtime::hal::BumperState;

    fn status() -> RobotStatus {
        RobotStatus {
            pose: Pose::new(1200.0, 800.0, 0.5),
            distance_since_fix_mm: 0.0,
            pose_trust: PoseTrust::Trusted { by: "test".into() },
            wheel_speeds_mm_s: (100.0, 300.0),
            wheel_base_mm: 400.0,
            driving: true,
            paused: false,
            mode: Mode::Autonomous,
            fault: None,
            estop: None,
            protective: None,
        }
    }

    #[test]
    fn faults_map_to_the_specs_safety_state_and_fatal_errors() {
        let bumper = Fault::Bumper {
            switches: BumperState { closed_mask: 1 },
        };
        let with = |fault: Option<Fault>, estop: Option<&str>| RobotStatus {
            fault,
            estop: estop.map(str::to_string),
            ..status()
        };
        assert_eq!(
            safety_state(&with(Some(bumper.clone()), None)).e_stop,
            EStop::Autoack
        );
        assert_eq!(
            safety_state(&with(None, Some("nurse"))).e_stop,
            EStop::Remote
        );
        assert_eq!(
            safety_state(&with(Some(bumper.clone()), Some("nurse"))).e_stop,
            EStop::Remote
        );
        let stale = Fault::StaleSamples {
            age_ms: 300,
            blind_mm: 60.0,
            bound_mm: 50.0,
        };
        assert_eq!(safety_state(&with(Some(stale), None)).e_stop, EStop::None);
        assert_eq!(safety_state(&status()).e_stop, EStop::None);
        assert!(
            robot_errors(&with(None, Some("nurse")))
                .iter()
                .any(|e| e.error_type == "emergencyStop")
        );
        let e = fault_error(&bumper);
        assert_eq!(
            (e.error_type.as_str(), e.error_level),
            ("bumperClosed", crate::messages::ErrorLevel::Fatal)
        );
        assert!(
            e.error_references
                .contains(&Reference::new("source", "watchdog"))
        );
    }

    #[test]
    fn the_joystick_is_manual_mode_and_a_lost_pose_is_not_initialized() {
        assert_eq!(
            operating_mode(&Mode::Manual { lost: false }),
            OperatingMode::Manual
        );
        assert_eq!(operating_mode(&Mode::Autonomous), OperatingMode::Automatic);
        let lost = RobotStatus {
            mode: Mode::Lost {
                reason: "slip".into(),
            },
            pose_trust: PoseTrust::Unknown {
                reason: "slip".into(),
                restarted: false,
            },
            ..status()
        };
        let p = agv_position(&lost, "room");
        assert!(!p.position_initialized);
        assert_eq!(p.localization_score, Some(0.0));
        assert!(
            robot_errors(&lost)
                .iter()
                .any(|e| e.error_type == "localizationLost")
        );
        let unknown = RobotStatus {
            pose_trust: PoseTrust::Unknown {
                reason: "restart".into(),
                restarted: true,
            },
            ..status()
        };
        assert!(!agv_position(&unknown, "room").position_initialized);
        assert!(
            robot_errors(&unknown)
                .iter()
                .any(|e| e.error_type == "positionUnknown")
        );
    }

    #[test]
    fn position_is_in_metres_and_the_score_halves_with_odometry_distance() {
        let p = agv_position(&status(), "room");
        assert!((p.x - 1.2).abs() < 1e-12 && (p.y - 0.8).abs() < 1e-12);
        assert_eq!(p.localization_score, Some(1.0));
        let far = RobotStatus {
            distance_since_fix_mm: SCORE_HALF_DISTANCE_MM,
            ..status()
        };
        assert_eq!(agv_position(&far, "room").localization_score, Some(0.5));
        let v = velocity(&status());
        assert!((v.vx - 0.2).abs() < 1e-12, "{v:?}");
        assert!((v.omega - 0.5).abs() < 1e-12, "{v:?}");
    }

    #[test]
    fn an_empty_book_gives_a_state_with_empty_order_fields() {
        let header = Header {
            header_id: 3,
            timestamp: "t".into(),
            version: "2.1.0".into(),
            manufacturer: "m".into(),
            serial_number: "s".into(),
        };
        let state = build_state(header, &status(), &OrderBook::default(), &[], "room");
        assert_eq!(state.order_id, "");
        assert!(state.node_states.is_empty() && state.action_states.is_empty());
        assert!(state.driving);
        assert_eq!(state.information[0].info_type, "batteryNotMeasured");
    }
}
