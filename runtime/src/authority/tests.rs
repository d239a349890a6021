use super::*;

fn by() -> String {
    "a caregiver".into()
}

fn clear() -> Result<(), String> {
    Ok(())
}

fn on(a: &mut MotionAuthority, event: Event) -> Result<Vec<Action>, Refused> {
    a.on(event, 1_000)
}

fn estop(a: &mut MotionAuthority) {
    on(
        a,
        Event::EStop {
            reason: "STOP".into(),
            by: by(),
        },
    )
    .unwrap();
}

fn resume(a: &mut MotionAuthority) -> Result<Vec<Action>, Refused> {
    on(
        a,
        Event::Resume {
            by: by(),
            protective_clear: clear(),
        },
    )
}

fn reset(a: &mut MotionAuthority) -> Result<Vec<Action>, Refused> {
    on(
        a,
        Event::Reset {
            by: by(),
            protective_clear: clear(),
        },
    )
}

fn press(a: &mut MotionAuthority, owner: Owner) -> Result<Vec<Action>, Refused> {
    on(
        a,
        Event::Press {
            owner,
            take_over: false,
        },
    )
}

fn bumper(a: &mut MotionAuthority, away: Option<Away>) {
    on(
        a,
        Event::Protective {
            reason: "bumper closed".into(),
            by: "the watchdog".into(),
            style: StopStyle::Now,
            contact: Some(away),
        },
    )
    .unwrap();
}

fn tab(id: &str) -> Owner {
    Owner::Screen(id.into())
}

#[test]
fn a_first_start_lets_the_missions_move() {
    let a = MotionAuthority::new();
    assert_eq!(a.permit().mover, Mover::Missions);
    assert!(a.permit().allows(Claim::MissionPlan, a.permit().epoch));
    assert!(!a.permit().allows(Claim::Manual, a.permit().epoch));
    assert!(!a.permit().allows(Claim::MissionPlan, a.permit().epoch + 1));
}

#[test]
fn an_estop_stops_now_and_a_reset_alone_starts_nothing() {
    let mut a = MotionAuthority::new();
    let before = a.permit().epoch;
    estop(&mut a);
    assert_eq!(a.permit().mover, Mover::Nobody);
    assert_eq!(a.permit().ending, StopStyle::Now);
    assert!(a.permit().epoch > before, "a new epoch revokes the plan");
    assert!(matches!(resume(&mut a), Err(Refused::EStopLatched(_))));
    reset(&mut a).unwrap();
    assert!(a.estop().is_none());
    assert_eq!(a.permit().mover, Mover::Nobody, "the reset started nothing");
    assert!(a.waiting().is_some());
    resume(&mut a).unwrap();
    assert_eq!(a.permit().mover, Mover::Missions);
}

#[test]
fn a_pause_is_a_controlled_stop_of_the_missions_and_resume_goes_on() {
    let mut a = MotionAuthority::new();
    on(
        &mut a,
        Event::Pause {
            reason: "patient asleep".into(),
            by: by(),
        },
    )
    .unwrap();
    assert_eq!(a.permit().mover, Mover::Nobody);
    assert_eq!(a.permit().ending, StopStyle::Controlled);
    assert_eq!(a.durable().pause.unwrap().reason, "patient asleep");
    resume(&mut a).unwrap();
    assert_eq!(a.permit().mover, Mover::Missions);
    assert!(a.durable().is_empty());
}

#[test]
fn a_protective_stop_needs_its_cause_gone_and_a_person() {
    let mut a = MotionAuthority::new();
    bumper(&mut a, Some(Away::Reverse));
    let refused = on(
        &mut a,
        Event::Resume {
            by: by(),
            protective_clear: Err("bumper closed (switches [0])".into()),
        },
    );
    assert!(
        matches!(refused, Err(Refused::CausePresent(_))),
        "{refused:?}"
    );
    assert!(a.protective().is_some());
    resume(&mut a).unwrap();
    assert!(a.protective().is_none());
    assert_eq!(a.permit().mover, Mover::Missions);
}

#[test]
fn stops_survive_a_restart_and_a_restart_waits_for_a_person() {
    let mut a = MotionAuthority::new();
    estop(&mut a);
    bumper(&mut a, None);
    on(
        &mut a,
        Event::Pause {
            reason: "night".into(),
            by: by(),
        },
    )
    .unwrap();
    let kept = a.durable();
    let restart = Restart {
        history: true,
        moved: true,
    };
    let mut b = MotionAuthority::restored(kept.clone(), &restart);
    assert_eq!(b.durable(), kept);
    assert_eq!(b.permit().mover, Mover::Nobody);
    reset(&mut b).unwrap();
    assert!(
        matches!(resume(&mut b), Err(Refused::PositionUnknown(_))),
        "the pose is unknown after the robot had moved"
    );
    on(&mut b, Event::PoseConfirmed { by: by() }).unwrap();
    assert_eq!(
        b.permit().mover,
        Mover::Nobody,
        "a confirmation starts nothing"
    );
    resume(&mut b).unwrap();
    assert_eq!(b.permit().mover, Mover::Missions);

    let quiet = MotionAuthority::restored(
        DurableStops::default(),
        &Restart {
            history: true,
            moved: false,
        },
    );
    assert_eq!(
        quiet.permit().mover,
        Mover::Nobody,
        "history: wait for a resume"
    );
}

#[test]
fn taking_over_holds_the_missions_until_control_is_given_back() {
    let mut a = MotionAuthority::new();
    press(&mut a, Owner::Gamepad).unwrap();
    assert_eq!(
        a.permit().mover,
        Mover::Manual {
            owner: Owner::Gamepad
        }
    );
    on(
        &mut a,
        Event::LetGo {
            owner: Owner::Gamepad,
        },
    )
    .unwrap();
    assert_eq!(a.permit().mover, Mover::Nobody);
    assert!(a.missions_held_by().unwrap().contains("joystick"));
    on(&mut a, Event::GiveBack { by: by() }).unwrap();
    assert_eq!(a.permit().mover, Mover::Missions);
}

#[test]
fn a_second_screen_is_told_and_takes_over_only_explicitly() {
    let mut a = MotionAuthority::new();
    press(&mut a, tab("a")).unwrap();
    assert_eq!(press(&mut a, tab("b")), Err(Refused::LeaseHeld(tab("a"))));
    assert!(a.may_steer(&tab("b")).is_err());
    assert!(a.may_steer(&tab("a")).is_ok());
    on(
        &mut a,
        Event::Press {
            owner: tab("b"),
            take_over: true,
        },
    )
    .unwrap();
    assert_eq!(
        a.may_steer(&tab("a")),
        Err(Refused::NotLeaseHolder(Some(tab("b")))),
        "the first may not steer"
    );
    assert_eq!(
        press(&mut a, tab("a")),
        Err(Refused::TakenOver(tab("b"))),
        "and when it presses again it is told who took over"
    );
    assert!(
        on(&mut a, Event::LetGo { owner: tab("a") }).is_err(),
        "the first letting go does not stop the second"
    );
    assert_eq!(a.permit().mover, Mover::Manual { owner: tab("b") });
}

#[test]
fn a_deadman_held_through_a_stop_drives_nothing_until_pressed_again() {
    let mut a = MotionAuthority::new();
    press(&mut a, Owner::Gamepad).unwrap();
    estop(&mut a);
    reset(&mut a).unwrap();
    assert_eq!(a.permit().mover, Mover::Nobody);
    assert!(a.may_steer(&Owner::Gamepad).is_err());
    press(&mut a, Owner::Gamepad).unwrap();
    assert_eq!(
        a.permit().mover,
        Mover::Manual {
            owner: Owner::Gamepad
        }
    );
}

#[test]
fn a_contact_can_be_backed_off_at_creep_only_with_a_fresh_press() {
    let mut a = MotionAuthority::new();
    press(&mut a, tab("a")).unwrap();
    bumper(&mut a, Some(Away::Reverse));
    assert_eq!(a.permit().mover, Mover::Nobody, "held through the contact");
    press(&mut a, tab("a")).unwrap();
    let Mover::Recovery { away, stop, .. } = a.permit().mover.clone() else {
        panic!("{:?}", a.permit());
    };
    assert_eq!(away, Away::Reverse);
    assert!(a.permit().allows(Claim::Manual, a.permit().epoch));
    assert!(!a.permit().allows(Claim::MissionPlan, a.permit().epoch));
    // Let go and pressed again: the same stop, so the same recovery budget.
    on(&mut a, Event::LetGo { owner: tab("a") }).unwrap();
    press(&mut a, tab("a")).unwrap();
    assert!(matches!(a.permit().mover, Mover::Recovery { stop: s, .. } if s == stop));
    // A contact at the side has no straight way off it.
    let mut side = MotionAuthority::new();
    bumper(&mut side, None);
    assert!(matches!(
        press(&mut side, tab("a")),
        Err(Refused::Stopped(_))
    ));
}

#[test]
fn the_way_off_a_contact_follows_its_bearings() {
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
    assert_eq!(Away::from_bearings([0.0]), Some(Away::Reverse));
    assert_eq!(
        Away::from_bearings([FRAC_PI_4, -FRAC_PI_4]),
        Some(Away::Reverse)
    );
    assert_eq!(Away::from_bearings([PI]), Some(Away::Forward));
    assert_eq!(Away::from_bearings([FRAC_PI_2]), None);
    assert_eq!(Away::from_bearings([0.0, PI]), None);
    assert_eq!(Away::from_bearings([]), None);
}

#[test]
fn a_lost_robot_is_steered_home_and_waits_for_a_person_after_the_fix() {
    let mut a = MotionAuthority::new();
    on(&mut a, Event::FixStarted).unwrap();
    on(
        &mut a,
        Event::FixFailed {
            reason: "box".into(),
        },
    )
    .unwrap();
    assert_eq!(a.permit().mover, Mover::Nobody);
    assert!(matches!(resume(&mut a), Err(Refused::PositionUnknown(_))));
    press(&mut a, Owner::Gamepad).unwrap();
    assert!(matches!(
        on(&mut a, Event::GiveBack { by: by() }),
        Err(Refused::PositionUnknown(_))
    ));
    assert_eq!(
        on(&mut a, Event::AtHome { by: by() }),
        Ok(vec![Action::Relocalise])
    );
    assert_eq!(
        a.permit().mover,
        Mover::Fix,
        "the fix turns, the stick does not"
    );
    assert_eq!(
        on(&mut a, Event::AtHome { by: by() }),
        Err(Refused::AlreadyRelocalising)
    );
    on(&mut a, Event::FixSucceeded).unwrap();
    assert_eq!(a.permit().mover, Mover::Nobody, "the fix starts nothing");
    on(&mut a, Event::GiveBack { by: by() }).unwrap();
    assert_eq!(a.permit().mover, Mover::Missions);
}

/// "At home now" asked while the missions may move: the fix takes the motion, and a good fix
/// starts nothing (the missions wait for a person).
#[test]
fn a_fix_asked_while_the_missions_move_leaves_them_waiting() {
    let mut a = MotionAuthority::new();
    on(&mut a, Event::AtHome { by: by() }).unwrap();
    assert_eq!(a.permit().mover, Mover::Fix);
    on(&mut a, Event::FixSucceeded).unwrap();
    assert_eq!(a.permit().mover, Mover::Nobody);
    resume(&mut a).unwrap();
    assert_eq!(a.permit().mover, Mover::Missions);
}

#[test]
fn a_failed_mission_pauses_until_a_resume() {
    let mut a = MotionAuthority::new();
    on(
        &mut a,
        Event::MissionFailed {
            reason: "mission #1 failed: no route".into(),
        },
    )
    .unwrap();
    assert_eq!(a.permit().mover, Mover::Nobody);
    assert!(a.durable().pause.is_some(), "kept across a restart");
    resume(&mut a).unwrap();
    assert_eq!(a.permit().mover, Mover::Missions);
}

#[test]
fn an_estop_blocks_a_press_and_an_at_home() {
    let mut a = MotionAuthority::new();
    estop(&mut a);
    assert!(matches!(
        press(&mut a, Owner::Gamepad),
        Err(Refused::Stopped(_))
    ));
    assert!(matches!(
        on(&mut a, Event::AtHome { by: by() }),
        Err(Refused::Stopped(_))
    ));
}
