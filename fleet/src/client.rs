//! The client's actor: it moves messages between the broker and the pure core. Orders go to
//! the [`OrderBook`], its legs to the mission queue; the queue's events, the safety state and
//! the mode come back as `state` messages. Two tasks: the MQTT event loop (connects, and
//! reconnects with a backoff after a broker restart) and the core loop (everything else), so
//! that a slow broker never holds up what the robot reports or does.

use crate::book::{CurrentOrder, Decision, LegEnd, OrderBook, OrderEnd};
use crate::instant::{self, Instant};
use crate::messages::{
    ActionState, ActionStatus, Connection, ConnectionState, Header, InstantActions, Order,
    PROTOCOL_VERSION,
};
use crate::order::Room;
use crate::settings::{BrokerAddress, LocalMissions, Vda5050Settings};
use crate::state::{
    FactsheetInput, RobotStatus, build_factsheet, build_state, build_visualization,
};
use crate::store::OrderStore;
use crate::timestamp;
use crate::topics::Topics;
use bedside_mission::{
    MissionEvent, MissionHandle, MissionId, Priority, RouteMap, RouteSettings, Submitted,
};
use bedside_runtime::actors::authority::AuthorityHandle;
use bedside_runtime::actors::motion::{MotionHandle, MotionState};
use bedside_runtime::actors::odometer::OdometerHandle;
use bedside_runtime::actors::watchdog::WatchdogHandle;
use bedside_runtime::mode::Mode;
use bedside_runtime::settings::Places;
use rumqttc::{
    AsyncClient, Event, LastWill, MqttOptions, Packet, QoS, TlsConfiguration, Transport,
};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, oneshot};
use tokio::task::JoinHandle;

/// The longest id this client accepts (the factsheet says so).
pub const MAX_ID_CHARS: u32 = 80;
/// Reconnection backoff after a lost connection: doubling from the first to the last.
const BACKOFF_FIRST: Duration = Duration::from_millis(100);
const BACKOFF_MAX: Duration = Duration::from_secs(5);
/// How long a clean stop waits for `OFFLINE` to reach the broker.
const OFFLINE_TIMEOUT: Duration = Duration::from_secs(2);
/// How many instant actions' states the state reports at most.
const MAX_INSTANT_STATES: usize = 16;
/// The largest message read or written (an order of a few hundred nodes).
const MAX_PACKET_BYTES: usize = 1 << 20;

/// What the client needs of the running robot.
pub struct FleetParts {
    pub missions: MissionHandle,
    pub odometer: OdometerHandle,
    pub motion: MotionHandle,
    /// Who may move the robot: `startPause`, `stopPause` and every stop go here.
    pub authority: AuthorityHandle,
    pub watchdog: WatchdogHandle,
    pub places: Places,
    pub routes: RouteSettings,
    pub wheel_base_mm: f64,
    /// Wheel speed at a full command, to turn the last command into a velocity.
    pub full_command_speed_mm_s: f64,
    pub factsheet: FactsheetInput,
    /// The mission database, where the held order is kept too.
    pub database: Option<PathBuf>,
}

/// The running client; [`FleetClient::stop`] says `OFFLINE` and disconnects.
pub struct FleetClient {
    stop: oneshot::Sender<()>,
    task: JoinHandle<()>,
}

impl FleetClient {
    /// Publishes `OFFLINE`, disconnects cleanly (so the broker sends no last will) and ends.
    pub async fn stop(self) {
        let _ = self.stop.send(());
        let _ = self.task.await;
    }
}

/// What the MQTT task tells the core.
enum Inbound {
    Connected,
    Message { topic: String, payload: Vec<u8> },
}

/// Starts the client: opens the order store (restoring what it held), connects in the
/// background and returns at once; the broker may come up later.
pub async fn start_client(
    settings: &Vda5050Settings,
    parts: FleetParts,
) -> Result<FleetClient, String> {
    let address = BrokerAddress::parse(&settings.broker)
        .map_err(|allowed| format!("vda5050.broker `{}`: {allowed}", settings.broker))?;
    let topics = Topics::new(settings);
    let store = OrderStore::open(parts.database.as_deref())?;
    let restored = store.load()?;
    let mut options = MqttOptions::new(
        format!("{}-{}", settings.manufacturer, settings.serial_number),
        address.host.clone(),
        address.port,
    );
    options
        .set_keep_alive(Duration::from_secs(settings.keep_alive_s))
        .set_clean_session(true)
        .set_max_packet_size(MAX_PACKET_BYTES, MAX_PACKET_BYTES);
    if let Some(user) = &settings.username {
        options.set_credentials(user, settings.password.clone().unwrap_or_default());
    }
    if address.tls {
        let path = settings
            .ca_file
            .as_ref()
            .ok_or("vda5050.ca_file is required")?;
        let ca =
            std::fs::read(path).map_err(|e| format!("vda5050.ca_file {}: {e}", path.display()))?;
        options.set_transport(Transport::tls_with_config(TlsConfiguration::Simple {
            ca,
            alpn: None,
            client_auth: None,
        }));
    }
    let identity = Identity {
        manufacturer: settings.manufacturer.clone(),
        serial_number: settings.serial_number.clone(),
    };
    let will = Connection {
        header: identity.header(0),
        connection_state: ConnectionState::Connectionbroken,
    };
    options.set_last_will(LastWill::new(
        topics.topic("connection"),
        serde_json::to_vec(&will).expect("a connection message serialises"),
        QoS::AtLeastOnce,
        true,
    ));
    let (mqtt, eventloop) = AsyncClient::new(options, 64);
    let (inbound_tx, inbound) = mpsc::channel(64);
    let network = tokio::spawn(drive_connection(eventloop, inbound_tx));
    let mut core = Core {
        routes: RouteMap::new(&parts.places, &parts.routes),
        parts,
        settings: settings.clone(),
        topics,
        identity,
        mqtt,
        headers: HashMap::new(),
        book: OrderBook::default(),
        instant: Vec::new(),
        pending_pause: None,
        store: Arc::new(Mutex::new(store)),
        last_driving: false,
    };
    if let Some(order) = restored {
        core.restore(order).await;
    }
    let (stop, stop_rx) = oneshot::channel();
    let task = tokio::spawn(core.run(inbound, stop_rx, network));
    Ok(FleetClient { stop, task })
}

/// The MQTT event loop: polls the connection, hands connects and messages to the core, and
/// after an error waits a doubling backoff before the next poll reconnects.
async fn drive_connection(mut eventloop: rumqttc::EventLoop, inbound: mpsc::Sender<Inbound>) {
    let mut backoff = BACKOFF_FIRST;
    loop {
        match eventloop.poll().await {
            Ok(Event::Incoming(Packet::ConnAck(_))) => {
                backoff = BACKOFF_FIRST;
                tracing::info!("vda5050: connected to the broker");
                if inbound.send(Inbound::Connected).await.is_err() {
                    return;
                }
            }
            Ok(Event::Incoming(Packet::Publish(p))) => {
                let message = Inbound::Message {
                    topic: p.topic.clone(),
                    payload: p.payload.to_vec(),
                };
                if inbound.send(message).await.is_err() {
                    return;
                }
            }
            Ok(Event::Outgoing(rumqttc::Outgoing::Disconnect)) => return,
            Ok(_) => {}
            Err(e) => {
                tracing::warn!(error = %e, retry_ms = backoff.as_millis() as u64, "vda5050: broker connection lost");
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(BACKOFF_MAX);
            }
        }
    }
}

#[derive(Clone)]
struct Identity {
    manufacturer: String,
    serial_number: String,
}

impl Identity {
    fn header(&self, header_id: u32) -> Header {
        Header {
            header_id,
            timestamp: timestamp::now(),
            version: PROTOCOL_VERSION.into(),
            manufacturer: self.manufacturer.clone(),
            serial_number: self.serial_number.clone(),
        }
    }
}

struct Core {
    parts: FleetParts,
    routes: RouteMap,
    settings: Vda5050Settings,
    topics: Topics,
    identity: Identity,
    mqtt: AsyncClient,
    /// The next headerId per topic.
    headers: HashMap<&'static str, u32>,
    book: OrderBook,
    /// The instant actions' states.
    instant: Vec<ActionState>,
    /// A `startPause` that finishes once the robot stands.
    pending_pause: Option<String>,
    store: Arc<Mutex<OrderStore>>,
    last_driving: bool,
}

impl Core {
    async fn run(
        mut self,
        mut inbound: mpsc::Receiver<Inbound>,
        mut stop: oneshot::Receiver<()>,
        network: JoinHandle<()>,
    ) {
        let mut events = self.parts.missions.subscribe();
        let mut safety = self.parts.watchdog.subscribe();
        let mut authority = self.parts.authority.subscribe();
        let mut mode = self.parts.authority.mode();
        let mut state_tick = tokio::time::interval(self.settings.state_interval());
        state_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let vis_period = self.settings.visualization_period();
        let mut vis_tick = tokio::time::interval(vis_period.unwrap_or(Duration::from_secs(3600)));
        vis_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            tokio::select! {
                _ = &mut stop => break,
                message = inbound.recv() => match message {
                    Some(Inbound::Connected) => self.on_connect(),
                    Some(Inbound::Message { topic, payload }) => self.on_message(&topic, &payload).await,
                    None => break,
                },
                event = events.recv() => match event {
                    Ok(event) => self.on_mission_event(event).await,
                    Err(broadcast::error::RecvError::Lagged(_)) => {
                        self.resync().await;
                        self.publish_state();
                    }
                    Err(broadcast::error::RecvError::Closed) => break,
                },
                changed = safety.changed() => {
                    if changed.is_err() { break; }
                    self.publish_state();
                }
                changed = authority.changed() => {
                    if changed.is_err() { break; }
                    let now = authority.borrow_and_update().control.clone();
                    if now != mode {
                        mode = now.clone();
                        self.on_mode(now).await;
                    } else {
                        self.publish_state();
                    }
                }
                _ = state_tick.tick() => self.publish_state(),
                _ = vis_tick.tick(), if vis_period.is_some() => {
                    self.publish_visualization();
                    // A change of `driving` is an event of its own (section 6.10).
                    if self.driving() != self.last_driving {
                        self.publish_state();
                    }
                }
            }
        }
        self.go_offline(network).await;
    }

    /// Publishes `OFFLINE` and disconnects, waiting (bounded) for both to reach the broker.
    async fn go_offline(&mut self, network: JoinHandle<()>) {
        let offline = Connection {
            header: self.next_header("connection"),
            connection_state: ConnectionState::Offline,
        };
        let topic = self.topics.topic("connection");
        let payload = serde_json::to_vec(&offline).expect("serialises");
        let sent = async {
            let _ = self
                .mqtt
                .publish(topic, QoS::AtLeastOnce, true, payload)
                .await;
            let _ = self.mqtt.disconnect().await;
            let _ = network.await;
        };
        if tokio::time::timeout(OFFLINE_TIMEOUT, sent).await.is_err() {
            tracing::warn!("vda5050: OFFLINE not confirmed by the broker in time");
        }
    }

    fn next_header(&mut self, topic: &'static str) -> Header {
        let id = self.headers.entry(topic).or_insert(0);
        let header = self.identity.header(*id);
        *id = id.wrapping_add(1);
        header
    }

    /// Queues a message for the broker without waiting: while the broker is away, the MQTT
    /// client's queue fills and the newest state is dropped (a fresh one follows the
    /// reconnect).
    fn publish(&self, topic: &str, qos: QoS, retain: bool, payload: Vec<u8>) {
        if let Err(e) = self
            .mqtt
            .try_publish(self.topics.topic(topic), qos, retain, payload)
        {
            tracing::debug!(error = %e, topic, "vda5050: message not queued");
        }
    }

    fn on_connect(&mut self) {
        for topic in ["order", "instantActions"] {
            // try_: never wait on the MQTT task from here (it may be waiting to hand us a
            // message).
            if let Err(e) = self
                .mqtt
                .try_subscribe(self.topics.topic(topic), QoS::AtMostOnce)
            {
                tracing::warn!(error = %e, "vda5050: cannot subscribe");
            }
        }
        let online = Connection {
            header: self.next_header("connection"),
            connection_state: ConnectionState::Online,
        };
        self.publish(
            "connection",
            QoS::AtLeastOnce,
            true,
            serde_json::to_vec(&online).expect("serialises"),
        );
        self.publish_factsheet();
        self.publish_state();
    }

    fn status(&self) -> RobotStatus {
        let estimate = self.parts.odometer.estimate();
        let motion = self.parts.motion.status();
        let speed = |c: bedside_runtime::hal::DriveCommand| {
            c.fraction() * self.parts.full_command_speed_mm_s
        };
        let view = self.parts.authority.view();
        let fault = self.parts.watchdog.safety().fault().cloned();
        RobotStatus {
            pose: estimate.pose,
            distance_since_fix_mm: estimate.distance_since_fix_mm,
            pose_trust: view.pose.clone(),
            wheel_speeds_mm_s: (speed(motion.command.left), speed(motion.command.right)),
            wheel_base_mm: self.parts.wheel_base_mm,
            driving: self.driving(),
            // Anything a resume (stopPause, after a reset for an e-stop) lets go of.
            paused: view.estop.is_some()
                || view.protective.is_some()
                || view.pause.is_some()
                || view.waiting.is_some(),
            mode: view.control,
            estop: view.estop.map(|e| e.reason),
            protective: view
                .protective
                .filter(|_| fault.is_none())
                .map(|p| p.latch.reason),
            fault,
        }
    }

    fn driving(&self) -> bool {
        let motion = self.parts.motion.status();
        match motion.state {
            MotionState::Running { .. } => true,
            MotionState::Manual => {
                !motion.command.left.is_stop() || !motion.command.right.is_stop()
            }
            MotionState::Idle => false,
        }
    }

    fn publish_state(&mut self) {
        let status = self.status();
        // A pause is done once the robot stands (it brakes now, not at the next node).
        if let Some(id) = &self.pending_pause
            && !status.driving
        {
            set_status(&mut self.instant, id, ActionStatus::Finished, None);
            self.pending_pause = None;
        }
        self.last_driving = status.driving;
        let header = self.next_header("state");
        let state = build_state(
            header,
            &status,
            &self.book,
            &self.instant,
            &self.settings.map_id,
        );
        self.publish(
            "state",
            QoS::AtMostOnce,
            false,
            serde_json::to_vec(&state).expect("a state serialises"),
        );
    }

    fn publish_visualization(&mut self) {
        let status = self.status();
        let header = self.next_header("visualization");
        let message = build_visualization(header, &status, &self.settings.map_id);
        self.publish(
            "visualization",
            QoS::AtMostOnce,
            false,
            serde_json::to_vec(&message).expect("serialises"),
        );
    }

    fn publish_factsheet(&mut self) {
        let header = self.next_header("factsheet");
        let sheet = build_factsheet(header, &self.parts.factsheet);
        self.publish(
            "factsheet",
            QoS::AtMostOnce,
            true,
            serde_json::to_vec(&sheet).expect("serialises"),
        );
    }

    async fn on_message(&mut self, topic: &str, payload: &[u8]) {
        match self.topics.subtopic(topic) {
            Some("order") => self.on_order(payload).await,
            Some("instantActions") => self.on_instant_actions(payload).await,
            _ => {}
        }
    }

    async fn on_order(&mut self, payload: &[u8]) {
        let order: Order = match serde_json::from_slice(payload) {
            Ok(order) => order,
            Err(e) => {
                // Section 6.6.4.1: a malformed order is a validationError, kept until an
                // order is accepted.
                self.book.refuse(crate::messages::Error::warning(
                    "validationError",
                    format!("the order is not a VDA 5050 order: {e}"),
                    vec![crate::messages::Reference::new("topic", "order")],
                ));
                self.publish_state();
                return;
            }
        };
        let pose = self.parts.odometer.pose();
        let room = Room {
            places: &self.parts.places,
            routes: &self.routes,
            map_id: &self.settings.map_id,
            default_deviation_m: self.settings.default_deviation_m,
        };
        let new_order = self
            .book
            .current
            .as_ref()
            .is_none_or(|c| c.order_id != order.order_id);
        match self.book.receive(&order, &pose, &room) {
            Decision::Submit(legs) => {
                if new_order {
                    self.instant.retain(|a| !a.action_status.is_over());
                }
                tracing::info!(order = %order.order_id, update = order.order_update_id, legs = legs.len(), "vda5050: order accepted");
                self.save().await;
                self.submit(legs).await;
                self.save().await;
            }
            Decision::Duplicate => return,
            Decision::Refused => {
                tracing::warn!(order = %order.order_id, "vda5050: order refused");
            }
        }
        self.publish_state();
    }

    /// Queues the legs' missions in order, each with a key that makes a retry after a crash
    /// find the mission queued before instead of queuing a second.
    async fn submit(&mut self, legs: Vec<usize>) {
        let priority = match self.settings.local_missions {
            LocalMissions::WaitForOrder => Priority::Urgent,
            LocalMissions::InTurn => Priority::Normal,
        };
        for leg in legs {
            let Some(current) = &self.book.current else {
                return;
            };
            if current.end.is_some() {
                return;
            }
            let mission = current.legs[leg].mission.clone();
            let key = format!("vda5050:{}:{leg}", current.order_id);
            match self
                .parts
                .missions
                .submit_idempotent(mission, priority, Some(key))
                .await
            {
                Ok(Submitted::New(record) | Submitted::Replayed(record)) => {
                    if let Some(current) = &mut self.book.current {
                        current.legs[leg].id = Some(record.id);
                        current.observe(record.id, &record.state);
                    }
                }
                Ok(Submitted::KeyReused(record)) => self.book.submit_failed(
                    leg,
                    format!("order id already used for mission {}", record.id),
                ),
                Err(e) => self
                    .book
                    .submit_failed(leg, format!("the queue refused the leg: {e}")),
            }
        }
    }

    async fn save(&self) {
        let Some(order) = self.book.current.clone() else {
            return;
        };
        let store = self.store.clone();
        let written = tokio::task::spawn_blocking(move || {
            store
                .lock()
                .map_err(|_| "poisoned".to_string())?
                .save(&order)
        })
        .await;
        match written {
            Ok(Ok(())) => {}
            Ok(Err(e)) => tracing::error!(error = %e, "vda5050: the held order was not stored"),
            Err(e) => tracing::error!(error = %e, "vda5050: the order store task failed"),
        }
    }

    async fn on_mission_event(&mut self, event: MissionEvent) {
        let Some(current) = &mut self.book.current else {
            if matches!(
                event,
                MissionEvent::Motion { .. }
                    | MissionEvent::Paused { .. }
                    | MissionEvent::Resumed
                    | MissionEvent::Finished(_)
            ) {
                self.publish_state();
            }
            return;
        };
        let changed = match &event {
            MissionEvent::StepStarted {
                id,
                step,
                description,
            } => current.observe(
                *id,
                &bedside_mission::MissionState::Active {
                    step: *step,
                    description: description.clone(),
                },
            ),
            MissionEvent::Waiting { id, what } => current.observe_wait(*id, *what),
            MissionEvent::Finished(record) => current.observe(record.id, &record.state),
            MissionEvent::Motion { .. } | MissionEvent::Paused { .. } | MissionEvent::Resumed => {
                self.publish_state();
                return;
            }
            _ => false,
        };
        if changed {
            self.save().await;
            self.publish_state();
        } else if self.pending_pause.is_some() && matches!(event, MissionEvent::Finished(_)) {
            self.publish_state();
        }
    }

    /// Reads every leg's mission again (after missed events, or at start).
    async fn resync(&mut self) {
        let ids: Vec<MissionId> = self
            .book
            .current
            .iter()
            .flat_map(|c| c.legs.iter().filter_map(|l| l.id))
            .collect();
        for id in ids {
            let record = self.parts.missions.get(id).await;
            if let Some(current) = &mut self.book.current {
                match record {
                    Ok(record) => {
                        current.observe(id, &record.state);
                    }
                    Err(e) => {
                        if let Some(leg) = current.legs.iter_mut().find(|l| l.id == Some(id))
                            && leg.end.is_none()
                        {
                            leg.end = Some(LegEnd::Failed(e.to_string()));
                            current.end.get_or_insert(OrderEnd::Failed {
                                reason: format!("mission {id}: {e}"),
                            });
                        }
                    }
                }
            }
        }
        self.save().await;
    }

    /// The order held before a restart: its legs' missions as the queue restored them (an
    /// active one is interrupted), and a leg not yet submitted then fails the order.
    async fn restore(&mut self, order: CurrentOrder) {
        tracing::info!(order = %order.order_id, "vda5050: restored the held order");
        let unsubmitted: Vec<usize> = order
            .legs
            .iter()
            .enumerate()
            .filter(|(_, l)| l.id.is_none() && l.end.is_none())
            .map(|(i, _)| i)
            .collect();
        self.book.current = Some(order);
        if self.book.current.as_ref().is_some_and(|c| c.end.is_none()) {
            for leg in unsubmitted {
                self.book
                    .submit_failed(leg, "not queued before the runtime stopped".into());
            }
        }
        self.resync().await;
    }

    async fn on_mode(&mut self, mode: Mode) {
        // Section 6.10.6: entering MANUAL clears the orders.
        if matches!(mode, Mode::Manual { .. })
            && let Some(current) = &mut self.book.current
            && current.in_progress()
        {
            let missions = current.unfinished_missions();
            current.end = Some(OrderEnd::Failed {
                reason: "the joystick took control (MANUAL): the order is cleared".into(),
            });
            for id in missions {
                let _ = self.parts.missions.cancel(id).await;
            }
            self.save().await;
        }
        self.publish_state();
    }

    async fn on_instant_actions(&mut self, payload: &[u8]) {
        let message: InstantActions = match serde_json::from_slice(payload) {
            Ok(message) => message,
            Err(e) => {
                self.book.refuse(crate::messages::Error::warning(
                    "validationError",
                    format!("the instantActions message is not VDA 5050: {e}"),
                    vec![crate::messages::Reference::new("topic", "instantActions")],
                ));
                self.publish_state();
                return;
            }
        };
        for action in &message.actions {
            self.instant.retain(|a| a.action_id != action.action_id);
            // The latest instant actions only: a master's stream of stateRequests must not
            // grow the state without bound (the oldest finished ones go first).
            while self.instant.len() >= MAX_INSTANT_STATES {
                let oldest = self
                    .instant
                    .iter()
                    .position(|a| a.action_status.is_over())
                    .unwrap_or(0);
                self.instant.remove(oldest);
            }
            self.instant.push(ActionState {
                action_id: action.action_id.clone(),
                action_type: Some(action.action_type.clone()),
                action_status: ActionStatus::Running,
                result_description: None,
            });
            let outcome = match instant::read(action, &self.settings.map_id) {
                Ok(what) => self.carry_out(&action.action_id, what).await,
                Err(error) => {
                    let description = error.error_description.clone();
                    self.book.refuse(error);
                    Err(description.unwrap_or_default())
                }
            };
            match outcome {
                Ok(Some(status)) => set_status(&mut self.instant, &action.action_id, status, None),
                Ok(None) => {}
                Err(reason) => set_status(
                    &mut self.instant,
                    &action.action_id,
                    ActionStatus::Failed,
                    Some(reason),
                ),
            }
        }
        self.publish_state();
    }

    /// Carries out one instant action: its final status, `None` if it finishes later.
    async fn carry_out(
        &mut self,
        action_id: &str,
        what: Instant,
    ) -> Result<Option<ActionStatus>, String> {
        let missions = self.parts.missions.clone();
        match what {
            Instant::CancelOrder => match self.book.cancel(action_id) {
                Ok(ids) => {
                    for id in ids {
                        // The active one stops the robot before this returns.
                        let _ = missions.cancel(id).await;
                    }
                    self.save().await;
                    Ok(Some(ActionStatus::Finished))
                }
                Err(error) => {
                    let reason = error.error_description.clone().unwrap_or_default();
                    self.book.refuse(error);
                    Err(reason)
                }
            },
            Instant::StartPause => {
                self.parts
                    .authority
                    .pause(
                        "paused by the fleet",
                        format!("VDA 5050 startPause {action_id}"),
                    )
                    .await
                    .map_err(|e| e.to_string())?;
                // Finished once the robot stands (it brakes at once, at its deceleration).
                self.pending_pause = Some(action_id.to_string());
                Ok(None)
            }
            Instant::StopPause => {
                self.parts
                    .authority
                    .resume(format!("VDA 5050 stopPause {action_id}"))
                    .await
                    .map_err(|e| e.to_string())?;
                if let Some(pause) = self.pending_pause.take() {
                    set_status(
                        &mut self.instant,
                        &pause,
                        ActionStatus::Failed,
                        Some("stopped by stopPause".into()),
                    );
                }
                Ok(Some(ActionStatus::Finished))
            }
            Instant::InitPosition { pose, last_node_id } => {
                missions
                    .confirm_pose(Some(pose), format!("VDA 5050 initPosition {action_id}"))
                    .await
                    .map_err(|e| e.to_string())?;
                if let Some(node) = last_node_id {
                    tracing::info!(%node, "vda5050: initPosition names a last node");
                }
                Ok(Some(ActionStatus::Finished))
            }
            Instant::StateRequest => Ok(Some(ActionStatus::Finished)),
            Instant::FactsheetRequest => {
                self.publish_factsheet();
                Ok(Some(ActionStatus::Finished))
            }
        }
    }
}

fn set_status(states: &mut [ActionState], id: &str, status: ActionStatus, reason: Option<String>) {
    if let Some(state) = states.iter_mut().find(|a| a.action_id == id) {
        state.action_status = status;
        state.result_description = reason;
    }
}
