//! The simulated platform in its room: pure state and physics, no clock and no I/O, so that tests
//! step it deterministically and the async devices only decide *when* to advance it.
//!
//! Mechanical errors are injected the way the paper describes them: the encoders count wheel
//! *angle* at the nominal millimetres per pulse, while the ground travel is that angle times the
//! *true* radius, and the heading changes with the *true* wheel base.
//!
//! The non-systematic error sources (each `None` unless configured) enter one sub-step in the
//! order a real drive train has them: speed-dependent friction and floor bumps load the motors
//! ([`Stribeck`], [`Floor::load`]), each wheel has its own [`Motor`] ([`crate::spread`]), the
//! encoder counts the motor shaft ([`Edges`]) while the wheel follows it through the gear's
//! [`Backlash`], the tyre rolls at its wandering effective radius over its wandering effective
//! base ([`Tyre`]), and its contact point slips ([`Traction`]) and loses travel at bumps.

use crate::backlash::Backlash;
use crate::castor::Castors;
use crate::contact::Obstacles;
use crate::encoder::Edges;
use crate::floor::Floor;
use crate::motor::{Motor, StepDecay, WheelState};
use crate::settings::LoadKind;
use crate::settings::{BoxSettings, LoadSettings, SimSettings, SlipSettings};
use crate::stribeck::Stribeck;
use crate::traction::Traction;
use crate::tyre::Tyre;
use bedside_runtime::hal::{BumperState, DriveCommand};
use bedside_runtime::odometry::integrate_arc;
use bedside_runtime::pose::Pose;
use bedside_runtime::settings::{PlatformSettings, RoomSettings};
use bedside_runtime::wheels::{Wheel, WheelPair};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::time::Duration;

/// The longest bound [`SimWorld::time_until_possible_contact_change`] reports.
const LONGEST_BOUND_S: f64 = 3600.0;

/// Taken off the clearance's lower bound at every sub-step besides the distance moved: far more
/// than the rounding of the clearance and of the distances summed into the bound (~10⁻¹² mm).
const CLEARANCE_BOUND_SLACK_MM: f64 = 1e-9;

/// Gauss–Legendre nodes on [−1, 1] and their weights, four points: exact for polynomials up to
/// degree 7. The integrands of an exact step ([`SimWorld::exact_step`]) are smooth sums of the
/// motors' exponentials between their kinks, over a sample period or less, well under the motors'
/// time constant: the quadrature's error there is below 10⁻⁹ mm.
const GAUSS_LEGENDRE_4: [(f64, f64); 4] = [
    (-0.861_136_311_594_052_6, 0.347_854_845_137_453_9),
    (-0.339_981_043_584_856_3, 0.652_145_154_862_546_1),
    (0.339_981_043_584_856_3, 0.652_145_154_862_546_1),
    (0.861_136_311_594_052_6, 0.347_854_845_137_453_9),
];

/// The simulated platform, its motors and the obstacles around it.
#[derive(Debug, Clone)]
pub struct SimWorld {
    step: Duration,
    motors: WheelPair<Motor>,
    /// Each motor's decay over one full `step`, precomputed.
    step_decays: WheelPair<StepDecay>,
    friction: f64,
    command_levels: u32,
    nominal_radius_mm: f64,
    rad_per_pulse: f64,
    true_radius_mm: WheelPair<f64>,
    true_base_mm: f64,
    body_radius_mm: f64,
    rigid_radius_mm: f64,
    obstacles: Obstacles,
    loads: Vec<LoadSettings>,
    time: Duration,
    wheels: WheelPair<WheelState>,
    command: WheelPair<DriveCommand>,
    /// `command` at the drive's resolution, kept with it (every sub-step reads it).
    quantised: WheelPair<f64>,
    pose: Pose,
    /// Distance from the centre to the nearest obstacle at `pose` where `clearance_exact`,
    /// otherwise a lower bound of it (see [`SimWorld::sub_step`]).
    clearance_mm: f64,
    clearance_exact: bool,
    path_mm: f64,
    /// The last sub-step was rejected against an obstacle; with nothing changed the next one would
    /// be too, so the world is at rest until a command, an obstacle or a load changes.
    blocked: bool,
    bumpers: BumperState,
    slip: Option<Slip>,
    traction: Option<Traction>,
    floor: Option<Floor>,
    tyre: Option<Tyre>,
    backlash: Option<Backlash>,
    edges: Option<Edges>,
    stribeck: Option<Stribeck>,
    castors: Option<Castors>,
    /// Each wheel's rolled path (both directions counted) at its effective radius: where it is on
    /// the floor's bumps and the traction's patches.
    wheel_path_mm: WheelPair<f64>,
    /// Bounds of the error sources' effects, for [`SimWorld::time_until_possible_contact_change`]:
    /// the most friction they add, the most they add to a true radius, and the most the ground
    /// travel can exceed the rolled one.
    max_extra_friction: f64,
    max_radius_offset_mm: f64,
    max_ground_factor: f64,
    /// Physics sub-steps taken so far (the simulator's unit of work, reported by the sim-speed
    /// bench), exact steps included.
    sub_steps: u64,
    /// Whether nothing in this world depends on the length of a sub-step, so that a stretch far
    /// from every obstacle can be advanced in one exact step ([`SimWorld::exact_step`]).
    exact_steps: bool,
    /// Fixed sub-steps everywhere, whatever the world ([`SimWorld::with_fixed_steps`]).
    fixed_steps_only: bool,
}

/// The slip process: its distribution and its seeded generator.
#[derive(Debug, Clone)]
struct Slip {
    fraction: Normal<f64>,
    rng: ChaCha8Rng,
}

impl Slip {
    fn new(settings: &SlipSettings) -> Option<Self> {
        let fraction = Normal::new(0.0, settings.stddev).ok()?;
        Some(Slip {
            fraction,
            rng: ChaCha8Rng::seed_from_u64(settings.seed),
        })
    }

    /// The share of each wheel's rolled distance its contact point really travels.
    fn factors(&mut self) -> WheelPair<f64> {
        let mut draw = || (1.0 - self.fraction.sample(&mut self.rng)).clamp(0.0, 2.0);
        let left = draw();
        WheelPair::new(left, draw())
    }
}

impl SimWorld {
    /// Builds the world at rest at `start`. Values are validated by [`SimSettings::check`], not
    /// here; the few that would hang or poison the physics (a zero step, a zero time constant)
    /// are clamped into a usable range instead of panicking.
    pub fn new(
        settings: &SimSettings,
        platform: &PlatformSettings,
        room: &RoomSettings,
        start: Pose,
    ) -> Self {
        let nominal_radius_mm = platform.wheel_diameter_mm / 2.0;
        let step_ms = usable(
            settings.step_ms,
            crate::settings::MIN_STEP_MS,
            crate::settings::MAX_STEP_MS,
        );
        let true_radius = |d: Option<f64>| d.unwrap_or(platform.wheel_diameter_mm) / 2.0;
        let obstacles = Obstacles {
            room: room.clone(),
            // The furniture the runtime knows is in the world too, with the boxes only the
            // simulator knows.
            boxes: room
                .obstacles
                .iter()
                .chain(&settings.boxes)
                .cloned()
                .collect(),
        };
        let bumpers = obstacles.bumpers(&start, platform.body_radius_mm);
        let clearance_mm = obstacles.clearance(start.position());
        let step = Duration::from_secs_f64(step_ms / 1000.0);
        let motor = Motor {
            full_speed_rad_s: platform.full_command_speed_mm_s / nominal_radius_mm,
            time_constant_s: usable(
                settings.motor_time_constant_ms,
                crate::settings::MIN_MOTOR_TIME_CONSTANT_MS,
                crate::settings::MAX_MOTOR_TIME_CONSTANT_MS,
            ) / 1000.0,
        };
        let seed = settings.seed;
        let motors = settings
            .motor_spread
            .map_or(WheelPair::splat(motor), |s| s.motors(motor, seed));
        let max_extra_friction = settings.floor.map_or(0.0, |f| f.max_load())
            + settings.stribeck.map_or(0.0, |s| s.max_extra())
            + settings
                .castor
                .map_or(0.0, |c| c.max_load(platform.wheel_base_mm));
        let mut world = Self {
            step,
            step_decays: motors.map(|m| StepDecay::new(&m, step.as_secs_f64())),
            motors,
            friction: settings.friction.max(0.0),
            command_levels: settings.command_levels,
            nominal_radius_mm,
            rad_per_pulse: platform.mm_per_pulse / nominal_radius_mm,
            true_radius_mm: WheelPair::new(
                true_radius(settings.left_wheel_diameter_mm),
                true_radius(settings.right_wheel_diameter_mm),
            ),
            true_base_mm: settings.wheel_base_mm.unwrap_or(platform.wheel_base_mm),
            body_radius_mm: platform.body_radius_mm,
            rigid_radius_mm: (platform.body_radius_mm - settings.bumper_travel_mm).max(0.0),
            obstacles,
            loads: settings.loads.clone(),
            time: Duration::ZERO,
            wheels: WheelPair::default(),
            command: WheelPair::splat(DriveCommand::STOP),
            quantised: WheelPair::splat(0.0),
            pose: start,
            clearance_mm,
            clearance_exact: true,
            path_mm: 0.0,
            blocked: false,
            bumpers,
            // `check` keeps the deviation finite and non-negative, which is all Normal needs.
            slip: settings.slip.as_ref().and_then(Slip::new),
            traction: settings.traction.map(|s| Traction::new(&s, seed)),
            floor: settings.floor.map(|s| Floor::new(&s, seed)),
            tyre: settings.tyre.map(|s| Tyre::new(&s, seed)),
            backlash: settings.backlash.map(|s| Backlash::new(&s, seed)),
            edges: settings.encoder.map(|s| Edges::new(&s, seed)),
            stribeck: settings.stribeck.map(|s| Stribeck::new(&s, seed)),
            castors: settings
                .castor
                .map(|s| Castors::new(&s, platform.wheel_base_mm, seed)),
            wheel_path_mm: WheelPair::splat(0.0),
            max_extra_friction,
            max_radius_offset_mm: settings.tyre.map_or(0.0, |t| t.max_radius_offset_mm()),
            max_ground_factor: if settings.traction.is_some() {
                Traction::max_factor()
            } else {
                1.0
            },
            sub_steps: 0,
            exact_steps: false,
            fixed_steps_only: false,
        };
        world.refresh_exact_steps();
        world
    }

    /// Sets `exact_steps`: a world takes fixed sub-steps of `step` wherever something in it
    /// evolves per sub-step — every non-systematic error source does (slip and the tyres draw
    /// per sub-step, the castors swivel, the floor's bumps and Stribeck friction act on the motors
    /// from one sub-step to the next) — or acts at a point of the path (a step or ramp load), or
    /// the two motors differ in time constant (the centre's speed then has no closed-form zero,
    /// which the path length needs). Otherwise the motors' solution and the pose's quadrature are
    /// exact over any stretch, and only contact needs the fine step.
    fn refresh_exact_steps(&mut self) {
        self.exact_steps = !self.fixed_steps_only
            && self.slip.is_none()
            && self.traction.is_none()
            && self.floor.is_none()
            && self.tyre.is_none()
            && self.backlash.is_none()
            && self.stribeck.is_none()
            && self.castors.is_none()
            && self.motors.left.time_constant_s == self.motors.right.time_constant_s
            && self.loads.iter().all(|l| l.kind == LoadKind::Constant);
    }

    /// This world as it is, with every non-systematic error source taken out (slip, traction,
    /// floor, tyre, backlash, encoder edges, Stribeck friction, castors) and the systematic ones
    /// kept: what the sim-speed bench replays a run's physics on to tell the error sources' share
    /// of the time from the sub-steps' own.
    pub fn without_error_sources(&self) -> SimWorld {
        let mut world = SimWorld {
            slip: None,
            traction: None,
            floor: None,
            tyre: None,
            backlash: None,
            edges: None,
            stribeck: None,
            castors: None,
            max_extra_friction: 0.0,
            max_radius_offset_mm: 0.0,
            max_ground_factor: 1.0,
            ..self.clone()
        };
        world.refresh_exact_steps();
        world
    }

    /// The same world, always in fixed sub-steps of `step` (the simulator as it was before
    /// exact steps: for comparing the two).
    pub fn with_fixed_steps(mut self) -> SimWorld {
        self.fixed_steps_only = true;
        self.refresh_exact_steps();
        self
    }

    /// Whether stretches far from obstacles are advanced in one exact step.
    pub fn takes_exact_steps(&self) -> bool {
        self.exact_steps
    }

    /// Physics sub-steps taken since the world was built.
    pub fn sub_steps(&self) -> u64 {
        self.sub_steps
    }

    /// Advances by `dt`: a world at rest jumps; far from every obstacle, where the world allows
    /// it, in one exact step; otherwise (and within reach of an obstacle) in sub-steps of `step`,
    /// the last one partial.
    pub fn advance(&mut self, dt: Duration) {
        let end = self.time.saturating_add(dt);
        while self.time < end {
            if self.is_at_rest() {
                self.time = end;
                return;
            }
            let remaining = end - self.time;
            let h = match self.exact_stretch(remaining) {
                Some((h, clearance_mm)) => {
                    self.exact_step(h.as_secs_f64(), clearance_mm);
                    h
                }
                None => {
                    let h = remaining.min(self.step);
                    self.sub_step(h.as_secs_f64());
                    h
                }
            };
            self.time += h;
        }
    }

    /// How much of `remaining` one exact step may take, and the clearance it starts from: all
    /// of it while the body provably stays beyond its radius of every obstacle (the clearance
    /// against the farthest the centre can get: the faster rim's speed bound over the stretch),
    /// the part up to where contact becomes possible if that is longer than a fixed sub-step,
    /// else none.
    fn exact_stretch(&self, remaining: Duration) -> Option<(Duration, f64)> {
        if !self.exact_steps {
            return None;
        }
        let clearance_mm = self.exact_clearance();
        let room = clearance_mm - self.body_radius_mm - CLEARANCE_BOUND_SLACK_MM;
        if room.is_nan() || room <= 0.0 {
            return None;
        }
        let command = self.quantised;
        let friction = self.friction_per_wheel();
        let bound = |w: Wheel| {
            let (motor, wheel) = (self.motors.get(w), self.wheels.get(w));
            let target = motor.full_speed_rad_s * (command.get(w).abs() + friction.get(w));
            wheel.speed_rad_s.abs().max(target) * self.true_radius_mm.get(w)
        };
        let speed_mm_s = bound(Wheel::Left).max(bound(Wheel::Right));
        if speed_mm_s * remaining.as_secs_f64() < room {
            return Some((remaining, clearance_mm));
        }
        // A little short of the bound, so that rounding the time to nanoseconds cannot cross it.
        let reach = Duration::try_from_secs_f64(room / speed_mm_s * 0.999).ok()?;
        (reach > self.step).then_some((reach, clearance_mm))
    }

    /// Advances `dt` seconds in one step, exactly: each motor's own solution over the whole
    /// stretch (the command and friction are constant in it), and the pose by quadrature of the
    /// centre's velocity along the heading the wheels' travel makes — split where a motor's speed
    /// or the centre's has a kink or changes sign, so that every piece is smooth and the path
    /// length sums its pieces' travel. The fixed sub-steps' arcs take each 2 ms as a constant
    /// curvature; this integrates the curvature as it changes (the two agree to ~10⁻⁵ mm over a
    /// mission, and the counts to the pulse).
    fn exact_step(&mut self, dt: f64, clearance_mm: f64) {
        self.sub_steps += 1;
        let command = self.quantised;
        let friction = self.friction_per_wheel();
        let (start, motors) = (self.wheels, self.motors);
        let at = |t: f64| {
            WheelPair::new(
                motors
                    .left
                    .advance(start.left, command.left, friction.left, t),
                motors
                    .right
                    .advance(start.right, command.right, friction.right, t),
            )
        };
        let radius = self.true_radius_mm;
        let base = self.true_base_mm;
        // Each wheel's travel and the centre's velocity `t` seconds into the step.
        let travel_at = |w: &WheelPair<WheelState>| {
            w.zip_with(start, |n, o| n.angle_rad - o.angle_rad)
                .zip_with(radius, |angle, r| angle * r)
        };
        let velocity = |w: &WheelPair<WheelState>| {
            (w.left.speed_rad_s * radius.left + w.right.speed_rad_s * radius.right) / 2.0
        };
        // At most one kink per wheel, then the step's end: on the stack, as the control thread
        // that steps the world allocates nothing per cycle (`tests/no_alloc.rs`).
        let mut kinks = [dt; 3];
        let mut pieces = 0;
        for &w in &Wheel::BOTH {
            if let Some(t) = motors
                .get(w)
                .zero_crossing(*start.get(w), *command.get(w), *friction.get(w))
                .filter(|&t| t > 0.0 && t < dt)
            {
                kinks[pieces] = t;
                pieces += 1;
            }
        }
        kinks[..pieces].sort_by(f64::total_cmp);
        kinks[pieces] = dt;
        pieces += 1;
        let heading = self.pose.heading_rad;
        let (mut dx, mut dy, mut path, mut from) = (0.0, 0.0, 0.0, 0.0);
        let mut from_travel = WheelPair::splat(0.0);
        for &to in &kinks[..pieces] {
            // Within a piece both speeds are ω* + (ω0 − ω*)·e^{−t/τ} with one τ: so is the
            // centre's, whose sign change (if any) splits the path's sum.
            let state = at(from);
            let target = |w: Wheel| {
                let s = *state.get(w);
                let u = *command.get(w);
                let f = *friction.get(w);
                let turning = if s.speed_rad_s == 0.0 {
                    u
                } else {
                    s.speed_rad_s
                };
                if s.speed_rad_s == 0.0 && Motor::holds(u, f) {
                    0.0
                } else {
                    motors.get(w).full_speed_rad_s * (u - f * turning.signum())
                }
            };
            let steady =
                (target(Wheel::Left) * radius.left + target(Wheel::Right) * radius.right) / 2.0;
            let transient = velocity(&state) - steady;
            let tau = motors.left.time_constant_s;
            let turn = -steady / transient;
            let mut ends = [to; 2];
            let mut parts = 1;
            if transient != 0.0 && turn > 0.0 && turn < 1.0 {
                let reverses = from - tau * turn.ln();
                if reverses > from && reverses < to {
                    ends = [reverses, to];
                    parts = 2;
                }
            }
            for &end in &ends[..parts] {
                let (mid, half) = ((from + end) / 2.0, (end - from) / 2.0);
                for (node, weight) in GAUSS_LEGENDRE_4 {
                    let wheels = at(mid + half * node);
                    let travel = travel_at(&wheels);
                    let (sin, cos) = (heading + (travel.right - travel.left) / base).sin_cos();
                    let v = velocity(&wheels) * half * weight;
                    dx += v * cos;
                    dy += v * sin;
                }
                let travel = travel_at(&at(end));
                path += ((travel.left + travel.right) / 2.0
                    - (from_travel.left + from_travel.right) / 2.0)
                    .abs();
                (from, from_travel) = (end, travel);
            }
        }
        let next = at(dt);
        let travel = travel_at(&next);
        let moved = dx.abs() + dy.abs();
        self.wheels = next;
        self.pose = Pose::new(
            self.pose.x_mm + dx,
            self.pose.y_mm + dy,
            heading + (travel.right - travel.left) / base,
        );
        self.path_mm += path;
        // Beyond reach of every obstacle throughout (`exact_stretch`): no stall, no switch.
        self.clearance_mm = clearance_mm - moved - CLEARANCE_BOUND_SLACK_MM;
        self.clearance_exact = false;
        self.blocked = false;
        self.bumpers = BumperState::default();
    }

    /// Advances to the absolute sim time `t`; a time already passed is a no-op.
    pub fn advance_to(&mut self, t: Duration) {
        if t > self.time {
            self.advance(t - self.time);
        }
    }

    fn sub_step(&mut self, dt: f64) {
        self.sub_steps += 1;
        let command = self.quantised;
        let friction = self.friction_per_wheel();
        let (motors, decays) = (&self.motors, &self.step_decays);
        let next = WheelPair::new(
            motors.left.advance_with(
                self.wheels.left,
                command.left,
                friction.left,
                dt,
                &decays.left,
            ),
            motors.right.advance_with(
                self.wheels.right,
                command.right,
                friction.right,
                dt,
                &decays.right,
            ),
        );
        let mut turned = next.zip_with(self.wheels, |n, o| n.angle_rad - o.angle_rad);
        let mut lag = None;
        if let Some(backlash) = &self.backlash {
            let followed = turned.zip_with(backlash.lag(), |t, l| backlash.follow(l, t));
            turned = followed.map(|(wheel, _)| wheel);
            lag = Some(followed.map(|(_, lag)| lag));
        }
        let radius = match &self.tyre {
            Some(tyre) => WheelPair::new(
                self.true_radius_mm.left + tyre.radius_offset_mm(Wheel::Left),
                self.true_radius_mm.right + tyre.radius_offset_mm(Wheel::Right),
            ),
            None => self.true_radius_mm,
        };
        let rolled = turned.zip_with(radius, |angle, radius| angle * radius);
        let mut travel = rolled;
        if let Some(slip) = &mut self.slip {
            travel = travel.zip_with(slip.factors(), |t, f| t * f);
        }
        if let Some(traction) = &self.traction {
            for w in Wheel::BOTH {
                let accel = (next.get(w).speed_rad_s - self.wheels.get(w).speed_rad_s) / dt
                    * self.nominal_radius_mm;
                *travel.get_mut(w) *= traction.factor(w, accel, *rolled.get(w));
            }
        }
        if let Some(floor) = &self.floor {
            for w in Wheel::BOTH {
                *travel.get_mut(w) = floor.travel(w, *travel.get(w));
            }
        }
        let base = self.true_base_mm + self.tyre.as_ref().map_or(0.0, Tyre::base_offset_mm);
        let pose = integrate_arc(&self.pose, travel.left, travel.right, base);
        // The clearance decides something only within the body's radius of an obstacle: it
        // stalls the wheels short of the rigid contact, and it closes switches. The clearance
        // changes no faster than the centre moves (a distance to walls and boxes), so the last
        // exact value less the distance moved since (taxicab: never less than the straight
        // line) is a lower bound; while that bound is beyond the body's radius, neither test can
        // come out otherwise than with the exact value, and the per-obstacle scan is skipped.
        let moved = (pose.x_mm - self.pose.x_mm).abs() + (pose.y_mm - self.pose.y_mm).abs();
        let bound = self.clearance_mm - moved - CLEARANCE_BOUND_SLACK_MM;
        let after = if bound > self.body_radius_mm {
            None
        } else {
            let before = self.exact_clearance();
            let after = self.obstacles.clearance(pose.position());
            // The wheels stall: the body stops within one sub-step's travel short of the rigid
            // contact. Only motion *into* an obstacle is rejected, so a body that starts (or is
            // boxed in) too close can still back out.
            if after < self.rigid_radius_mm && after < before {
                self.wheels.left.speed_rad_s = 0.0;
                self.wheels.right.speed_rad_s = 0.0;
                self.blocked = true;
                (self.clearance_mm, self.clearance_exact) = (before, true);
                return;
            }
            Some(after)
        };
        self.wheels = next;
        self.pose = pose;
        if let Some(castors) = &mut self.castors {
            castors.commit(
                (travel.left + travel.right) / 2.0,
                (travel.right - travel.left) / base,
            );
        }
        (self.clearance_mm, self.clearance_exact) = (after.unwrap_or(bound), after.is_some());
        let centre_mm = ((travel.left + travel.right) / 2.0).abs();
        self.path_mm += centre_mm;
        self.commit_error_sources(rolled, lag, centre_mm);
        self.blocked = false;
        // A switch closes only for an obstacle within the body radius, and the nearest one is
        // at least `clearance_mm` away: beyond it none can be closed, and the per-obstacle scan
        // is skipped.
        self.bumpers = if self.clearance_mm > self.body_radius_mm {
            BumperState::default()
        } else {
            self.obstacles.bumpers(&self.pose, self.body_radius_mm)
        };
    }

    /// The distance from the centre to the nearest obstacle: the value kept, or, where only a
    /// bound of it is kept, computed (the same value, a function of the pose alone).
    fn exact_clearance(&self) -> f64 {
        if self.clearance_exact {
            self.clearance_mm
        } else {
            self.obstacles.clearance(self.pose.position())
        }
    }

    /// Moves the error sources on after an accepted sub-step in which the wheels rolled `rolled`
    /// (mm at their effective radius) and the centre travelled `centre_mm`.
    fn commit_error_sources(
        &mut self,
        rolled: WheelPair<f64>,
        lag: Option<WheelPair<f64>>,
        centre_mm: f64,
    ) {
        if let (Some(backlash), Some(lag)) = (&mut self.backlash, lag) {
            backlash.set_lag(lag);
        }
        if self.traction.is_none() && self.floor.is_none() {
            return self.commit_tyre(centre_mm);
        }
        for w in Wheel::BOTH {
            let path = self.wheel_path_mm.get_mut(w);
            *path += rolled.get(w).abs();
            let path = *path;
            if let Some(traction) = &mut self.traction {
                traction.commit(w, path);
            }
            if let Some(floor) = &mut self.floor {
                floor.commit(w, *rolled.get(w), path);
            }
        }
        self.commit_tyre(centre_mm);
    }

    fn commit_tyre(&mut self, centre_mm: f64) {
        if let Some(tyre) = &mut self.tyre {
            tyre.commit(centre_mm);
        }
    }

    fn quantised_command(&self) -> WheelPair<f64> {
        self.quantised
    }

    fn quantise(&self, command: WheelPair<DriveCommand>) -> WheelPair<f64> {
        let levels = f64::from(self.command_levels);
        command.map(|c| {
            let u = c.fraction();
            if self.command_levels == 0 {
                u
            } else {
                u.signum() * (u.abs() * levels).round() / levels
            }
        })
    }

    fn friction_per_wheel(&self) -> WheelPair<f64> {
        let mut friction = WheelPair::splat(self.friction);
        for load in &self.loads {
            *friction.get_mut(load.wheel) += load.fraction_at(self.path_mm).max(0.0);
        }
        if let Some(stribeck) = &self.stribeck {
            for w in Wheel::BOTH {
                let rim_mm_s = self.wheels.get(w).speed_rad_s.abs() * self.nominal_radius_mm;
                *friction.get_mut(w) += stribeck.extra(w, rim_mm_s);
            }
        }
        // A bump loads a wheel that rolls over it, not one standing on it: where on the edge a
        // wheel stopped decides whether starting takes more or less, and a stopped wheel held
        // for ever by its bump would be a stall no real one has.
        if let Some(floor) = &self.floor {
            for w in Wheel::BOTH {
                if self.wheels.get(w).speed_rad_s != 0.0 {
                    *friction.get_mut(w) += floor.load(w, *self.wheel_path_mm.get(w));
                }
            }
        }
        // The castors' forces act along the platform: a drive turning backward is helped by what
        // loads one turning forward. Like a bump they load only a turning wheel, and with the
        // other friction they never drive one (the castors only resist the platform's motion).
        if let Some(castors) = &self.castors {
            let loads = castors.loads_at(self.wheel_speeds_mm_s());
            for w in Wheel::BOTH {
                let speed = self.wheels.get(w).speed_rad_s;
                if speed != 0.0 {
                    let f = friction.get_mut(w);
                    *f = (*f + loads.get(w) * speed.signum()).max(0.0);
                }
            }
        }
        friction
    }

    pub fn set_command(&mut self, command: WheelPair<DriveCommand>) {
        if command != self.command {
            self.blocked = false;
        }
        self.command = command;
        self.quantised = self.quantise(command);
    }

    pub fn command(&self) -> WheelPair<DriveCommand> {
        self.command
    }

    /// Encoder counts: motor angle in nominal pulses, floored towards −∞ (or counted against
    /// jittered edges, [`Edges`]).
    pub fn counts(&self) -> WheelPair<i64> {
        if let Some(edges) = &self.edges {
            return WheelPair::new(
                edges.count(Wheel::Left, self.wheels.left.angle_rad / self.rad_per_pulse),
                edges.count(
                    Wheel::Right,
                    self.wheels.right.angle_rad / self.rad_per_pulse,
                ),
            );
        }
        // `as` saturates; the angle of a real run is far inside i64.
        self.wheels
            .map(|w| (w.angle_rad / self.rad_per_pulse).floor() as i64)
    }

    /// Each wheel's travel at the nominal radius (mm, forward positive) before the encoder
    /// quantises it: what a motor-side encoder (a drive's position estimate) measures.
    pub fn wheel_travel_mm(&self) -> WheelPair<f64> {
        self.wheels.map(|w| w.angle_rad * self.nominal_radius_mm)
    }

    pub fn true_pose(&self) -> Pose {
        self.pose
    }

    /// The room and its boxes (for the simulated range finders).
    pub(crate) fn obstacles(&self) -> &Obstacles {
        &self.obstacles
    }

    /// Rim speed of each wheel at the nominal radius: what the encoders would report.
    pub fn wheel_speeds_mm_s(&self) -> WheelPair<f64> {
        self.wheels.map(|w| w.speed_rad_s * self.nominal_radius_mm)
    }

    /// Distance travelled by the centre point (path length, both directions counted).
    pub fn path_length_mm(&self) -> f64 {
        self.path_mm
    }

    /// Closed switches, one bit per sector as laid out in [`crate::BUMPER_SECTORS`]: a switch
    /// closes when an obstacle is within `platform.body_radius_mm` of the centre.
    pub fn bumpers(&self) -> BumperState {
        self.bumpers
    }

    /// Sim time since the world was built.
    pub fn time(&self) -> Duration {
        self.time
    }

    /// The physics sub-step (at most 20 ms).
    pub fn step(&self) -> Duration {
        self.step
    }

    /// Whether the last sub-step stalled against an obstacle.
    pub fn is_blocked(&self) -> bool {
        self.blocked
    }

    /// Whether nothing moves until a command, an obstacle or a load changes: both wheels still
    /// and neither command above its friction, or stalled against an obstacle.
    pub fn is_at_rest(&self) -> bool {
        if self.blocked {
            return true;
        }
        // Checked on every physics sub-step: the cheap test first.
        if self.wheels.left.speed_rad_s != 0.0 || self.wheels.right.speed_rad_s != 0.0 {
            return false;
        }
        let command = self.quantised_command();
        let friction = self.friction_per_wheel();
        Wheel::BOTH.iter().all(|&w| {
            self.wheels.get(w).speed_rad_s == 0.0 && Motor::holds(*command.get(w), *friction.get(w))
        })
    }

    /// Adds an obstacle, replacing any box of the same name.
    pub fn add_box(&mut self, b: BoxSettings) {
        self.obstacles.boxes.retain(|other| other.name != b.name);
        self.obstacles.boxes.push(b);
        self.obstacles_changed();
    }

    /// Removes the box called `name`; returns whether there was one.
    pub fn remove_box(&mut self, name: &str) -> bool {
        let count = self.obstacles.boxes.len();
        self.obstacles.boxes.retain(|b| b.name != name);
        self.obstacles_changed();
        self.obstacles.boxes.len() != count
    }

    fn obstacles_changed(&mut self) {
        self.blocked = false;
        self.clearance_mm = self.obstacles.clearance(self.pose.position());
        self.clearance_exact = true;
        self.bumpers = self.obstacles.bumpers(&self.pose, self.body_radius_mm);
    }

    pub fn set_loads(&mut self, loads: Vec<LoadSettings>) {
        self.loads = loads;
        self.blocked = false;
        self.refresh_exact_steps();
    }

    /// A conservative bound on how long the bumper state cannot change, whatever commands are
    /// given meanwhile: `None` at rest (only a new command can change anything), zero when a
    /// switch is closed or the shell touches (rotation or release can change it at any moment:
    /// poll), otherwise the gap to the nearest obstacle over an upper bound of the centre's speed.
    ///
    /// The speed bound: a wheel's speed stays between its current speed and its motor target, and
    /// a target's magnitude is at most `ω_full · (1 + f)` — full command, so that a new command
    /// never shortens the bound and the bumper watcher need not wake for each one (the control
    /// loop gives one every sample) — with friction `f` adding to the drive while a wheel is
    /// braked against its turning direction, every load at full strength; the centre moves no
    /// faster than the faster rim at the larger true radius (the error sources' worst cases
    /// included: their extra friction, the fastest motor, the largest tyre, skid while braking).
    pub fn time_until_possible_contact_change(&self) -> Option<Duration> {
        if self.is_at_rest() {
            return None;
        }
        let gap = self.exact_clearance() - self.body_radius_mm;
        if self.bumpers.any_closed() || gap.is_nan() || gap <= 0.0 {
            return Some(Duration::ZERO);
        }
        let max_friction = self.friction
            + self.loads.iter().map(|l| l.fraction.max(0.0)).sum::<f64>()
            + self.max_extra_friction;
        let full_speed = self
            .motors
            .left
            .full_speed_rad_s
            .max(self.motors.right.full_speed_rad_s);
        let max_target = full_speed * (1.0 + max_friction);
        let max_speed = self
            .wheels
            .left
            .speed_rad_s
            .abs()
            .max(self.wheels.right.speed_rad_s.abs())
            .max(max_target);
        let radius = self.true_radius_mm.left.max(self.true_radius_mm.right);
        let centre_bound =
            max_speed * (radius + self.max_radius_offset_mm) * self.max_ground_factor;
        let secs = (gap / centre_bound).min(LONGEST_BOUND_S);
        Some(Duration::try_from_secs_f64(secs).unwrap_or(Duration::ZERO))
    }
}

/// `value` clamped to [lo, hi], NaN mapped to `lo` (`f64::clamp` keeps NaN).
fn usable(value: f64, lo: f64, hi: f64) -> f64 {
    if value.is_nan() {
        lo
    } else {
        value.clamp(lo, hi)
    }
}

/// The pose after the wheels travel `travel` along a circular arc (exact for constant curvature).
#[cfg(test)]
mod tests;
