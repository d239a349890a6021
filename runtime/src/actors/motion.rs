//! The motion actor: executes plans segment by segment through the [`SegmentController`], and is
//! the single writer to the motors.
//!
//! An actor with an inbox and a handle like the others, but without a task of its own: the
//! control loop ([`super::sampler`]) owns it, calls `Motion::on_sample` with each sample (sample
//! → command is one call chain), and serves its inbox between samples. It serves the safety
//! state with priority: a latched fault stops the motors before anything
//! else is looked at, and fails the active plan. When the requester of a plan goes away (its
//! future was dropped, e.g. a cancelled mission), the plan is aborted and the robot stops.
//!
//! Manual driving (the joystick) goes through here too, as wheel-speed setpoints stepped by the
//! [`ManualController`] on each sample, so that every safety rule applies to it. While a fault is
//! latched the actor keeps commanding zero on every sample, which also tells whether the drives
//! still answer. It watches for a stalled wheel (driven, not turning) with the
//! [`StallMonitor`].
//!
//! **Who may move is not decided here.** The motion authority ([`crate::authority`]) publishes a
//! [`Permit`]; every plan and every manual setpoint carries the epoch it was granted under, and
//! this stage takes it only if [`Permit::allows`] it — so a request from a source that no longer
//! holds the permit, or from before a stop, never moves the robot. When the epoch changes,
//! whatever ran under the old one ends the way the permit says: at once ([`StopStyle::Now`]), or
//! braking along the path at the configured deceleration ([`StopStyle::Controlled`], a pause),
//! the plan failing with [`MotionError::Revoked`] only once the robot stands. Under a protective
//! stop for a bumper the permit may let the lease holder back off the contact
//! ([`Mover::Recovery`]): this stage clamps those setpoints itself — straight, away, at creep
//! speed, within the recovery distance of that stop.

use super::{Condition, Fault, FaultReporter, Safety, Sample};
use crate::authority::{Away, Claim, Mover, Permit, StopStyle};
use crate::controller::{ControllerConfig, Phase, SegmentController, SegmentOutcome, Step};
use crate::hal::{DriveCommand, WheelMotors};
use crate::manual::ManualController;
use crate::planner::{Plan, Segment};
use crate::plausibility::StallMonitor;
use crate::record_tap::{ControllerTrace, StepKind, StepTrace};
use crate::wheels::WheelPair;
use futures_util::FutureExt;
use serde::Serialize;
use std::ops::ControlFlow;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio::time::Instant;

/// Why a plan did not complete.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MotionError {
    #[error("stopped by a fault: {0}")]
    Fault(Fault),
    #[error("refused: a fault is latched ({0}); reset it first")]
    Faulted(Fault),
    #[error("refused: another plan is running")]
    Busy,
    #[error("refused: no counter sample yet")]
    NoSamples,
    /// The permit does not let this request's source move now (a stop, another source).
    #[error("not permitted to move now: {0}")]
    NotPermitted(String),
    /// The permit changed under the plan (a stop, a take-over): the robot has stopped.
    #[error("stopped: {0}")]
    Revoked(String),
    #[error("segment {index} did not finish within {limit_ms} ms")]
    SegmentTimeout { index: usize, limit_ms: u64 },
    #[error("halted")]
    Halted,
    #[error("no plan: {0}")]
    Plan(String),
    #[error("the motion actor is not running")]
    Stopped,
}

/// A completed plan: each segment's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanOutcome {
    pub segments: Vec<SegmentOutcome>,
}

/// What the motion actor is doing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "state", rename_all = "kebab-case")]
pub enum MotionState {
    Idle,
    Running {
        segment: usize,
        of: usize,
    },
    /// Driven by manual setpoints (the joystick).
    Manual,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MotionStatus {
    pub state: MotionState,
    /// The last command written to the motors.
    pub command: WheelPair<DriveCommand>,
}

/// Progress of a plan, for logs and displays.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "motion", rename_all = "kebab-case")]
pub enum MotionEvent {
    SegmentStarted {
        index: usize,
        of: usize,
        segment: Segment,
    },
    SegmentFinished {
        index: usize,
        outcome: SegmentOutcome,
    },
    Stopped {
        reason: String,
    },
}

enum Request {
    Execute {
        plan: Plan,
        /// What the plan claims to be and the permit's epoch it was granted under.
        claim: Claim,
        epoch: u64,
        reply: oneshot::Sender<Result<PlanOutcome, MotionError>>,
    },
    Halt {
        reply: oneshot::Sender<()>,
    },
}

/// Wheel-speed setpoints (mm/s) for manual driving, with the permit's epoch they were granted
/// under; `None`: not driving manually.
pub type ManualSetpoint = Option<(u64, WheelPair<f64>)>;

/// How a contact is backed off under a protective stop ([`Mover::Recovery`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecoveryLimits {
    /// Creep speed of the centre point (mm/s).
    pub speed_mm_s: f64,
    /// How far the robot may back off per protective stop (mm of centre travel).
    pub travel_mm: f64,
}

/// The manual setpoint a recovery may take: straight (the mean of the wheels), only `away`,
/// at most `speed_mm_s`; zero once `travelled_mm` has reached the allowance.
pub fn recovery_setpoint(
    asked: WheelPair<f64>,
    away: Away,
    limits: RecoveryLimits,
    travelled_mm: f64,
) -> WheelPair<f64> {
    if travelled_mm >= limits.travel_mm {
        return WheelPair::splat(0.0);
    }
    let mean = (asked.left + asked.right) / 2.0;
    let allowed = match away {
        Away::Forward => mean.clamp(0.0, limits.speed_mm_s),
        Away::Reverse => mean.clamp(-limits.speed_mm_s, 0.0),
    };
    let allowed = if allowed.is_finite() { allowed } else { 0.0 };
    WheelPair::splat(allowed)
}

#[derive(Debug, Clone)]
pub struct MotionHandle {
    requests: mpsc::Sender<Request>,
    status: watch::Receiver<MotionStatus>,
    events: broadcast::Sender<MotionEvent>,
    manual: std::sync::Arc<watch::Sender<ManualSetpoint>>,
}

impl MotionHandle {
    /// Runs a plan to its end, as `claim` under the permit's `epoch` (the authority's
    /// [`crate::actors::authority::PlanGate`] is the way in). Dropping the returned future aborts
    /// the plan and stops the robot.
    pub(crate) async fn execute(
        &self,
        plan: Plan,
        claim: Claim,
        epoch: u64,
    ) -> Result<PlanOutcome, MotionError> {
        let (reply, rx) = oneshot::channel();
        self.requests
            .send(Request::Execute {
                plan,
                claim,
                epoch,
                reply,
            })
            .await
            .map_err(|_| MotionError::Stopped)?;
        rx.await.map_err(|_| MotionError::Stopped)?
    }

    /// Stops the motors now and aborts any plan (which fails with [`MotionError::Halted`]).
    /// Returns once the stop command has been written.
    pub async fn halt(&self) -> Result<(), MotionError> {
        let (reply, rx) = oneshot::channel();
        self.requests
            .send(Request::Halt { reply })
            .await
            .map_err(|_| MotionError::Stopped)?;
        rx.await.map_err(|_| MotionError::Stopped)
    }

    /// Drives manually at these wheel speeds (mm/s) from the next sample on, under the permit's
    /// `epoch`, until [`MotionHandle::stop_manual`]. Never waits. Ignored unless the permit lets
    /// a manual setpoint of that epoch move (only the authority's actor sends these).
    pub(crate) fn drive_manual(&self, epoch: u64, left_mm_s: f64, right_mm_s: f64) {
        self.manual
            .send_replace(Some((epoch, WheelPair::new(left_mm_s, right_mm_s))));
    }

    /// Stops manual driving: the motors are stopped as soon as the actor sees it, without
    /// waiting for a sample. Never waits.
    pub(crate) fn stop_manual(&self) {
        self.manual.send_replace(None);
    }

    pub fn status(&self) -> MotionStatus {
        *self.status.borrow()
    }

    pub fn subscribe_events(&self) -> broadcast::Receiver<MotionEvent> {
        self.events.subscribe()
    }
}

struct Active {
    plan: Plan,
    /// Set when a new epoch ended it with a controlled stop: the segment is braking to rest, and
    /// the plan then fails with this reason.
    revoked: Option<String>,
    reply: oneshot::Sender<Result<PlanOutcome, MotionError>>,
    /// Counts when the plan started: segment targets are relative to these.
    origin: WheelPair<i64>,
    index: usize,
    segment_start: WheelPair<i64>,
    controller: SegmentController,
    deadline: Instant,
    outcomes: Vec<SegmentOutcome>,
    /// The running segment's serial (see [`ControllerTrace::serial`]).
    serial: u64,
}

enum Progress {
    Running,
    Complete,
}

/// What the motion actor watches besides its plan.
#[derive(Debug)]
pub struct MotionChecks {
    pub stall: StallMonitor,
    /// `Some` while the drives refuse commands (the watchdog refuses a reset until it clears).
    pub condition: watch::Sender<Condition>,
}

struct MotionActor {
    params: ControllerConfig,
    recovery: RecoveryLimits,
    /// The authority's permit as last read.
    permit: Permit,
    /// The protective stop whose recovery budget `recovered_mm` counts, and how far the centre
    /// has travelled backing off its contact.
    recovery_of: Option<u64>,
    recovered_mm: f64,
    motors: Box<dyn WheelMotors>,
    faults: FaultReporter,
    checks: MotionChecks,
    /// The manual speed loop while the joystick drives.
    manual: Option<ManualController>,
    setpoint: ManualSetpoint,
    status: watch::Sender<MotionStatus>,
    events: broadcast::Sender<MotionEvent>,
    active: Option<Active>,
    latest: Option<Sample>,
    /// The sample before `latest` (a recovery's travel is counted between them).
    latest_before: Option<Sample>,
    fault: Option<Fault>,
    /// When the last command write started, for the loop's phase breakdown.
    write_started: Option<Instant>,
    /// What the last sample did, for the flight recorder (reset with each sample).
    trace: StepTrace,
    /// Segments started so far (the serial of the last).
    segments_started: u64,
}

/// What the rest of the robot sends the motion stage: plan requests, manual setpoints and the
/// safety state. Served by the control loop between samples ([`Motion::serve_until`]).
struct Inbox {
    requests: mpsc::Receiver<Request>,
    manual: watch::Receiver<ManualSetpoint>,
    safety: watch::Receiver<Safety>,
    permit: watch::Receiver<Permit>,
}

impl Inbox {
    /// Whether nothing has arrived (a closed channel counts as something: it ends the stage).
    fn nothing_pending(&self) -> bool {
        matches!(self.safety.has_changed(), Ok(false))
            && matches!(self.permit.has_changed(), Ok(false))
            && matches!(self.manual.has_changed(), Ok(false))
            && self.requests.is_empty()
            && !self.requests.is_closed()
    }
}

/// The motion stage: the plan being executed, the manual speed loop, the motors. It has no task
/// of its own — the control loop owns it and calls `Motion::on_sample` right after each
/// sample is read, so sample → controller step → command is one call chain with no hand-over
/// between tasks (the latency issue 8 measures), and serves its inbox in between.
pub struct Motion {
    actor: MotionActor,
    inbox: Inbox,
}

/// What the motion stage obeys: the watchdog's latch (a fault stops the motors before anything
/// else) and the authority's permit (who may move).
pub struct MotionRule {
    pub safety: watch::Receiver<Safety>,
    pub permit: watch::Receiver<Permit>,
    pub recovery: RecoveryLimits,
}

/// Makes the motion stage and the handle the rest of the robot drives it through.
pub fn motion(
    params: ControllerConfig,
    motors: Box<dyn WheelMotors>,
    rule: MotionRule,
    faults: FaultReporter,
    checks: MotionChecks,
) -> (MotionHandle, Motion) {
    let MotionRule {
        safety,
        mut permit,
        recovery,
    } = rule;
    let (request_tx, requests) = mpsc::channel(8);
    let (manual_tx, manual) = watch::channel::<ManualSetpoint>(None);
    let (status_tx, status_rx) = watch::channel(MotionStatus {
        state: MotionState::Idle,
        command: WheelPair::splat(DriveCommand::STOP),
    });
    let (events, _) = broadcast::channel(64);
    let actor = MotionActor {
        params,
        recovery,
        permit: permit.borrow_and_update().clone(),
        recovery_of: None,
        recovered_mm: 0.0,
        motors,
        faults,
        checks,
        manual: None,
        setpoint: None,
        status: status_tx,
        events: events.clone(),
        active: None,
        latest: None,
        latest_before: None,
        fault: safety.borrow().fault().cloned(),
        write_started: None,
        trace: StepTrace::default(),
        segments_started: 0,
    };
    (
        MotionHandle {
            requests: request_tx,
            status: status_rx,
            events,
            manual: std::sync::Arc::new(manual_tx),
        },
        Motion {
            actor,
            inbox: Inbox {
                requests,
                manual,
                safety,
                permit,
            },
        },
    )
}

impl Motion {
    /// Serves the inbox — the safety state first, so a latched fault stops the motors before
    /// anything else is looked at — until `until` completes, and returns its output. The loop
    /// passes its timer (sleeping between samples), the counter read (a read that hangs must not
    /// delay a stop), or a ready future (serve what is pending, without waiting). Breaks, with
    /// the motors stopped, when the stage must end: every handle dropped, or the watchdog gone.
    pub(crate) async fn serve_until<F: Future>(&mut self, until: F) -> ControlFlow<(), F::Output> {
        let Self { actor, inbox } = self;
        let mut until = std::pin::pin!(until);
        loop {
            // The usual case costs no waker registrations: nothing pending, and `until` (a read,
            // or an expired timer) already done. Otherwise wait on everything, in priority order.
            if inbox.nothing_pending()
                && let Some(output) = (&mut until).now_or_never()
            {
                return ControlFlow::Continue(output);
            }
            tokio::select! {
                biased;
                changed = inbox.safety.changed() => {
                    if changed.is_err() {
                        actor.shut_down("watchdog gone").await;
                        return ControlFlow::Break(());
                    }
                    let state = inbox.safety.borrow_and_update().clone();
                    actor.on_safety(state).await;
                }
                changed = inbox.permit.changed() => {
                    if changed.is_err() {
                        actor.shut_down("motion authority gone").await;
                        return ControlFlow::Break(());
                    }
                    let permit = inbox.permit.borrow_and_update().clone();
                    actor.on_permit(permit).await;
                }
                changed = inbox.manual.changed() => {
                    if changed.is_ok() {
                        let setpoint = *inbox.manual.borrow_and_update();
                        actor.on_manual(setpoint).await;
                    }
                    // Err: the handles own the sender, so the requests close at the same time
                    // and end the stage below.
                }
                request = inbox.requests.recv() => match request {
                    Some(request) => actor.on_request(request).await,
                    None => {
                        actor.shut_down("motion stage stopping").await;
                        return ControlFlow::Break(());
                    }
                },
                output = &mut until => return ControlFlow::Continue(output),
            }
        }
    }

    /// Steps the controller with a new sample and writes the command (one call: the sample →
    /// command path).
    pub(crate) async fn on_sample(&mut self, sample: Sample) {
        self.actor.on_sample(sample).await;
    }

    /// The fastest either wheel may be moving after the last sample (mm/s): the larger of the
    /// speed measured over the last sample period and the speed the command now in force drives
    /// towards (the watchdog's blind-travel bound is a distance at this speed).
    pub(crate) fn speed_bound_mm_s(&self) -> f64 {
        let a = &self.actor;
        let p = &a.params;
        let commanded = a
            .status
            .borrow()
            .command
            .map(|c| c.fraction().abs() * p.full_command_speed_mm_s);
        let measured = match (a.latest_before, a.latest) {
            (Some(before), Some(latest)) => {
                let dt = latest
                    .taken_at
                    .saturating_duration_since(before.taken_at)
                    .as_secs_f64();
                if dt > 0.0 {
                    latest
                        .counts
                        .since(before.counts)
                        .map(|n| n.unsigned_abs() as f64 * p.mm_per_pulse / dt)
                } else {
                    WheelPair::splat(0.0)
                }
            }
            _ => WheelPair::splat(0.0),
        };
        commanded
            .left
            .max(commanded.right)
            .max(measured.left)
            .max(measured.right)
    }

    /// What the last sample did: the controller's step and the command (the recorder's tap).
    pub(crate) fn trace(&self) -> StepTrace {
        self.actor.trace
    }

    /// When the last command write started (taken once read: the loop's phase timestamps).
    pub(crate) fn take_write_started(&mut self) -> Option<Instant> {
        self.actor.write_started.take()
    }

    /// Requests waiting to be served: the depth of the motion stage's queue.
    pub(crate) fn queued_requests(&self) -> usize {
        self.inbox.requests.len()
    }

    /// Stops the motors as the loop ends for another reason (nobody reads the samples).
    pub(crate) async fn stop(&mut self, reason: &str) {
        self.actor.shut_down(reason).await;
    }
}

impl MotionActor {
    async fn on_safety(&mut self, safety: Safety) {
        match safety {
            Safety::Faulted { fault, .. } => {
                // The stop first; a recovery the permit allows goes on from the next sample.
                self.stop_motors(&fault.to_string()).await;
                self.abort(MotionError::Fault(fault.clone()));
                if !self.recovering() {
                    self.end_manual();
                }
                self.fault = Some(fault);
            }
            Safety::Clear => self.fault = None,
        }
    }

    /// Whether manual setpoints now back off a contact under a protective stop: the permit says
    /// so, and the watchdog's latch (if any) is that bumper.
    fn recovering(&self) -> bool {
        matches!(self.permit.mover, Mover::Recovery { .. })
            && self
                .fault
                .as_ref()
                .is_none_or(|f| matches!(f, Fault::Bumper { .. }))
    }

    /// A new permit: whatever runs under an older epoch ends as the permit says.
    async fn on_permit(&mut self, permit: Permit) {
        let epoch_changed = permit.epoch != self.permit.epoch;
        self.permit = permit;
        if !epoch_changed {
            return;
        }
        let because = self.permit.because.clone();
        if let Mover::Recovery { stop, .. } = self.permit.mover
            && self.recovery_of != Some(stop)
        {
            self.recovery_of = Some(stop);
            self.recovered_mm = 0.0;
        }
        if self.manual.is_some() {
            self.end_manual();
            self.setpoint = None;
            self.stop_motors(&because).await;
        }
        let Some(mut active) = self.active.take() else {
            return;
        };
        match self.permit.ending {
            StopStyle::Controlled if active.revoked.is_none() => {
                // Brake along the path; the plan fails once the robot stands.
                if let Some(sample) = self.latest {
                    active
                        .controller
                        .stop_short(sample.counts.since(active.segment_start));
                }
                active.revoked = Some(because);
                self.active = Some(active);
            }
            _ => {
                self.stop_motors(&because).await;
                let _ = active.reply.send(Err(MotionError::Revoked(because)));
                self.set_idle();
            }
        }
    }

    async fn on_request(&mut self, request: Request) {
        match request {
            Request::Halt { reply } => {
                self.stop_motors("halt requested").await;
                self.abort(MotionError::Halted);
                self.end_manual();
                let _ = reply.send(());
            }
            Request::Execute {
                plan,
                claim,
                epoch,
                reply,
            } => {
                if let Some(fault) = &self.fault {
                    let _ = reply.send(Err(MotionError::Faulted(fault.clone())));
                } else if !self.permit.allows(claim, epoch) {
                    let _ = reply.send(Err(MotionError::NotPermitted(self.who_may_move())));
                } else if self.active.is_some() {
                    let _ = reply.send(Err(MotionError::Busy));
                } else if let Some(sample) = self.latest {
                    if plan.segments.is_empty() {
                        let _ = reply.send(Ok(PlanOutcome {
                            segments: Vec::new(),
                        }));
                        return;
                    }
                    let mut active = Active {
                        controller: SegmentController::new(self.params, WheelPair::splat(0)),
                        deadline: sample.taken_at,
                        plan,
                        revoked: None,
                        reply,
                        origin: sample.counts,
                        index: 0,
                        segment_start: sample.counts,
                        outcomes: Vec::new(),
                        serial: 0,
                    };
                    self.begin_segment(&mut active, sample);
                    self.active = Some(active);
                } else {
                    let _ = reply.send(Err(MotionError::NoSamples));
                }
            }
        }
    }

    /// Who the permit lets move, for a refusal's text.
    fn who_may_move(&self) -> String {
        let who = match &self.permit.mover {
            Mover::Nobody => "nobody may move".to_string(),
            Mover::Missions => "only the missions may move".to_string(),
            Mover::Fix => "only the home fix may move".to_string(),
            Mover::Manual { owner } | Mover::Recovery { owner, .. } => {
                format!("only {owner} may move")
            }
        };
        format!("{who} ({})", self.permit.because)
    }

    /// Sets up `active.index` as the running segment, starting from `sample`.
    fn begin_segment(&mut self, active: &mut Active, sample: Sample) {
        let segment = active.plan.segments[active.index];
        self.segments_started += 1;
        active.serial = self.segments_started;
        let target = active.origin.zip_with(segment.target, |o, t| o + t);
        active.segment_start = sample.counts;
        let tpc = target.since(sample.counts);
        active.controller = SegmentController::new(self.params, tpc);
        active.deadline = sample.taken_at + self.segment_time_limit(tpc);
        let of = active.plan.segments.len();
        tracing::info!(index = active.index, of, kind = %segment.kind, tpc = ?tpc, "segment start");
        let _ = self.events.send(MotionEvent::SegmentStarted {
            index: active.index,
            of,
            segment,
        });
        self.publish(|s| {
            s.state = MotionState::Running {
                segment: active.index,
                of,
            }
        });
    }

    /// Generous bound on a segment's duration: three times the ideal trapezoid plus the
    /// correction timeout and a second. Beyond it something is wrong (a stalled wheel).
    fn segment_time_limit(&self, tpc: WheelPair<i64>) -> Duration {
        let p = &self.params;
        let distance = tpc.left.abs().max(tpc.right.abs()) as f64 * p.mm_per_pulse;
        let ideal = distance / p.max_speed_mm_s + p.max_speed_mm_s / p.accel_mm_s2;
        let correction = p.correction_timeout_samples as f64 * p.period_s;
        Duration::from_secs_f64(3.0 * ideal + correction + 1.0)
    }

    /// A new manual setpoint, or the end of manual driving.
    async fn on_manual(&mut self, setpoint: ManualSetpoint) {
        // A setpoint granted under another epoch, or under a permit that lets no manual driving
        // move, is not followed: it is what someone asked for before a stop.
        let setpoint = setpoint.filter(|(epoch, _)| self.permit.allows(Claim::Manual, *epoch));
        self.setpoint = setpoint;
        match setpoint {
            None if self.manual.is_some() => {
                self.end_manual();
                self.stop_motors("manual driving stopped").await;
            }
            None => {}
            Some(_) if self.manual.is_some() => {}
            Some(_) => {
                if self.fault.is_some() && !self.recovering() {
                    tracing::warn!("manual driving refused: a fault is latched");
                } else if self.active.is_some() {
                    tracing::warn!("manual driving refused: a plan is running");
                } else {
                    tracing::info!("manual driving");
                    self.manual = Some(ManualController::new(self.params));
                    self.publish(|s| s.state = MotionState::Manual);
                }
            }
        }
    }

    fn end_manual(&mut self) {
        if self.manual.take().is_some() {
            self.publish(|s| s.state = MotionState::Idle);
        }
    }

    /// The setpoint to drive with now: the one asked for, clamped for a recovery.
    fn manual_setpoint(&mut self, sample: &Sample) -> WheelPair<f64> {
        let asked = self.setpoint.map(|(_, s)| s).unwrap_or_default();
        let Mover::Recovery { away, .. } = self.permit.mover else {
            return asked;
        };
        if let Some(previous) = self.latest_before {
            let travel = sample.counts.since(previous.counts);
            let mean = (travel.left + travel.right) as f64 / 2.0;
            self.recovered_mm += mean.abs() * self.params.mm_per_pulse;
        }
        recovery_setpoint(asked, away, self.recovery, self.recovered_mm)
    }

    async fn on_sample(&mut self, sample: Sample) {
        self.latest_before = self.latest;
        self.latest = Some(sample);
        self.trace = StepTrace::default();
        // Under a latched stop, zero on every sample — but a plan braking for a controlled
        // protective stop brakes to rest first.
        let stopped = self.fault.is_some() || (self.permit.latched && self.active.is_none());
        if stopped && !(self.recovering() && self.manual.is_some()) {
            self.trace.kind = StepKind::Faulted;
            // Keep the drives at zero while stopped: a drive that lost a message stops anyway,
            // and a silent one shows up as a condition that blocks the reset.
            self.stop_motors_quietly().await;
            return;
        }
        let command_in_force = self.status.borrow().command;
        if let Some((wheel, stalled)) =
            self.checks
                .stall
                .observe(command_in_force, sample.counts, sample.taken_at)
        {
            let fault = Fault::EncoderStall {
                wheel,
                stalled_ms: stalled.as_millis() as u64,
            };
            self.faults.report(fault.clone());
            self.stop_motors(&fault.to_string()).await;
            self.abort(MotionError::Fault(fault));
            self.end_manual();
            return;
        }
        if let Some(mut manual) = self.manual.take() {
            self.trace.kind = StepKind::Manual;
            let setpoint = self.manual_setpoint(&sample);
            let command = manual.step(sample.counts, setpoint);
            self.manual = Some(manual);
            if let Err(error) = self.write(command).await {
                self.end_manual();
                self.stop_motors(&error.to_string()).await;
            }
            return;
        }
        let Some(mut active) = self.active.take() else {
            return;
        };
        if active.reply.is_closed() {
            self.stop_motors("plan abandoned by its requester").await;
            self.set_idle();
            return;
        }
        match self.advance(&mut active, sample).await {
            Ok(Progress::Running) => self.active = Some(active),
            Ok(Progress::Complete) => {
                self.stop_motors("plan complete").await;
                let result = match active.revoked.take() {
                    Some(because) => Err(MotionError::Revoked(because)),
                    None => Ok(PlanOutcome {
                        segments: active.outcomes,
                    }),
                };
                let _ = active.reply.send(result);
                self.set_idle();
            }
            Err(error) => {
                self.stop_motors(&error.to_string()).await;
                let _ = active.reply.send(Err(error));
                self.set_idle();
            }
        }
    }

    /// Steps the running segment with `sample`, moving on to the next segment when it finishes.
    async fn advance(
        &mut self,
        active: &mut Active,
        sample: Sample,
    ) -> Result<Progress, MotionError> {
        if sample.taken_at > active.deadline {
            return Err(MotionError::SegmentTimeout {
                index: active.index,
                limit_ms: self.segment_time_limit(active.controller.tpc()).as_millis() as u64,
            });
        }
        self.trace.kind = StepKind::Segment;
        loop {
            let counts = sample.counts.since(active.segment_start);
            let step = active.controller.step(counts);
            if let Some(earlier) = self.trace.controller {
                self.trace.finished_before = earlier.serial;
            }
            self.trace.controller = Some(ControllerTrace {
                serial: active.serial,
                index: active.index as u32,
                tpc: active.controller.tpc(),
                counts,
                phase: active.controller.phase(),
                terms: active.controller.terms(),
                finished: matches!(step, Step::Finished(_)),
            });
            match step {
                // A controlled stop is over once the ramp has braked to creep speed: the robot
                // stands there, with no correction moves to a target it no longer has.
                Step::Drive(_)
                    if active.revoked.is_some() && active.controller.phase() != Phase::Ramp =>
                {
                    return Ok(Progress::Complete);
                }
                Step::Drive(command) => {
                    self.write(command).await?;
                    return Ok(Progress::Running);
                }
                Step::Finished(outcome) => {
                    let _ = self.events.send(MotionEvent::SegmentFinished {
                        index: active.index,
                        outcome,
                    });
                    tracing::info!(index = active.index, residual = ?outcome.residual(), settled = outcome.settled, "segment done");
                    active.outcomes.push(outcome);
                    active.index += 1;
                    // A plan braking for a controlled stop ends with the segment it braked in.
                    if active.index == active.plan.segments.len() || active.revoked.is_some() {
                        return Ok(Progress::Complete);
                    }
                    // Start the next segment on this same sample: no sample is wasted.
                    self.begin_segment(active, sample);
                }
            }
        }
    }

    /// Writes a command; a failure is reported to the watchdog and fails the plan.
    async fn write(&mut self, command: WheelPair<DriveCommand>) -> Result<(), MotionError> {
        self.write_started = Some(Instant::now());
        self.trace.command = Some(command.map(DriveCommand::fraction));
        match self.motors.command(command).await {
            Ok(()) => {
                self.drives_answer();
                self.publish(|s| s.command = command);
                Ok(())
            }
            Err(error) => {
                let fault = Fault::Backend(error);
                self.drives_fail(&fault);
                Err(MotionError::Fault(fault))
            }
        }
    }

    fn drives_answer(&mut self) {
        self.checks
            .condition
            .send_if_modified(|c| c.take().is_some());
    }

    /// Records that the drives refused a command; the first refusal is reported.
    fn drives_fail(&mut self, fault: &Fault) {
        let first = self.checks.condition.borrow().is_none();
        self.checks.condition.send_replace(Some(fault.clone()));
        if first {
            self.faults.report(fault.clone());
        }
    }

    /// Commands zero without announcing it (used on every sample while stopped).
    async fn stop_motors_quietly(&mut self) {
        self.write_started = Some(Instant::now());
        self.trace.command = Some(WheelPair::splat(0.0));
        match self.motors.stop().await {
            Ok(()) => self.drives_answer(),
            Err(error) => self.drives_fail(&Fault::Backend(error)),
        }
        self.checks.stall.reset();
    }

    async fn stop_motors(&mut self, reason: &str) {
        self.write_started = Some(Instant::now());
        self.trace.command = Some(WheelPair::splat(0.0));
        if let Err(error) = self.motors.stop().await {
            tracing::error!(%error, reason, "stopping the motors failed");
            self.drives_fail(&Fault::Backend(error));
        } else {
            self.drives_answer();
        }
        self.checks.stall.reset();
        self.status
            .send_modify(|s| s.command = WheelPair::splat(DriveCommand::STOP));
        let _ = self.events.send(MotionEvent::Stopped {
            reason: reason.to_string(),
        });
    }

    /// The stage is ending: motors stopped, any plan failed as `Stopped`.
    async fn shut_down(&mut self, reason: &str) {
        self.stop_motors(reason).await;
        self.abort(MotionError::Stopped);
    }

    fn abort(&mut self, error: MotionError) {
        if let Some(active) = self.active.take() {
            let _ = active.reply.send(Err(error));
        }
        self.set_idle();
    }

    /// Updates the status. Its readers only ever borrow the latest value (the handle offers no
    /// subscription), so nobody is woken: the command changes every sample, and waking would
    /// cost the control loop for nothing.
    fn publish(&self, update: impl FnOnce(&mut MotionStatus)) {
        self.status.send_if_modified(|status| {
            update(status);
            false
        });
    }

    fn set_idle(&mut self) {
        self.active = None;
        self.publish(|s| s.state = MotionState::Idle);
    }
}
