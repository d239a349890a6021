//! The `[sim]` configuration section: the simulated platform's true mechanics (which may differ
//! from the nominal `[platform]` the controller believes in), its motors, and the obstacles and
//! load disturbances only the simulator knows about.

use bedside_runtime::settings::{Checker, PlaceSettings, PlatformSettings, RoomSettings};
use bedside_runtime::wheels::Wheel;
use serde::{Deserialize, Serialize};

/// The shortest physics sub-step: finer buys no accuracy (contacts resolve in micrometres)
/// and costs a simulated second a hundred thousand steps.
pub const MIN_STEP_MS: f64 = 0.01;
/// The longest: coarser would let the body pass through a bumper's travel in one step.
pub const MAX_STEP_MS: f64 = 20.0;

/// The range of a motor's time constant the world integrates stably (it keeps the value in it).
pub const MIN_MOTOR_TIME_CONSTANT_MS: f64 = 0.001;
pub const MAX_MOTOR_TIME_CONSTANT_MS: f64 = 1e9;

/// `[sim]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSettings {
    /// Physics sub-step in milliseconds, (0, 20]: the resolution of contact detection, and the
    /// step of a world whose error sources evolve sub-step by sub-step. A world without them
    /// advances in exact steps wherever no obstacle is within reach (`SimWorld::advance`).
    pub step_ms: f64,
    /// First-order time constant of each wheel motor.
    pub motor_time_constant_ms: f64,
    /// Coulomb friction of each drive as a fraction of full drive, [0, 1): the command a wheel at
    /// rest must exceed to move, and the drag on a moving wheel.
    pub friction: f64,
    /// Levels of the drive command magnitude (the paper's 8-bit DAC: 255); 0 = not quantised.
    pub command_levels: u32,
    /// True left wheel diameter; `None` = the nominal `platform.wheel_diameter_mm`.
    pub left_wheel_diameter_mm: Option<f64>,
    /// True right wheel diameter; `None` = nominal.
    pub right_wheel_diameter_mm: Option<f64>,
    /// True wheel base; `None` = the nominal `platform.wheel_base_mm`.
    pub wheel_base_mm: Option<f64>,
    /// How far the bumper shell gives before the rigid body touches: a switch closes at
    /// `platform.body_radius_mm` from an obstacle, the body stops at that minus this travel.
    pub bumper_travel_mm: f64,
    /// True start pose; `None`: the supervisor starts the simulator at the `home` place.
    pub start: Option<PlaceSettings>,
    #[serde(default)]
    pub boxes: Vec<BoxSettings>,
    #[serde(default)]
    pub loads: Vec<LoadSettings>,
    /// Random wheel slip; `None`: the wheels roll without slipping.
    #[serde(default)]
    pub slip: Option<SlipSettings>,
    /// Noise and dropouts of the simulated range finders (their mounts are `[ranging]`).
    #[serde(default)]
    pub ranging: SimRangingSettings,
    /// Faults injected at given times into the run (README: the fault matrix).
    #[serde(default)]
    pub faults: Vec<crate::faults::ScheduledFault>,
    /// Master seed of the simulator's non-systematic error sources (the floor, the tyres, the
    /// encoders' edges): one run is one draw of them, and the accuracy bench's Monte Carlo runs
    /// differ only in this seed. The range finders and `slip` keep their own seeds. Omitted: 1,
    /// as in [`SimSettings::paper`].
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// The non-systematic error sources, each off unless its table is given, each drawing from
    /// its own stream of `seed` (`docs/simulator-errors.md`; `config/sim-realistic.toml` turns
    /// them all on).
    #[serde(default)]
    pub traction: Option<crate::traction::TractionSettings>,
    #[serde(default)]
    pub floor: Option<crate::floor::FloorSettings>,
    #[serde(default)]
    pub tyre: Option<crate::tyre::TyreSettings>,
    #[serde(default)]
    pub backlash: Option<crate::backlash::BacklashSettings>,
    #[serde(default)]
    pub motor_spread: Option<crate::spread::MotorSpreadSettings>,
    #[serde(default)]
    pub encoder: Option<crate::encoder::EncoderSettings>,
    #[serde(default)]
    pub stribeck: Option<crate::stribeck::StribeckSettings>,
    #[serde(default)]
    pub castor: Option<crate::castor::CastorSettings>,
}

fn default_seed() -> u64 {
    1
}

/// `[sim.ranging]`: how the simulated ultrasonic sensors err.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimRangingSettings {
    /// Standard deviation of each reading (mm).
    pub noise_mm: f64,
    /// Probability that a reading gets no echo.
    pub dropout: f64,
    pub seed: u64,
}

impl Default for SimRangingSettings {
    /// A good sensor on a flat wall: 2 mm of noise, one reading in twenty lost.
    fn default() -> Self {
        Self {
            noise_mm: 2.0,
            dropout: 0.05,
            seed: 1,
        }
    }
}

/// Random slip of the wheels on the floor: in every physics sub-step each wheel's contact point
/// travels `1 − s` of what its rotation would give, with `s` drawn from a normal distribution
/// (mean 0, the given standard deviation) independently per wheel. Seeded, so a run is
/// repeatable.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlipSettings {
    /// Standard deviation of the slip fraction per sub-step, [0, 0.5].
    pub stddev: f64,
    pub seed: u64,
}

/// An obstacle only the simulator knows about: the runtime's own obstacle type, so that a box
/// moved from `[[sim.boxes]]` to `[[room.obstacles]]` (made known to the planner) reads the same.
pub use bedside_runtime::settings::ObstacleSettings as BoxSettings;

/// Extra friction on one wheel (the paper's asymmetric load, Figs. 6 and 7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "LoadRepr", into = "LoadRepr")]
pub struct LoadSettings {
    pub wheel: Wheel,
    /// Extra friction as a fraction of full drive, [0, 1).
    pub fraction: f64,
    pub kind: LoadKind,
}

/// When a load acts, by the path length the centre point has travelled since the start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LoadKind {
    /// From the start.
    Constant,
    /// In full once the centre has travelled `after_mm`.
    Step { after_mm: f64 },
    /// Rising linearly from 0 at `from_mm` to the full fraction at `to_mm`.
    Ramp { from_mm: f64, to_mm: f64 },
}

/// The TOML shape of a load, with `kind` beside `wheel` and `fraction`. `#[serde(flatten)]` would
/// read the same, but it cannot deny unknown keys (a unit variant ignores them), so a typo in a
/// disturbance would silently drop it.
#[derive(Clone, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
enum LoadRepr {
    Constant {
        wheel: Wheel,
        fraction: f64,
    },
    Step {
        wheel: Wheel,
        fraction: f64,
        after_mm: f64,
    },
    Ramp {
        wheel: Wheel,
        fraction: f64,
        from_mm: f64,
        to_mm: f64,
    },
}

impl From<LoadRepr> for LoadSettings {
    fn from(repr: LoadRepr) -> Self {
        let (wheel, fraction, kind) = match repr {
            LoadRepr::Constant { wheel, fraction } => (wheel, fraction, LoadKind::Constant),
            LoadRepr::Step {
                wheel,
                fraction,
                after_mm,
            } => (wheel, fraction, LoadKind::Step { after_mm }),
            LoadRepr::Ramp {
                wheel,
                fraction,
                from_mm,
                to_mm,
            } => (wheel, fraction, LoadKind::Ramp { from_mm, to_mm }),
        };
        Self {
            wheel,
            fraction,
            kind,
        }
    }
}

impl From<LoadSettings> for LoadRepr {
    fn from(
        LoadSettings {
            wheel,
            fraction,
            kind,
        }: LoadSettings,
    ) -> Self {
        match kind {
            LoadKind::Constant => Self::Constant { wheel, fraction },
            LoadKind::Step { after_mm } => Self::Step {
                wheel,
                fraction,
                after_mm,
            },
            LoadKind::Ramp { from_mm, to_mm } => Self::Ramp {
                wheel,
                fraction,
                from_mm,
                to_mm,
            },
        }
    }
}

impl LoadSettings {
    pub fn new(wheel: Wheel, fraction: f64, kind: LoadKind) -> Self {
        Self {
            wheel,
            fraction,
            kind,
        }
    }

    /// The extra friction fraction once the centre has travelled `path_mm`.
    pub fn fraction_at(&self, path_mm: f64) -> f64 {
        let share = match self.kind {
            LoadKind::Constant => 1.0,
            LoadKind::Step { after_mm } => f64::from(u8::from(path_mm >= after_mm)),
            // A degenerate ramp (to ≤ from) acts as a step at `from_mm` rather than dividing by 0.
            LoadKind::Ramp { from_mm, to_mm } if to_mm <= from_mm => {
                f64::from(u8::from(path_mm >= from_mm))
            }
            LoadKind::Ramp { from_mm, to_mm } => {
                ((path_mm - from_mm) / (to_mm - from_mm)).clamp(0.0, 1.0)
            }
        };
        self.fraction * share
    }
}

impl SimSettings {
    /// The values the default config file uses: 2 ms steps, 80 ms motors, 2 % friction, 8-bit
    /// commands, nominal mechanics, 20 mm of bumper travel, no obstacles and no loads.
    pub fn paper() -> Self {
        Self {
            step_ms: 2.0,
            motor_time_constant_ms: 80.0,
            friction: 0.02,
            command_levels: 255,
            left_wheel_diameter_mm: None,
            right_wheel_diameter_mm: None,
            wheel_base_mm: None,
            bumper_travel_mm: 20.0,
            start: None,
            boxes: Vec::new(),
            loads: Vec::new(),
            slip: None,
            ranging: SimRangingSettings::default(),
            faults: Vec::new(),
            seed: 1,
            traction: None,
            floor: None,
            tyre: None,
            backlash: None,
            motor_spread: None,
            encoder: None,
            stribeck: None,
            castor: None,
        }
    }

    /// Records every value that is invalid on its own or against the room.
    pub fn check(&self, room: &RoomSettings, c: &mut Checker) {
        // The world refuses nothing itself (it keeps the step in this range so that a bug
        // cannot hang it): the range is enforced here, where a value outside it is an error.
        c.within(
            "sim.step_ms",
            self.step_ms,
            MIN_STEP_MS,
            MAX_STEP_MS,
            "milliseconds",
        );
        c.within(
            "sim.motor_time_constant_ms",
            self.motor_time_constant_ms,
            MIN_MOTOR_TIME_CONSTANT_MS,
            MAX_MOTOR_TIME_CONSTANT_MS,
            "milliseconds",
        );
        below_one(c, "sim.friction", self.friction);
        let optional = [
            ("sim.left_wheel_diameter_mm", self.left_wheel_diameter_mm),
            ("sim.right_wheel_diameter_mm", self.right_wheel_diameter_mm),
            ("sim.wheel_base_mm", self.wheel_base_mm),
        ];
        for (key, value) in optional {
            if let Some(value) = value {
                c.positive(key, value, "millimetres");
            }
        }
        c.non_negative("sim.bumper_travel_mm", self.bumper_travel_mm, "millimetres");
        if let Some(start) = &self.start {
            within_room(
                c,
                "sim.start",
                [("x_mm", start.x_mm), ("y_mm", start.y_mm)],
                room,
            );
            if !start.heading_deg.is_finite() {
                c.invalid("sim.start.heading_deg", start.heading_deg, "a finite angle");
            }
        }
        c.within(
            "sim.ranging.noise_mm",
            self.ranging.noise_mm,
            0.0,
            500.0,
            "millimetres",
        );
        c.within(
            "sim.ranging.dropout",
            self.ranging.dropout,
            0.0,
            1.0,
            "probability",
        );
        for (i, f) in self.faults.iter().enumerate() {
            f.check(&format!("sim.faults[{i}]"), c);
        }
        for (i, b) in self.boxes.iter().enumerate() {
            b.check(&format!("sim.boxes[{i}]"), room, c);
            let named_before = |other: &BoxSettings| other.name == b.name;
            if self.boxes[..i].iter().any(named_before) || room.obstacles.iter().any(named_before) {
                c.invalid(
                    format!("sim.boxes[{i}].name"),
                    &b.name,
                    "a name no other box or room obstacle has",
                );
            }
        }
        for (i, load) in self.loads.iter().enumerate() {
            check_load(load, &format!("sim.loads[{i}]"), c);
        }
        if let Some(slip) = &self.slip {
            c.within("sim.slip.stddev", slip.stddev, 0.0, 0.5, "(a fraction)");
        }
        self.check_error_sources(c);
    }

    fn check_error_sources(&self, c: &mut Checker) {
        if let Some(s) = &self.traction {
            s.check(c);
        }
        if let Some(s) = &self.floor {
            s.check(c);
        }
        if let Some(s) = &self.tyre {
            s.check(c);
        }
        if let Some(s) = &self.backlash {
            s.check(c);
        }
        if let Some(s) = &self.motor_spread {
            s.check(c);
        }
        if let Some(s) = &self.encoder {
            s.check(c);
        }
        if let Some(s) = &self.stribeck {
            s.check(c);
        }
        if let Some(s) = &self.castor {
            s.check(c);
        }
    }

    /// Records the values that are invalid against the platform: a bumper travel that leaves no
    /// rigid body, and a start pose whose body does not fit in the room. Separate from
    /// [`SimSettings::check`] because only these need `[platform]`.
    pub fn check_with_platform(
        &self,
        platform: &PlatformSettings,
        room: &RoomSettings,
        c: &mut Checker,
    ) {
        let radius = platform.body_radius_mm;
        if self.bumper_travel_mm >= radius {
            c.invalid(
                "sim.bumper_travel_mm",
                self.bumper_travel_mm,
                format!("less than platform.body_radius_mm ({radius} mm)"),
            );
        }
        if let Some(start) = &self.start
            && !room.fits(start.x_mm, start.y_mm, radius)
        {
            c.invalid(
                "sim.start",
                format!("({} mm, {} mm)", start.x_mm, start.y_mm),
                format!("a point at least the body radius ({radius} mm) inside the room"),
            );
        }
    }
}

/// Requires `0 <= value < 1` (and finite): a friction of a full drive would never let a wheel move.
fn below_one(c: &mut Checker, key: &str, value: f64) {
    if !(value.is_finite() && (0.0..1.0).contains(&value)) {
        c.invalid(key, value, "a fraction of full drive from 0 to less than 1");
    }
}

/// Requires each `(x, y)` pair of `fields` (x first) to lie inside the room.
fn within_room<const N: usize>(
    c: &mut Checker,
    key: &str,
    fields: [(&str, f64); N],
    room: &RoomSettings,
) {
    for (i, (field, value)) in fields.into_iter().enumerate() {
        let hi = if i % 2 == 0 {
            room.width_mm
        } else {
            room.depth_mm
        };
        c.within(&format!("{key}.{field}"), value, 0.0, hi, "millimetres");
    }
}

fn check_load(load: &LoadSettings, key: &str, c: &mut Checker) {
    below_one(c, &format!("{key}.fraction"), load.fraction);
    match load.kind {
        LoadKind::Constant => {}
        LoadKind::Step { after_mm } => {
            c.non_negative(&format!("{key}.after_mm"), after_mm, "millimetres")
        }
        LoadKind::Ramp { from_mm, to_mm } => {
            c.non_negative(&format!("{key}.from_mm"), from_mm, "millimetres");
            if !(to_mm.is_finite() && to_mm > from_mm) {
                c.invalid(
                    format!("{key}.to_mm"),
                    to_mm,
                    format!("more than from_mm ({from_mm})"),
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{platform, room};

    fn keys(settings: &SimSettings) -> Vec<String> {
        let mut c = Checker::new();
        settings.check(&room(), &mut c);
        c.issues().iter().map(|i| i.key.clone()).collect()
    }

    fn bed(x_min_mm: f64, x_max_mm: f64) -> BoxSettings {
        let (name, y_min_mm, y_max_mm) = ("bed".into(), 100.0, 900.0);
        BoxSettings {
            name,
            x_min_mm,
            y_min_mm,
            x_max_mm,
            y_max_mm,
        }
    }

    #[test]
    fn paper_settings_are_valid() {
        assert!(keys(&SimSettings::paper()).is_empty());
    }

    #[test]
    fn check_reports_each_bad_value_by_key() {
        let mut s = SimSettings::paper();
        s.motor_time_constant_ms = -5.0;
        s.step_ms = 25.0;
        s.boxes = vec![bed(100.0, 900.0), bed(5000.0, 6500.0), bed(800.0, 300.0)];
        let backwards_ramp = LoadKind::Ramp {
            from_mm: 10.0,
            to_mm: 5.0,
        };
        s.loads = vec![
            LoadSettings::new(Wheel::Left, 1.0, LoadKind::Constant),
            LoadSettings::new(Wheel::Right, 0.1, backwards_ramp),
        ];
        let expected = [
            "sim.step_ms",
            "sim.motor_time_constant_ms",
            "sim.boxes[1].x_max_mm",
            "sim.boxes[1].name",
            "sim.boxes[2].x_max_mm",
            "sim.boxes[2].name",
            "sim.loads[0].fraction",
            "sim.loads[1].to_mm",
        ];
        assert_eq!(keys(&s), expected);
    }

    /// The issue's `sim.step_ms = 0.000001` was clamped by the world without a word.
    #[test]
    fn a_step_finer_than_the_world_takes_is_refused_not_clamped() {
        for step_ms in [0.000001, 0.0, 20.5] {
            let s = SimSettings {
                step_ms,
                ..SimSettings::paper()
            };
            assert_eq!(keys(&s), ["sim.step_ms"], "{step_ms}");
        }
        let finest = SimSettings {
            step_ms: MIN_STEP_MS,
            ..SimSettings::paper()
        };
        assert!(keys(&finest).is_empty());
    }

    #[test]
    fn check_with_platform_rejects_travel_beyond_body_and_start_against_wall() {
        let mut s = SimSettings::paper();
        s.bumper_travel_mm = 400.0;
        s.start = Some(PlaceSettings {
            x_mm: 300.0,
            y_mm: 2000.0,
            heading_deg: 0.0,
        });
        let mut c = Checker::new();
        s.check_with_platform(&platform(), &room(), &mut c);
        let keys: Vec<_> = c.issues().iter().map(|i| i.key.as_str()).collect();
        assert_eq!(keys, ["sim.bumper_travel_mm", "sim.start"]);
    }

    #[test]
    fn loads_follow_their_profile() {
        let step = LoadSettings::new(Wheel::Left, 0.1, LoadKind::Step { after_mm: 500.0 });
        assert_eq!(
            (step.fraction_at(499.9), step.fraction_at(500.0)),
            (0.0, 0.1)
        );
        let ramp = LoadSettings::new(
            Wheel::Left,
            0.1,
            LoadKind::Ramp {
                from_mm: 100.0,
                to_mm: 300.0,
            },
        );
        assert_eq!(
            (ramp.fraction_at(50.0), ramp.fraction_at(1000.0)),
            (0.0, 0.1)
        );
        assert!((ramp.fraction_at(200.0) - 0.05).abs() < 1e-12);
    }

    /// Parses through the `config` crate, as the `bedside` binary does, so TOML integers, omitted
    /// options and the tag layout are exercised the way a user's file is.
    fn parse(toml: &str) -> Result<SimSettings, config::ConfigError> {
        config::Config::builder()
            .add_source(config::File::from_str(toml, config::FileFormat::Toml))
            .build()?
            .get("sim")
    }

    const SECTION: &str = "[sim]\nstep_ms = 2.0\nmotor_time_constant_ms = 80\nfriction = 0.02\n\
        command_levels = 255\nbumper_travel_mm = 20.0\n";

    #[test]
    fn a_toml_section_reads_naturally() {
        let toml = format!(
            "{SECTION}[[sim.boxes]]\nname = \"bed\"\nx_min_mm = 100\ny_min_mm = 100.0\n\
             x_max_mm = 900\ny_max_mm = 900\n[[sim.loads]]\nwheel = \"left\"\nfraction = 0.05\n\
             kind = \"step\"\nafter_mm = 5000\n"
        );
        let mut expected = SimSettings::paper();
        expected.boxes.push(bed(100.0, 900.0));
        let step = LoadKind::Step { after_mm: 5000.0 };
        expected
            .loads
            .push(LoadSettings::new(Wheel::Left, 0.05, step));
        assert_eq!(parse(&toml).map_err(|e| e.to_string()), Ok(expected));
    }

    #[test]
    fn unknown_keys_in_a_load_are_rejected() {
        for typo in [
            "kind = \"step\"\nafte_mm = 1.0",
            "kind = \"constant\"\nfraktion = 0.1",
        ] {
            let toml =
                format!("{SECTION}[[sim.loads]]\nwheel = \"left\"\nfraction = 0.05\n{typo}\n");
            assert!(parse(&toml).is_err(), "{typo}");
        }
        assert!(parse(&format!("{SECTION}wheel_bas_mm = 600\n")).is_err());
    }
}
