//! The backend: two ODrive axes as bedside's wheel counters and wheel motors.
//!
//! [`open`] brings both axes up (clear errors, velocity control, closed loop, and waits for the
//! heartbeats to confirm it), then a bus task owns the axes: it reads every frame, keeps each
//! axis' [`NodeMonitor`], sends each axis its setpoint at least every `keepalive_ms` (so the
//! drives' own watchdog can be enabled), and on any fault — a lost heartbeat, overdue encoder
//! estimates (a silent drive), an axis error, an axis leaving closed-loop control, a fatal CAN
//! error frame, a socket error — sends `Estop` and a zero setpoint to both axes at once and
//! latches the fault. The devices then answer every call with that fault as a typed
//! [`HalError`], which the sampler and motion actors hand to the watchdog, which latches it and
//! fails the mission with the decoded reason: the fault's text is the CAN cause, naming every
//! axis it concerns.
//!
//! A silent drive is caught at the counter read, not only at the bus task's next check: a read
//! that finds an axis' estimates overdue answers with the silence fault and has the bus task
//! trip at once. Its deadline lies one counter read before the samples would go stale (see
//! [`crate::OdriveSettings::silence_limits`]), so the watchdog's stale-samples fault can never
//! be the first, causeless, word on it.
//!
//! When both devices are gone the bus task sends a zero setpoint and `Set_Axis_State(IDLE)` to
//! both axes — after a fault too — and ends; [`OdriveDevices::bus`] lets the caller wait for that
//! before the process exits. A start-up that fails sends the same to both axes before it returns
//! its error: one axis may already be in closed-loop control while the other never answered.
//!
//! Every stop sends its frames first and logs after: a log line is a synchronous write (to a
//! console or a pipe that can be slow or full), and in one guest run it held the `Estop` back
//! 165 ms after the cause was known. A send that fails during a stop is reported once the rest
//! of the stop's frames are out.

use crate::candump::CanLog;
use crate::link::{Incoming, Link, Transport};
use crate::node::{Axis, Heard, NodeMonitor, SilenceLimits, silence};
use crate::protocol::{
    AxisState, CONTROL_MODE_VELOCITY, DecodeError, INPUT_MODE_PASSTHROUGH, Message, cmd, encode,
};
use crate::settings::{EstimateSource, OdriveSettings};
use crate::tap::{Direction, FrameTap};
use crate::units::WheelScale;
use bedside_runtime::hal::{
    CounterReading, DeviceRole, DriveCommand, ErrorKind, HalError, HalFuture, HalResult,
    WheelCounters, WheelMotors,
};
use bedside_runtime::settings::PlatformSettings;
use bedside_runtime::wheels::{Wheel, WheelPair};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::task::JoinHandle;
use tokio::time::Instant;

/// The backend's name in errors and config.
pub const BACKEND: &str = "odrive-can";

/// How long the bus task stops reading after a socket read error, so a broken socket cannot
/// spin it.
const READ_RETRY: Duration = Duration::from_millis(100);

/// What leaves an axis idle rather than holding a setpoint: the bus task's last words, and a
/// failed start-up's.
const LEAVE_IDLE: [Message; 2] = [
    Message::SetInputVel {
        vel_turns_s: 0.0,
        torque_ff: 0.0,
    },
    Message::SetAxisState(AxisState::IDLE),
];

/// A latched fault: what the devices answer with from then on.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Latched {
    kind: ErrorKind,
    message: String,
}

impl Latched {
    fn hal(&self, role: DeviceRole) -> HalError {
        HalError::new(role, BACKEND, self.kind, self.message.clone())
    }
}

/// What the bus task publishes: the latest estimate of each axis, when each was last heard
/// from, and the fault if one latched.
#[derive(Debug, Clone)]
struct Status {
    estimates: WheelPair<Option<crate::node::Estimate>>,
    heard: WheelPair<Heard>,
    /// When the bus task last ran its own silence check: a read trusts what it sees of the
    /// axes only while the bus task is running on time (see [`OdriveCounters::reading`]).
    checked_at: Instant,
    fault: Option<Latched>,
}

enum Request {
    Command {
        command: WheelPair<DriveCommand>,
        reply: oneshot::Sender<Result<(), Latched>>,
    },
    Stop {
        reply: oneshot::Sender<Result<(), Latched>>,
    },
    /// Ask both axes for their encoder estimates (RTR).
    Poll,
    /// A device found a fault (a counter read found an axis silent): stop both axes now.
    Trip(Latched),
}

/// Why the backend did not start.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    #[error(
        "cannot open CAN interface `{iface}`: {source} (is it up? `ip link set {iface} up type can bitrate 500000`, or for a virtual bus `ip link add dev {iface} type vcan`)"
    )]
    Socket {
        iface: String,
        source: std::io::Error,
    },
    #[error("start-up on `{iface}`: cannot send to {axis}: {source}")]
    Send {
        iface: String,
        axis: Axis,
        source: std::io::Error,
    },
    #[error("{axis} did not reach closed-loop control within {waited_ms} ms: {last}")]
    NotReady {
        axis: Axis,
        waited_ms: u64,
        last: String,
    },
    #[error("start-up on `{iface}`: {reason}")]
    Bus { iface: String, reason: String },
}

/// The two devices the backend serves, and the bus task that owns the axes.
pub struct OdriveDevices {
    pub counters: OdriveCounters,
    pub motors: OdriveMotors,
    /// Ends once both devices are dropped, after it has set both axes idle: awaited before the
    /// process exits, so that those last frames go out.
    pub bus: JoinHandle<()>,
    /// Every frame the bus task sends and receives, for whoever subscribes (the recorder).
    pub frames: FrameTap,
}

/// Opens `settings.interface`, brings both axes into closed-loop velocity control and starts the
/// bus task. Fails, naming the axis, if one does not confirm closed-loop control in time.
/// `estimates_due` is how long cyclic estimates may be overdue before an axis is declared
/// silent ([`OdriveSettings::silence_limits`]).
pub async fn open(
    settings: &OdriveSettings,
    platform: &PlatformSettings,
    estimates_due: Duration,
    log: Option<Arc<CanLog>>,
) -> Result<OdriveDevices, OpenError> {
    let iface = settings.interface.clone();
    let link = Link::open(&iface, log).map_err(|source| OpenError::Socket {
        iface: iface.clone(),
        source,
    })?;
    open_on(link, settings, platform, estimates_due).await
}

/// [`open`] on any [`Transport`] (an in-process bus in the tests).
pub async fn open_on<T: Transport>(
    link: T,
    settings: &OdriveSettings,
    platform: &PlatformSettings,
    estimates_due: Duration,
) -> Result<OdriveDevices, OpenError> {
    let iface = link.iface().to_string();
    let now = Instant::now();
    let ids = settings.node_ids();
    let mut nodes = WheelPair::new(Wheel::Left, Wheel::Right).map(|wheel| {
        NodeMonitor::new(
            Axis {
                node: *ids.get(wheel),
                wheel,
            },
            now,
        )
    });
    if let Err(failure) = start_up(&link, settings, &mut nodes).await {
        leave_idle_after_failed_start(&link, &nodes).await;
        return Err(failure);
    }
    let origin_of = |n: &NodeMonitor| n.estimate().map_or(0.0, |e| f64::from(e.pos_turns));
    let origin = WheelPair::new(origin_of(&nodes.left), origin_of(&nodes.right));
    let scale = settings.scale(platform);
    let now = Instant::now();
    for node in [&mut nodes.left, &mut nodes.right] {
        node.rearm(now);
    }
    let limits = settings.silence_limits(estimates_due);
    let (status_tx, status_rx) = watch::channel(Status {
        estimates: WheelPair::new(nodes.left.estimate(), nodes.right.estimate()),
        heard: WheelPair::new(nodes.left.heard(), nodes.right.heard()),
        checked_at: now,
        fault: None,
    });
    let (request_tx, request_rx) = mpsc::channel(8);
    let frames = FrameTap::default();
    let bus = Bus {
        link: Arc::new(link),
        nodes,
        scale,
        setpoint: WheelPair::splat(0.0),
        last_sent: WheelPair::splat(now),
        keepalive: settings.keepalive(),
        limits,
        status: status_tx,
        fault: None,
        tap: frames.clone(),
    };
    let bus = tokio::spawn(bus.run(request_rx));
    tracing::info!(%iface, "ODrive axes in closed-loop velocity control");
    Ok(OdriveDevices {
        counters: OdriveCounters {
            requests: request_tx.clone(),
            status: status_rx,
            scale,
            origin,
            source: settings.encoder_estimates,
            request_timeout: Duration::from_millis(settings.request_timeout_ms),
            limits,
            keepalive: settings.keepalive(),
        },
        motors: OdriveMotors {
            requests: request_tx,
        },
        bus,
        frames,
    })
}

/// Clear errors, velocity control with passthrough input, zero setpoint, closed loop; then wait
/// until both heartbeats report closed-loop control without an error and both axes have sent an
/// encoder estimate.
async fn start_up<T: Transport>(
    link: &T,
    settings: &OdriveSettings,
    nodes: &mut WheelPair<NodeMonitor>,
) -> Result<(), OpenError> {
    let setup = [
        Message::ClearErrors,
        Message::SetControllerModes {
            control_mode: CONTROL_MODE_VELOCITY,
            input_mode: INPUT_MODE_PASSTHROUGH,
        },
        Message::SetInputVel {
            vel_turns_s: 0.0,
            torque_ff: 0.0,
        },
        Message::SetAxisState(AxisState::CLOSED_LOOP_CONTROL),
    ];
    for node in [&nodes.left, &nodes.right] {
        for message in &setup {
            link.send(&encode(node.axis.node, message))
                .await
                .map_err(|source| OpenError::Send {
                    iface: link.iface().to_string(),
                    axis: node.axis,
                    source,
                })?;
        }
    }
    let timeout = Duration::from_millis(settings.startup_timeout_ms);
    let deadline = Instant::now() + timeout;
    let ready = |n: &NodeMonitor| n.is_closed_loop() && n.estimate().is_some();
    let mut poll = tokio::time::interval(settings.keepalive() / 2);
    while !(ready(&nodes.left) && ready(&nodes.right)) {
        tokio::select! {
            () = tokio::time::sleep_until(deadline) => {
                let waiting = if ready(&nodes.left) { &nodes.right } else { &nodes.left };
                let last = match (waiting.heartbeat(), waiting.estimate()) {
                    (None, _) => "no heartbeat received".to_string(),
                    (Some(h), _) if !waiting.is_closed_loop() => {
                        format!("last heartbeat: state {}, axis error {}", h.state, h.axis_error)
                    }
                    (Some(_), _) => "no encoder estimate received".to_string(),
                };
                return Err(OpenError::NotReady {
                    axis: waiting.axis,
                    waited_ms: timeout.as_millis() as u64,
                    last,
                });
            }
            _ = poll.tick() => {
                // A zero setpoint keeps a ready axis' watchdog fed while the other comes up.
                let mut messages = vec![Message::SetInputVel { vel_turns_s: 0.0, torque_ff: 0.0 }];
                if settings.encoder_estimates == EstimateSource::Request {
                    messages.push(Message::Request(cmd::GET_ENCODER_ESTIMATES));
                }
                for node in [&nodes.left, &nodes.right] {
                    for message in &messages {
                        if let Err(e) = link.send(&encode(node.axis.node, message)).await {
                            tracing::warn!(axis = %node.axis, error = %e, "cannot send during start-up");
                        }
                    }
                }
            }
            incoming = link.recv() => match incoming {
                Ok(Incoming::Frame(frame)) => {
                    let Ok((id, message)) = frame.decode() else { continue };
                    for node in [&mut nodes.left, &mut nodes.right] {
                        if node.axis.node == id {
                            node.on_message(&message, Instant::now(), false).map_err(|f| {
                                OpenError::Bus { iface: link.iface().to_string(), reason: f.to_string() }
                            })?;
                        }
                    }
                }
                Ok(Incoming::BusError(e)) => {
                    if let Some(reason) = e.fatal {
                        return Err(OpenError::Bus { iface: link.iface().to_string(), reason });
                    }
                    tracing::warn!(error = %e.description, "CAN error frame during start-up");
                }
                Err(e) => {
                    return Err(OpenError::Bus {
                        iface: link.iface().to_string(),
                        reason: format!("read failed: {e}"),
                    });
                }
            },
        }
    }
    Ok(())
}

/// Sends [`LEAVE_IDLE`] to both axes after a start-up that failed (both were asked into closed
/// loop, and one may be there), then logs: the frames first, best effort — the start-up's own
/// error is what the caller reports.
async fn leave_idle_after_failed_start<T: Transport>(link: &T, nodes: &WheelPair<NodeMonitor>) {
    let mut failures = Vec::new();
    for message in &LEAVE_IDLE {
        for node in [&nodes.left, &nodes.right] {
            if let Err(e) = link.send(&encode(node.axis.node, message)).await {
                failures.push(format!("cannot send to {}: {e}", node.axis));
            }
        }
    }
    for failure in &failures {
        tracing::warn!(iface = link.iface(), "{failure}");
    }
    if failures.is_empty() {
        tracing::info!(
            iface = link.iface(),
            "ODrive start-up failed: both axes set idle"
        );
    }
}

/// The task that owns both axes after start-up.
struct Bus<T> {
    link: Arc<T>,
    nodes: WheelPair<NodeMonitor>,
    scale: WheelScale,
    /// The velocity setpoint of each axis (motor turns/s), re-sent as the keepalive.
    setpoint: WheelPair<f32>,
    last_sent: WheelPair<Instant>,
    keepalive: Duration,
    limits: SilenceLimits,
    status: watch::Sender<Status>,
    fault: Option<Latched>,
    /// A copy of every frame sent and received, for the flight recorder; never waits.
    tap: FrameTap,
}

impl<T: Transport> Bus<T> {
    async fn run(mut self, mut requests: mpsc::Receiver<Request>) {
        // Checked twice per keepalive period: no axis goes longer than `keepalive` unaddressed,
        // and a lost heartbeat is seen within half a keepalive period of its deadline.
        let mut tick = tokio::time::interval(self.keepalive / 2);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut read_paused_until: Option<Instant> = None;
        loop {
            let reading = read_paused_until.is_none_or(|t| Instant::now() >= t);
            tokio::select! {
                biased;
                request = requests.recv() => match request {
                    Some(request) => self.on_request(request).await,
                    None => break,
                },
                incoming = self.link.recv(), if reading => match incoming {
                    Ok(incoming) => {
                        read_paused_until = None;
                        self.on_incoming(incoming).await;
                    }
                    Err(e) => {
                        read_paused_until = Some(Instant::now() + READ_RETRY);
                        let message = format!("CAN socket {}: read failed: {e}", self.link.iface());
                        self.trip(ErrorKind::Io, message).await;
                    }
                },
                _ = tick.tick() => self.on_tick().await,
            }
        }
        // Every device is gone (the robot shut down): leave the axes idle, not holding a setpoint.
        self.setpoint = WheelPair::splat(0.0);
        let failures = self.send_all(&LEAVE_IDLE).await;
        self.report(failures);
        tracing::info!("ODrive axes set idle");
    }

    async fn on_request(&mut self, request: Request) {
        match request {
            Request::Command { command, reply } => {
                let result = match &self.fault {
                    Some(fault) => Err(fault.clone()),
                    None => {
                        self.setpoint = WheelPair::new(
                            self.scale.velocity_turns_s(Wheel::Left, command.left),
                            self.scale.velocity_turns_s(Wheel::Right, command.right),
                        );
                        let failures = self.send_setpoints().await;
                        self.trip_on(failures).await;
                        self.fault.clone().map_or(Ok(()), Err)
                    }
                };
                let _ = reply.send(result);
            }
            Request::Stop { reply } => {
                self.setpoint = WheelPair::splat(0.0);
                let mut failures = self.send_setpoints().await;
                if self.fault.is_some() {
                    failures.extend(self.send_all(&[Message::Estop]).await);
                }
                let _ = reply.send(Ok(()));
                self.trip_on(failures).await;
            }
            Request::Poll => {
                let failures = self
                    .send_all(&[Message::Request(cmd::GET_ENCODER_ESTIMATES)])
                    .await;
                self.trip_on(failures).await;
            }
            Request::Trip(fault) => self.trip(fault.kind, fault.message).await,
        }
    }

    async fn on_incoming(&mut self, incoming: Incoming) {
        match incoming {
            Incoming::Frame(frame) => {
                self.tap.tell(Direction::Received, &frame);
                let (id, message) = match frame.decode() {
                    Ok(decoded) => decoded,
                    Err(e @ DecodeError::TooShort { node, .. }) => {
                        if let Some(axis) = self.axis(node) {
                            let message = format!("{axis}: malformed frame: {e}");
                            self.trip(ErrorKind::InvalidData, message).await;
                        }
                        return;
                    }
                    // Another device's traffic, or a message bedside does not use.
                    Err(_) => return,
                };
                let now = Instant::now();
                let mut fault = None;
                for wheel in Wheel::BOTH {
                    let node = self.nodes.get_mut(wheel);
                    if node.axis.node == id
                        && let Err(f) = node.on_message(&message, now, true)
                    {
                        fault = Some(f);
                    }
                }
                if matches!(
                    message,
                    Message::EncoderEstimates { .. } | Message::Heartbeat(_)
                ) {
                    let estimates =
                        WheelPair::new(self.nodes.left.estimate(), self.nodes.right.estimate());
                    let heard = WheelPair::new(self.nodes.left.heard(), self.nodes.right.heard());
                    self.status.send_modify(|s| {
                        s.estimates = estimates;
                        s.heard = heard;
                    });
                }
                if let Some(f) = fault {
                    self.trip(f.kind(), f.to_string()).await;
                }
            }
            Incoming::BusError(e) => match e.fatal {
                Some(reason) => {
                    let message = format!(
                        "CAN bus {}: {reason} ({})",
                        self.link.iface(),
                        e.description
                    );
                    self.trip(ErrorKind::NotConnected, message).await;
                }
                None => tracing::warn!(error = %e.description, "CAN error frame"),
            },
        }
    }

    fn axis(&self, node: u8) -> Option<Axis> {
        [self.nodes.left.axis, self.nodes.right.axis]
            .into_iter()
            .find(|a| a.node == node)
    }

    async fn on_tick(&mut self) {
        let now = Instant::now();
        let heard = [self.nodes.left.heard(), self.nodes.right.heard()];
        if self.fault.is_none()
            && let Some(f) = silence(&heard, self.limits, now)
        {
            self.trip(f.kind(), f.to_string()).await;
        }
        self.status.send_modify(|s| s.checked_at = now);
        // Keepalive: an axis not addressed for half a period gets its setpoint again.
        let due = Wheel::BOTH
            .iter()
            .any(|&w| now.saturating_duration_since(*self.last_sent.get(w)) >= self.keepalive / 2);
        if due {
            let failures = self.send_setpoints().await;
            self.trip_on(failures).await;
        }
    }

    /// Sends each axis its setpoint; the failures' texts.
    async fn send_setpoints(&mut self) -> Vec<String> {
        let mut failures = Vec::new();
        for wheel in Wheel::BOTH {
            let message = Message::SetInputVel {
                vel_turns_s: *self.setpoint.get(wheel),
                torque_ff: 0.0,
            };
            failures.extend(self.send_to(wheel, &message).await.err());
        }
        failures
    }

    /// Sends each of `messages` to both axes, one message to both before the next; the failures'
    /// texts.
    async fn send_all(&mut self, messages: &[Message]) -> Vec<String> {
        let mut failures = Vec::new();
        for message in messages {
            for wheel in Wheel::BOTH {
                failures.extend(self.send_to(wheel, message).await.err());
            }
        }
        failures
    }

    /// Sends one message. A failure comes back as its text rather than being logged or tripped
    /// on here, so that a stop sends all its frames before anything else happens.
    async fn send_to(&mut self, wheel: Wheel, message: &Message) -> Result<(), String> {
        let axis = self.nodes.get(wheel).axis;
        let frame = encode(axis.node, message);
        match self.link.send(&frame).await {
            Ok(()) => {
                self.tap.tell(Direction::Sent, &frame);
                *self.last_sent.get_mut(wheel) = Instant::now();
                Ok(())
            }
            Err(e) => Err(format!(
                "CAN socket {}: cannot send to {axis}: {e}",
                self.link.iface()
            )),
        }
    }

    /// After sends that were not a stop: the first failure latches an I/O fault (and stops both
    /// axes); once stopped, failures are only reported.
    async fn trip_on(&mut self, failures: Vec<String>) {
        let mut failures = failures.into_iter();
        if self.fault.is_none()
            && let Some(first) = failures.next()
        {
            self.trip(ErrorKind::Io, first).await;
        }
        self.report(failures.collect());
    }

    /// Logs the sends that failed during a stop, after it.
    fn report(&self, failures: Vec<String>) {
        for failure in failures {
            tracing::warn!("{failure}");
        }
    }

    /// Latches the first fault: `Estop` and a zero setpoint to both axes — the frames first, the
    /// log after — then every device call answers with it.
    async fn trip(&mut self, kind: ErrorKind, message: String) {
        if self.fault.is_some() {
            tracing::debug!(%message, "further CAN fault while stopped");
            return;
        }
        let latched = Latched { kind, message };
        self.fault = Some(latched.clone());
        // Published at once (a watch, no wait): the counters answer with the fault from now on.
        self.status.send_modify(|s| s.fault = Some(latched.clone()));
        self.setpoint = WheelPair::splat(0.0);
        let mut failures = self.send_all(&[Message::Estop]).await;
        failures.extend(self.send_setpoints().await);
        tracing::error!(message = %latched.message, "CAN fault: both axes stopped");
        self.report(failures);
    }
}

/// Both axes' encoders as bedside's wheel counters, in pulses of `platform.mm_per_pulse` since
/// start-up, forward positive.
pub struct OdriveCounters {
    requests: mpsc::Sender<Request>,
    status: watch::Receiver<Status>,
    scale: WheelScale,
    /// Each axis' position at start-up (motor turns): counts are relative to it.
    origin: WheelPair<f64>,
    source: EstimateSource,
    request_timeout: Duration,
    limits: SilenceLimits,
    /// The bus task checks twice per keepalive period.
    keepalive: Duration,
}

impl OdriveCounters {
    /// The latest pair of estimates as a reading, or why there is none: the latched fault, or
    /// an axis silent past its deadline. Silence is judged here only while the bus task is
    /// running on time (it checked within the last keepalive period): then the frames have
    /// been read as they came, and an old estimate means a silent axis. When the host itself
    /// stalled, every axis looks silent until the bus task has read the frames queued in the
    /// socket; the bus task's own check, which reads them first, decides then.
    fn reading(&self, status: &Status, now: Instant) -> HalResult<CounterReading> {
        if let Some(fault) = &status.fault {
            return Err(fault.hal(DeviceRole::Counters));
        }
        let bus_on_time = now.saturating_duration_since(status.checked_at) <= self.keepalive;
        if let Some(f) = silence(&[status.heard.left, status.heard.right], self.limits, now)
            .filter(|_| bus_on_time)
        {
            // The cause is known now: the bus task stops both axes without waiting for its
            // next check (if its inbox is full it is busy with requests and checks soon).
            let latched = Latched {
                kind: f.kind(),
                message: f.to_string(),
            };
            let _ = self.requests.try_send(Request::Trip(latched.clone()));
            return Err(latched.hal(DeviceRole::Counters));
        }
        let (Some(left), Some(right)) = (status.estimates.left, status.estimates.right) else {
            return Err(HalError::new(
                DeviceRole::Counters,
                BACKEND,
                ErrorKind::Timeout,
                "no encoder estimate from both axes yet",
            ));
        };
        let counts = WheelPair::new(
            self.scale
                .pulses(Wheel::Left, f64::from(left.pos_turns) - self.origin.left),
            self.scale
                .pulses(Wheel::Right, f64::from(right.pos_turns) - self.origin.right),
        );
        // The older of the two receive times: the sample is no fresher than its staler half.
        let taken_at = left.received_at.min(right.received_at);
        Ok(CounterReading { counts, taken_at })
    }
}

impl WheelCounters for OdriveCounters {
    /// Cyclic estimates: the latest pair, no bus traffic. Requested estimates: an RTR to both
    /// axes, then the answers (or a timeout naming the silent side).
    fn read(&mut self) -> HalFuture<'_, CounterReading> {
        HalFuture::from(self.read_estimates())
    }
}

impl OdriveCounters {
    async fn read_estimates(&mut self) -> HalResult<CounterReading> {
        if self.source == EstimateSource::Request {
            let asked = Instant::now();
            if self.requests.send(Request::Poll).await.is_err() {
                return Err(bus_gone(DeviceRole::Counters));
            }
            let answered = |s: &Status| {
                s.fault.is_some()
                    || (s.estimates.left.is_some_and(|e| e.received_at >= asked)
                        && s.estimates.right.is_some_and(|e| e.received_at >= asked))
            };
            let waited = tokio::time::timeout(self.request_timeout, self.status.wait_for(answered))
                .await
                .map(|answer| answer.is_ok());
            match waited {
                Ok(true) => {}
                Ok(false) => return Err(bus_gone(DeviceRole::Counters)),
                Err(_) => {
                    let status = self.status.borrow();
                    let silent: Vec<String> = [status.heard.left, status.heard.right]
                        .iter()
                        .zip([status.estimates.left, status.estimates.right])
                        .filter(|(_, e)| e.is_none_or(|e| e.received_at < asked))
                        .map(|(h, _)| h.axis.to_string())
                        .collect();
                    return Err(HalError::new(
                        DeviceRole::Counters,
                        BACKEND,
                        ErrorKind::Timeout,
                        format!(
                            "encoder estimates not answered by {} within {} ms of the RTR request",
                            silent.join(" and "),
                            self.request_timeout.as_millis()
                        ),
                    ));
                }
            }
        }
        let status = self.status.borrow().clone();
        self.reading(&status, Instant::now())
    }
}

fn bus_gone(role: DeviceRole) -> HalError {
    HalError::new(
        role,
        BACKEND,
        ErrorKind::NotConnected,
        "the CAN bus task has stopped",
    )
}

/// Both axes as bedside's wheel motors. Dropping them zeroes both setpoints.
pub struct OdriveMotors {
    requests: mpsc::Sender<Request>,
}

impl OdriveMotors {
    async fn ask(
        &self,
        make: impl FnOnce(oneshot::Sender<Result<(), Latched>>) -> Request,
    ) -> HalResult<()> {
        let (reply, answer) = oneshot::channel();
        if self.requests.send(make(reply)).await.is_err() {
            return Err(bus_gone(DeviceRole::Motors));
        }
        match answer.await {
            Ok(Ok(())) => Ok(()),
            Ok(Err(fault)) => Err(fault.hal(DeviceRole::Motors)),
            Err(_) => Err(bus_gone(DeviceRole::Motors)),
        }
    }
}

impl WheelMotors for OdriveMotors {
    fn command(&mut self, command: WheelPair<DriveCommand>) -> HalFuture<'_, ()> {
        HalFuture::from(self.ask(move |reply| Request::Command { command, reply }))
    }

    /// Zero setpoints (and, after a fault, `Estop` again); never refused.
    fn stop(&mut self) -> HalFuture<'_, ()> {
        HalFuture::from(self.ask(|reply| Request::Stop { reply }))
    }
}

impl Drop for OdriveMotors {
    fn drop(&mut self) {
        let (reply, _) = oneshot::channel();
        let _ = self.requests.try_send(Request::Stop { reply });
    }
}

/// The bus task against the drive emulator on an in-process bus, on tokio's paused clock: the
/// keepalive period, how soon a silent drive is named and stopped, and the axes left idle.
#[cfg(test)]
mod tests {
    use super::*;
    use crate::emulator::{Emulator, EmulatorConfig, Injection};
    use crate::memory::{MemoryBus, MemoryLink, Sent};
    use crate::protocol::RawFrame;
    use bedside_runtime::pose::Pose;
    use bedside_runtime::settings::RoomSettings;
    use bedside_sim::{SimSettings, SimWorld};

    /// What the bedside crate passes with the ODrive profile's watchdog (3 × 50 ms): one read
    /// before the samples would go stale.
    const ESTIMATES_DUE: Duration = Duration::from_millis(100);
    /// The sampler's period in the ODrive profile.
    const READ_PERIOD: Duration = Duration::from_millis(50);

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    struct Rig {
        bus: MemoryBus,
        host: usize,
        /// The emulated drives' endpoint.
        drives: usize,
        emulator: Emulator,
        devices: OdriveDevices,
    }

    fn platform() -> PlatformSettings {
        PlatformSettings {
            wheel_base_mm: 600.0,
            wheel_diameter_mm: 114.0,
            mm_per_pulse: 2.0,
            full_command_speed_mm_s: 500.0,
            body_radius_mm: 400.0,
            left_wheel_scale: 1.0,
            right_wheel_scale: 1.0,
        }
    }

    /// Emulated drives answering as `nodes` on `bus`; returns their endpoint's id.
    fn drives_on(bus: &MemoryBus, nodes: WheelPair<u8>) -> (Emulator, usize) {
        let settings = OdriveSettings::default();
        let platform = platform();
        let room = RoomSettings {
            width_mm: 6000.0,
            depth_mm: 4000.0,
            obstacles: Vec::new(),
        };
        let world = SimWorld::new(
            &SimSettings::paper(),
            &platform,
            &room,
            Pose::new(1000.0, 2000.0, 0.0),
        );
        let drives_link = bus.endpoint();
        let drives = drives_link.id();
        let emulator = Emulator::start(
            drives_link,
            EmulatorConfig {
                nodes,
                scale: settings.scale(&platform),
                heartbeat_period: ms(settings.heartbeat_period_ms),
                estimate_period: Some(ms(10)),
                watchdog: None,
            },
            world,
        );
        (emulator, drives)
    }

    /// Records, at each log line written from now on (until the guard drops), whether both axes'
    /// `Estop` was already on the bus.
    fn watch_estops(rig: &Rig) -> (EstopsAtEachLine, tracing::subscriber::DefaultGuard) {
        use tracing_subscriber::layer::SubscriberExt;
        let watch = EstopsAtEachLine {
            bus: rig.bus.clone(),
            host: rig.host,
            lines: Arc::default(),
        };
        let guard =
            tracing::subscriber::set_default(tracing_subscriber::registry().with(watch.clone()));
        (watch, guard)
    }

    /// Reads the counters every period until a read fails: the error the injected fault made.
    async fn first_read_error(rig: &mut Rig) -> HalError {
        loop {
            tokio::time::sleep(READ_PERIOD).await;
            if let Err(e) = rig.devices.counters.read().await {
                return e;
            }
        }
    }

    async fn rig() -> Rig {
        rig_through(|link| link).await
    }

    /// [`rig`] with the host's link wrapped by `wrap` (a link that fails on demand).
    async fn rig_through<T: Transport>(wrap: impl FnOnce(MemoryLink) -> T) -> Rig {
        let settings = OdriveSettings::default();
        let platform = platform();
        let bus = MemoryBus::new("mem0");
        let (emulator, drives) = drives_on(&bus, settings.node_ids());
        let link = bus.endpoint();
        let host = link.id();
        let devices = open_on(wrap(link), &settings, &platform, ESTIMATES_DUE)
            .await
            .expect("both axes come up");
        Rig {
            bus,
            host,
            drives,
            emulator,
            devices,
        }
    }

    /// The host's frames to `node`, decoded, with when they were sent.
    fn sent_to(bus: &MemoryBus, host: usize, node: u8) -> Vec<(Instant, Message)> {
        bus.history()
            .iter()
            .filter(|s| s.from == host)
            .filter_map(|s| match s.frame.decode() {
                Ok((n, m)) if n == node => Some((s.at, m)),
                _ => None,
            })
            .collect()
    }

    fn last_from(history: &[Sent], from: usize, node: u8) -> Instant {
        history
            .iter()
            .rev()
            .find(|s| s.from == from && s.frame.decode().is_ok_and(|(n, _)| n == node))
            .map(|s| s.at)
            .expect("frames from the node")
    }

    /// Whether `part` is a run of consecutive frames of `whole`.
    fn is_window(whole: &[RawFrame], part: &[RawFrame]) -> bool {
        part.is_empty() || whole.windows(part.len()).any(|w| w == part)
    }

    /// The recorder's copy: every frame the bus task sent and received, in order, as the bus
    /// carried them.
    #[tokio::test(start_paused = true)]
    async fn the_tap_copies_every_frame_the_bus_task_sends_and_receives_in_order() {
        let rig = rig().await;
        let mut frames = rig.devices.frames.subscribe();
        tokio::time::sleep(ms(200)).await;
        let mut tapped = Vec::new();
        while let Ok(frame) = frames.try_recv() {
            tapped.push(frame);
        }
        let history = rig.bus.history();
        let on_bus = |from: usize| -> Vec<RawFrame> {
            history
                .iter()
                .filter(|s| s.from == from)
                .map(|s| s.frame)
                .collect()
        };
        let copied = |direction: Direction| -> Vec<RawFrame> {
            tapped
                .iter()
                .filter(|f| f.direction == direction)
                .map(|f| f.frame)
                .collect()
        };
        let (sent, received) = (copied(Direction::Sent), copied(Direction::Received));
        // 200 ms: the keepalive to both axes, and both axes' estimates every 10 ms.
        assert!(sent.len() >= 8, "{} frames sent", sent.len());
        assert!(received.len() >= 30, "{} frames received", received.len());
        assert!(is_window(&on_bus(rig.host), &sent), "{sent:?}");
        assert!(is_window(&on_bus(rig.drives), &received), "{received:?}");
        // Stamped on the bus task's clock, in order.
        assert!(tapped.windows(2).all(|w| w[0].at <= w[1].at));
    }

    /// Issue 14 (18): the keepalive guarantee, as the task keeps it on a clock nothing delays:
    /// every axis is addressed at least every `keepalive_ms` (50 ms) with no command from the
    /// robot at all. (A host that stalls the task stretches the gap by the stall: the drive's
    /// own watchdog timeout must leave room for that — `odrive.drive_watchdog_timeout_ms`.)
    #[tokio::test(start_paused = true)]
    async fn every_axis_is_addressed_at_least_every_keepalive_period() {
        let rig = rig().await;
        let from = Instant::now();
        tokio::time::sleep(Duration::from_secs(2)).await;
        let keepalive = OdriveSettings::default().keepalive();
        for node in [0, 1] {
            let times: Vec<Instant> = sent_to(&rig.bus, rig.host, node)
                .into_iter()
                .map(|(at, _)| at)
                .filter(|at| *at >= from)
                .collect();
            assert!(times.len() >= 40, "node {node}: {} frames", times.len());
            let widest = times.windows(2).map(|w| w[1] - w[0]).max().expect("gaps");
            assert!(widest <= keepalive, "node {node}: a gap of {widest:?}");
            eprintln!("node {node}: widest gap between host frames {widest:?}");
        }
    }

    /// Issue 14 (14): a silent drive was reported as "no counter sample for 151 ms" and the
    /// Estop reached the axes 212 ms after its last frame. A counter read — the sampler's, every
    /// 50 ms — names the silent axis once its estimates are `ESTIMATES_DUE` overdue, which is
    /// before the samples could go stale, and both axes get `Estop` at that read.
    #[tokio::test(start_paused = true)]
    async fn a_silent_drive_is_named_and_both_axes_stopped_before_the_samples_go_stale() {
        let mut rig = rig().await;
        tokio::time::sleep(ms(500)).await;
        rig.emulator.inject(Injection::Silence { node: 1 }).await;
        let error = first_read_error(&mut rig).await;
        let failed_at = Instant::now();
        // The bus task takes the trip in its next turn; the paused clock stands still meanwhile.
        for _ in 0..10 {
            tokio::task::yield_now().await;
        }
        assert_eq!(Instant::now(), failed_at);
        let history = rig.bus.history();
        let last_heard = last_from(&history, rig.drives, 1);
        assert_eq!(error.kind, ErrorKind::Timeout);
        assert!(
            error
                .message
                .starts_with("encoder estimates lost on node 1 (right wheel) for "),
            "{error}"
        );
        assert!(!error.message.contains("node 0"), "{error}");
        eprintln!(
            "named and stopped {:?} after the silent drive's last frame",
            failed_at - last_heard
        );
        // One read period after the deadline at the latest: before the watchdog's bound.
        assert!(
            failed_at - last_heard < ESTIMATES_DUE + READ_PERIOD,
            "{:?}",
            failed_at - last_heard
        );
        for node in [0, 1] {
            let estop = sent_to(&rig.bus, rig.host, node)
                .into_iter()
                .find(|(_, m)| *m == Message::Estop)
                .map(|(at, _)| at)
                .unwrap_or_else(|| panic!("no Estop to node {node}"));
            assert!(estop <= failed_at, "node {node}: Estop after the read");
        }
        // The motors answer with the same cause.
        let refused = rig
            .devices
            .motors
            .command(WheelPair::splat(DriveCommand::STOP))
            .await
            .unwrap_err();
        assert_eq!(refused.message, error.message);
    }

    /// Issue 14 (18): the axes are set idle on exit — after an axis error too (only `Estop` had
    /// been seen): once both devices are dropped the bus task sends each axis a zero setpoint
    /// and `Set_Axis_State(IDLE)`, after the `Estop`, and ends.
    #[tokio::test(start_paused = true)]
    async fn the_axes_are_set_idle_on_exit_after_an_axis_error() {
        let mut rig = rig().await;
        rig.emulator
            .inject(Injection::AxisError {
                node: 1,
                error: 0x40,
            })
            .await;
        let error = first_read_error(&mut rig).await;
        assert!(
            error.message.contains("node 1 (right wheel): axis error"),
            "{error}"
        );
        let OdriveDevices {
            counters,
            motors,
            bus,
            ..
        } = rig.devices;
        drop((counters, motors));
        tokio::time::timeout(Duration::from_secs(1), bus)
            .await
            .expect("the bus task ends once its devices are gone")
            .expect("without a panic");
        for node in [0, 1] {
            let frames = sent_to(&rig.bus, rig.host, node);
            let estop = frames
                .iter()
                .position(|(_, m)| *m == Message::Estop)
                .expect("an Estop");
            let after: Vec<&Message> = frames[estop..].iter().map(|(_, m)| m).collect();
            assert_eq!(
                after.last(),
                Some(&&Message::SetAxisState(AxisState::IDLE)),
                "node {node}: {after:?}"
            );
        }
    }

    /// Issue 25, item 13: with node 1 absent, start-up gave up naming node 1 but left node 0,
    /// already in closed-loop control, enabled: no Estop, no IDLE on the bus. Every axis it
    /// enabled gets a zero setpoint and `Set_Axis_State(IDLE)` before the failure is returned,
    /// and the drive that answered really is idle.
    #[tokio::test(start_paused = true)]
    async fn a_failed_start_up_sets_every_axis_it_enabled_idle_before_it_returns() {
        let settings = OdriveSettings::default();
        let bus = MemoryBus::new("mem0");
        // The drives answer as nodes 0 and 9: node 1 is not on the bus.
        let (emulator, _) = drives_on(&bus, WheelPair::new(0, 9));
        let link = bus.endpoint();
        let host = link.id();
        let started = Instant::now();
        let Err(error) = open_on(link, &settings, &platform(), ESTIMATES_DUE).await else {
            panic!("node 1 never answers: the start-up must fail")
        };
        let returned = Instant::now();
        let text = error.to_string();
        assert!(
            text.starts_with("node 1 (right wheel) did not reach closed-loop control"),
            "{text}"
        );
        assert!(text.contains("no heartbeat received"), "{text}");
        assert_eq!(
            returned - started,
            ms(settings.startup_timeout_ms),
            "gave up at its timeout"
        );
        for node in [0, 1] {
            let frames = sent_to(&bus, host, node);
            let enabled = frames
                .iter()
                .position(|(_, m)| *m == Message::SetAxisState(AxisState::CLOSED_LOOP_CONTROL))
                .unwrap_or_else(|| panic!("node {node} was asked into closed loop"));
            let after: Vec<&Message> = frames[enabled..].iter().map(|(_, m)| m).collect();
            let last_two = &after[after.len() - 2..];
            assert_eq!(
                last_two,
                [
                    &Message::SetInputVel {
                        vel_turns_s: 0.0,
                        torque_ff: 0.0
                    },
                    &Message::SetAxisState(AxisState::IDLE)
                ],
                "node {node}: ends with {:?}",
                &after[after.len().saturating_sub(4)..]
            );
            let idled_at = frames.last().map(|(at, _)| *at).unwrap();
            assert!(idled_at <= returned, "node {node}: idle after the return");
        }
        // The emulated drive on node 0 took it: idle, nothing driven.
        tokio::task::yield_now().await;
        let left = emulator.status().axes.left;
        assert_eq!(left.state, AxisState::IDLE, "{left:?}");
        assert_eq!(left.velocity_setpoint(), 0.0);
    }

    /// Every log line the bus task writes, and how many `Estop` frames the host had put on the
    /// bus when it was written.
    #[derive(Clone)]
    struct EstopsAtEachLine {
        bus: MemoryBus,
        host: usize,
        lines: Arc<std::sync::Mutex<Vec<(String, usize)>>>,
    }

    impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for EstopsAtEachLine {
        fn on_event(
            &self,
            event: &tracing::Event<'_>,
            _: tracing_subscriber::layer::Context<'_, S>,
        ) {
            struct Text<'a>(&'a mut String);
            impl tracing::field::Visit for Text<'_> {
                fn record_debug(
                    &mut self,
                    field: &tracing::field::Field,
                    value: &dyn std::fmt::Debug,
                ) {
                    self.0.push_str(&format!("{}={value:?} ", field.name()));
                }
            }
            let mut text = String::new();
            event.record(&mut Text(&mut text));
            let estops = self
                .bus
                .history()
                .iter()
                .filter(|s| s.from == self.host)
                .filter(|s| matches!(s.frame.decode(), Ok((_, Message::Estop))))
                .count();
            self.lines.lock().unwrap().push((text, estops));
        }
    }

    /// Issue 25, item 15: the trip wrote its log line before the `Estop` went out (in a guest run
    /// the cause was known at 101 ms and the Estop left at 266 ms, behind a slow console). When
    /// the trip's line is written, both axes' `Estop` is already on the bus.
    #[tokio::test(start_paused = true)]
    async fn the_estop_is_on_the_bus_before_the_trip_is_logged() {
        let mut rig = rig().await;
        let (watch, _logging) = watch_estops(&rig);
        tokio::time::sleep(ms(500)).await;
        rig.emulator
            .inject(Injection::AxisError {
                node: 1,
                error: 0x40,
            })
            .await;
        let error = first_read_error(&mut rig).await;
        assert!(error.message.contains("axis error"), "{error}");
        let lines = watch.lines.lock().unwrap().clone();
        let (line, estops) = lines
            .iter()
            .find(|(text, _)| text.contains("CAN fault"))
            .unwrap_or_else(|| panic!("no trip logged: {lines:#?}"));
        assert_eq!(*estops, 2, "Estops on the bus when `{line}` was written");
    }

    /// A link whose sends to one node fail once `failing` is set (a frame the socket refuses).
    struct RefusingNode {
        link: MemoryLink,
        node: u8,
        failing: Arc<std::sync::atomic::AtomicBool>,
    }

    impl Transport for RefusingNode {
        fn iface(&self) -> &str {
            self.link.iface()
        }

        async fn send(&self, frame: &RawFrame) -> std::io::Result<()> {
            let to_node = frame.decode().is_ok_and(|(n, _)| n == self.node);
            if to_node && self.failing.load(std::sync::atomic::Ordering::Relaxed) {
                return Err(std::io::ErrorKind::BrokenPipe.into());
            }
            self.link.send(frame).await
        }

        async fn recv(&self) -> std::io::Result<Incoming> {
            self.link.recv().await
        }
    }

    /// A send that fails trips the bus task; the stop's other frames go out before anything is
    /// logged — the trip's line and the failed sends' alike.
    #[tokio::test(start_paused = true)]
    async fn a_send_that_fails_during_a_stop_is_logged_after_the_stop() {
        let failing = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let refusing = failing.clone();
        let rig = rig_through(move |link| RefusingNode {
            link,
            node: 0,
            failing: refusing,
        })
        .await;
        let (watch, _logging) = watch_estops(&rig);
        tokio::time::sleep(ms(200)).await;
        failing.store(true, std::sync::atomic::Ordering::Relaxed);
        // The next keepalive to node 0 fails: an I/O fault.
        tokio::time::sleep(OdriveSettings::default().keepalive()).await;
        let status = rig.devices.counters.status.borrow().clone();
        let fault = status.fault.expect("the failed send latched a fault");
        assert!(fault.message.contains("cannot send to node 0"), "{fault:?}");
        let lines = watch.lines.lock().unwrap().clone();
        assert!(
            lines.iter().any(|(t, _)| t.contains("CAN fault")),
            "{lines:#?}"
        );
        // Node 0 refuses everything; node 1's Estop was out before the first line.
        for (line, estops) in &lines {
            assert_eq!(*estops, 1, "Estops on the bus when `{line}` was written");
        }
    }
}
