//! The motion authority's actor: runs the [`MotionAuthority`] and carries out what it decides.
//!
//! Every interface's stop, pause, resume and reset, every manual lease (the gamepad, the web
//! app's on-screen joystick, any later one) and every home fix someone asks for come here as
//! requests; the watchdog's latch, the home fixes' outcomes and the joystick's events come as
//! what this actor watches. It publishes two things: the [`Permit`] (read by the motion stage
//! before every command, and by the [`PlanGate`]s that plans go through) and an
//! [`AuthorityView`] (read by the mission queue, the API, the fleet client).
//!
//! On every event the permit is published *first* — the motion stage stops the motors as soon as
//! it sees it — then the log line, then the stops that survive a restart are written
//! ([`StopStore`]), and only then is the request answered: an answered e-stop is on disk.

use super::motion::{MotionError, MotionHandle, PlanOutcome};
use super::relocaliser::{FixEvent, FixReport, Prior, RelocaliserHandle};
use super::watchdog::{ResetRefused, WatchdogHandle};
use super::{Fault, Safety};
use crate::authority::{
    Action, Away, Claim, DurableStops, Event, Latch, Lease, MotionAuthority, Owner, Permit,
    PoseTrust, Protective, Refused, StopStyle,
};
use crate::hal::Joystick;
use crate::joystick::{JoystickIntent, JoystickMapper};
use crate::mode::Mode;
use crate::planner::Plan;
use serde::Serialize;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio::task::JoinHandle;
use tokio::time::Instant;

/// Where the stops that survive a restart are kept.
pub trait StopStore: Send + 'static {
    /// Writes `stops` whole and durably before returning.
    fn save(&mut self, stops: &DurableStops) -> std::io::Result<()>;
}

/// Why a request to the authority was not carried out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AuthorityError {
    #[error(transparent)]
    Refused(#[from] Refused),
    /// Carried out, but the stops could not be written: held in memory only (and the robot is
    /// under a protective stop for it).
    #[error("carried out, but it could not be stored: {0}")]
    NotStored(String),
    /// "At home" cannot be honoured on this robot: no range finder can fix its pose.
    #[error("the home fix is unavailable: {0}")]
    FixUnavailable(String),
    #[error("the motion authority is not running")]
    Stopped,
}

/// Why an "at home" re-localisation gave no fix.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AtHomeError {
    #[error(transparent)]
    Refused(#[from] AuthorityError),
    /// The fix failed: the robot is lost.
    #[error("re-localisation failed: {0}")]
    Failed(String),
    /// Not finished within the wait; it goes on, and the status shows its outcome.
    #[error(
        "the re-localisation did not finish within {} s; it goes on, and the status's `position` and `control` show its outcome",
        .0.as_secs_f64()
    )]
    TimedOut(Duration),
}

/// Everything the authority holds, as the rest of the runtime reads it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AuthorityView {
    pub permit: Permit,
    pub estop: Option<Latch>,
    pub protective: Option<Protective>,
    pub pause: Option<Latch>,
    /// Why the missions wait for a person's resume (`None`: armed).
    pub waiting: Option<String>,
    pub pose: PoseTrust,
    /// When the pose's trust last changed (wall-clock ms).
    pub pose_since_ms: u64,
    pub manual: bool,
    pub lease: Option<Lease>,
    pub relocalising: bool,
    /// Why the missions do not move now, most pressing first (`None`: they may).
    pub missions_held_by: Option<String>,
    /// Who drives, in the older one-word form the API's `control` gives.
    pub control: Mode,
}

impl AuthorityView {
    /// The view of `machine` as it stands.
    pub fn of(machine: &MotionAuthority) -> Self {
        let lost = match machine.pose() {
            PoseTrust::Unknown { reason, .. } => Some(reason.clone()),
            PoseTrust::Trusted { .. } => None,
        };
        let stopped = machine
            .estop()
            .map(|e| format!("emergency stop requested: {}", e.reason))
            .or_else(|| machine.protective().map(|p| p.latch.reason.clone()));
        let control = if let Some(fault) = stopped {
            Mode::StoppedOnFault { fault, lost }
        } else if machine.fixing() {
            Mode::Relocalising
        } else if machine.manual() {
            Mode::Manual {
                lost: lost.is_some(),
            }
        } else if let Some(reason) = lost {
            Mode::Lost { reason }
        } else {
            Mode::Autonomous
        };
        AuthorityView {
            permit: machine.permit().clone(),
            estop: machine.estop().cloned(),
            protective: machine.protective().cloned(),
            pause: machine.pause().cloned(),
            waiting: machine.waiting().map(str::to_string),
            pose: machine.pose().clone(),
            pose_since_ms: machine.pose_since_ms(),
            manual: machine.manual(),
            lease: machine.lease().cloned(),
            relocalising: machine.fixing(),
            missions_held_by: machine.missions_held_by(),
            control,
        }
    }

    /// Whether the missions may move now.
    pub fn missions_may_move(&self) -> bool {
        self.missions_held_by.is_none()
    }
}

type Reply = oneshot::Sender<Result<(), AuthorityError>>;

enum Request {
    Event(Event, Reply),
    Resume {
        by: String,
        reply: Reply,
    },
    Reset {
        by: String,
        reply: Reply,
    },
    /// Drive manually as `owner`: press (or take over) if not holding the lease, then steer.
    /// `lease`: the press holds this long unless renewed (an on-screen joystick); `None`: until
    /// let go (a device whose release is an event).
    Drive {
        owner: Owner,
        left_mm_s: f64,
        right_mm_s: f64,
        take_over: bool,
        lease: Option<Duration>,
        reply: Reply,
    },
    LetGo {
        owner: Owner,
        reply: Reply,
    },
}

/// Plans into the motion stage, under the authority's permit, as one kind of source: each plan
/// is granted the permit's current epoch, and the motion stage refuses it if that is not the
/// epoch in force or the permit does not let this kind move.
#[derive(Debug, Clone)]
pub struct PlanGate {
    motion: MotionHandle,
    permit: watch::Receiver<Permit>,
    claim: Claim,
}

impl PlanGate {
    pub fn new(motion: MotionHandle, permit: watch::Receiver<Permit>, claim: Claim) -> Self {
        PlanGate {
            motion,
            permit,
            claim,
        }
    }

    /// Runs a plan to its end. Dropping the returned future aborts the plan and stops the robot.
    pub async fn execute(&self, plan: Plan) -> Result<PlanOutcome, MotionError> {
        let epoch = {
            let permit = self.permit.borrow();
            if !permit.allows(self.claim, permit.epoch) {
                return Err(MotionError::NotPermitted(permit.because.clone()));
            }
            permit.epoch
        };
        self.motion.execute(plan, self.claim, epoch).await
    }

    /// The motion stage behind the gate (its status and events).
    pub fn motion(&self) -> &MotionHandle {
        &self.motion
    }

    /// The same gate for another kind of source.
    pub fn as_claim(&self, claim: Claim) -> PlanGate {
        PlanGate {
            claim,
            ..self.clone()
        }
    }
}

#[derive(Debug, Clone)]
pub struct AuthorityHandle {
    view: watch::Receiver<AuthorityView>,
    permit: watch::Receiver<Permit>,
    requests: mpsc::Sender<Request>,
    relocaliser: RelocaliserHandle,
}

impl AuthorityHandle {
    pub fn view(&self) -> AuthorityView {
        self.view.borrow().clone()
    }

    pub fn subscribe(&self) -> watch::Receiver<AuthorityView> {
        self.view.clone()
    }

    pub fn permit(&self) -> watch::Receiver<Permit> {
        self.permit.clone()
    }

    /// Who drives, in the one-word form.
    pub fn mode(&self) -> Mode {
        self.view.borrow().control.clone()
    }

    async fn ask(&self, request: impl FnOnce(Reply) -> Request) -> Result<(), AuthorityError> {
        let (reply, rx) = oneshot::channel();
        self.requests
            .send(request(reply))
            .await
            .map_err(|_| AuthorityError::Stopped)?;
        rx.await.map_err(|_| AuthorityError::Stopped)?
    }

    async fn event(&self, event: Event) -> Result<(), AuthorityError> {
        self.ask(|reply| Request::Event(event, reply)).await
    }

    /// An e-stop: motors to zero now, latched until a reset. Answered once it is stored.
    pub async fn estop(
        &self,
        reason: impl Into<String>,
        by: impl Into<String>,
    ) -> Result<(), AuthorityError> {
        self.event(Event::EStop {
            reason: reason.into(),
            by: by.into(),
        })
        .await
    }

    /// A pause: the missions stop now at the configured deceleration and hold until a resume.
    pub async fn pause(
        &self,
        reason: impl Into<String>,
        by: impl Into<String>,
    ) -> Result<(), AuthorityError> {
        self.event(Event::Pause {
            reason: reason.into(),
            by: by.into(),
        })
        .await
    }

    /// A person's "go on": lifts the pause and a protective stop whose cause is gone, and arms
    /// the missions. Refused under an e-stop (reset it first) and while the pose is unknown.
    pub async fn resume(&self, by: impl Into<String>) -> Result<(), AuthorityError> {
        let by = by.into();
        self.ask(|reply| Request::Resume { by, reply }).await
    }

    /// Clears the e-stop and a protective stop whose cause is gone; nothing moves until a resume.
    pub async fn reset(&self, by: impl Into<String>) -> Result<(), AuthorityError> {
        let by = by.into();
        self.ask(|reply| Request::Reset { by, reply }).await
    }

    /// The robot stopped itself for a cause outside the watchdog (the mission store cannot
    /// write): a protective stop, braking along the path.
    pub async fn protective_stop(
        &self,
        reason: impl Into<String>,
        by: impl Into<String>,
    ) -> Result<(), AuthorityError> {
        self.event(Event::Protective {
            reason: reason.into(),
            by: by.into(),
            style: StopStyle::Controlled,
            contact: None,
        })
        .await
    }

    /// A mission failed: the missions pause until a person resumes.
    pub async fn mission_failed(&self, reason: impl Into<String>) -> Result<(), AuthorityError> {
        self.event(Event::MissionFailed {
            reason: reason.into(),
        })
        .await
    }

    /// Someone confirmed where the robot is (after the odometer took the pose).
    pub async fn pose_confirmed(&self, by: impl Into<String>) -> Result<(), AuthorityError> {
        self.event(Event::PoseConfirmed { by: by.into() }).await
    }

    /// Gives manual control back to the missions (refused while the pose is not trusted).
    pub async fn give_back(&self, by: impl Into<String>) -> Result<(), AuthorityError> {
        self.event(Event::GiveBack { by: by.into() }).await
    }

    /// "At home now": re-localise (the result arrives as a change of the view).
    pub async fn at_home(&self, by: impl Into<String>) -> Result<(), AuthorityError> {
        if let Some(reason) = self.relocaliser.unavailable() {
            return Err(AuthorityError::FixUnavailable(reason.to_string()));
        }
        self.event(Event::AtHome { by: by.into() }).await
    }

    /// "At home now", and waits (at most `bound`) for the fix's outcome.
    pub async fn at_home_and_wait(
        &self,
        by: impl Into<String>,
        bound: Duration,
    ) -> Result<FixReport, AtHomeError> {
        // Subscribed before asking, so the outcome cannot slip past.
        let mut fixes = self.relocaliser.subscribe();
        self.at_home(by).await?;
        let outcome = async {
            loop {
                match fixes.recv().await {
                    Ok(FixEvent::Succeeded(report)) => return Ok(report),
                    Ok(FixEvent::Failed { reason }) => return Err(AtHomeError::Failed(reason)),
                    Ok(FixEvent::Interrupted { reason }) => {
                        return Err(AtHomeError::Failed(format!("interrupted: {reason}")));
                    }
                    Ok(FixEvent::Started) | Err(broadcast::error::RecvError::Lagged(_)) => {}
                    Err(broadcast::error::RecvError::Closed) => {
                        return Err(AtHomeError::Refused(AuthorityError::Stopped));
                    }
                }
            }
        };
        tokio::time::timeout(bound, outcome)
            .await
            .unwrap_or(Err(AtHomeError::TimedOut(bound)))
    }

    /// Drives manually as `owner` at these wheel speeds (mm/s): takes the lease if free (or,
    /// with `take_over`, from whoever holds it), for `lease` unless renewed by the next call.
    pub async fn drive(
        &self,
        owner: Owner,
        left_mm_s: f64,
        right_mm_s: f64,
        take_over: bool,
        lease: Option<Duration>,
    ) -> Result<(), AuthorityError> {
        self.ask(|reply| Request::Drive {
            owner,
            left_mm_s,
            right_mm_s,
            take_over,
            lease,
            reply,
        })
        .await
    }

    /// `owner`'s dead-man let go: stop now (refused if it does not hold the lease).
    pub async fn let_go(&self, owner: Owner) -> Result<(), AuthorityError> {
        self.ask(|reply| Request::LetGo { owner, reply }).await
    }
}

/// What the authority starts from, made before the motion stage so that the motion stage can
/// watch the permit from its first sample.
pub struct AuthoritySeed {
    machine: MotionAuthority,
    permit: watch::Sender<Permit>,
}

impl AuthoritySeed {
    /// The machine after a start (a fresh one, or one restored from the stops kept), and the
    /// permit the motion stage watches.
    pub fn new(machine: MotionAuthority) -> (Self, watch::Receiver<Permit>) {
        let (permit, rx) = watch::channel(machine.permit().clone());
        (AuthoritySeed { machine, permit }, rx)
    }
}

/// The devices and actors the authority works with.
pub struct AuthorityParts {
    pub motion: MotionHandle,
    pub watchdog: WatchdogHandle,
    pub relocaliser: RelocaliserHandle,
    /// The joystick and how its events map; `None`: no joystick.
    pub joystick: Option<(Box<dyn Joystick>, JoystickMapper)>,
    /// Where the stops are kept across a restart; `None`: in memory only.
    pub store: Option<Box<dyn StopStore>>,
    /// Each bumper switch's bearing (radians from the heading, counter-clockwise): which way the
    /// robot may back off a contact.
    pub bumper_bearings_rad: Vec<f64>,
}

/// Wall-clock milliseconds since the Unix epoch, for the times people read on a stop.
pub fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

struct AuthorityActor {
    machine: MotionAuthority,
    permit: watch::Sender<Permit>,
    view: watch::Sender<AuthorityView>,
    motion: MotionHandle,
    watchdog: WatchdogHandle,
    relocaliser: RelocaliserHandle,
    store: Option<Box<dyn StopStore>>,
    bearings: Vec<f64>,
    /// An on-screen lease's end unless renewed: whose, and when.
    lease_ends: Option<(Owner, Instant)>,
}

pub fn spawn_authority(
    seed: AuthoritySeed,
    parts: AuthorityParts,
) -> (AuthorityHandle, JoinHandle<()>) {
    let AuthorityParts {
        motion,
        watchdog,
        relocaliser,
        joystick,
        store,
        bumper_bearings_rad,
    } = parts;
    let AuthoritySeed { machine, permit } = seed;
    let (view_tx, view_rx) = watch::channel(AuthorityView::of(&machine));
    let (request_tx, mut requests) = mpsc::channel::<Request>(16);
    let (intent_tx, mut intents) = mpsc::channel::<JoystickIntent>(64);
    let reader =
        joystick.map(|(device, mapper)| tokio::spawn(read_joystick(device, mapper, intent_tx)));
    let mut fixes = relocaliser.subscribe();
    let mut safety = watchdog.subscribe();
    let handle = AuthorityHandle {
        view: view_rx,
        permit: permit.subscribe(),
        requests: request_tx,
        relocaliser: relocaliser.clone(),
    };
    let mut actor = AuthorityActor {
        machine,
        permit,
        view: view_tx,
        motion,
        watchdog,
        relocaliser,
        store,
        bearings: bumper_bearings_rad,
        lease_ends: None,
    };
    let task = tokio::spawn(async move {
        let _reader = reader.map(AbortOnDrop);
        // A fault latched before this actor started is a protective stop from its first moment.
        let latched = safety.borrow_and_update().clone();
        actor.on_safety(latched).await;
        loop {
            let lease_end = actor.lease_ends.as_ref().map(|(_, at)| *at);
            tokio::select! {
                biased;
                changed = safety.changed() => {
                    if changed.is_err() {
                        break;
                    }
                    let now = safety.borrow_and_update().clone();
                    actor.on_safety(now).await;
                }
                request = requests.recv() => match request {
                    Some(request) => actor.on_request(request).await,
                    None => break,
                },
                intent = intents.recv(), if !intents.is_closed() => {
                    if let Some(intent) = intent {
                        actor.on_joystick(intent).await;
                    }
                }
                () = sleep_until(lease_end) => {
                    if let Some((owner, _)) = actor.lease_ends.take() {
                        tracing::info!(%owner, "on-screen lease ran out: stopping");
                        let _ = actor.apply(Event::LetGo { owner }).await;
                        actor.motion.stop_manual();
                    }
                }
                fix = fixes.recv() => match fix {
                    Ok(FixEvent::Started) => { let _ = actor.apply(Event::FixStarted).await; }
                    Ok(FixEvent::Succeeded(_)) => { let _ = actor.apply(Event::FixSucceeded).await; }
                    Ok(FixEvent::Failed { reason }) => {
                        let _ = actor.apply(Event::FixFailed { reason }).await;
                    }
                    Ok(FixEvent::Interrupted { .. }) => {
                        let _ = actor.apply(Event::FixInterrupted).await;
                    }
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        tracing::warn!(missed = n, "fix events lagged");
                    }
                    Err(broadcast::error::RecvError::Closed) => break,
                },
            }
        }
        actor.motion.stop_manual();
    });
    (handle, task)
}

async fn sleep_until(at: Option<Instant>) {
    match at {
        Some(at) => tokio::time::sleep_until(at).await,
        None => std::future::pending().await,
    }
}

impl AuthorityActor {
    /// Applies `event`: the permit goes out first, then the log line, then the stops are stored.
    async fn apply(&mut self, event: Event) -> Result<(), AuthorityError> {
        let durable_before = self.machine.durable();
        let epoch_before = self.machine.permit().epoch;
        let described = describe(&event);
        let actions = self.machine.on(event, now_ms());
        self.publish();
        let actions = match actions {
            Ok(actions) => actions,
            Err(refused) => {
                tracing::info!(%refused, event = described, "refused");
                return Err(refused.into());
            }
        };
        let permit = self.machine.permit();
        if permit.epoch != epoch_before {
            tracing::info!(mover = ?permit.mover, because = %permit.because, "permit");
        }
        for action in actions {
            match action {
                Action::Relocalise => {
                    // Someone says the robot is at home: the fix is checked against the home
                    // pose. Its outcome comes back as a fix event; this actor stays responsive.
                    let relocaliser = self.relocaliser.clone();
                    tokio::spawn(async move {
                        let _ = relocaliser.relocalise(Prior::Home).await;
                    });
                }
            }
        }
        let durable = self.machine.durable();
        if durable != durable_before {
            self.store(durable).await?;
        }
        Ok(())
    }

    /// Writes the stops; a store that fails is itself a protective stop (held in memory).
    async fn store(&mut self, stops: DurableStops) -> Result<(), AuthorityError> {
        let Some(mut store) = self.store.take() else {
            return Ok(());
        };
        let written = tokio::task::spawn_blocking(move || {
            let result = store.save(&stops);
            (store, result)
        })
        .await;
        let error = match written {
            Ok((store, result)) => {
                self.store = Some(store);
                match result {
                    Ok(()) => return Ok(()),
                    Err(e) => e.to_string(),
                }
            }
            Err(e) => format!("the store's writer ended: {e}"),
        };
        tracing::error!(%error, "the stops could not be stored");
        let _ = self.machine.on(
            Event::Protective {
                reason: format!("the stop state could not be stored: {error}"),
                by: "the stop store".into(),
                style: StopStyle::Controlled,
                contact: None,
            },
            now_ms(),
        );
        self.publish();
        Err(AuthorityError::NotStored(error))
    }

    fn publish(&self) {
        let permit = self.machine.permit();
        self.permit.send_if_modified(|p| {
            let changed = p != permit;
            if changed {
                *p = permit.clone();
            }
            changed
        });
        let view = AuthorityView::of(&self.machine);
        self.view.send_if_modified(|v| {
            let changed = *v != view;
            if changed {
                *v = view;
            }
            changed
        });
    }

    async fn on_safety(&mut self, safety: Safety) {
        let Safety::Faulted { fault, .. } = safety else {
            // Cleared: only a reset or resume here clears the watchdog, and it has already
            // cleared the protective stop with it.
            return;
        };
        let contact = match &fault {
            Fault::Bumper { switches } => Some(Away::from_bearings(
                switches
                    .closed()
                    .filter_map(|i| self.bearings.get(i as usize).copied()),
            )),
            _ => None,
        };
        let _ = self
            .apply(Event::Protective {
                reason: fault.to_string(),
                by: "the watchdog".into(),
                style: StopStyle::Now,
                contact,
            })
            .await;
    }

    /// A resume or a reset: tried first as if the watchdog's latch could be cleared, so that a
    /// refusal for another reason (an e-stop, the pose) leaves the watchdog latched.
    async fn clearing(
        &mut self,
        make: impl Fn(Result<(), String>) -> Event,
    ) -> Result<(), AuthorityError> {
        let mut trial = self.machine.clone();
        trial.on(make(Ok(())), now_ms())?;
        let clear = if self.machine.protective().is_some() {
            watchdog_clear(&self.watchdog.clone()).await
        } else {
            Ok(())
        };
        self.apply(make(clear)).await
    }

    async fn on_request(&mut self, request: Request) {
        match request {
            Request::Event(event, reply) => {
                let _ = reply.send(self.apply(event).await);
            }
            Request::Resume { by, reply } => {
                let result = self
                    .clearing(|protective_clear| Event::Resume {
                        by: by.clone(),
                        protective_clear,
                    })
                    .await;
                let _ = reply.send(result);
            }
            Request::Reset { by, reply } => {
                let result = self
                    .clearing(|protective_clear| Event::Reset {
                        by: by.clone(),
                        protective_clear,
                    })
                    .await;
                let _ = reply.send(result);
            }
            Request::Drive {
                owner,
                left_mm_s,
                right_mm_s,
                take_over,
                lease,
                reply,
            } => {
                let result = self
                    .drive(owner, left_mm_s, right_mm_s, take_over, lease)
                    .await;
                let _ = reply.send(result);
            }
            Request::LetGo { owner, reply } => {
                if self.lease_ends.as_ref().is_some_and(|(o, _)| *o == owner) {
                    self.lease_ends = None;
                }
                let result = self.apply(Event::LetGo { owner }).await;
                if result.is_ok() {
                    self.motion.stop_manual();
                }
                let _ = reply.send(result);
            }
        }
    }

    async fn drive(
        &mut self,
        owner: Owner,
        left_mm_s: f64,
        right_mm_s: f64,
        take_over: bool,
        lease: Option<Duration>,
    ) -> Result<(), AuthorityError> {
        if self.machine.may_steer(&owner).is_err() {
            self.apply(Event::Press {
                owner: owner.clone(),
                take_over,
            })
            .await?;
        }
        self.machine.may_steer(&owner)?;
        self.motion
            .drive_manual(self.machine.permit().epoch, left_mm_s, right_mm_s);
        if let Some(lease) = lease {
            self.lease_ends = Some((owner, Instant::now() + lease));
        }
        Ok(())
    }

    async fn on_joystick(&mut self, intent: JoystickIntent) {
        let result = match intent {
            JoystickIntent::Press => {
                self.apply(Event::Press {
                    owner: Owner::Gamepad,
                    take_over: true,
                })
                .await
            }
            JoystickIntent::LetGo => {
                let result = self
                    .apply(Event::LetGo {
                        owner: Owner::Gamepad,
                    })
                    .await;
                self.motion.stop_manual();
                result
            }
            JoystickIntent::Stick {
                left_mm_s,
                right_mm_s,
            } => {
                // A stick without the dead-man (or after a stop, before it is pressed again)
                // drives nothing.
                if self.machine.may_steer(&Owner::Gamepad).is_ok() {
                    self.motion
                        .drive_manual(self.machine.permit().epoch, left_mm_s, right_mm_s);
                }
                Ok(())
            }
            JoystickIntent::AtHome => match self.relocaliser.unavailable() {
                Some(reason) => Err(AuthorityError::FixUnavailable(reason.to_string())),
                None => {
                    self.apply(Event::AtHome {
                        by: "the gamepad".into(),
                    })
                    .await
                }
            },
            JoystickIntent::GiveBack => {
                self.apply(Event::GiveBack {
                    by: "the gamepad".into(),
                })
                .await
            }
            JoystickIntent::Reset => {
                self.clearing(|protective_clear| Event::Reset {
                    by: "the gamepad".into(),
                    protective_clear,
                })
                .await
            }
        };
        if let Err(e) = result {
            tracing::warn!(error = %e, "gamepad request refused");
        }
    }
}

/// Whether the watchdog's latch can be cleared: its reset (which clears it) succeeded, or
/// nothing is latched there.
async fn watchdog_clear(watchdog: &WatchdogHandle) -> Result<(), String> {
    if watchdog.safety().fault().is_none() {
        return Ok(());
    }
    watchdog.reset().await.map_err(|e| match e {
        ResetRefused::CauseStillPresent(fault) => fault.to_string(),
        ResetRefused::Stopped => "the watchdog is not running".into(),
    })
}

/// An event in a few words for a refusal's log line.
fn describe(event: &Event) -> &'static str {
    match event {
        Event::EStop { .. } => "e-stop",
        Event::Protective { .. } => "protective stop",
        Event::Pause { .. } => "pause",
        Event::Resume { .. } => "resume",
        Event::Reset { .. } => "reset",
        Event::Press { .. } => "dead-man pressed",
        Event::LetGo { .. } => "dead-man let go",
        Event::GiveBack { .. } => "give control back",
        Event::AtHome { .. } => "at home",
        Event::FixStarted => "fix started",
        Event::FixSucceeded => "fix succeeded",
        Event::FixFailed { .. } => "fix failed",
        Event::FixInterrupted => "fix interrupted",
        Event::PoseConfirmed { .. } => "pose confirmed",
        Event::MissionFailed { .. } => "mission failed",
    }
}

/// Reads the joystick and forwards what its events mean. A device error ends the reader after
/// reporting the dead-man released (the robot stops).
async fn read_joystick(
    mut device: Box<dyn Joystick>,
    mut mapper: JoystickMapper,
    intents: mpsc::Sender<JoystickIntent>,
) {
    loop {
        let event = match device.next_event().await {
            Ok(event) => event,
            Err(error) => {
                tracing::warn!(%error, "joystick lost");
                crate::hal::JoystickEvent::Disconnected
            }
        };
        let gone = event == crate::hal::JoystickEvent::Disconnected;
        if let Some(intent) = mapper.on(event)
            && intents.send(intent).await.is_err()
        {
            return;
        }
        if gone {
            tracing::warn!("joystick disconnected");
            return;
        }
    }
}

/// Aborts the joystick reader with the actor.
struct AbortOnDrop(JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}
