//! The stop contract, checked by a model: every state the motion authority can reach from a
//! first start or a restart, under every interleaving of events from every interface — STOP,
//! pause, resume, reset, missions submitted, finished and cancelled, a mission that fails, leases
//! taken, taken over and let go, a bumper pressed and released, a store that cannot write, home
//! fixes, pose confirmations, restarts — explored breadth-first to its closure (the authority's
//! epoch counters zeroed, so states that differ only in them are one).
//!
//! The model is the real [`MotionAuthority`] and the motion stage's real rule
//! ([`Permit::allows`]) around a small model of what the other actors do with them: the mission
//! queue (missions queued, active under a grant, held by a stop, done, failed, cancelled;
//! interrupted by a crash) and the sources' grants (a plan or a setpoint carries the epoch it was
//! granted under). After every transition it asserts:
//!
//! 1. from any stop (e-stop, protective stop, pause, a lost pose, a take-over, a failed mission,
//!    a restart with history) until a person's resume or give-back, no mission moves; from an
//!    e-stop or protective stop until a fresh dead-man press, no manual setpoint moves, and under
//!    them only a contact recovery may (a protective stop with a bumper contact);
//! 2. at most one source of motion at a time;
//! 3. no accepted mission vanishes, and a stop never finishes one (it is held);
//! 4. a latched stop survives a restart.
//!
//! It prints how many states and transitions it explored.

use bedside_runtime::authority::{
    Away, Claim, DurableStops, Event, MotionAuthority, Mover, Owner, Permit, Restart, StopStyle,
};
use std::collections::{HashSet, VecDeque};

/// At most this many missions are accepted in one exploration.
const MISSIONS: usize = 2;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum MissionState {
    Queued,
    /// Queued again by a stop, to go on from the step it was at.
    Held,
    /// Running, with a plan granted under the permit (`valid`: that permit is still in force).
    Active {
        valid: bool,
    },
    Done,
    Failed,
    Cancelled,
    Interrupted,
}

impl MissionState {
    fn waiting(self) -> bool {
        matches!(self, MissionState::Queued | MissionState::Held)
    }
}

/// A manual setpoint someone sends: whose, and whether the permit it was granted under is in
/// force.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
struct Setpoint {
    owner: Owner,
    valid: bool,
}

/// What the monitor remembers of the history: what is blocked until a person lets it go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
struct Blocks {
    /// Since a stop, no mission may move until a person's resume or give-back.
    missions: bool,
    /// Since an e-stop, a protective stop or a let-go, no setpoint may move until a fresh press.
    manual: bool,
}

#[derive(Debug, Clone, PartialEq, Eq, Hash)]
struct World {
    authority: MotionAuthority,
    missions: Vec<MissionState>,
    accepted: usize,
    setpoint: Option<Setpoint>,
    /// The bumper is pressed now (a protective stop's cause).
    bumper: bool,
    blocks: Blocks,
}

/// Everything that can happen, from every interface and from the robot itself.
#[derive(Debug, Clone)]
enum Step {
    Authority(Event),
    Submit,
    /// The active mission's drive ends (it arrived).
    Arrive,
    /// The active mission fails for itself (no route, off target).
    MissionFails,
    Cancel(usize),
    Steer(Owner),
    BumperPress,
    BumperRelease,
    StoreFails,
    Restart,
}

fn by() -> String {
    "a person".into()
}

fn tab(id: &str) -> Owner {
    Owner::Screen(id.into())
}

fn steps(world: &World) -> Vec<Step> {
    let mut steps = vec![
        Step::Authority(Event::EStop {
            reason: "STOP".into(),
            by: by(),
        }),
        Step::Authority(Event::Pause {
            reason: "asleep".into(),
            by: by(),
        }),
        Step::Authority(Event::GiveBack { by: by() }),
        Step::Authority(Event::AtHome { by: by() }),
        Step::Authority(Event::FixSucceeded),
        Step::Authority(Event::FixFailed {
            reason: "box".into(),
        }),
        Step::Authority(Event::PoseConfirmed { by: by() }),
        Step::Authority(Event::Press {
            owner: Owner::Gamepad,
            take_over: true,
        }),
        Step::Authority(Event::Press {
            owner: tab("a"),
            take_over: false,
        }),
        Step::Authority(Event::Press {
            owner: tab("b"),
            take_over: true,
        }),
        Step::Authority(Event::LetGo {
            owner: Owner::Gamepad,
        }),
        Step::Authority(Event::LetGo { owner: tab("a") }),
        Step::Steer(Owner::Gamepad),
        Step::Steer(tab("a")),
        Step::Steer(tab("b")),
        Step::BumperPress,
        Step::BumperRelease,
        Step::StoreFails,
        Step::Arrive,
        Step::MissionFails,
        Step::Restart,
    ];
    // Resume and reset: the watchdog clears its latch only once the bumper is free.
    let clear = if world.bumper {
        Err("bumper closed".to_string())
    } else {
        Ok(())
    };
    steps.push(Step::Authority(Event::Resume {
        by: by(),
        protective_clear: clear.clone(),
    }));
    steps.push(Step::Authority(Event::Reset {
        by: by(),
        protective_clear: clear,
    }));
    if world.accepted < MISSIONS {
        steps.push(Step::Submit);
    }
    for i in 0..world.missions.len() {
        steps.push(Step::Cancel(i));
    }
    steps
}

/// Whether `event` is a person's "go on" for the missions (when the machine accepted it).
fn arms_missions(event: &Event) -> bool {
    matches!(event, Event::Resume { .. } | Event::GiveBack { .. })
}

/// Whether `event` stops the missions until a person lets them go.
fn blocks_missions(event: &Event) -> bool {
    matches!(
        event,
        Event::EStop { .. }
            | Event::Protective { .. }
            | Event::Pause { .. }
            | Event::FixFailed { .. }
            | Event::MissionFailed { .. }
            | Event::Press { .. }
            | Event::AtHome { .. }
    )
}

impl World {
    fn start(authority: MotionAuthority, missions: Vec<MissionState>, blocked: bool) -> World {
        World {
            authority,
            accepted: missions.len(),
            missions,
            setpoint: None,
            bumper: false,
            blocks: Blocks {
                missions: blocked,
                manual: true,
            },
        }
    }

    fn permit(&self) -> &Permit {
        self.authority.permit()
    }

    /// An event reaches the authority (through its actor): a new epoch revokes every grant
    /// under the old one, and the motion stage ends what ran under it — an active mission's plan
    /// fails as revoked, so the queue holds the mission.
    fn authority_event(&mut self, event: Event) {
        let epoch = self.permit().epoch;
        let accepted = self.authority.on(event.clone(), 0).is_ok();
        if accepted && blocks_missions(&event) {
            self.blocks.missions = true;
        }
        if accepted && arms_missions(&event) {
            self.blocks.missions = false;
        }
        if accepted && matches!(event, Event::EStop { .. } | Event::Protective { .. }) {
            self.blocks.manual = true;
        }
        if accepted && matches!(event, Event::LetGo { .. }) {
            self.blocks.manual = true;
        }
        if accepted && matches!(event, Event::Press { .. }) {
            self.blocks.manual = false;
        }
        if self.permit().epoch != epoch {
            for m in &mut self.missions {
                if let MissionState::Active { valid: true } = m {
                    // The motion stage revokes the plan; the queue holds the mission.
                    *m = MissionState::Held;
                }
            }
            if let Some(s) = &mut self.setpoint {
                s.valid = false;
            }
        }
    }

    /// The queue starts the next mission whenever the authority lets the missions move.
    fn queue_runs(&mut self) {
        let active = self
            .missions
            .iter()
            .any(|m| matches!(m, MissionState::Active { .. }));
        if active || self.permit().mover != Mover::Missions {
            return;
        }
        let next = self
            .missions
            .iter()
            .position(|m| *m == MissionState::Held)
            .or_else(|| {
                self.missions
                    .iter()
                    .position(|m| *m == MissionState::Queued)
            });
        if let Some(i) = next {
            self.missions[i] = MissionState::Active { valid: true };
        }
    }

    fn apply(&mut self, step: &Step) {
        match step.clone() {
            Step::Authority(event) => self.authority_event(event),
            Step::Submit => {
                self.missions.push(MissionState::Queued);
                self.accepted += 1;
            }
            Step::Arrive => {
                if let Some(m) = self
                    .missions
                    .iter_mut()
                    .find(|m| **m == MissionState::Active { valid: true })
                {
                    *m = MissionState::Done;
                }
            }
            Step::MissionFails => {
                if let Some(i) = self
                    .missions
                    .iter()
                    .position(|m| *m == MissionState::Active { valid: true })
                {
                    self.missions[i] = MissionState::Failed;
                    self.authority_event(Event::MissionFailed {
                        reason: "no route".into(),
                    });
                }
            }
            Step::Cancel(i) => {
                if !matches!(
                    self.missions[i],
                    MissionState::Done
                        | MissionState::Failed
                        | MissionState::Cancelled
                        | MissionState::Interrupted
                ) {
                    self.missions[i] = MissionState::Cancelled;
                }
            }
            Step::Steer(owner) => {
                if self.authority.may_steer(&owner).is_ok() {
                    self.setpoint = Some(Setpoint { owner, valid: true });
                }
            }
            Step::BumperPress => {
                self.bumper = true;
                self.authority_event(Event::Protective {
                    reason: "bumper closed".into(),
                    by: "the watchdog".into(),
                    style: StopStyle::Now,
                    contact: Some(Some(Away::Reverse)),
                });
            }
            Step::BumperRelease => self.bumper = false,
            Step::StoreFails => self.authority_event(Event::Protective {
                reason: "the mission store cannot write".into(),
                by: "the mission queue".into(),
                style: StopStyle::Controlled,
                contact: None,
            }),
            Step::Restart => {
                let kept = self.authority.durable();
                let history = true;
                let restart = Restart {
                    history,
                    moved: true,
                };
                let authority = MotionAuthority::restored(kept.clone(), &restart);
                // Property 4: every latched stop is held again.
                assert_eq!(authority.durable(), kept, "a restart kept the stops");
                let missions = self
                    .missions
                    .iter()
                    .map(|m| match m {
                        MissionState::Active { .. } => MissionState::Interrupted,
                        other => *other,
                    })
                    .collect();
                let mut next = World::start(authority, missions, history);
                next.accepted = self.accepted;
                next.bumper = self.bumper;
                *self = next;
            }
        }
        self.queue_runs();
    }

    /// Who the motion stage lets move now: the sources whose grant is in force and whose claim
    /// the permit allows.
    fn moving(&self) -> Vec<&'static str> {
        let permit = self.permit();
        let mut moving = Vec::new();
        if self
            .missions
            .contains(&MissionState::Active { valid: true })
            && permit.allows(Claim::MissionPlan, permit.epoch)
        {
            moving.push("missions");
        }
        if let Some(s) = &self.setpoint
            && s.valid
            && permit.allows(Claim::Manual, permit.epoch)
        {
            moving.push("manual");
        }
        moving
    }

    fn check(&self, before: &World, step: &Step) {
        let moving = self.moving();
        let permit = self.permit();
        let context = || format!("after {step:?} from {before:#?}\nto {self:#?}");
        // 2. At most one source of motion.
        assert!(
            moving.len() <= 1,
            "two sources move: {moving:?}; {}",
            context()
        );
        // 1. Stops hold until a person lets go of them.
        if moving.contains(&"missions") {
            assert!(
                !self.blocks.missions,
                "a mission moves before a resume; {}",
                context()
            );
            assert!(self.authority.estop().is_none() && self.authority.protective().is_none());
            assert!(
                self.authority.pause().is_none(),
                "a mission moves while paused"
            );
        }
        if moving.contains(&"manual") {
            assert!(
                !self.blocks.manual,
                "a setpoint moves before a fresh press; {}",
                context()
            );
            assert!(
                self.authority.estop().is_none(),
                "manual motion under an e-stop"
            );
            if self.authority.protective().is_some() {
                assert!(
                    matches!(permit.mover, Mover::Recovery { .. }),
                    "manual motion under a protective stop that is not a recovery; {}",
                    context()
                );
            }
        }
        // 3. No accepted mission vanishes, and a stop never finishes one.
        assert_eq!(self.missions.len(), self.accepted, "{}", context());
        if let Step::Authority(event) = step
            && !matches!(event, Event::MissionFailed { .. })
        {
            for (was, now) in before.missions.iter().zip(&self.missions) {
                let finished_by_it = !matches!(
                    now,
                    MissionState::Queued | MissionState::Held | MissionState::Active { .. }
                ) && *was != *now;
                assert!(
                    !finished_by_it,
                    "{event:?} finished a mission; {}",
                    context()
                );
            }
        }
        let _ = self.missions.iter().filter(|m| m.waiting()).count();
    }

    /// The state without the authority's counters — what decides every later event — as a
    /// 64-bit fingerprint (a collision among a few hundred thousand states has odds of about
    /// one in 10⁹, and would only leave a state unexplored).
    fn key(&self) -> u64 {
        use std::hash::{Hash, Hasher};
        let mut h = std::collections::hash_map::DefaultHasher::new();
        self.authority.without_counters().hash(&mut h);
        self.missions.hash(&mut h);
        self.accepted.hash(&mut h);
        self.setpoint.hash(&mut h);
        self.bumper.hash(&mut h);
        self.blocks.hash(&mut h);
        h.finish()
    }
}

/// The states worth showing the exploration reached (kept whole; the rest only as fingerprints).
fn interesting(w: &World) -> bool {
    matches!(w.authority.permit().mover, Mover::Recovery { .. })
        || w.missions.contains(&MissionState::Held)
        || !w.moving().is_empty()
        || (w.authority.estop().is_some() && w.authority.pause().is_some())
}

#[test]
fn every_reachable_state_keeps_the_stop_contract() {
    let started = std::time::Instant::now();
    let first = World::start(MotionAuthority::new(), Vec::new(), false);
    let restarted = |stops: DurableStops| {
        World::start(
            MotionAuthority::restored(
                stops,
                &Restart {
                    history: true,
                    moved: true,
                },
            ),
            vec![MissionState::Queued],
            true,
        )
    };
    let mut frontier: VecDeque<World> = VecDeque::new();
    let mut seen: HashSet<u64> = HashSet::new();
    let mut reached: Vec<World> = Vec::new();
    for world in [first, restarted(DurableStops::default())] {
        seen.insert(world.key());
        frontier.push_back(world);
    }
    let mut transitions = 0_u64;
    let mut deepest_missions = 0;
    while let Some(world) = frontier.pop_front() {
        for step in steps(&world) {
            let mut next = world.clone();
            next.apply(&step);
            next.check(&world, &step);
            transitions += 1;
            deepest_missions = deepest_missions.max(next.accepted);
            if seen.insert(next.key()) {
                if interesting(&next) {
                    reached.push(next.clone());
                }
                frontier.push_back(next);
            }
        }
    }
    println!(
        "stop contract: {} states, {} transitions explored to closure in {:.2?} (up to {deepest_missions} missions)",
        seen.len(),
        transitions,
        started.elapsed()
    );
    // The exploration reached the states the contract is about (a model that never got there
    // would pass by saying nothing).
    let reached = |wanted: fn(&World) -> bool| reached.iter().any(wanted);
    assert!(reached(|w| matches!(
        w.authority.permit().mover,
        Mover::Recovery { .. }
    )));
    assert!(reached(|w| w.missions.contains(&MissionState::Held)));
    assert!(reached(|w| w.moving() == ["manual"]));
    assert!(reached(|w| w.moving() == ["missions"]));
    assert!(reached(
        |w| w.authority.estop().is_some() && w.authority.pause().is_some()
    ));
    assert!(seen.len() > 1_000, "only {} states", seen.len());
}
