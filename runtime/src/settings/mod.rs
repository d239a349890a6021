//! Configuration sections owned by the core, and the validation vocabulary every section uses.
//!
//! Each crate owns the sections it reads (the simulator its `[sim]`, the mission queue its
//! `[missions]`); the `bedside` binary layers the files and environment with the `config` crate
//! and composes the sections. Validation never stops at the first problem: it collects every
//! [`Invalid`] so that a user fixes a file in one go.

use crate::geometry::Geometry;
use crate::pose::Pose;
use crate::timing::LoopKind;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

mod controller;
mod navigation;

pub use controller::ControllerSettings;
pub use navigation::{NavigationSettings, OffTarget};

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
    /// Dedicated thread only: wake this many microseconds before each deadline, then sleep the
    /// rest (0: sleep straight to the deadline). A CPU that has idled a whole long period can
    /// take hundreds of microseconds to wake (a deep C-state; on a VM, a halted vCPU the host
    /// must reschedule); the short second sleep starts from an awake CPU. Costs one extra
    /// wake-up per cycle. Less than the period.
    #[serde(default)]
    pub wake_ahead_us: u64,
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
        if self.wake_ahead_us >= self.period_ms.saturating_mul(1000) {
            c.invalid(
                "sampler.wake_ahead_us",
                self.wake_ahead_us,
                format!(
                    "fewer microseconds than the period ({} µs)",
                    self.period_ms.saturating_mul(1000)
                ),
            );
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
            if self.wake_ahead_us != 0 {
                c.invalid("sampler.wake_ahead_us", self.wake_ahead_us, only_dedicated);
            }
        }
    }
}

/// `[watchdog]`: when the collision watchdog stops the robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WatchdogSettings {
    /// Samples may be missing for this many sample periods before the robot is stopped.
    pub stale_after_periods: u32,
    /// A wheel commanded to move whose counter has not changed for this long is stalled (a
    /// blocked wheel, a dead encoder).
    pub stall_after_ms: u64,
    /// Commands at or below this fraction of full drive may not move a wheel (friction), so they
    /// never count towards a stall.
    pub stall_min_command: f64,
    /// A counter changing by more than full-drive speed × period × this factor between two
    /// samples is garbage.
    pub jump_margin: f64,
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
    pub fn stall_after(&self) -> std::time::Duration {
        std::time::Duration::from_millis(self.stall_after_ms)
    }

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
        if !(50..=10_000).contains(&self.stall_after_ms) {
            c.invalid(
                "watchdog.stall_after_ms",
                self.stall_after_ms,
                "50 to 10000 milliseconds",
            );
        }
        c.within(
            "watchdog.stall_min_command",
            self.stall_min_command,
            0.0,
            0.5,
            "of full drive",
        );
        c.within(
            "watchdog.jump_margin",
            self.jump_margin,
            1.0,
            100.0,
            "times",
        );
    }
}

/// A point in room coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointSettings {
    pub x_mm: f64,
    pub y_mm: f64,
}

/// One ultrasonic sensor: where it sits on the body (robot frame: x forward, y to the left of
/// the centre point) and which way it points.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSettings {
    pub x_mm: f64,
    pub y_mm: f64,
    pub heading_deg: f64,
}

impl SensorSettings {
    pub fn mount(&self) -> crate::relocalise::SensorMount {
        crate::relocalise::SensorMount {
            x_mm: self.x_mm,
            y_mm: self.y_mm,
            heading_rad: self.heading_deg.to_radians(),
        }
    }
}

/// `[ranging]`: the ultrasonic range finders on the body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangingSettings {
    pub sensors: Vec<SensorSettings>,
    /// Readings outside [min, max] are errors (too close to echo, or no echo at all).
    pub min_range_mm: f64,
    pub max_range_mm: f64,
    /// A reading that takes longer is abandoned as a timeout (it never holds up anything else:
    /// ranging runs off the control path).
    pub read_timeout_ms: u64,
}

impl RangingSettings {
    pub fn read_timeout(&self) -> std::time::Duration {
        std::time::Duration::from_millis(self.read_timeout_ms)
    }

    pub fn check(&self, body_radius_mm: f64, c: &mut Checker) {
        for (i, s) in self.sensors.iter().enumerate() {
            let key = format!("ranging.sensors[{i}]");
            if !(s.x_mm.is_finite() && s.y_mm.is_finite()) || s.x_mm.hypot(s.y_mm) > body_radius_mm
            {
                c.invalid(
                    &key,
                    format!("({} mm, {} mm)", s.x_mm, s.y_mm),
                    format!("a mount on the body, within platform.body_radius_mm ({body_radius_mm} mm) of the centre"),
                );
            }
            if !s.heading_deg.is_finite() {
                c.invalid(
                    format!("{key}.heading_deg"),
                    s.heading_deg,
                    "a finite angle",
                );
            }
        }
        c.positive("ranging.min_range_mm", self.min_range_mm, "millimetres");
        if !(self.max_range_mm.is_finite() && self.max_range_mm > self.min_range_mm) {
            c.invalid(
                "ranging.max_range_mm",
                self.max_range_mm,
                "a range above ranging.min_range_mm",
            );
        }
        if !(1..=5000).contains(&self.read_timeout_ms) {
            c.invalid(
                "ranging.read_timeout_ms",
                self.read_timeout_ms,
                "1 to 5000 milliseconds",
            );
        }
    }
}

/// `[home]`: the cleared corner where the robot renews its absolute position (the paper's
/// section V), and when a fix is believed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HomeSettings {
    /// Where the two walls meet.
    pub corner: PointSettings,
    /// Direction of each wall from the corner (degrees from the X axis).
    pub wall_directions_deg: [f64; 2],
    /// Rotations (degrees, from the home heading) at which every sensor is read; one view is
    /// enough with sensors that see both walls at once, a single sensor needs several.
    pub views_deg: Vec<f64>,
    /// Readings per sensor and view; outliers are rejected and a majority must agree.
    pub readings: u32,
    /// Readings farther than this from their median are outliers.
    pub outlier_mm: f64,
    /// A range disagreeing with the walls by more than this rejects the fix.
    pub max_residual_mm: f64,
    /// A fix moving the pose farther than this from odometry is rejected (something stands in
    /// front of a wall, or the robot is not where it thinks).
    pub max_correction_mm: f64,
    pub max_correction_deg: f64,
    /// The wheels must have been still for this long before ranges are taken.
    pub settle_ms: u64,
}

impl HomeSettings {
    pub fn walls(&self) -> [crate::relocalise::Wall; 2] {
        self.wall_directions_deg.map(|d| crate::relocalise::Wall {
            from_x_mm: self.corner.x_mm,
            from_y_mm: self.corner.y_mm,
            direction_rad: d.to_radians(),
        })
    }

    pub fn bounds(&self) -> crate::relocalise::FixBounds {
        crate::relocalise::FixBounds {
            max_residual_mm: self.max_residual_mm,
            max_correction_mm: self.max_correction_mm,
            max_correction_rad: self.max_correction_deg.to_radians(),
        }
    }

    pub fn check(&self, room: &RoomSettings, c: &mut Checker) {
        let (x, y) = (self.corner.x_mm, self.corner.y_mm);
        if !(x.is_finite()
            && y.is_finite()
            && (0.0..=room.width_mm).contains(&x)
            && (0.0..=room.depth_mm).contains(&y))
        {
            c.invalid(
                "home.corner",
                format!("({x} mm, {y} mm)"),
                "a point inside the room",
            );
        }
        let [a, b] = self.wall_directions_deg;
        let between = crate::pose::wrap_angle((a - b).to_radians())
            .abs()
            .to_degrees();
        if !(a.is_finite() && b.is_finite() && (30.0..=150.0).contains(&between)) {
            c.invalid(
                "home.wall_directions_deg",
                format!("[{a}, {b}]"),
                "two wall directions 30° to 150° apart (a corner)",
            );
        }
        if self.views_deg.is_empty()
            || self
                .views_deg
                .iter()
                .any(|v| !(v.is_finite() && v.abs() <= 180.0))
        {
            c.invalid(
                "home.views_deg",
                format!("{:?}", self.views_deg),
                "one or more rotations from -180 to 180 degrees",
            );
        }
        if !(1..=50).contains(&self.readings) {
            c.invalid(
                "home.readings",
                self.readings,
                "1 to 50 readings per sensor and view",
            );
        }
        c.positive("home.outlier_mm", self.outlier_mm, "millimetres");
        c.positive("home.max_residual_mm", self.max_residual_mm, "millimetres");
        c.positive(
            "home.max_correction_mm",
            self.max_correction_mm,
            "millimetres",
        );
        c.within(
            "home.max_correction_deg",
            self.max_correction_deg,
            0.0,
            90.0,
            "degrees",
        );
        if self.settle_ms > 10_000 {
            c.invalid("home.settle_ms", self.settle_ms, "0 to 10000 milliseconds");
        }
    }
}

/// Checks that the range finders can fix the pose from the home place: enough of their rays,
/// at the configured views, reach the corner's walls within range, and together they determine
/// x, y and θ. A home that faces away from its corner is refused here rather than found lost on
/// the first home mission. Without sensors there is nothing to check (no re-localisation).
pub fn check_relocalisation(
    home: &Pose,
    settings: &HomeSettings,
    ranging: &RangingSettings,
    c: &mut Checker,
) {
    use crate::relocalise::{Observation, predicted_range, solve};
    if ranging.sensors.is_empty() {
        return;
    }
    let walls = settings.walls();
    let observations: Vec<Observation> = settings
        .views_deg
        .iter()
        .flat_map(|v| {
            ranging
                .sensors
                .iter()
                .map(move |s| (v.to_radians(), s.mount()))
        })
        .filter_map(|(view_rad, sensor)| {
            predicted_range(&walls, home, &sensor, view_rad)
                .filter(|d| (ranging.min_range_mm..=ranging.max_range_mm).contains(d))
                .map(|range_mm| Observation {
                    sensor,
                    view_rad,
                    range_mm,
                })
        })
        .collect();
    let guess = Pose::new(home.x_mm + 20.0, home.y_mm - 20.0, home.heading_rad + 0.02);
    if let Err(e) = solve(&walls, &observations, guess) {
        c.invalid(
            "home",
            format!("the home place {home} with {} range finder(s)", ranging.sensors.len()),
            format!("sensors and views that fix the pose from home ({e}); face the corner, add views_deg, or set ranging.sensors = [] to go without re-localisation"),
        );
    }
}

/// `[joystick]`: manual steering when the robot is lost, or on demand.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JoystickSettings {
    /// Linux input device (`/dev/input/eventN`); without it the first device with two absolute
    /// axes and the dead-man button is taken.
    pub device: Option<String>,
    /// Absolute axis codes (Linux `ABS_*`): 1 = ABS_Y (forward, pushed up is negative on most
    /// gamepads: see `invert_forward`), 0 = ABS_X (turn).
    pub forward_axis: u16,
    pub turn_axis: u16,
    pub invert_forward: bool,
    /// Pushing the stick right turns clockwise unless inverted.
    pub invert_turn: bool,
    /// Key codes (Linux `BTN_*`): hold to drive (dead-man; pressing it takes control), at home
    /// now, reset a fault, give control back to the missions.
    pub deadman_button: u16,
    pub at_home_button: u16,
    pub reset_button: u16,
    pub release_button: u16,
    /// Deflection (of full) ignored around the centre.
    pub dead_zone: f64,
    /// Speed limit for manual driving near a bed.
    pub max_speed_mm_s: f64,
    pub max_turn_deg_s: f64,
}

impl JoystickSettings {
    pub fn mapping(&self, wheel_base_mm: f64) -> crate::manual::StickMapping {
        crate::manual::StickMapping {
            dead_zone: self.dead_zone,
            max_speed_mm_s: self.max_speed_mm_s,
            max_turn_rad_s: self.max_turn_deg_s.to_radians(),
            wheel_base_mm,
        }
    }

    pub fn check(&self, c: &mut Checker) {
        c.within(
            "joystick.dead_zone",
            self.dead_zone,
            0.0,
            0.9,
            "of full deflection",
        );
        c.within(
            "joystick.max_speed_mm_s",
            self.max_speed_mm_s,
            1.0,
            500.0,
            "mm/s",
        );
        c.within(
            "joystick.max_turn_deg_s",
            self.max_turn_deg_s,
            1.0,
            90.0,
            "degrees per second",
        );
        let buttons = [
            ("joystick.deadman_button", self.deadman_button),
            ("joystick.at_home_button", self.at_home_button),
            ("joystick.reset_button", self.reset_button),
            ("joystick.release_button", self.release_button),
        ];
        for (i, (key, code)) in buttons.iter().enumerate() {
            if buttons[..i].iter().any(|(_, other)| other == code) {
                c.invalid(*key, code, "a button no other joystick action uses");
            }
        }
        if self.forward_axis == self.turn_axis {
            c.invalid(
                "joystick.turn_axis",
                self.turn_axis,
                "an axis other than joystick.forward_axis",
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

#[cfg(test)]
pub(crate) mod tests {
    use super::PlatformSettings;

    /// `config/default.toml`'s `[platform]`: the paper's.
    pub(crate) fn paper_platform() -> PlatformSettings {
        PlatformSettings {
            wheel_base_mm: 600.0,
            wheel_diameter_mm: 114.0,
            mm_per_pulse: 2.0,
            full_command_speed_mm_s: 500.0,
            body_radius_mm: 380.0,
            left_wheel_scale: 1.0,
            right_wheel_scale: 1.0,
        }
    }
}
