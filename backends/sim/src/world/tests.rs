use super::*;
use crate::settings::LoadKind;
use crate::testing::{wall_ahead, world};
use proptest::prelude::*;

fn forward(u: f64) -> WheelPair<DriveCommand> {
    WheelPair::splat(DriveCommand::new(u))
}

fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}

/// The steady rim speed under command 0.5 with the paper's 8-bit levels and 2 % friction.
fn steady_mm_s() -> f64 {
    500.0 * (128.0 / 255.0 - 0.02)
}

#[test]
fn wheel_reaches_commanded_speed_with_the_time_constant() {
    let mut w = world(&SimSettings::paper());
    w.set_command(forward(0.5));
    w.advance(ms(80));
    let one_tau = steady_mm_s() * (1.0 - (-1.0_f64).exp());
    assert!((w.wheel_speeds_mm_s().left - one_tau).abs() < 1e-6);
    w.advance(ms(320));
    let speed = w.wheel_speeds_mm_s();
    assert!(speed.left < steady_mm_s() && speed.left > 0.99 * steady_mm_s());
    assert_eq!(speed.left, speed.right);
}

#[test]
fn zero_command_coasts_to_exactly_zero_and_stays() {
    let mut w = world(&SimSettings::paper());
    w.set_command(forward(0.5));
    w.advance(ms(1000));
    assert!(!w.is_at_rest());
    w.set_command(forward(0.0));
    w.advance(ms(2000));
    assert_eq!(w.wheel_speeds_mm_s(), WheelPair::splat(0.0));
    assert!(w.is_at_rest());
    assert_eq!(w.time_until_possible_contact_change(), None);
    let (counts, pose) = (w.counts(), w.true_pose());
    w.advance(Duration::from_secs(3600));
    assert_eq!((w.counts(), w.true_pose()), (counts, pose));
    assert_eq!(w.time(), Duration::from_secs(3603));
}

#[test]
fn a_command_within_friction_does_not_move_a_wheel() {
    let mut w = world(&SimSettings::paper());
    w.set_command(forward(0.015));
    assert!(w.is_at_rest());
    w.advance(ms(1000));
    assert_eq!(w.path_length_mm(), 0.0);
}

#[test]
fn counts_are_floored_and_negative_backward() {
    let mut w = world(&SimSettings::paper());
    w.set_command(forward(-0.3));
    w.advance(ms(10)); // well under one pulse (2 mm) of travel
    assert!(w.path_length_mm() > 0.0 && w.path_length_mm() < 2.0);
    assert_eq!(w.counts(), WheelPair::splat(-1));
    w.advance(ms(990));
    let expected = (-w.path_length_mm() / 2.0).floor() as i64;
    assert!(expected < -50);
    assert_eq!(w.counts(), WheelPair::splat(expected));
    assert!(w.true_pose().x_mm < 1000.0);
}

#[test]
fn equal_wheels_drive_a_straight_line() {
    let start = Pose::from_degrees(1000.0, 1000.0, 30.0);
    let mut w = SimWorld::new(
        &SimSettings::paper(),
        &crate::testing::platform(),
        &crate::testing::room(),
        start,
    );
    w.set_command(forward(0.6));
    w.advance(ms(5000));
    let pose = w.true_pose();
    assert_eq!(pose.heading_rad, start.heading_rad);
    let along = start.error_of(&pose);
    assert!(along.longitudinal_mm > 1000.0 && along.transversal_mm.abs() < 1e-9);
}

#[test]
fn wheel_diameter_mismatch_bends_the_path_but_not_the_counts() {
    let mut s = SimSettings::paper();
    s.left_wheel_diameter_mm = Some(113.5);
    s.right_wheel_diameter_mm = Some(114.5);
    let mut w = world(&s);
    w.set_command(forward(0.5));
    w.advance(ms(10_000));
    let counts = w.counts();
    assert_eq!(counts.left, counts.right);
    // Paper eq. 6: R = b·D/ΔD = 600 · 114 / 1 = 68.4 m.
    let radius = w.path_length_mm() / w.true_pose().heading_rad;
    assert!(
        (radius - 68_400.0).abs() < 0.02 * 68_400.0,
        "radius {radius}"
    );
}

#[test]
fn asymmetric_load_slows_the_loaded_wheel() {
    let mut s = SimSettings::paper();
    s.loads = vec![LoadSettings {
        wheel: Wheel::Left,
        fraction: 0.05,
        kind: LoadKind::Constant,
    }];
    let mut w = world(&s);
    w.set_command(forward(0.5));
    w.advance(ms(2000));
    let speed = w.wheel_speeds_mm_s();
    assert!((speed.right - speed.left - 500.0 * 0.05).abs() < 0.1);
    assert!(w.counts().left < w.counts().right);
    assert!(
        w.true_pose().heading_rad > 0.0,
        "a slow left wheel turns the platform left"
    );
}

#[test]
fn step_load_applies_only_after_its_distance() {
    let mut s = SimSettings::paper();
    s.loads = vec![LoadSettings {
        wheel: Wheel::Right,
        fraction: 0.1,
        kind: LoadKind::Step { after_mm: 500.0 },
    }];
    let mut w = world(&s);
    w.set_command(forward(0.5));
    while w.path_length_mm() < 490.0 {
        w.advance(ms(10));
        assert_eq!(w.wheel_speeds_mm_s().left, w.wheel_speeds_mm_s().right);
    }
    w.advance(ms(1000));
    assert!(w.wheel_speeds_mm_s().right < w.wheel_speeds_mm_s().left - 40.0);
    assert!(w.true_pose().heading_rad < 0.0);
}

#[test]
fn driving_into_a_box_closes_the_front_bumper_then_stalls_on_the_rigid_body() {
    let mut s = SimSettings::paper();
    s.boxes.push(wall_ahead(2500.0));
    let mut w = world(&s);
    w.set_command(forward(0.5));
    let distance = |w: &SimWorld| 2500.0 - w.true_pose().x_mm;
    while !w.bumpers().any_closed() {
        assert!(distance(&w) > 400.0 && w.time() < Duration::from_secs(20));
        w.advance(ms(1));
    }
    assert_eq!(w.bumpers().closed_mask, 1);
    assert!(distance(&w) <= 400.0 && distance(&w) > 399.0);
    let mut closest = distance(&w);
    for _ in 0..2000 {
        w.advance(ms(1));
        closest = closest.min(distance(&w));
    }
    assert!((380.0..381.0).contains(&closest), "closest {closest}");
    assert!(w.is_blocked() && w.is_at_rest());
    let stalled = w.counts();
    w.advance(ms(1000));
    assert_eq!(w.counts(), stalled);
    assert_eq!(w.bumpers().closed_mask, 1);
    // Backing away is never blocked, and opens the switch.
    w.set_command(forward(-0.5));
    w.advance(ms(1000));
    assert!(!w.bumpers().any_closed() && w.counts().left < stalled.left);
}

#[test]
fn removing_the_box_frees_the_stalled_robot() {
    let mut s = SimSettings::paper();
    s.boxes.push(wall_ahead(2000.0));
    let mut w = world(&s);
    w.set_command(forward(0.5));
    w.advance(ms(6000));
    assert!(w.is_blocked() && w.bumpers().any_closed());
    assert!(w.remove_box("cabinet") && !w.remove_box("cabinet"));
    assert!(!w.bumpers().any_closed());
    w.advance(ms(1000));
    assert!(w.true_pose().x_mm > 1700.0);
}

#[test]
fn far_from_obstacles_the_contact_bound_is_long() {
    let mut w = world(&SimSettings::paper());
    w.set_command(forward(1.0));
    // 600 mm of gap at no more than 500·(1 + 0.02) mm/s.
    let bound = w
        .time_until_possible_contact_change()
        .map(|d| d.as_secs_f64());
    assert!(
        bound.is_some_and(|s| (s - 600.0 / 510.0).abs() < 1e-9),
        "{bound:?}"
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Stepping by the bound never skips a change of the bumper state: on a clone, the state stays
    /// the same at every fine sub-step strictly inside each bound — even when the command
    /// changes within the bound (the control loop's commands do not wake the bumper watcher).
    #[test]
    fn contact_bound_never_hides_a_change(
        x_min in 1500.0..4000.0_f64, width in 200.0..1500.0_f64,
        y_min in 300.0..3000.0_f64, depth in 200.0..1000.0_f64,
        right_diameter in 112.0..116.0_f64,
        commands in prop::collection::vec((-1.0..1.0_f64, -1.0..1.0_f64, 200_u64..2500), 1..6),
        switch in (-1.0..1.0_f64, -1.0..1.0_f64),
        error_seed in prop::option::of(0..1000_u64),
    ) {
        let mut s = error_seed.map_or_else(SimSettings::paper, realistic);
        s.right_wheel_diameter_mm = Some(right_diameter);
        s.boxes.push(BoxSettings {
            name: "box".into(), x_min_mm: x_min, y_min_mm: y_min,
            x_max_mm: x_min + width, y_max_mm: (y_min + depth).min(4000.0),
        });
        let mut w = world(&s);
        let fine = ms(1) / 2;
        for (left, right, hold_ms) in commands {
            w.set_command(WheelPair::new(DriveCommand::new(left), DriveCommand::new(right)));
            let end = w.time() + ms(hold_ms);
            while w.time() < end {
                let Some(bound) = w.time_until_possible_contact_change() else { break };
                let bound = bound.min(end - w.time());
                let before = w.bumpers();
                let mut probe = w.clone();
                let mut elapsed = fine;
                while elapsed < bound {
                    if elapsed >= bound / 2 {
                        probe.set_command(WheelPair::new(DriveCommand::new(switch.0), DriveCommand::new(switch.1)));
                    }
                    probe.advance(fine);
                    prop_assert_eq!(probe.bumpers(), before, "changed {:?} into a {:?} bound", elapsed, bound);
                    elapsed += fine;
                }
                w.advance(bound.max(w.step()));
            }
        }
    }
}

#[test]
fn slip_makes_the_true_path_differ_from_the_counts_and_repeats_with_its_seed() {
    let drive = |slip: Option<crate::settings::SlipSettings>| {
        let mut w = world(&SimSettings {
            slip,
            ..SimSettings::paper()
        });
        w.set_command(forward(0.5));
        w.advance(ms(4000));
        (w.counts(), w.true_pose(), w.path_length_mm())
    };
    let slipping = |seed| Some(crate::settings::SlipSettings { stddev: 0.05, seed });
    let (counts, clean, clean_path) = drive(None);
    let (slip_counts, slipped, slip_path) = drive(slipping(7));
    // The encoders count wheel rotation, which slip does not change...
    assert_eq!(counts, slip_counts);
    // ...but the contact points travel differently, so the robot goes elsewhere.
    assert!(
        (slip_path - clean_path).abs() > 0.01,
        "{slip_path} vs {clean_path}"
    );
    assert!(slipped.heading_rad != clean.heading_rad);
    // The same seed gives the same run; another seed another one.
    assert_eq!(drive(slipping(7)).1, slipped);
    assert_ne!(drive(slipping(8)).1, slipped);
}

/// A scripted drive touching every part of the physics (ramps, reversal, a turn, a load, a
/// diameter error, quantisation), for the golden test below.
fn scripted_drive(s: &SimSettings) -> (WheelPair<i64>, [u64; 3], u64) {
    let mut w = world(s);
    let script = [
        (0.6, 0.6, 1500),
        (0.3, -0.3, 700),
        (-0.4, -0.2, 900),
        (0.0, 0.0, 600),
    ];
    for (left, right, hold) in script {
        w.set_command(WheelPair::new(
            DriveCommand::new(left),
            DriveCommand::new(right),
        ));
        w.advance(ms(hold));
    }
    let p = w.true_pose();
    let bits = [p.x_mm.to_bits(), p.y_mm.to_bits(), p.heading_rad.to_bits()];
    (w.counts(), bits, w.path_length_mm().to_bits())
}

fn golden_settings() -> SimSettings {
    let mut s = SimSettings::paper();
    s.right_wheel_diameter_mm = Some(114.3);
    s.loads = vec![LoadSettings::new(
        Wheel::Left,
        0.03,
        LoadKind::Ramp {
            from_mm: 100.0,
            to_mm: 400.0,
        },
    )];
    s
}

/// Every error source off is the simulator as it was before they existed, bit for bit: these
/// are the counts, pose and path this drive gave then (commit 1fb7622).
#[test]
fn with_the_error_sources_off_motion_is_bit_identical_to_before_them() {
    let before = (
        WheelPair::new(179, 127),
        [
            4653481771008882326,
            4656639470645584018,
            13818759164747074041,
        ],
        4648038693229414931,
    );
    assert_eq!(scripted_drive(&golden_settings()), before);
}

/// Every error source on, at the realistic profile's magnitudes (`config/sim-realistic.toml`).
fn realistic(seed: u64) -> SimSettings {
    SimSettings {
        seed,
        traction: Some(crate::traction::TractionSettings {
            slip_per_m_s2: 0.015,
            rolling_slip: 0.001,
            spread: 0.3,
            patch_mm: 500.0,
        }),
        floor: Some(crate::floor::FloorSettings {
            bumps_per_m: 2.0,
            loss_mm: 0.3,
            load: 0.03,
            length_mm: 10.0,
        }),
        tyre: Some(crate::tyre::TyreSettings {
            radius_sd_mm: 0.02,
            base_sd_mm: 4.0,
            correlation_mm: 20000.0,
        }),
        backlash: Some(crate::backlash::BacklashSettings { wheel_deg: 0.5 }),
        motor_spread: Some(crate::spread::MotorSpreadSettings {
            gain: 0.02,
            time_constant: 0.05,
        }),
        encoder: Some(crate::encoder::EncoderSettings { edge_jitter: 0.15 }),
        stribeck: Some(crate::stribeck::StribeckSettings {
            extra: 0.02,
            speed_mm_s: 100.0,
            spread: 0.3,
        }),
        castor: Some(crate::castor::CastorSettings {
            offset_mm: 350.0,
            spacing_mm: 400.0,
            trail_mm: 30.0,
            swivel_load: 0.05,
            rolling_load: 0.01,
            spread: 0.3,
        }),
        ..golden_settings()
    }
}

#[test]
fn castors_left_sideways_by_a_turn_slow_one_wheel_at_the_start_of_a_leg() {
    // Open loop, equal commands: with the castors as a counter-clockwise turn leaves them, the
    // outer castor's swivel loads the left wheel for the first ~100 mm and the robot turns left;
    // with castors already trailing, both wheels see the same rolling friction.
    let leg = |headings: [f64; 2]| {
        let mut w = world(&SimSettings {
            castor: realistic(1)
                .castor
                .map(|c| crate::castor::CastorSettings { spread: 0.0, ..c }),
            ..SimSettings::paper()
        });
        w.castors.as_mut().unwrap().set_headings(headings);
        w.set_command(forward(0.6));
        w.advance(ms(2000));
        let c = w.counts();
        (c.right - c.left, w.true_pose().heading_rad)
    };
    let (trailing_e, trailing_theta) = leg([0.0, 0.0]);
    assert_eq!(trailing_e, 0);
    assert!(trailing_theta.abs() < 1e-9);
    let (e, theta) = leg([-2.1, -1.05]);
    assert!(e >= 2, "{e}");
    assert!(theta > 0.005, "{theta}");
}

#[test]
fn the_error_sources_repeat_with_the_seed_and_differ_with_another() {
    let run = scripted_drive(&realistic(3));
    assert_ne!(run, scripted_drive(&golden_settings()));
    assert_eq!(scripted_drive(&realistic(3)), run);
    assert_ne!(scripted_drive(&realistic(4)).1, run.1);
}

#[test]
fn switching_one_source_leaves_the_others_draws_alone() {
    // The encoder's edges change only what is counted: the true motion of the other six sources
    // is the same with or without it, bit for bit.
    let without_encoder = SimSettings {
        encoder: None,
        ..realistic(3)
    };
    let (counts, pose, path) = scripted_drive(&realistic(3));
    let (plain_counts, plain_pose, plain_path) = scripted_drive(&without_encoder);
    assert_eq!((pose, path), (plain_pose, plain_path));
    assert!((counts.left - plain_counts.left).abs() <= 1);
    assert!((counts.right - plain_counts.right).abs() <= 1);
}

#[test]
fn backlash_is_seen_by_the_encoder_but_not_by_the_floor() {
    let play = |wheel_deg| {
        let mut w = world(&SimSettings {
            backlash: Some(crate::backlash::BacklashSettings { wheel_deg }),
            ..SimSettings::paper()
        });
        w.set_command(forward(0.5));
        w.advance(ms(2000));
        w.set_command(forward(-0.5));
        w.advance(ms(2000));
        w.set_command(forward(0.0));
        w.advance(ms(1000));
        (w.counts(), w.true_pose().x_mm)
    };
    let (counts, x) = play(0.0);
    let (play_counts, play_x) = play(2.0);
    assert_eq!(counts, play_counts);
    // Forward, then back by as much: the reversal's 2° of play (1.99 mm on a 57 mm wheel) is
    // lost backwards, the start's place in the play (uniform) is lost forwards, so the robot
    // ends between 0 and one play's travel ahead of where the play-free one does.
    let play_mm = 2.0_f64.to_radians() * 57.0;
    let shift = play_x - x;
    assert!(
        shift > 0.0 && shift <= play_mm + 1e-9,
        "{shift} vs {play_mm}"
    );
}

#[test]
fn stribeck_friction_costs_speed_only_at_low_speed() {
    let speed = |u: f64, stribeck| {
        let mut w = world(&SimSettings {
            stribeck,
            ..SimSettings::paper()
        });
        w.set_command(forward(u));
        w.advance(ms(2000));
        w.wheel_speeds_mm_s().left
    };
    let s = Some(crate::stribeck::StribeckSettings {
        extra: 0.02,
        speed_mm_s: 100.0,
        spread: 0.0,
    });
    // At 300 mm/s the extra has faded to e^{−9}; at creep (~30 mm/s) it costs most of its 10 mm/s.
    assert!((speed(0.6, s) - speed(0.6, None)).abs() < 0.01);
    let slow = speed(0.1, None) - speed(0.1, s);
    assert!(slow > 5.0 && slow < 10.0, "{slow}");
}

#[test]
fn floor_bumps_and_traction_slip_shorten_the_true_path_not_the_counts() {
    // Rolled distance (motor side, nominal radius: the encoders' view) and true path, all in
    // the fixed sub-steps a world with an error source takes: what differs is the sources alone.
    let drive = |s: &SimSettings| {
        let mut w = world(s).with_fixed_steps();
        w.set_command(forward(0.6));
        w.advance(ms(10_000));
        let rolled = w.wheel_travel_mm();
        ((rolled.left + rolled.right) / 2.0, w.path_length_mm())
    };
    let (rolled, path) = drive(&SimSettings::paper());
    assert!((rolled - path).abs() < 1e-9);
    let floor = realistic(1).floor;
    let (floor_rolled, floor_path) = drive(&SimSettings {
        floor,
        ..SimSettings::paper()
    });
    // The bumps' load slows the motors (the encoders see that: ~0.3 mm a bump at τ = 80 ms)...
    assert!(floor_rolled < rolled - 0.5, "{floor_rolled} vs {rolled}");
    // ...and over ~2.9 m, ~6 bumps a wheel at 0.24 mm each on average lose ~1.4 mm of the
    // centre's travel that the encoders never see.
    let unseen = floor_rolled - floor_path;
    assert!(unseen > 0.3 && unseen < 4.0, "{unseen}");
    let traction = realistic(1).traction;
    let (slip_rolled, slip_path) = drive(&SimSettings {
        traction,
        ..SimSettings::paper()
    });
    assert_eq!(slip_rolled, rolled);
    // The rolling slip (0.1 % ± 30 %) over ~2.9 m, and 0.6 mm on the start's ramp on top.
    let unseen = slip_rolled - slip_path;
    assert!(unseen > 1.5 && unseen < 6.0, "{unseen}");
}

/// A drive with every kind of stretch an exact step must get right: starts from rest, cruise,
/// unequal wheels (an arc whose curvature changes as the motors settle), a turn on the spot,
/// reversing through zero, coasting to a stop, a start against a constant load.
fn mixed_drive(w: &mut SimWorld, hold: impl Fn(&mut SimWorld, Duration)) {
    let script = [
        (0.6, 0.6, 1500),
        (0.62, 0.55, 700),
        (0.3, -0.3, 900),
        (-0.4, -0.2, 450),
        (0.5, 0.5, 333),
        (0.0, 0.0, 1200),
        (0.2, 0.45, 800),
    ];
    for (left, right, ms_) in script {
        w.set_command(WheelPair::new(
            DriveCommand::new(left),
            DriveCommand::new(right),
        ));
        hold(w, ms(ms_));
    }
}

fn constant_load() -> SimSettings {
    let mut s = SimSettings::paper();
    s.right_wheel_diameter_mm = Some(114.3);
    s.loads = vec![LoadSettings::new(Wheel::Left, 0.03, LoadKind::Constant)];
    s
}

/// In 50 ms stretches, as the control loop queries the world.
fn in_samples(w: &mut SimWorld, d: Duration) {
    let mut left = d;
    while !left.is_zero() {
        let h = left.min(ms(50));
        w.advance(h);
        left -= h;
    }
}

#[test]
fn an_exact_step_lands_where_a_hundredth_of_a_millisecond_of_sub_steps_does() {
    let mut fine_settings = constant_load();
    fine_settings.step_ms = 0.01;
    let mut exact = world(&constant_load());
    let mut fine = world(&fine_settings).with_fixed_steps();
    assert!(exact.takes_exact_steps() && !fine.takes_exact_steps());
    mixed_drive(&mut exact, in_samples);
    mixed_drive(&mut fine, in_samples);
    let (a, b) = (exact.true_pose(), fine.true_pose());
    let e = a.error_of(&b);
    // The fine sub-steps' own arc error is ~10⁻⁹ mm a step over 900 000 of them.
    assert!(e.distance_mm < 1e-5, "{e:?}");
    assert!(e.heading_rad.abs() < 1e-9, "{e:?}");
    assert_eq!(exact.counts(), fine.counts());
    assert!((exact.path_length_mm() - fine.path_length_mm()).abs() < 1e-5);
    assert!(exact.sub_steps() * 100 < fine.sub_steps());
}

#[test]
fn exact_steps_keep_the_counts_and_all_but_the_last_digits_of_two_millisecond_sub_steps() {
    let mut exact = world(&constant_load());
    let mut fixed = world(&constant_load()).with_fixed_steps();
    mixed_drive(&mut exact, in_samples);
    mixed_drive(&mut fixed, in_samples);
    assert_eq!(exact.counts(), fixed.counts());
    let e = exact.true_pose().error_of(&fixed.true_pose());
    assert!(e.distance_mm < 1e-3 && e.heading_rad.abs() < 1e-9, "{e:?}");
    assert!((exact.path_length_mm() - fixed.path_length_mm()).abs() < 1e-3);
    assert_eq!(exact.wheel_speeds_mm_s(), exact.wheel_speeds_mm_s());
}

#[test]
fn only_a_world_whose_physics_is_exact_over_any_stretch_takes_exact_steps() {
    assert!(world(&SimSettings::paper()).takes_exact_steps());
    assert!(world(&constant_load()).takes_exact_steps());
    assert!(
        !world(&golden_settings()).takes_exact_steps(),
        "a ramp load"
    );
    assert!(!world(&realistic(1)).takes_exact_steps());
    // Taking out the error sources keeps the motors' spread: two time constants, fixed steps.
    assert!(
        !world(&realistic(1))
            .without_error_sources()
            .takes_exact_steps()
    );
    let mut same_motors = realistic(1);
    same_motors.motor_spread = None;
    same_motors.loads.clear();
    assert!(
        world(&same_motors)
            .without_error_sources()
            .takes_exact_steps()
    );
    let mut w = world(&SimSettings::paper());
    w.set_loads(golden_settings().loads);
    assert!(!w.takes_exact_steps());
}

#[test]
fn within_reach_of_an_obstacle_the_fine_steps_take_over_and_contact_is_where_it_was() {
    let mut s = SimSettings::paper();
    s.boxes = vec![wall_ahead(3000.0)];
    let stop_at = |w: SimWorld| {
        let mut w = w;
        w.set_command(forward(0.5));
        let mut closed_at = None;
        for i in 0..400 {
            in_samples(&mut w, ms(50));
            if closed_at.is_none() && w.bumpers().any_closed() {
                closed_at = Some(i);
            }
        }
        (closed_at, w.true_pose(), w.is_blocked(), w.counts())
    };
    let (exact_closed, exact_pose, exact_blocked, exact_counts) = stop_at(world(&s));
    let (fixed_closed, fixed_pose, fixed_blocked, fixed_counts) =
        stop_at(world(&s).with_fixed_steps());
    assert_eq!(exact_closed, fixed_closed);
    assert!(exact_closed.is_some() && exact_blocked && fixed_blocked);
    // Stalled on the rigid body within one 2 ms sub-step's travel of each other.
    assert!((exact_pose.x_mm - fixed_pose.x_mm).abs() < steady_mm_s() * 0.002);
    assert!((exact_counts.left - fixed_counts.left).abs() <= 1);
}
