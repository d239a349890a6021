//! The motion authority: the one place that decides who may move the robot now.
//!
//! Every source of motion — the mission queue (and through it VDA 5050 orders and spoken
//! requests), a home fix someone asked for, the gamepad, an on-screen joystick, any interface
//! added later — asks here, and every way to stop the robot ends here. The machine is pure: it
//! takes an [`Event`], answers it (or refuses it, saying why) and derives one [`Permit`]: who may
//! command motion now ([`Mover`]), under which *epoch*. The motion stage (the single writer to the
//! motors) takes a plan or a manual setpoint only with the current epoch and only from the permit's
//! mover ([`Permit::allows`]), and ends everything begun under an older epoch the way the permit
//! says ([`StopStyle`]). So a stale request can never move the robot, and two sources can never
//! move it at once.
//!
//! # The three stops
//!
//! * **e-stop** — motors to zero now; latched, kept across a restart, cleared only by a reset.
//! * **protective stop** — the robot stopped itself: a bumper, a fault the watchdog latched, a
//!   store that cannot write. Latched until its cause is gone and a person resumes (or resets);
//!   kept across a restart. With a bumper closed, the lease holder may back away from the contact
//!   at creep speed ([`Mover::Recovery`]).
//! * **pause** — a controlled stop at the configured deceleration, now (not at the end of the
//!   leg); held, kept across a restart; a resume continues the same mission, re-planned from
//!   where the robot stands.
//!
//! # Restart needs a person
//!
//! Any stop, a lost pose, a take-over and a restart *disarm* the missions: they wait for a
//! person's resume (the patient's Continue, a caregiver's Resume, the fleet's `stopPause`) or for
//! manual control to be given back. A reset, a pose confirmation or a successful home fix never
//! starts motion by itself. Manual driving needs a dead-man pressed *after* the stop: one held
//! through a stop drives nothing until it is let go and pressed again.
//!
//! The table of every interface's stop is in the book (`docs/book/src/stops.md`).

use serde::{Deserialize, Serialize};

/// Who holds (or asks for) the manual lease: exclusive, one at a time.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(tag = "kind", content = "id", rename_all = "kebab-case")]
pub enum Owner {
    /// The gamepad at the robot. Pressing its dead-man takes the lease from anyone: a person is
    /// standing at the robot with it in hand.
    Gamepad,
    /// One web page (a browser tab), by the id the page made when it loaded.
    Screen(String),
    /// A program driving over another interface (a velocity topic, say), by its name.
    Remote(String),
}

impl std::fmt::Display for Owner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Owner::Gamepad => f.write_str("the gamepad"),
            Owner::Screen(id) => write!(f, "the on-screen joystick of a device ({id})"),
            Owner::Remote(name) => write!(f, "{name}"),
        }
    }
}

/// A stop as held: why, who asked, and when (wall-clock ms, for people to read).
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Latch {
    pub reason: String,
    pub by: String,
    pub since_ms: u64,
}

/// How motion begun under an older epoch ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StopStyle {
    /// Zero command at once (IEC 60204-1 stop category 0 as far as software goes: the drives'
    /// own braking stops the wheels). An e-stop, and a fault after which the loop's feedback
    /// cannot be trusted.
    Now,
    /// Decelerate along the path at the configured deceleration, then zero (category 1/2): a
    /// pause, a protective stop whose loop still works.
    Controlled,
}

/// Which way the robot may back off a contact.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Away {
    /// The contact is behind: drive forwards.
    Forward,
    /// The contact is in front: reverse.
    Reverse,
}

impl Away {
    /// The away direction for contacts at these bearings (radians from the heading,
    /// counter-clockwise): reverse when every contact is in front, forwards when every one is
    /// behind, none when a contact is at the side or they are on both sides (a straight move
    /// would push into one of them).
    pub fn from_bearings(bearings_rad: impl IntoIterator<Item = f64>) -> Option<Away> {
        /// cos 75°: a contact within 15° of the side is at the side.
        const SIDE: f64 = 0.2588;
        let mut front = false;
        let mut rear = false;
        let mut any = false;
        for b in bearings_rad {
            any = true;
            let c = b.cos();
            if c > SIDE {
                front = true;
            } else if c < -SIDE {
                rear = true;
            } else {
                return None;
            }
        }
        match (any, front, rear) {
            (true, true, false) => Some(Away::Reverse),
            (true, false, true) => Some(Away::Forward),
            _ => None,
        }
    }
}

/// A protective stop.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Protective {
    #[serde(flatten)]
    pub latch: Latch,
    pub style: StopStyle,
    /// A bumper contact: which way the robot may back off it (`None`: no straight way).
    pub contact: Option<Option<Away>>,
    /// Counted per protective stop: the motion stage's recovery budget belongs to one stop.
    pub serial: u64,
}

/// Whether the pose is trusted.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(tag = "pose", rename_all = "kebab-case")]
pub enum PoseTrust {
    Trusted {
        by: String,
    },
    Unknown {
        reason: String,
        /// Unknown because the runtime restarted after the robot had moved (not because a fix
        /// failed): the pose may well be right, it is just not known to be.
        #[serde(default)]
        restarted: bool,
    },
}

/// Who may command motion now.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize)]
#[serde(tag = "mover", rename_all = "kebab-case")]
pub enum Mover {
    Nobody,
    /// The mission queue's plans (and the home fixes of its missions).
    Missions,
    /// The home fix a person asked for ("at home now"): the relocaliser's turns.
    Fix,
    /// The lease holder, with the dead-man held.
    Manual {
        owner: Owner,
    },
    /// The lease holder backing away from a bumper contact under a protective stop: straight,
    /// `away`, at creep speed, for a bounded distance per protective stop (`stop`).
    Recovery {
        owner: Owner,
        away: Away,
        stop: u64,
    },
}

/// What a request to the motion stage claims to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Claim {
    /// A plan from the missions.
    MissionPlan,
    /// A plan from a home fix someone asked for.
    FixPlan,
    /// A manual setpoint.
    Manual,
}

/// Who may move now, under which epoch. Published by the authority's actor; the motion stage
/// reads it before every command.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize)]
pub struct Permit {
    /// Changes whenever the mover does; requests carry the epoch they were granted under.
    pub epoch: u64,
    pub mover: Mover,
    /// How motion under the previous epochs ends.
    pub ending: StopStyle,
    /// Why the previous epoch ended: what a plan it revoked fails with.
    pub because: String,
    /// An e-stop or a protective stop is latched: the motion stage commands zero on every sample
    /// (a drive that lost one message stops anyway), except a contact recovery's creep.
    pub latched: bool,
}

impl Permit {
    /// Whether a request of kind `claim`, granted under `epoch`, may move the robot now. The motion
    /// stage's one rule.
    pub fn allows(&self, claim: Claim, epoch: u64) -> bool {
        epoch == self.epoch
            && matches!(
                (claim, &self.mover),
                (Claim::MissionPlan, Mover::Missions)
                    | (Claim::FixPlan, Mover::Fix)
                    | (Claim::Manual, Mover::Manual { .. } | Mover::Recovery { .. })
            )
    }

    /// The first permit: nobody moves until the authority has decided.
    pub fn initial() -> Permit {
        Permit {
            epoch: 0,
            mover: Mover::Nobody,
            ending: StopStyle::Now,
            because: "starting".into(),
            latched: false,
        }
    }
}

/// Everything that can happen to the authority.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// Someone pressed an e-stop (STOP on a screen, `bedside estop`, a spoken "stop", …).
    EStop {
        reason: String,
        by: String,
    },
    /// The robot stopped itself: the watchdog latched a fault, the store cannot write.
    Protective {
        reason: String,
        by: String,
        style: StopStyle,
        /// `Some` for a bumper contact, with the way off it.
        contact: Option<Option<Away>>,
    },
    /// Hold the missions: a controlled stop now.
    Pause {
        reason: String,
        by: String,
    },
    /// A person says "go on". `protective_clear`: the watchdog found no cause of its latch
    /// present (its reset succeeded), or none is latched there.
    Resume {
        by: String,
        protective_clear: Result<(), String>,
    },
    /// Clear the e-stop and the protective stop (not the pause); nothing moves until a resume.
    Reset {
        by: String,
        protective_clear: Result<(), String>,
    },
    /// A dead-man pressed: take (or, with `take_over`, take over) the manual lease and drive.
    Press {
        owner: Owner,
        take_over: bool,
    },
    /// A dead-man let go (a page's lease ran out, a gamepad unplugged).
    LetGo {
        owner: Owner,
    },
    /// Give control back to the missions (and arm them: the person means "go on").
    GiveBack {
        by: String,
    },
    /// "At home now": re-localise against the home corner.
    AtHome {
        by: String,
    },
    FixStarted,
    FixSucceeded,
    FixFailed {
        reason: String,
    },
    /// A stop ended a fix before it decided: the pose stays as it was.
    FixInterrupted,
    /// Someone confirmed the pose (a caregiver, the fleet's `initPosition`).
    PoseConfirmed {
        by: String,
    },
    /// A mission failed: the queue pauses until a person resumes.
    MissionFailed {
        reason: String,
    },
}

/// Why an event was refused. Each names what to do instead.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refused {
    #[error("an emergency stop is latched ({0}): reset it first")]
    EStopLatched(String),
    #[error("a protective stop's cause is still present: {0}")]
    CausePresent(String),
    #[error("position unknown ({0}): confirm the pose or re-localise at home first")]
    PositionUnknown(String),
    #[error("driving from another device: {0} has the lease (take over to drive from here)")]
    LeaseHeld(Owner),
    /// Asked by a holder whose lease another took over: told who.
    #[error("{0} took over the joystick (take over again to drive from here)")]
    TakenOver(Owner),
    #[error("this joystick does not hold the lease{}", .0.as_ref().map(|o| format!(": {o} took over")).unwrap_or_default())]
    NotLeaseHolder(Option<Owner>),
    #[error("{0}")]
    Stopped(String),
    #[error("a re-localisation is already running")]
    AlreadyRelocalising,
    #[error("the joystick does not have control")]
    NotManual,
}

/// What the actor must do besides publishing the permit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Take the ranges at home and fix the pose (prior: the home pose).
    Relocalise,
}

/// The stops that survive a restart.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct DurableStops {
    pub estop: Option<Latch>,
    pub protective: Option<Latch>,
    pub pause: Option<Latch>,
}

impl DurableStops {
    pub fn is_empty(&self) -> bool {
        self.estop.is_none() && self.protective.is_none() && self.pause.is_none()
    }
}

/// The manual lease.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize)]
pub struct Lease {
    pub owner: Owner,
    /// The dead-man is held, pressed since the last stop.
    pub driving: bool,
    /// Whose lease this one took over, if it did: that holder is told so when it asks again.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub took_over_from: Option<Owner>,
}

/// The authority. See the module documentation for the rules.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct MotionAuthority {
    estop: Option<Latch>,
    protective: Option<Protective>,
    pause: Option<Latch>,
    /// Why the missions wait for a person's resume (`None`: armed).
    waiting: Option<String>,
    pose: PoseTrust,
    /// When the pose's trust last changed (wall-clock ms; 0 until the runtime says when it
    /// started, [`MotionAuthority::started_at`]).
    pose_since_ms: u64,
    /// Manual control: the missions are held until it is given back.
    manual: bool,
    lease: Option<Lease>,
    /// A home fix is under way (a mission's or a person's).
    fixing: bool,
    /// The fix under way is one a person asked for: its turns are [`Mover::Fix`].
    person_fix: bool,
    permit: Permit,
    protective_serial: u64,
}

/// Why a restart left the robot as it is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Restart {
    /// The store held this robot's history (missions, stops): this is a restart, not a first start.
    pub history: bool,
    /// The robot had moved on this store: the pose is unknown until confirmed or fixed.
    pub moved: bool,
}

impl Default for MotionAuthority {
    fn default() -> Self {
        Self::new()
    }
}

impl MotionAuthority {
    /// A first start: nothing held, the pose trusted (at the configured start pose), the
    /// missions armed.
    pub fn new() -> Self {
        let mut authority = MotionAuthority {
            estop: None,
            protective: None,
            pause: None,
            waiting: None,
            pose: PoseTrust::Trusted {
                by: "start: a fresh store starts at the start pose".into(),
            },
            pose_since_ms: 0,
            manual: false,
            lease: None,
            fixing: false,
            person_fix: false,
            permit: Permit::initial(),
            protective_serial: 0,
        };
        authority.update_permit(StopStyle::Now, "started");
        authority
    }

    /// After a restart: the stops the store kept are held again; with history the missions wait
    /// for a person, and if the robot had moved its pose is unknown.
    pub fn restored(stops: DurableStops, restart: &Restart) -> Self {
        let mut a = Self::new();
        a.estop = stops.estop;
        a.protective = stops.protective.map(|latch| Protective {
            latch,
            style: StopStyle::Now,
            contact: None,
            serial: 1,
        });
        a.protective_serial = u64::from(a.protective.is_some());
        a.pause = stops.pause;
        if restart.history || a.estop.is_some() || a.protective.is_some() {
            a.waiting = Some("the runtime restarted".into());
        }
        if restart.moved {
            a.pose = PoseTrust::Unknown {
                reason: "the runtime restarted after the robot had moved".into(),
                restarted: true,
            };
        }
        a.update_permit(StopStyle::Now, "restarted");
        a
    }

    pub fn permit(&self) -> &Permit {
        &self.permit
    }

    /// The runtime started at `now_ms`: the pose (trusted or not) is as of then.
    pub fn started_at(mut self, now_ms: u64) -> Self {
        self.pose_since_ms = now_ms;
        self
    }

    /// When the pose's trust last changed (wall-clock ms).
    pub fn pose_since_ms(&self) -> u64 {
        self.pose_since_ms
    }

    /// The state with its counters (the epoch, the protective stops' serial) zeroed and what only
    /// explains (why the epoch changed, why the missions wait, who trusted the pose, whose lease
    /// was taken over) blanked: two states that differ only in them decide every event alike, so a model checker
    /// explores one of them (`runtime/tests/stop_contract.rs`).
    #[doc(hidden)]
    pub fn without_counters(&self) -> Self {
        let mut state = self.clone();
        state.permit.epoch = 0;
        state.pose_since_ms = 0;
        state.permit.because.clear();
        if let Some(w) = &mut state.waiting {
            w.clear();
        }
        if let PoseTrust::Trusted { by } = &mut state.pose {
            by.clear();
        }
        // Whose lease was taken over only picks the words of a refusal, never what happens.
        if let Some(lease) = &mut state.lease {
            lease.took_over_from = None;
        }
        state.protective_serial = 0;
        if let Some(p) = &mut state.protective {
            p.serial = 0;
        }
        if let Mover::Recovery { stop, .. } = &mut state.permit.mover {
            *stop = 0;
        }
        state
    }

    pub fn durable(&self) -> DurableStops {
        DurableStops {
            estop: self.estop.clone(),
            protective: self.protective.as_ref().map(|p| p.latch.clone()),
            pause: self.pause.clone(),
        }
    }

    pub fn estop(&self) -> Option<&Latch> {
        self.estop.as_ref()
    }

    pub fn protective(&self) -> Option<&Protective> {
        self.protective.as_ref()
    }

    pub fn pause(&self) -> Option<&Latch> {
        self.pause.as_ref()
    }

    /// Why the missions wait for a person's resume, if they do.
    pub fn waiting(&self) -> Option<&str> {
        self.waiting.as_deref()
    }

    pub fn pose(&self) -> &PoseTrust {
        &self.pose
    }

    pub fn manual(&self) -> bool {
        self.manual
    }

    pub fn lease(&self) -> Option<&Lease> {
        self.lease.as_ref()
    }

    pub fn fixing(&self) -> bool {
        self.fixing
    }

    /// Why the missions do not move now, most pressing first (`None`: they may).
    pub fn missions_held_by(&self) -> Option<String> {
        if let Some(e) = &self.estop {
            return Some(format!("emergency stop ({})", e.reason));
        }
        if let Some(p) = &self.protective {
            return Some(format!("protective stop ({})", p.latch.reason));
        }
        if let Some(p) = &self.pause {
            return Some(format!("paused ({})", p.reason));
        }
        if let PoseTrust::Unknown { reason, .. } = &self.pose {
            return Some(format!(
                "position unknown ({reason}): confirm the pose or re-localise at home"
            ));
        }
        if self.fixing && self.person_fix {
            return Some("re-localising at home".into());
        }
        if self.manual {
            return Some("the joystick has control: give it back to go on".into());
        }
        self.waiting
            .as_ref()
            .map(|w| format!("waiting for a resume ({w})"))
    }

    /// Applies `event` at wall-clock `now_ms`. The permit changes (a new epoch) when the mover
    /// does.
    pub fn on(&mut self, event: Event, now_ms: u64) -> Result<Vec<Action>, Refused> {
        let pose_before = self.pose.clone();
        let result = self.apply(event, now_ms);
        if self.pose != pose_before {
            self.pose_since_ms = now_ms;
        }
        result
    }

    fn apply(&mut self, event: Event, now_ms: u64) -> Result<Vec<Action>, Refused> {
        let latch = |reason: String, by: String| Latch {
            reason,
            by,
            since_ms: now_ms,
        };
        let (style, because, actions) = match event {
            Event::EStop { reason, by } => {
                let why = format!("emergency stop: {reason}");
                self.stop_everything(&why);
                if self.estop.is_none() {
                    self.estop = Some(latch(reason, by));
                }
                (StopStyle::Now, why, Vec::new())
            }
            Event::Protective {
                reason,
                by,
                style,
                contact,
            } => {
                let why = format!("protective stop: {reason}");
                self.stop_everything(&why);
                if self.protective.is_none() {
                    self.protective_serial += 1;
                    self.protective = Some(Protective {
                        latch: latch(reason, by),
                        style,
                        contact,
                        serial: self.protective_serial,
                    });
                }
                (style, why, Vec::new())
            }
            Event::Pause { reason, by } => {
                let why = format!("paused: {reason}");
                self.disarm(&why);
                self.pause = Some(latch(reason, by));
                (StopStyle::Controlled, why, Vec::new())
            }
            Event::Resume {
                by,
                protective_clear,
            } => {
                if let Some(e) = &self.estop {
                    return Err(Refused::EStopLatched(e.reason.clone()));
                }
                if self.protective.is_some() {
                    protective_clear.map_err(Refused::CausePresent)?;
                }
                if let PoseTrust::Unknown { reason, .. } = &self.pose {
                    return Err(Refused::PositionUnknown(reason.clone()));
                }
                self.protective = None;
                self.pause = None;
                self.waiting = None;
                (StopStyle::Now, format!("resumed by {by}"), Vec::new())
            }
            Event::Reset {
                by,
                protective_clear,
            } => {
                if self.protective.is_some() {
                    protective_clear.map_err(Refused::CausePresent)?;
                }
                if self.estop.take().is_some() | self.protective.take().is_some() {
                    self.waiting = Some(format!("a stop was reset by {by}"));
                }
                (StopStyle::Now, format!("reset by {by}"), Vec::new())
            }
            Event::Press { owner, take_over } => {
                self.press(owner, take_over)?;
                let by = self.lease.as_ref().map(|l| l.owner.to_string());
                (
                    StopStyle::Now,
                    format!("taken over by {}", by.unwrap_or_default()),
                    Vec::new(),
                )
            }
            Event::LetGo { owner } => {
                match &mut self.lease {
                    Some(lease) if lease.owner == owner => lease.driving = false,
                    other => {
                        return Err(Refused::NotLeaseHolder(
                            other.as_ref().map(|l| l.owner.clone()),
                        ));
                    }
                }
                (StopStyle::Now, format!("{owner} let go"), Vec::new())
            }
            Event::GiveBack { by } => {
                if !self.manual {
                    return Err(Refused::NotManual);
                }
                if let PoseTrust::Unknown { reason, .. } = &self.pose {
                    return Err(Refused::PositionUnknown(reason.clone()));
                }
                self.manual = false;
                self.lease = None;
                self.waiting = None;
                (
                    StopStyle::Now,
                    format!("control given back by {by}"),
                    Vec::new(),
                )
            }
            Event::AtHome { by } => {
                if self.fixing {
                    return Err(Refused::AlreadyRelocalising);
                }
                if let Some(why) = self.hard_stop() {
                    return Err(Refused::Stopped(format!("{why}: reset it first")));
                }
                self.fixing = true;
                self.person_fix = true;
                // The fix takes the motion from whoever had it: once it is over, the missions
                // wait for a person (a good fix starts nothing).
                self.disarm(&format!("re-localising at home, asked by {by}"));
                if let Some(lease) = &mut self.lease {
                    lease.driving = false;
                }
                (
                    StopStyle::Now,
                    format!("re-localising at home, asked by {by}"),
                    vec![Action::Relocalise],
                )
            }
            Event::FixStarted => {
                self.fixing = true;
                (StopStyle::Now, "re-localising".into(), Vec::new())
            }
            Event::FixSucceeded => {
                self.fixing = false;
                self.person_fix = false;
                self.pose = PoseTrust::Trusted {
                    by: "the home fix".into(),
                };
                (StopStyle::Now, "re-localised".into(), Vec::new())
            }
            Event::FixFailed { reason } => {
                self.fixing = false;
                self.person_fix = false;
                let why = format!("lost: {reason}");
                self.disarm(&why);
                self.pose = PoseTrust::Unknown {
                    reason,
                    restarted: false,
                };
                (StopStyle::Now, why, Vec::new())
            }
            Event::FixInterrupted => {
                self.fixing = false;
                self.person_fix = false;
                (
                    StopStyle::Now,
                    "re-localisation interrupted".into(),
                    Vec::new(),
                )
            }
            Event::PoseConfirmed { by } => {
                self.pose = PoseTrust::Trusted {
                    by: format!("confirmed by {by}"),
                };
                (
                    StopStyle::Now,
                    format!("pose confirmed by {by}"),
                    Vec::new(),
                )
            }
            Event::MissionFailed { reason } => {
                self.disarm(&reason);
                self.pause = Some(latch(reason.clone(), "the mission queue".into()));
                (StopStyle::Now, reason, Vec::new())
            }
        };
        self.update_permit(style, &because);
        Ok(actions)
    }

    /// The e-stop or protective stop that blocks all motion, if one is latched.
    fn hard_stop(&self) -> Option<String> {
        if let Some(e) = &self.estop {
            return Some(format!("an emergency stop is latched ({})", e.reason));
        }
        self.protective
            .as_ref()
            .map(|p| format!("a protective stop is latched ({})", p.latch.reason))
    }

    /// Missions wait for a person's resume from now on.
    fn disarm(&mut self, why: &str) {
        if self.waiting.is_none() {
            self.waiting = Some(why.to_string());
        }
    }

    /// An e-stop or protective stop: the missions are disarmed and a held dead-man drives
    /// nothing until pressed again.
    fn stop_everything(&mut self, why: &str) {
        self.disarm(why);
        if let Some(lease) = &mut self.lease {
            lease.driving = false;
        }
    }

    fn press(&mut self, owner: Owner, take_over: bool) -> Result<(), Refused> {
        if let Some(e) = &self.estop {
            return Err(Refused::Stopped(format!(
                "an emergency stop is latched ({}): reset it first",
                e.reason
            )));
        }
        if let Some(p) = &self.protective
            && !matches!(p.contact, Some(Some(_)))
        {
            return Err(Refused::Stopped(format!(
                "a protective stop is latched ({}): reset it once its cause is gone",
                p.latch.reason
            )));
        }
        if let Some(lease) = &self.lease
            && lease.owner != owner
            && lease.driving
            && !take_over
            && owner != Owner::Gamepad
        {
            return Err(if lease.took_over_from.as_ref() == Some(&owner) {
                Refused::TakenOver(lease.owner.clone())
            } else {
                Refused::LeaseHeld(lease.owner.clone())
            });
        }
        let took_over_from = self
            .lease
            .as_ref()
            .filter(|l| l.driving && l.owner != owner)
            .map(|l| l.owner.clone());
        if !self.manual {
            self.manual = true;
            self.disarm(&format!("taken over by {owner}"));
        }
        // Pressing during a home fix takes over from it (the fix's turn is revoked).
        self.person_fix = false;
        self.lease = Some(Lease {
            owner,
            driving: true,
            took_over_from,
        });
        Ok(())
    }

    /// Whether `owner` may steer now (it holds the lease with the dead-man pressed, and the permit
    /// lets it drive).
    pub fn may_steer(&self, owner: &Owner) -> Result<(), Refused> {
        match (&self.lease, &self.permit.mover) {
            (Some(lease), Mover::Manual { owner: o } | Mover::Recovery { owner: o, .. })
                if lease.driving && &lease.owner == owner && o == owner =>
            {
                Ok(())
            }
            (Some(lease), _) if &lease.owner != owner => {
                Err(Refused::NotLeaseHolder(Some(lease.owner.clone())))
            }
            _ => Err(Refused::NotLeaseHolder(None)),
        }
    }

    fn mover(&self) -> Mover {
        if self.estop.is_some() {
            return Mover::Nobody;
        }
        if let Some(p) = &self.protective {
            return match (&self.lease, p.contact) {
                (Some(lease), Some(Some(away))) if lease.driving => Mover::Recovery {
                    owner: lease.owner.clone(),
                    away,
                    stop: p.serial,
                },
                _ => Mover::Nobody,
            };
        }
        if self.fixing && self.person_fix {
            return Mover::Fix;
        }
        if self.manual {
            return match &self.lease {
                Some(lease) if lease.driving => Mover::Manual {
                    owner: lease.owner.clone(),
                },
                _ => Mover::Nobody,
            };
        }
        if self.pause.is_none()
            && self.waiting.is_none()
            && matches!(self.pose, PoseTrust::Trusted { .. })
        {
            return Mover::Missions;
        }
        Mover::Nobody
    }

    fn update_permit(&mut self, style: StopStyle, because: &str) {
        let mover = self.mover();
        if mover != self.permit.mover {
            self.permit = Permit {
                epoch: self.permit.epoch + 1,
                mover,
                ending: style,
                because: because.to_string(),
                latched: false,
            };
        }
        self.permit.latched = self.hard_stop().is_some();
    }
}

#[cfg(test)]
mod tests;
