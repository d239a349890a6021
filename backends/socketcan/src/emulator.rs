//! A drive emulator: two ODrive axes answering CANSimple on a CAN interface, with the simulator's
//! physics ([`SimWorld`]: wheel motors, friction and load, encoders) behind them.
//!
//! Each axis is an [`EmulatedAxis`] (a plain state machine, unit-tested below): it honours
//! `Clear_Errors`, `Set_Controller_Modes`, `Set_Axis_Requested_State`, `Set_Input_Vel`, `Estop`
//! and RTR requests, and can have its own watchdog like a drive with `enable_watchdog` set. The
//! async shell sends heartbeats and encoder estimates at the ODrive defaults (100 ms, 10 ms),
//! turns velocity setpoints into the world's drive commands, and takes fault injections
//! ([`Injection`]) from a test or from the `bedside emulate` command line.

use crate::link::{Incoming, Transport};
use crate::protocol::{
    AXIS_ERROR_ESTOP_REQUESTED, AXIS_ERROR_WATCHDOG_TIMER_EXPIRED, AxisError, AxisState,
    CONTROL_MODE_VELOCITY, Heartbeat, Message, cmd, encode,
};
use crate::units::WheelScale;
use bedside_runtime::hal::DriveCommand;
use bedside_runtime::pose::Pose;
use bedside_runtime::wheels::{Wheel, WheelPair};
use bedside_sim::SimWorld;
use std::time::Duration;
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use tokio::time::Instant;

/// One emulated axis: what a drive remembers between messages.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatedAxis {
    pub node: u8,
    pub state: AxisState,
    pub axis_error: AxisError,
    pub control_mode: i32,
    /// The last `Set_Input_Vel` (motor turns/s); it acts only in closed-loop control.
    pub input_vel: f32,
    /// `Estop` messages received.
    pub estops: u32,
    /// The drive's watchdog timeout, if enabled.
    watchdog: Option<Duration>,
    last_addressed: Option<Instant>,
}

impl EmulatedAxis {
    pub fn new(node: u8, watchdog: Option<Duration>) -> Self {
        Self {
            node,
            state: AxisState::IDLE,
            axis_error: AxisError(0),
            control_mode: 0,
            input_vel: 0.0,
            estops: 0,
            watchdog,
            last_addressed: None,
        }
    }

    /// Takes a message addressed to this axis; returns the command id of a `Get_*` message the
    /// host asked for by RTR.
    pub fn on_message(&mut self, message: &Message, now: Instant) -> Option<u8> {
        // Any message addressed to the axis feeds its watchdog, as on the drive.
        self.last_addressed = Some(now);
        match *message {
            Message::ClearErrors => self.axis_error = AxisError(0),
            Message::SetControllerModes { control_mode, .. } => self.control_mode = control_mode,
            Message::SetAxisState(AxisState::CLOSED_LOOP_CONTROL) => {
                if self.axis_error.is_none() && self.control_mode == CONTROL_MODE_VELOCITY {
                    self.state = AxisState::CLOSED_LOOP_CONTROL;
                } else {
                    tracing::warn!(
                        node = self.node,
                        error = %self.axis_error,
                        control_mode = self.control_mode,
                        "closed loop refused: the emulator models velocity control without errors"
                    );
                }
            }
            Message::SetAxisState(state) => {
                self.state = state;
                self.input_vel = 0.0;
            }
            Message::Estop => {
                self.estops += 1;
                self.disarm(AXIS_ERROR_ESTOP_REQUESTED);
            }
            Message::SetInputVel { vel_turns_s, .. } if vel_turns_s.is_finite() => {
                self.input_vel = vel_turns_s;
            }
            Message::Request(cmd) => return Some(cmd),
            _ => {}
        }
        None
    }

    /// Raises an axis error: the drive disarms and goes idle.
    pub fn disarm(&mut self, error: u32) {
        self.axis_error = AxisError(self.axis_error.0 | error);
        self.state = AxisState::IDLE;
        self.input_vel = 0.0;
    }

    /// The drive's watchdog: closed-loop control with no message for longer than the timeout
    /// disarms with `WATCHDOG_TIMER_EXPIRED`.
    pub fn check_watchdog(&mut self, now: Instant) {
        if let (Some(timeout), Some(last)) = (self.watchdog, self.last_addressed)
            && self.state == AxisState::CLOSED_LOOP_CONTROL
            && now.saturating_duration_since(last) > timeout
        {
            self.disarm(AXIS_ERROR_WATCHDOG_TIMER_EXPIRED);
        }
    }

    /// The velocity the motor is driven at: the setpoint in closed loop, nothing otherwise.
    pub fn velocity_setpoint(&self) -> f32 {
        if self.state == AxisState::CLOSED_LOOP_CONTROL {
            self.input_vel
        } else {
            0.0
        }
    }

    pub fn heartbeat(&self) -> Heartbeat {
        Heartbeat {
            axis_error: self.axis_error,
            state: self.state,
            motor_error: false,
            encoder_error: false,
            controller_error: false,
            trajectory_done: false,
        }
    }
}

/// A fault to inject on one node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Injection {
    /// Stop sending heartbeats (everything else goes on).
    StopHeartbeats { node: u8 },
    /// Raise an axis error (the axis disarms and reports it in its heartbeats).
    AxisError { node: u8, error: u32 },
    /// Send nothing at all: no heartbeats, no estimates, no answers.
    Silence { node: u8 },
    /// Undo `StopHeartbeats` and `Silence` (an axis error stays until `Clear_Errors`).
    Resume { node: u8 },
}

impl Injection {
    pub fn node(&self) -> u8 {
        match *self {
            Injection::StopHeartbeats { node }
            | Injection::AxisError { node, .. }
            | Injection::Silence { node }
            | Injection::Resume { node } => node,
        }
    }

    /// Parses a command-line injection: `heartbeat-stop NODE`, `axis-error NODE CODE` (CODE
    /// decimal or 0x-hex), `silence NODE`, `resume NODE`.
    pub fn parse(line: &str) -> Result<Self, String> {
        let words: Vec<&str> = line.split_whitespace().collect();
        let number = |w: Option<&&str>| -> Result<u32, String> {
            let w = w.ok_or("missing a number")?;
            let parsed = match w.strip_prefix("0x") {
                Some(hex) => u32::from_str_radix(hex, 16),
                None => w.parse(),
            };
            parsed.map_err(|_| format!("`{w}` is not a number"))
        };
        let node = || -> Result<u8, String> {
            let n = number(words.get(1))?;
            u8::try_from(n)
                .ok()
                .filter(|n| *n <= crate::protocol::MAX_NODE_ID)
                .ok_or_else(|| format!("node {n} is not a CAN node id (0 to 63)"))
        };
        match words.first().copied() {
            Some("heartbeat-stop") => Ok(Injection::StopHeartbeats { node: node()? }),
            Some("axis-error") => Ok(Injection::AxisError {
                node: node()?,
                error: number(words.get(2))?,
            }),
            Some("silence") => Ok(Injection::Silence { node: node()? }),
            Some("resume") => Ok(Injection::Resume { node: node()? }),
            _ => Err(format!(
                "unknown injection `{line}`: expected heartbeat-stop NODE, axis-error NODE CODE, silence NODE or resume NODE"
            )),
        }
    }
}

/// How the emulator is set up.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    /// Node id of each wheel's axis.
    pub nodes: WheelPair<u8>,
    /// The same conversion the backend uses (gear ratio, wheel, directions).
    pub scale: WheelScale,
    pub heartbeat_period: Duration,
    /// `None`: no cyclic estimates, only answers to RTR requests.
    pub estimate_period: Option<Duration>,
    /// Each axis' watchdog timeout (a drive with `enable_watchdog`); `None` as shipped.
    pub watchdog: Option<Duration>,
}

/// What a test or a user sees of the emulator.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorStatus {
    pub axes: WheelPair<EmulatedAxis>,
    /// The drive commands the world runs on (from the velocity setpoints).
    pub command: WheelPair<DriveCommand>,
    pub wheel_speeds_mm_s: WheelPair<f64>,
    pub true_pose: Pose,
    pub at: Instant,
}

/// A running emulator.
pub struct Emulator {
    injections: mpsc::Sender<Injection>,
    status: watch::Receiver<EmulatorStatus>,
    task: JoinHandle<()>,
}

impl Emulator {
    /// Starts answering on `link` (a CAN interface, or an in-process bus in tests) with `world`
    /// behind the axes.
    pub fn start(link: impl Transport, config: EmulatorConfig, world: SimWorld) -> Self {
        let now = Instant::now();
        let axes = config
            .nodes
            .map(|node| EmulatedAxis::new(node, config.watchdog));
        let status = EmulatorStatus {
            axes: axes.clone(),
            command: WheelPair::splat(DriveCommand::STOP),
            wheel_speeds_mm_s: world.wheel_speeds_mm_s(),
            true_pose: world.true_pose(),
            at: now,
        };
        let (status_tx, status_rx) = watch::channel(status);
        let (inject_tx, inject_rx) = mpsc::channel(16);
        let drive = Drive {
            link,
            config,
            world,
            epoch: now,
            axes,
            no_heartbeats: WheelPair::splat(false),
            silent: WheelPair::splat(false),
            status: status_tx,
        };
        Self {
            injections: inject_tx,
            status: status_rx,
            task: tokio::spawn(drive.run(inject_rx)),
        }
    }

    /// Injects a fault; an unknown node is logged and ignored.
    pub async fn inject(&self, injection: Injection) {
        let _ = self.injections.send(injection).await;
    }

    pub fn status(&self) -> EmulatorStatus {
        self.status.borrow().clone()
    }

    pub fn subscribe(&self) -> watch::Receiver<EmulatorStatus> {
        self.status.clone()
    }

    /// Waits until the task ends (only on a panic: it runs until the emulator is dropped).
    pub async fn join(&mut self) {
        let _ = (&mut self.task).await;
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.task.abort();
    }
}

struct Drive<T> {
    link: T,
    config: EmulatorConfig,
    world: SimWorld,
    epoch: Instant,
    axes: WheelPair<EmulatedAxis>,
    no_heartbeats: WheelPair<bool>,
    silent: WheelPair<bool>,
    status: watch::Sender<EmulatorStatus>,
}

impl<T: Transport> Drive<T> {
    async fn run(mut self, mut injections: mpsc::Receiver<Injection>) {
        let mut heartbeat = tokio::time::interval(self.config.heartbeat_period);
        // With RTR-only estimates the physics still advance at the default estimate rate.
        let mut physics = tokio::time::interval(
            self.config
                .estimate_period
                .unwrap_or(Duration::from_millis(10)),
        );
        loop {
            // Frames first: after a scheduling gap the host's queued messages are taken in
            // before a tick can judge the drive's watchdog on stale knowledge; heartbeats
            // before estimates.
            tokio::select! {
                biased;
                incoming = self.link.recv() => match incoming {
                    Ok(Incoming::Frame(frame)) => {
                        if let Ok((node, message)) = frame.decode() {
                            self.on_message(node, &message).await;
                        }
                    }
                    Ok(Incoming::BusError(e)) => tracing::warn!(error = %e.description, "emulator: CAN error frame"),
                    Err(e) => {
                        tracing::error!(error = %e, "emulator: CAN read failed");
                        tokio::time::sleep(Duration::from_millis(100)).await;
                    }
                },
                injection = injections.recv() => match injection {
                    Some(injection) => self.inject(injection),
                    None => std::future::pending().await,
                },
                _ = heartbeat.tick() => {
                    let now = Instant::now();
                    for wheel in Wheel::BOTH {
                        self.axes.get_mut(wheel).check_watchdog(now);
                        if !*self.no_heartbeats.get(wheel) {
                            let h = Message::Heartbeat(self.axes.get(wheel).heartbeat());
                            self.send(wheel, &h).await;
                        }
                    }
                    self.advance();
                }
                _ = physics.tick() => {
                    self.advance();
                    if self.config.estimate_period.is_some() {
                        for wheel in Wheel::BOTH {
                            self.send_estimate(wheel).await;
                        }
                    }
                }
            }
        }
    }

    fn wheel_of(&self, node: u8) -> Option<Wheel> {
        Wheel::BOTH
            .into_iter()
            .find(|&w| self.axes.get(w).node == node)
    }

    fn inject(&mut self, injection: Injection) {
        let Some(wheel) = self.wheel_of(injection.node()) else {
            tracing::warn!(?injection, "emulator: no such node");
            return;
        };
        tracing::warn!(?injection, "emulator: injecting");
        match injection {
            Injection::StopHeartbeats { .. } => *self.no_heartbeats.get_mut(wheel) = true,
            Injection::AxisError { error, .. } => self.axes.get_mut(wheel).disarm(error),
            Injection::Silence { .. } => {
                *self.silent.get_mut(wheel) = true;
                *self.no_heartbeats.get_mut(wheel) = true;
            }
            Injection::Resume { .. } => {
                *self.silent.get_mut(wheel) = false;
                *self.no_heartbeats.get_mut(wheel) = false;
            }
        }
        self.advance();
    }

    async fn on_message(&mut self, node: u8, message: &Message) {
        let Some(wheel) = self.wheel_of(node) else {
            return;
        };
        let asked = self.axes.get_mut(wheel).on_message(message, Instant::now());
        self.advance();
        match asked {
            Some(cmd::GET_ENCODER_ESTIMATES) => self.send_estimate(wheel).await,
            Some(cmd::HEARTBEAT) => {
                let h = Message::Heartbeat(self.axes.get(wheel).heartbeat());
                self.send(wheel, &h).await;
            }
            _ => {}
        }
    }

    /// Brings the world up to now under the old commands, then applies the current setpoints.
    fn advance(&mut self) {
        let now = Instant::now();
        self.world
            .advance_to(now.saturating_duration_since(self.epoch));
        let scale = self.config.scale;
        let command = WheelPair::new(
            scale.drive_command(Wheel::Left, self.axes.left.velocity_setpoint()),
            scale.drive_command(Wheel::Right, self.axes.right.velocity_setpoint()),
        );
        self.world.set_command(command);
        let status = EmulatorStatus {
            axes: self.axes.clone(),
            command,
            wheel_speeds_mm_s: self.world.wheel_speeds_mm_s(),
            true_pose: self.world.true_pose(),
            at: now,
        };
        self.status.send_replace(status);
    }

    async fn send_estimate(&mut self, wheel: Wheel) {
        let scale = self.config.scale;
        let travel = *self.world.wheel_travel_mm().get(wheel);
        let speed = *self.world.wheel_speeds_mm_s().get(wheel);
        let message = Message::EncoderEstimates {
            pos_turns: scale.motor_turns(wheel, travel) as f32,
            vel_turns_s: scale.motor_turns(wheel, speed) as f32,
        };
        self.send(wheel, &message).await;
    }

    async fn send(&mut self, wheel: Wheel, message: &Message) {
        if *self.silent.get(wheel) {
            return;
        }
        let node = self.axes.get(wheel).node;
        if let Err(e) = self.link.send(&encode(node, message)).await {
            tracing::warn!(node, error = %e, "emulator: cannot send");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn closed_loop(now: Instant, watchdog: Option<Duration>) -> EmulatedAxis {
        let mut axis = EmulatedAxis::new(0, watchdog);
        axis.on_message(
            &Message::SetControllerModes {
                control_mode: CONTROL_MODE_VELOCITY,
                input_mode: 1,
            },
            now,
        );
        axis.on_message(&Message::SetAxisState(AxisState::CLOSED_LOOP_CONTROL), now);
        axis
    }

    fn vel(v: f32) -> Message {
        Message::SetInputVel {
            vel_turns_s: v,
            torque_ff: 0.0,
        }
    }

    #[test]
    fn velocity_acts_only_in_closed_loop() {
        let now = Instant::now();
        let mut idle = EmulatedAxis::new(0, None);
        idle.on_message(&vel(2.0), now);
        assert_eq!(idle.velocity_setpoint(), 0.0);
        let mut axis = closed_loop(now, None);
        axis.on_message(&vel(2.0), now);
        assert_eq!(axis.velocity_setpoint(), 2.0);
        axis.on_message(&vel(f32::NAN), now);
        assert_eq!(axis.velocity_setpoint(), 2.0, "a NaN setpoint is ignored");
    }

    #[test]
    fn estop_disarms_until_errors_are_cleared() {
        let now = Instant::now();
        let mut axis = closed_loop(now, None);
        axis.on_message(&vel(2.0), now);
        axis.on_message(&Message::Estop, now);
        assert_eq!(axis.velocity_setpoint(), 0.0);
        assert_eq!(axis.state, AxisState::IDLE);
        assert_eq!(axis.estops, 1);
        assert!(
            axis.heartbeat()
                .axis_error
                .to_string()
                .contains("ESTOP_REQUESTED")
        );
        // Closed loop is refused while the error stands, accepted after Clear_Errors.
        axis.on_message(&Message::SetAxisState(AxisState::CLOSED_LOOP_CONTROL), now);
        assert_eq!(axis.state, AxisState::IDLE);
        axis.on_message(&Message::ClearErrors, now);
        axis.on_message(&Message::SetAxisState(AxisState::CLOSED_LOOP_CONTROL), now);
        assert_eq!(axis.state, AxisState::CLOSED_LOOP_CONTROL);
    }

    #[test]
    fn the_drive_watchdog_expires_without_messages() {
        let t0 = Instant::now();
        let mut axis = closed_loop(t0, Some(Duration::from_millis(200)));
        axis.check_watchdog(t0 + Duration::from_millis(150));
        axis.on_message(&vel(1.0), t0 + Duration::from_millis(150));
        axis.check_watchdog(t0 + Duration::from_millis(300));
        assert_eq!(axis.state, AxisState::CLOSED_LOOP_CONTROL);
        axis.check_watchdog(t0 + Duration::from_millis(351));
        assert_eq!(axis.state, AxisState::IDLE);
        assert!(
            axis.axis_error
                .to_string()
                .contains("WATCHDOG_TIMER_EXPIRED")
        );
    }

    #[test]
    fn rtr_requests_are_answered() {
        let now = Instant::now();
        let mut axis = EmulatedAxis::new(3, None);
        assert_eq!(
            axis.on_message(&Message::Request(cmd::GET_ENCODER_ESTIMATES), now),
            Some(cmd::GET_ENCODER_ESTIMATES)
        );
    }

    #[test]
    fn injections_parse_and_bad_ones_are_explained() {
        assert_eq!(
            Injection::parse("heartbeat-stop 1"),
            Ok(Injection::StopHeartbeats { node: 1 })
        );
        assert_eq!(
            Injection::parse("axis-error 0 0x40"),
            Ok(Injection::AxisError {
                node: 0,
                error: 0x40
            })
        );
        assert_eq!(
            Injection::parse("silence 0"),
            Ok(Injection::Silence { node: 0 })
        );
        assert!(
            Injection::parse("silence 99")
                .unwrap_err()
                .contains("0 to 63")
        );
        assert!(Injection::parse("axis-error 0").is_err());
        assert!(
            Injection::parse("reboot")
                .unwrap_err()
                .contains("unknown injection")
        );
    }
}
