//! The fault matrix (README): each injected fault, in the middle of a drive, stops the motors
//! within one sample period of being detectable, latches the named fault (a protective stop),
//! loses no mission (the active one is held at the head of the queue), and has its reset refused
//! while the cause persists. Simulator, paused clock.

mod common;

use bedside::Robot;
use bedside_mission::{MissionId, MissionState};
use bedside_runtime::actors::Fault;
use bedside_runtime::actors::Safety;
use bedside_runtime::actors::authority::AuthorityError;
use bedside_runtime::actors::motion::MotionEvent;
use bedside_runtime::authority::Refused;
use bedside_runtime::hal::DeviceRole;
use bedside_runtime::wheels::Wheel;
use bedside_sim::{SimFault, SimHandle};
use common::*;
use std::time::Duration;
use tokio::time::Instant;

/// What a case expects.
struct Case {
    fault: SimFault,
    /// How long after injection the fault can first be seen (a stall needs its time).
    detectable_after: Duration,
    named: fn(&Fault) -> bool,
    /// Whether the cause can be observed with the robot at rest (else the reset is accepted and
    /// the fault comes back on the next drive).
    observable_at_rest: bool,
}

struct Running {
    robot: Robot,
    sim: SimHandle,
    active: MissionId,
    queued: MissionId,
    period: Duration,
}

/// Starts a long drive with a second mission queued behind it, and waits until the robot is
/// driving straight at speed.
async fn driving() -> Running {
    let config = config();
    let period = config.sampler.period();
    let (robot, sim) = start(&config).await;
    let mut motion = robot.motion.subscribe_events();
    let active = robot
        .missions
        .submit(go_to(place(3000.0, 700.0, 0.0)))
        .await
        .unwrap();
    let queued = robot
        .missions
        .submit(go_to(place(1500.0, 1500.0, 90.0)))
        .await
        .unwrap();
    loop {
        if let Ok(MotionEvent::SegmentStarted { index: 1, .. }) = motion.recv().await {
            break;
        }
    }
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert!(
        sim.wheel_speeds_mm_s().left > 100.0,
        "driving before the fault"
    );
    Running {
        robot,
        sim,
        active,
        queued,
        period,
    }
}

async fn latched(robot: &Robot) -> (Fault, Instant) {
    let mut safety = robot.watchdog.subscribe();
    let state = tokio::time::timeout(
        Duration::from_secs(10),
        safety.wait_for(|s| *s != Safety::Clear),
    )
    .await
    .expect("a fault is latched")
    .unwrap()
    .clone();
    match state {
        Safety::Faulted { fault, since } => (fault, since),
        Safety::Clear => unreachable!(),
    }
}

async fn run_case(case: Case) {
    let Running {
        robot,
        sim,
        active,
        queued,
        period,
    } = driving().await;
    let injected_at = Instant::now();
    sim.inject(case.fault);
    let (fault, since) = latched(&robot).await;
    assert!((case.named)(&fault), "{:?} latched {fault:?}", case.fault);
    let detection = since - injected_at;
    assert!(
        detection <= case.detectable_after + period,
        "{:?}: latched {detection:?} after injection (detectable after {:?})",
        case.fault,
        case.detectable_after
    );
    // Motors stopped within one sample period of the latch.
    tokio::time::sleep_until(since + period).await;
    let command = sim.command();
    assert!(
        command.left.is_stop() && command.right.is_stop(),
        "{:?}: still commanding {command:?}",
        case.fault
    );
    assert_eq!(robot.motion.status().command.left.fraction(), 0.0);
    // No mission lost: the active one is held at the head of the queue, the next one queued.
    let held = wait_held(&robot, active).await;
    assert_eq!(held.state, MissionState::Queued, "{:?}", case.fault);
    assert_eq!(
        robot.missions.get(queued).await.unwrap().state,
        MissionState::Queued
    );
    let refused_for_its_cause = |result: Result<(), AuthorityError>| match result {
        Err(AuthorityError::Refused(Refused::CausePresent(cause))) => {
            println!("{:?}: reset refused: {cause}", case.fault)
        }
        other => panic!(
            "{:?}: reset while the cause persists gave {other:?}",
            case.fault
        ),
    };
    if case.observable_at_rest {
        refused_for_its_cause(robot.authority.reset("a test").await);
        assert!(robot.watchdog.safety().fault().is_some());
        assert!(robot.authority.view().protective.is_some());
    } else {
        // A dead encoder cannot be told from a wheel at rest: the reset is accepted, and the
        // first drive (the held mission, going on after a resume) finds it again.
        robot
            .authority
            .reset("a test")
            .await
            .expect("reset accepted at rest");
        robot
            .authority
            .resume("a test")
            .await
            .expect("resumed after the reset");
        let (fault, _) = latched(&robot).await;
        assert!(
            (case.named)(&fault),
            "found again on the next drive: {fault:?}"
        );
        wait_held(&robot, active).await;
    }
    sim.clear(case.fault);
    // Long enough for a read started under the fault to finish and two good ones to follow.
    tokio::time::sleep(Duration::from_millis(500) + period * 4).await;
    robot
        .authority
        .reset("a test")
        .await
        .expect("reset once the cause is gone");
    // Nothing moves until a person resumes; then both missions run to their end.
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert_eq!(
        robot.missions.get(active).await.unwrap().state,
        MissionState::Queued,
        "the reset started nothing"
    );
    let mut events = robot.missions.subscribe();
    robot.authority.resume("a test").await.expect("resumed");
    let (record, _) =
        tokio::time::timeout(Duration::from_secs(600), run_to_end(&mut events, queued))
            .await
            .expect("the queued mission finishes");
    assert_eq!(record.state, MissionState::Done, "{:?}", case.fault);
    assert_eq!(
        robot.missions.get(active).await.unwrap().state,
        MissionState::Done,
        "the held mission went on first"
    );
}

#[tokio::test(start_paused = true)]
async fn bumper_closed() {
    run_case(Case {
        fault: SimFault::BumperPress { mask: 0b1 },
        detectable_after: Duration::ZERO,
        named: |f| matches!(f, Fault::Bumper { switches } if switches.closed_mask & 1 != 0),
        observable_at_rest: true,
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn encoder_stuck_is_a_stall() {
    run_case(Case {
        fault: SimFault::Stuck { wheel: Wheel::Left },
        detectable_after: config().watchdog.stall_after(),
        named: |f| {
            matches!(
                f,
                Fault::EncoderStall {
                    wheel: Wheel::Left,
                    ..
                }
            )
        },
        observable_at_rest: false,
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn encoder_garbage_is_a_counter_jump() {
    run_case(Case {
        fault: SimFault::Garbage {
            wheel: Wheel::Right,
        },
        detectable_after: Duration::ZERO,
        named: |f| {
            matches!(
                f,
                Fault::CounterJump {
                    wheel: Wheel::Right,
                    ..
                }
            )
        },
        observable_at_rest: true,
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn encoder_dropout_is_a_backend_error() {
    run_case(Case {
        fault: SimFault::Dropout { wheel: Wheel::Left },
        detectable_after: Duration::ZERO,
        named: |f| matches!(f, Fault::Backend(e) if e.role == DeviceRole::Counters),
        observable_at_rest: true,
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn delayed_counters_are_stale_samples() {
    let config = config();
    // Stale once the robot, at its speed, could have gone its blind-travel bound.
    let fastest = config.controller.max_speed_mm_s;
    let bounds = config
        .watchdog
        .stale_bounds(config.sampler.period(), fastest);
    let stale = Duration::from_secs_f64(bounds.blind_travel_mm / fastest);
    run_case(Case {
        fault: SimFault::DelayedCounters { delay_ms: 300 },
        detectable_after: stale,
        named: |f| matches!(f, Fault::StaleSamples { .. }),
        observable_at_rest: true,
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn silent_drive_is_a_backend_error() {
    run_case(Case {
        fault: SimFault::SilentDrive,
        detectable_after: Duration::ZERO,
        named: |f| matches!(f, Fault::Backend(e) if e.role == DeviceRole::Motors),
        observable_at_rest: true,
    })
    .await;
}
