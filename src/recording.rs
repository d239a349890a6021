//! The flight recorder's sources outside the control loop: the robot's channels (odometry,
//! safety, bumpers, mode, missions, motion, range readings and fixes, the simulator's true pose)
//! forwarded to the recorder, and the scene (room, places, routes, footprint) written at the
//! start of each file; and the start and end of a recording around a robot (`bedside run
//! --record`, and the tests).
//!
//! The forwarding is one task that only moves messages: it waits on the robot's watch and
//! broadcast channels and hands each change to [`EventSender`], which never waits.

use crate::{BedsideSettings, Robot};
use bedside_mission::MissionEvent;
use bedside_recorder::live::LiveFeed;
use bedside_recorder::messages::{
    BumperMessage, CanMessage, FoxglovePose, Level, Log, PoseEstimate, ROBOT_FRAME, ROOM_FRAME,
    RangeMessage, Time, pose_messages,
};
use bedside_recorder::{EventSender, Topic};
use bedside_recorder::{Header, Recorder, RecordingReport};
use bedside_runtime::actors::Safety;
use bedside_runtime::actors::relocaliser::{FixEvent, RangeEvent};
use bedside_runtime::record_tap::RecordTap;
use bedside_sim::SimHandle;
use bedside_socketcan::tap::{Direction, TappedFrame};
use serde_json::{Value, json};
use std::net::SocketAddr;
use std::path::Path;
use tokio::sync::broadcast::error::{RecvError, TryRecvError};
use tokio::sync::{broadcast, oneshot};
use tokio::task::JoinHandle;

/// A recording under way.
pub struct Recording {
    recorder: Recorder,
    sources: JoinHandle<()>,
    /// The CAN frames' forwarding, on the ODrive backend.
    can: Option<CanForwarding>,
    live: Option<LiveView>,
}

/// The task that forwards the CAN frames, and how to tell it to forward the last and end.
struct CanForwarding {
    task: JoinHandle<()>,
    stop: oneshot::Sender<()>,
}

/// How often the CAN frames are forwarded: woken by each frame of a busy bus (thousands a
/// second at 1 kHz), the task would spend more on waking than on the frames. The frames keep
/// the bus task's times; the broadcast holds most of a second of them.
const CAN_BATCH: std::time::Duration = std::time::Duration::from_millis(20);

/// The live view's server (`--foxglove ADDR`).
pub struct LiveView {
    pub feed: LiveFeed,
    /// Where it listens (the port is the system's choice for port 0).
    pub addr: SocketAddr,
    task: JoinHandle<()>,
}

/// Binds the live view at `addr` and serves it: loopback as it is; any other address only with
/// `api.token` set, which every viewer must then send (the API's rule).
pub async fn serve_live(config: &BedsideSettings, addr: SocketAddr) -> Result<LiveView, String> {
    if let Some(why) = crate::api::bind_refusal(addr, config.api.token()) {
        return Err(format!("--foxglove {addr}: {why}"));
    }
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|e| format!("--foxglove {addr}: cannot listen: {e}"))?;
    let addr = listener
        .local_addr()
        .map_err(|e| format!("--foxglove: cannot read the listening address: {e}"))?;
    let feed = LiveFeed::new();
    let topics = config.record.recorder(None).topics.into_iter().collect();
    let token = config.api.token().map(str::to_string);
    let task = tokio::spawn(bedside_recorder::live::serve(
        listener,
        feed.clone(),
        topics,
        token,
    ));
    Ok(LiveView { feed, addr, task })
}

/// Starts the recorder when `--record`, `[record] enabled` or the live view asks for one: the
/// first file is open (an unwritable path fails here, before anything moves) with the
/// configuration and the scene in it.
pub fn start(
    config: &BedsideSettings,
    path: Option<&Path>,
    live: Option<&LiveView>,
) -> Result<Option<(Recorder, RecordTap)>, String> {
    if path.is_none() && !config.record.enabled && live.is_none() {
        return Ok(None);
    }
    let header = Header {
        config_toml: config.to_toml(),
        scene: serde_json::to_vec(&scene(config)).ok(),
    };
    let recorder_config = config.record.recorder(path);
    let feed = live.map(|l| l.feed.clone());
    bedside_recorder::start(recorder_config, header, tokio::time::Instant::now(), feed).map(Some)
}

/// Forwards the running robot's channels into the recording (and the live view).
pub fn attach(
    recorder: Recorder,
    robot: &Robot,
    sim: Option<SimHandle>,
    live: Option<LiveView>,
) -> Recording {
    let sources = spawn_sources(robot, sim, recorder.events());
    Recording {
        recorder,
        sources,
        can: None,
        live,
    }
}

impl Recording {
    /// Records every frame of a CAN backend's bus task on `/can`: `frames` is subscribed to
    /// `opened.can_frames` (before the robot starts, so that its first frames are in).
    pub fn record_can(&mut self, mut frames: broadcast::Receiver<TappedFrame>) {
        let events = self.recorder.events();
        if let Some(earlier) = self.can.take() {
            earlier.task.abort();
        }
        let (stop, mut stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(async move {
            loop {
                // (A dropped `stop` ends it too.)
                let last = tokio::select! {
                    _ = &mut stopped => true,
                    () = tokio::time::sleep(CAN_BATCH) => false,
                };
                loop {
                    match frames.try_recv() {
                        Ok(tapped) => {
                            let at = events.since_epoch(tapped.at);
                            events.send_at(Topic::Can, at, &can_message(at, &tapped));
                        }
                        Err(TryRecvError::Lagged(n)) => lagged(&events, n, "CAN frame(s)"),
                        Err(TryRecvError::Empty) => break,
                        Err(TryRecvError::Closed) => return,
                    }
                }
                if last {
                    return;
                }
            }
        });
        self.can = Some(CanForwarding { task, stop });
    }

    /// Ends the recording once the robot has stopped: the last events, then the file closed.
    pub async fn finish(self) -> RecordingReport {
        // The robot's channels have closed with its actors; give the task the moment it needs
        // to forward what they last said, then end it.
        tokio::task::yield_now().await;
        self.sources.abort();
        let _ = self.sources.await;
        if let Some(can) = self.can {
            // The frames up to the bus task's last (the axes set idle), then the end.
            let _ = can.stop.send(());
            let _ = can.task.await;
        }
        if let Some(live) = self.live {
            live.task.abort();
        }
        let recorder = self.recorder;
        recorder.send_stats();
        match tokio::task::spawn_blocking(move || recorder.finish()).await {
            Ok(report) => report,
            Err(e) => RecordingReport {
                writer: bedside_recorder::WriterReport {
                    error: Some(format!("the recorder did not finish: {e}")),
                    ..Default::default()
                },
                ..Default::default()
            },
        }
    }
}

/// The `/scene` message: the room's floor and walls, the furniture, each place as a marker with
/// its name, and the robot's footprint on the robot's frame.
pub fn scene(config: &BedsideSettings) -> Value {
    let room = &config.room;
    let (w, d) = (room.width_mm / 1000.0, room.depth_mm / 1000.0);
    let color = |r: f64, g: f64, b: f64, a: f64| json!({"r": r, "g": g, "b": b, "a": a});
    let at = |x_m: f64, y_m: f64, z_m: f64| {
        json!(FoxglovePose::planar(x_m * 1000.0, y_m * 1000.0, 0.0, z_m))
    };
    let cube = |x: f64, y: f64, sx: f64, sy: f64, sz: f64, c: Value| json!({"pose": at(x, y, sz / 2.0), "size": {"x": sx, "y": sy, "z": sz}, "color": c});
    let wall = color(0.6, 0.6, 0.65, 1.0);
    let mut cubes = vec![
        cube(w / 2.0, d / 2.0, w, d, 0.001, color(0.93, 0.93, 0.9, 1.0)),
        cube(w / 2.0, -0.025, w + 0.1, 0.05, 0.3, wall.clone()),
        cube(w / 2.0, d + 0.025, w + 0.1, 0.05, 0.3, wall.clone()),
        cube(-0.025, d / 2.0, 0.05, d, 0.3, wall.clone()),
        cube(w + 0.025, d / 2.0, 0.05, d, 0.3, wall),
    ];
    for obstacle in &room.obstacles {
        let (x0, y0) = (obstacle.x_min_mm / 1000.0, obstacle.y_min_mm / 1000.0);
        let (x1, y1) = (obstacle.x_max_mm / 1000.0, obstacle.y_max_mm / 1000.0);
        let furniture = color(0.55, 0.4, 0.3, 0.8);
        cubes.push(cube(
            (x0 + x1) / 2.0,
            (y0 + y1) / 2.0,
            x1 - x0,
            y1 - y0,
            0.5,
            furniture,
        ));
    }
    let mut texts = Vec::new();
    let mut markers = Vec::new();
    for (name, place) in &config.places {
        let (x, y) = (place.x_mm / 1000.0, place.y_mm / 1000.0);
        texts.push(
            json!({"pose": at(x, y, 0.3), "billboard": true, "font_size": 14.0,
            "scale_invariant": true, "color": color(0.1, 0.1, 0.1, 1.0), "text": name}),
        );
        markers.push(
            json!({"pose": at(x, y, 0.005), "size": {"x": 0.08, "y": 0.08, "z": 0.01},
            "bottom_scale": 1.0, "top_scale": 1.0, "color": color(0.2, 0.5, 0.9, 0.8)}),
        );
    }
    for (name, waypoint) in &config.routes.waypoints {
        let (x, y) = (waypoint.x_mm / 1000.0, waypoint.y_mm / 1000.0);
        texts.push(
            json!({"pose": at(x, y, 0.1), "billboard": true, "font_size": 11.0,
            "scale_invariant": true, "color": color(0.2, 0.45, 0.2, 1.0), "text": name}),
        );
    }
    let lines = route_lines(config, at(0.0, 0.0, 0.0));
    let zero = Time { sec: 0, nsec: 0 };
    let entity = |frame: &str,
                  id: &str,
                  locked: bool,
                  cubes: Vec<Value>,
                  cylinders: Vec<Value>,
                  lines: Vec<Value>,
                  texts: Vec<Value>| {
        json!({"timestamp": zero, "frame_id": frame, "id": id, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": locked, "metadata": [], "arrows": [], "cubes": cubes, "spheres": [],
            "cylinders": cylinders, "lines": lines, "triangles": [], "texts": texts, "models": []})
    };
    let diameter = 2.0 * config.platform.body_radius_mm / 1000.0;
    let footprint = json!({"pose": at(0.0, 0.0, 0.15), "size": {"x": diameter, "y": diameter, "z": 0.3},
        "bottom_scale": 1.0, "top_scale": 1.0, "color": color(0.9, 0.4, 0.2, 0.7)});
    let nose = cube(
        diameter / 2.0 * 0.8,
        0.0,
        diameter / 4.0,
        0.04,
        0.32,
        color(0.2, 0.2, 0.2, 1.0),
    );
    json!({"deletions": [], "entities": [
        entity(ROOM_FRAME, "room", false, cubes, markers, lines, texts),
        entity(ROBOT_FRAME, "robot", true, vec![nose], vec![footprint], vec![], vec![]),
    ]})
}

/// The legs of `[routes]` as one line list (a pair of points per leg, just above the floor),
/// the ways the robot is allowed to drive. `origin`: the identity pose the points are relative
/// to.
fn route_lines(config: &BedsideSettings, origin: Value) -> Vec<Value> {
    let routes = &config.routes;
    let node = |name: &str| {
        config
            .places
            .get(name)
            .map(|p| (p.x_mm, p.y_mm))
            .or_else(|| routes.waypoints.get(name).map(|w| (w.x_mm, w.y_mm)))
    };
    let point = |(x, y): (f64, f64)| json!({"x": x / 1000.0, "y": y / 1000.0, "z": 0.01});
    let points: Vec<Value> = routes
        .legs
        .iter()
        // Validation refused a leg naming nothing; were one here, it is left out, not guessed.
        .filter_map(|[a, b]| Some([point(node(a)?), point(node(b)?)]))
        .flatten()
        .collect();
    if points.is_empty() {
        return Vec::new();
    }
    // Type 2: LINE_LIST, each pair of points one segment.
    vec![
        json!({"type": 2, "pose": origin, "thickness": 0.02, "scale_invariant": false,
        "points": points, "color": {"r": 0.3, "g": 0.7, "b": 0.3, "a": 0.9}, "colors": [],
        "indices": []}),
    ]
}

/// The odometry channels' least interval (50 Hz: every sample at the paper's 20 Hz).
const DISPLAY_INTERVAL: std::time::Duration = std::time::Duration::from_millis(20);

fn log(events: &EventSender, level: Level, name: &'static str, message: String) {
    let at = events.since_epoch(tokio::time::Instant::now());
    events.send_at(Topic::Log, at, &Log::new(at, level, name, message));
}

/// Forwards the robot's channels to the recorder until they close.
pub fn spawn_sources(robot: &Robot, sim: Option<SimHandle>, events: EventSender) -> JoinHandle<()> {
    let mut estimate = robot.odometer.subscribe();
    let mut safety = robot.watchdog.subscribe();
    let mut mode = robot.authority.subscribe();
    let mut control = robot.authority.mode();
    let mut missions = robot.missions.subscribe();
    let mut motion = robot.motion.subscribe_events();
    let mut fixes = robot.relocaliser.subscribe();
    let mut ranges = robot.relocaliser.subscribe_ranges();
    let (bumpers_now, mut bumpers) = robot.watchdog.subscribe_bumpers();
    tokio::spawn(async move {
        events.send(Topic::Bumpers, &BumperMessage::from(bumpers_now));
        // The display channels (and the exact estimate, which replay integrates across) at most
        // every DISPLAY_INTERVAL of the loop's clock: at 1 kHz every sample's pose would be most
        // of the recording. The estimate is not even looked at in between: woken by each of a
        // thousand samples a second, this task cost more than the whole writer. A fix's estimate
        // is recorded when the fix is announced (the relocaliser announces it once the odometer
        // has published it), or else lands in the next estimate recorded (replay finds where it
        // was applied).
        let gate = tokio::time::sleep(std::time::Duration::ZERO);
        tokio::pin!(gate);
        let mut gate_open = true;
        let mut last_recorded = None;
        let mut record_estimate = |e: bedside_runtime::actors::odometer::PoseEstimate| {
            if last_recorded == Some(e) {
                return;
            }
            last_recorded = Some(e);
            let at = events.since_epoch(tokio::time::Instant::now());
            events.send_at(
                Topic::Estimate,
                at,
                &PoseEstimate {
                    sample_seq: e.sample_seq,
                    x_mm: e.pose.x_mm,
                    y_mm: e.pose.y_mm,
                    heading_rad: e.pose.heading_rad,
                    distance_since_fix_mm: e.distance_since_fix_mm,
                },
            );
            let (pose, transform) = pose_messages(at, &e.pose);
            events.send_at(Topic::Pose, at, &pose);
            events.send_at(Topic::Transform, at, &transform);
            if let Some(sim) = &sim {
                let (truth, _) = pose_messages(at, &sim.true_pose());
                events.send_at(Topic::TruePose, at, &truth);
            }
        };
        // The states as they are at the start, then every change.
        estimate.mark_changed();
        mode.mark_changed();
        let mut first_mode = true;
        safety.mark_changed();
        loop {
            tokio::select! {
                biased;
                // The bumpers before the safety state: a press is recorded before its fault.
                change = bumpers.recv() => match change {
                    Ok(change) => {
                        let at = events.since_epoch(change.at);
                        events.send_at(Topic::Bumpers, at, &BumperMessage::from(change.state));
                    }
                    Err(RecvError::Lagged(n)) => lagged(&events, n, "bumper change(s)"),
                    Err(RecvError::Closed) => break,
                },
                changed = safety.changed() => {
                    if changed.is_err() { break; }
                    let state = safety.borrow_and_update().clone();
                    let (message, level, value) = match &state {
                        Safety::Clear => ("safety clear (reset)".to_string(), Level::Info,
                            json!({"state": "clear", "fault": null, "detail": null})),
                        Safety::Faulted { fault, .. } => (format!("fault: {fault}"), Level::Error,
                            json!({"state": "faulted", "fault": fault.to_string(), "detail": fault})),
                    };
                    events.send(Topic::Safety, &value);
                    log(&events, level, "watchdog", message);
                }
                () = &mut gate, if !gate_open => gate_open = true,
                changed = estimate.changed(), if gate_open => {
                    if changed.is_err() { break; }
                    gate_open = false;
                    gate.as_mut().reset(tokio::time::Instant::now() + DISPLAY_INTERVAL);
                    record_estimate(*estimate.borrow_and_update());
                }
                changed = mode.changed() => {
                    if changed.is_err() { break; }
                    let now = mode.borrow_and_update().control.clone();
                    // The mode channel holds who drives; the rest of the authority's view
                    // changes with every epoch and is in the log.
                    if now == control && !first_mode {
                        continue;
                    }
                    first_mode = false;
                    control = now.clone();
                    let value = serde_json::to_value(&now).unwrap_or(Value::Null);
                    events.send(Topic::Mode, &value);
                    log(&events, Level::Info, "modes", format!("mode: {value}"));
                }
                event = missions.recv() => match event {
                    Ok(event) => forward(&events, Topic::Missions, "missions", &event, mission_level(&event)),
                    Err(RecvError::Lagged(n)) => log(&events, Level::Warning, "recorder", format!("{n} mission event(s) missed")),
                    Err(RecvError::Closed) => break,
                },
                event = motion.recv() => match event {
                    Ok(event) => forward(&events, Topic::Motion, "motion", &event, Level::Info),
                    Err(RecvError::Lagged(n)) => log(&events, Level::Warning, "recorder", format!("{n} motion event(s) missed")),
                    Err(RecvError::Closed) => break,
                },
                // The readings and a fix's inputs before the fix they give.
                event = ranges.recv() => match event {
                    Ok(RangeEvent::Reading { reading, at }) => {
                        let at = events.since_epoch(at);
                        events.send_at(Topic::Ranges, at, &RangeMessage { timestamp: at.into(), reading });
                    }
                    Ok(RangeEvent::Inputs(attempt)) => events.send(Topic::FixInputs, &attempt),
                    Err(RecvError::Lagged(n)) => lagged(&events, n, "range event(s)"),
                    Err(RecvError::Closed) => break,
                },
                event = fixes.recv() => match event {
                    Ok(event) => {
                        forward(&events, Topic::Fix, "relocaliser", &event, Level::Info);
                        if matches!(event, FixEvent::Succeeded(_)) {
                            record_estimate(*estimate.borrow());
                        }
                    }
                    Err(RecvError::Lagged(n)) => log(&events, Level::Warning, "recorder", format!("{n} fix event(s) missed")),
                    Err(RecvError::Closed) => break,
                },
            }
        }
    })
}

/// A tapped frame as `/can` records it.
fn can_message(at: std::time::Duration, tapped: &TappedFrame) -> CanMessage {
    let frame = &tapped.frame;
    CanMessage {
        timestamp: at.into(),
        direction: match tapped.direction {
            Direction::Sent => "sent",
            Direction::Received => "received",
        }
        .to_string(),
        id: frame.id,
        extended: frame.extended,
        remote: frame.remote,
        dlc: frame.len.min(8),
        data: if frame.remote {
            Vec::new()
        } else {
            frame.payload().to_vec()
        },
    }
}

/// `n` messages a source's channel lost before the forwarding took them: counted with the
/// events dropped, and said in the log.
fn lagged(events: &EventSender, n: u64, what: &str) {
    events.count_dropped(n);
    log(
        events,
        Level::Warning,
        "recorder",
        format!("{n} {what} missed"),
    );
}

fn mission_level(event: &MissionEvent) -> Level {
    let text = serde_json::to_value(event).unwrap_or(Value::Null);
    match text.get("type").and_then(Value::as_str) {
        Some("failed") | Some("interrupted") | Some("held") => Level::Warning,
        _ => Level::Info,
    }
}

/// An event on its own channel (its JSON, and a one-line text) and as a log line.
fn forward(
    events: &EventSender,
    topic: Topic,
    name: &'static str,
    event: &impl serde::Serialize,
    level: Level,
) {
    let value = serde_json::to_value(event).unwrap_or(Value::Null);
    let text = value.to_string();
    events.send(topic, &json!({"text": text, "event": value}));
    log(events, level, name, format!("{name}: {text}"));
}

/// The pure core's parameters as the robot derives them from `config`: the segment controller's
/// and odometry's geometry (what replay feeds the recorded counts through).
pub fn core_parameters(
    config: &BedsideSettings,
) -> (
    bedside_runtime::controller::ControllerConfig,
    bedside_runtime::Geometry,
) {
    let tolerance = config.navigation.tolerance(&config.platform);
    let params = config.controller.params(
        &config.platform,
        tolerance.position_mm,
        config.sampler.period(),
    );
    (params, config.platform.geometry())
}
