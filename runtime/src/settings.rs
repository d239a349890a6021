//! Configuration sections owned by the core, and the validation vocabulary every section uses.
//!
//! Each crate owns the sections it reads (the simulator its `[sim]`, the mission queue its
//! `[missions]`); the `bedside` binary layers the files and environment with the `config` crate
//! and composes the sections. Validation never stops at the first problem: it collects every
//! [`Invalid`] so that a user fixes a file in one go.

use crate::controller::ControllerMode;
use crate::geometry::Geometry;
use crate::pose::Pose;
use crate::timing::LoopKind;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One invalid configuration value: the key, what it was, what is allowed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Invalid {
    pub key: String,
    pub value: String,
    pub allowed: String,
}

impl std::fmt::Display for Invalid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "`{}` = {} is not allowed: expected {}",
            self.key, self.value, self.allowed
        )
    }
}

/// Collects [`Invalid`] values under a section prefix.
#[derive(Debug, Default)]
pub struct Checker {
    issues: Vec<Invalid>,
}

impl Checker {
    pub fn new() -> Self {
        Self::default()
    }

    /// Records a problem unconditionally.
    pub fn invalid(
        &mut self,
        key: impl Into<String>,
        value: impl std::fmt::Display,
        allowed: impl Into<String>,
    ) {
        self.issues.push(Invalid {
            key: key.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        });
    }

    /// Requires `lo <= value <= hi` (and finite).
    pub fn within(&mut self, key: &str, value: f64, lo: f64, hi: f64, unit: &str) {
        if !(value.is_finite() && value >= lo && value <= hi) {
            self.invalid(key, value, format!("a number from {lo} to {hi} {unit}"));
        }
    }

    /// Requires `value > 0` (and finite).
    pub fn positive(&mut self, key: &str, value: f64, unit: &str) {
        if !(value.is_finite() && value > 0.0) {
            self.invalid(key, value, format!("a positive number of {unit}"));
        }
    }

    /// Requires `value >= 0` (and finite).
    pub fn non_negative(&mut self, key: &str, value: f64, unit: &str) {
        if !(value.is_finite() && value >= 0.0) {
            self.invalid(key, value, format!("zero or a positive number of {unit}"));
        }
    }

    pub fn into_result(self) -> Result<(), Vec<Invalid>> {
        if self.issues.is_empty() {
            Ok(())
        } else {
            Err(self.issues)
        }
    }

    pub fn issues(&self) -> &[Invalid] {
        &self.issues
    }
}

/// `[platform]`: the vehicle's dimensions and its drive's speed at full command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlatformSettings {
    pub wheel_base_mm: f64,
    pub wheel_diameter_mm: f64,
    pub mm_per_pulse: f64,
    /// Wheel rim speed at full drive command with no load: converts a speed reference into a
    /// drive command (the paper's reference velocity R is a voltage).
    pub full_command_speed_mm_s: f64,
    /// Radius of the body's round footprint, bumper shell included.
    pub body_radius_mm: f64,
    /// Odometry calibration of unequal wheel diameters (UMBmark's c_L and c_R, written by
    /// `bedside calibrate umbmark`): each wheel's travel per pulse is `mm_per_pulse × scale`.
    #[serde(default = "one")]
    pub left_wheel_scale: f64,
    #[serde(default = "one")]
    pub right_wheel_scale: f64,
}

fn one() -> f64 {
    1.0
}

impl PlatformSettings {
    pub fn geometry(&self) -> Geometry {
        Geometry {
            wheel_base_mm: self.wheel_base_mm,
            wheel_diameter_mm: self.wheel_diameter_mm,
            mm_per_pulse: self.mm_per_pulse,
            wheel_scale: crate::wheels::WheelPair::new(
                self.left_wheel_scale,
                self.right_wheel_scale,
            ),
        }
    }

    pub fn check(&self, c: &mut Checker) {
        c.positive("platform.wheel_base_mm", self.wheel_base_mm, "millimetres");
        c.positive(
            "platform.wheel_diameter_mm",
            self.wheel_diameter_mm,
            "millimetres",
        );
        c.positive("platform.mm_per_pulse", self.mm_per_pulse, "millimetres");
        c.positive(
            "platform.full_command_speed_mm_s",
            self.full_command_speed_mm_s,
            "millimetres per second",
        );
        c.positive(
            "platform.body_radius_mm",
            self.body_radius_mm,
            "millimetres",
        );
        if self.body_radius_mm.is_finite()
            && self.wheel_base_mm.is_finite()
            && self.body_radius_mm * 2.0 < self.wheel_base_mm
        {
            c.invalid(
                "platform.body_radius_mm",
                self.body_radius_mm,
                format!(
                    "at least half the wheel base ({} mm): the wheels are inside the body",
                    self.wheel_base_mm / 2.0
                ),
            );
        }
    }
}

/// `[sampler]`: how often both counters are sampled, and by which loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplerSettings {
    /// Sample period in milliseconds, 1 to 1000 (the paper: about 50 ms).
    pub period_ms: u64,
    /// `tokio` (a task on the runtime's millisecond timer; the only one for a paused clock) or
    /// `dedicated-thread` (absolute-deadline sleeps on a thread of its own, for fast loops).
    #[serde(rename = "loop", default)]
    pub loop_kind: LoopKind,
    /// Dedicated thread only: SCHED_FIFO priority 1 to 99; 0 keeps the normal scheduler.
    #[serde(default)]
    pub priority: u8,
    /// Dedicated thread only: lock the process's memory (`mlockall`) so no page fault stalls it.
    #[serde(default)]
    pub lock_memory: bool,
    /// Dedicated thread only: the CPU to pin the loop thread to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu: Option<usize>,
}

/// The highest SCHED_FIFO priority Linux accepts.
pub const MAX_FIFO_PRIORITY: u8 = 99;
/// CPUs a `cpu_set_t` can name.
pub const MAX_CPUS: usize = 1024;

impl SamplerSettings {
    pub fn period(&self) -> std::time::Duration {
        std::time::Duration::from_millis(self.period_ms)
    }

    pub fn check(&self, c: &mut Checker) {
        if !(1..=1000).contains(&self.period_ms) {
            c.invalid(
                "sampler.period_ms",
                self.period_ms,
                "a whole number of milliseconds from 1 to 1000",
            );
        }
        if self.priority > MAX_FIFO_PRIORITY {
            c.invalid(
                "sampler.priority",
                self.priority,
                format!(
                    "0 (normal scheduling) or a SCHED_FIFO priority from 1 to {MAX_FIFO_PRIORITY}"
                ),
            );
        }
        if let Some(cpu) = self.cpu
            && cpu >= MAX_CPUS
        {
            c.invalid("sampler.cpu", cpu, format!("a CPU number below {MAX_CPUS}"));
        }
        if self.loop_kind == LoopKind::Tokio {
            // These act on the loop's own thread; a tokio task has none.
            let only_dedicated =
                "not set: it applies only with sampler.loop = \"dedicated-thread\"";
            if self.priority != 0 {
                c.invalid("sampler.priority", self.priority, only_dedicated);
            }
            if self.lock_memory {
                c.invalid("sampler.lock_memory", true, only_dedicated);
            }
            if let Some(cpu) = self.cpu {
                c.invalid("sampler.cpu", cpu, only_dedicated);
            }
        }
    }
}

/// `[controller]`: the motion controller and its speed profile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSettings {
    pub mode: ControllerMode,
    /// Maximum allowed wheel speed (the paper runs both motors at it except while ramping).
    pub max_speed_mm_s: f64,
    /// Acceleration and deceleration of the trapezoidal ramp.
    pub accel_mm_s2: f64,
    /// Lowest speed of the deceleration ramp and the speed of the overshoot-correction phase.
    pub creep_speed_mm_s: f64,
    /// Remaining pulses (mean of both wheels) at which the overshoot-correction phase takes over.
    pub correction_window_pulses: u32,
    /// Cross-coupling proportional gain Kp: drive fraction per pulse of E.
    pub kp: f64,
    /// Cross-coupling integral gain, per second: the paper's Kc is `ki_per_s × period`.
    pub ki_per_s: f64,
    /// Independent mode: per-wheel velocity loop proportional gain, drive fraction per (pulse per
    /// sample) of speed error.
    pub velocity_kp: f64,
    /// Independent mode: per-wheel velocity loop integral gain, per second.
    pub velocity_ki_per_s: f64,
    /// Consecutive samples both wheels must sit exactly on their TPC for a segment to end.
    pub settle_samples: u32,
    /// Longest the overshoot-correction phase may take before the segment ends with a residual.
    pub correction_timeout_ms: u64,
}

impl ControllerSettings {
    pub fn check(&self, c: &mut Checker) {
        c.positive(
            "controller.max_speed_mm_s",
            self.max_speed_mm_s,
            "millimetres per second",
        );
        c.positive(
            "controller.accel_mm_s2",
            self.accel_mm_s2,
            "millimetres per second squared",
        );
        c.positive(
            "controller.creep_speed_mm_s",
            self.creep_speed_mm_s,
            "millimetres per second",
        );
        if self.creep_speed_mm_s > self.max_speed_mm_s {
            c.invalid(
                "controller.creep_speed_mm_s",
                self.creep_speed_mm_s,
                format!(
                    "at most controller.max_speed_mm_s ({})",
                    self.max_speed_mm_s
                ),
            );
        }
        c.non_negative("controller.kp", self.kp, "drive fraction per pulse");
        c.non_negative(
            "controller.ki_per_s",
            self.ki_per_s,
            "drive fraction per pulse-second",
        );
        c.non_negative(
            "controller.velocity_kp",
            self.velocity_kp,
            "drive fraction per pulse",
        );
        c.non_negative(
            "controller.velocity_ki_per_s",
            self.velocity_ki_per_s,
            "drive fraction per pulse-second",
        );
        if self.settle_samples == 0 {
            c.invalid("controller.settle_samples", 0, "at least 1 sample");
        }
        if self.correction_timeout_ms == 0 {
            c.invalid(
                "controller.correction_timeout_ms",
                0,
                "at least 1 millisecond",
            );
        }
    }
}

/// `[navigation]`: when a drive counts as arrived.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NavigationSettings {
    /// A final position miss (odometry) beyond this gets a correction move.
    pub goal_tolerance_mm: f64,
    /// A final heading miss beyond this gets a correction move.
    pub goal_tolerance_deg: f64,
    /// Correction moves at most per drive (0: none).
    pub max_corrections: u32,
}

impl NavigationSettings {
    pub fn tolerance(&self) -> crate::navigate::Tolerance {
        crate::navigate::Tolerance {
            position_mm: self.goal_tolerance_mm,
            heading_rad: self.goal_tolerance_deg.to_radians(),
            max_corrections: self.max_corrections,
        }
    }

    pub fn check(&self, c: &mut Checker) {
        c.positive(
            "navigation.goal_tolerance_mm",
            self.goal_tolerance_mm,
            "millimetres",
        );
        c.positive(
            "navigation.goal_tolerance_deg",
            self.goal_tolerance_deg,
            "degrees",
        );
        if self.max_corrections > 5 {
            c.invalid("navigation.max_corrections", self.max_corrections, "0 to 5");
        }
    }
}

/// `[watchdog]`: when the collision watchdog stops the robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WatchdogSettings {
    /// Samples may be missing for this many sample periods before the robot is stopped.
    pub stale_after_periods: u32,
    /// This many overruns in a row (cycles that did not get their command written within the
    /// period) stop the robot. The default leaves room for a loaded machine's hiccups: ten in a
    /// row is half a second of a 50 ms loop not keeping its period.
    #[serde(default = "default_overrun_limit")]
    pub overrun_limit_periods: u32,
}

fn default_overrun_limit() -> u32 {
    10
}

impl WatchdogSettings {
    pub fn check(&self, c: &mut Checker) {
        if self.stale_after_periods < 2 {
            c.invalid(
                "watchdog.stale_after_periods",
                self.stale_after_periods,
                "2 or more periods (one late sample is not yet a fault)",
            );
        }
        if self.overrun_limit_periods < 2 {
            c.invalid(
                "watchdog.overrun_limit_periods",
                self.overrun_limit_periods,
                "2 or more periods (one overrun is not yet a fault)",
            );
        }
    }
}

/// `[room]`: the rectangle the robot lives in, walls at x = 0, y = 0, x = width, y = depth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoomSettings {
    pub width_mm: f64,
    pub depth_mm: f64,
}

impl RoomSettings {
    pub fn check(&self, c: &mut Checker) {
        c.positive("room.width_mm", self.width_mm, "millimetres");
        c.positive("room.depth_mm", self.depth_mm, "millimetres");
    }

    /// Whether a body of `radius_mm` centred at (x, y) fits inside the walls.
    pub fn fits(&self, x_mm: f64, y_mm: f64, radius_mm: f64) -> bool {
        x_mm - radius_mm >= 0.0
            && y_mm - radius_mm >= 0.0
            && x_mm + radius_mm <= self.width_mm
            && y_mm + radius_mm <= self.depth_mm
    }
}

/// A named pose, as written in config (degrees for people).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaceSettings {
    pub x_mm: f64,
    pub y_mm: f64,
    pub heading_deg: f64,
}

impl PlaceSettings {
    pub fn pose(&self) -> Pose {
        Pose::from_degrees(self.x_mm, self.y_mm, self.heading_deg)
    }
}

/// `[places]`: named poses; `home` is required (the robot starts there and returns there to
/// renew its absolute position).
pub type Places = BTreeMap<String, PlaceSettings>;

/// Checks that every place is a finite pose whose body fits in the room, and that `home` exists.
pub fn check_places(places: &Places, room: &RoomSettings, body_radius_mm: f64, c: &mut Checker) {
    if !places.contains_key("home") {
        c.invalid(
            "places.home",
            "(missing)",
            "a `home` place: the robot starts there and re-localises there",
        );
    }
    for (name, place) in places {
        let key = format!("places.{name}");
        if !(place.x_mm.is_finite() && place.y_mm.is_finite() && place.heading_deg.is_finite()) {
            c.invalid(
                &key,
                format!("{place:?}"),
                "finite x_mm, y_mm and heading_deg",
            );
        } else if !room.fits(place.x_mm, place.y_mm, body_radius_mm) {
            c.invalid(
                &key,
                format!("({} mm, {} mm)", place.x_mm, place.y_mm),
                format!(
                    "a point at least the body radius ({body_radius_mm} mm) inside the {} × {} mm room",
                    room.width_mm, room.depth_mm
                ),
            );
        }
    }
}
