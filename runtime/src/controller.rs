//! The motion controller of the paper's section III-B, as a state machine stepped once per sample.
//!
//! A segment is one rotation or one straight line with a terminal pulse count (TPC) per wheel.
//! The software counters N1, N2 count pulses since the segment began. In the cross-coupled modes
//!
//! * E_i = |N1| − |N2| (eq. 3), M_i = Kc·ΣE + Kp·E_i (eq. 5; Kc = 0 is the P controller eq. 4
//!   intends);
//! * M is subtracted from the reference of the *faster* wheel only (the sign of M names it); the
//!   slower wheel keeps the reference: the controller keeps the maximum allowed speed and only
//!   equalises the two;
//! * the reference is the maximum allowed speed except during a trapezoidal acceleration and a
//!   deceleration ramp that is computed from the pulses still to go;
//! * near the TPC an *overshoot-correction* phase moves each wheel on its own, at creep speed and
//!   without the speed controller, to its TPC: exactly, on an encoder as coarse as the paper's;
//!   within a terminal band of a few pulses on a fine one, where a pulse is far below what the
//!   drive can position (the band is derived from the goal tolerance, see
//!   `settings::ControllerSettings::params`).
//!
//! `independent` is the conventional controller the paper compares against: two per-wheel PI
//! velocity loops on the same reference, neither knowing about the other.
//!
//! The gains here are per pulse and per sample, derived from the physical settings in the
//! settings layer; this module knows nothing of configuration.
//!
//! Integrator state lives in a [`SegmentController`], made anew for every segment and dropped when
//! a segment is aborted, so it restarts from zero and never winds up while a fault holds the
//! motors.

use crate::hal::DriveCommand;
use crate::wheels::WheelPair;
use serde::{Deserialize, Serialize};

/// A ramp in which neither wheel has made a pulse for this many pulse intervals at creep speed
/// has stalled, and the segment goes to overshoot correction, whose breakaway drive gets a wheel
/// that the creep reference cannot move going again. The window is in *time*, not samples: at a
/// 1 ms period a wheel starting at the 30 mm/s creep makes a pulse only every 67 samples, and a
/// window of a few samples would take every start for a stall.
const STALL_PULSE_INTERVALS: f64 = 2.0;

/// ... and never fewer samples than this, so one unchanged reading is not a stall.
const MIN_STALL_SAMPLES: u32 = 3;

/// In overshoot correction, a wheel short of its TPC that has made no pulse for this long counts
/// as stuck, and its breakaway drive grows. 50 ms is the paper's sample period, at which the rule
/// was tuned (one unchanged sample); as a time it holds at every period.
const STUCK_AFTER_S: f64 = 0.05;

/// Breakaway growth per second stuck, as a fraction of the creep command (0.25 per 50 ms sample).
const BREAKAWAY_PER_S: f64 = 5.0;

/// In overshoot correction a wheel moves at most this share of its remaining travel per sample
/// (and never faster than creep speed): one pulse of the paper's platform at 50 ms is exactly its
/// 30 mm/s creep, and on a fine encoder or near the target the wheel slows by itself instead of
/// overshooting back and forth at creep until the correction times out.
const APPROACH_SHARE_PER_SAMPLE: f64 = 0.75;

/// Most samples the independent loop's speed window holds.
pub const MAX_SPEED_WINDOW_SAMPLES: usize = 128;

/// Samples covering at least `seconds` at `period_s` (at least one). The small tolerance keeps a
/// duration that is a whole number of periods (50 ms / 50 ms) from rounding up to one more.
pub(crate) fn samples_covering(seconds: f64, period_s: f64) -> u32 {
    (seconds / period_s - 1e-9).ceil().max(1.0) as u32
}

/// Which controller drives the wheels. Read from a string so that an unknown name is answered
/// with the list of known ones (the `config` crate's own enum error does not list them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", try_from = "String")]
pub enum ControllerMode {
    /// Two independent per-wheel PI velocity loops (the paper's "conventional controller").
    Independent,
    /// Cross-coupled, proportional only: equal speeds, but a constant load leaves a constant
    /// count difference and so a heading error (the paper's Fig. 6a).
    CrossCoupledP,
    /// Cross-coupled PI (eq. 5): equal total counts, only a parallel distortion (Fig. 6b).
    CrossCoupledPi,
}

impl ControllerMode {
    pub const ALL: [ControllerMode; 3] = [
        ControllerMode::Independent,
        ControllerMode::CrossCoupledP,
        ControllerMode::CrossCoupledPi,
    ];
}

impl TryFrom<String> for ControllerMode {
    type Error = String;

    fn try_from(name: String) -> Result<Self, Self::Error> {
        Self::ALL
            .into_iter()
            .find(|m| m.to_string() == name)
            .ok_or_else(|| {
                let known: Vec<String> = Self::ALL.iter().map(ToString::to_string).collect();
                format!(
                    "unknown controller mode `{name}`: expected one of {}",
                    known.join(", ")
                )
            })
    }
}

impl std::fmt::Display for ControllerMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ControllerMode::Independent => "independent",
            ControllerMode::CrossCoupledP => "cross-coupled-p",
            ControllerMode::CrossCoupledPi => "cross-coupled-pi",
        })
    }
}

/// Everything a segment controller needs, in the units it computes in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    pub mode: ControllerMode,
    /// Sample period T in seconds.
    pub period_s: f64,
    pub mm_per_pulse: f64,
    /// Per-wheel travel per pulse relative to `mm_per_pulse` (odometry calibration): E compares
    /// the wheels' *travel*, which is their counts only when both wheels are nominal.
    pub wheel_scale: WheelPair<f64>,
    pub full_command_speed_mm_s: f64,
    pub max_speed_mm_s: f64,
    pub accel_mm_s2: f64,
    /// Highest overshoot-correction speed, and the end of the deceleration ramp.
    pub creep_speed_mm_s: f64,
    pub correction_window_pulses: u32,
    /// A wheel within this many pulses of its TPC is on target (0: exactly on it).
    pub terminal_band_pulses: u32,
    /// Kp, drive fraction per pulse of E.
    pub kp: f64,
    /// The paper's Kc: drive fraction per pulse of E per sample.
    pub kc: f64,
    /// Independent mode: drive fraction per pulse of speed error over the speed window.
    pub velocity_kp: f64,
    /// Independent mode: drive fraction per pulse of position lag (the speed error's integral).
    pub velocity_ki: f64,
    /// Independent mode: samples each wheel's speed is measured over (1 ..=
    /// [`MAX_SPEED_WINDOW_SAMPLES`]).
    pub speed_window_samples: u32,
    pub settle_samples: u32,
    pub correction_timeout_samples: u32,
}

impl ControllerConfig {
    /// Ramp samples without a pulse on either wheel that make a stall (see
    /// [`STALL_PULSE_INTERVALS`]).
    fn stall_samples(&self) -> u32 {
        let pulse_interval_s = self.mm_per_pulse / self.creep_speed_mm_s;
        samples_covering(STALL_PULSE_INTERVALS * pulse_interval_s, self.period_s)
            .max(MIN_STALL_SAMPLES)
    }

    /// Correction samples without a pulse after which a wheel counts as stuck.
    fn stuck_samples(&self) -> u32 {
        samples_covering(STUCK_AFTER_S, self.period_s)
    }

    /// Breakaway growth per stuck sample, as a fraction of the creep command.
    fn breakaway_step(&self) -> f64 {
        BREAKAWAY_PER_S * self.period_s
    }

    fn drive_fraction(&self, speed_mm_s: f64) -> f64 {
        speed_mm_s / self.full_command_speed_mm_s
    }

    /// The overshoot correction's speed for a wheel `to_go` pulses from its TPC (mm/s).
    fn approach_speed_mm_s(&self, to_go: i64) -> f64 {
        let remaining_mm = to_go.unsigned_abs() as f64 * self.mm_per_pulse;
        (APPROACH_SHARE_PER_SAMPLE * remaining_mm / self.period_s).min(self.creep_speed_mm_s)
    }
}

/// Where a segment is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Phase {
    /// Accelerating, cruising at the maximum allowed speed, or decelerating.
    Ramp,
    /// Each wheel on its own to exactly its TPC.
    OvershootCorrection,
    Done,
}

/// How a segment ended.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SegmentOutcome {
    /// Segment-relative counts at the end.
    pub counts: WheelPair<i64>,
    /// The targets.
    pub tpc: WheelPair<i64>,
    /// Samples the segment took.
    pub samples: u32,
    /// False if the correction phase timed out before both wheels sat on their TPC (within the
    /// terminal band): the segment ended off target.
    pub settled: bool,
}

impl SegmentOutcome {
    /// Counts minus targets.
    pub fn residual(&self) -> WheelPair<i64> {
        self.counts.since(self.tpc)
    }
}

/// The result of one controller step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Step {
    /// Apply these commands until the next sample.
    Drive(WheelPair<DriveCommand>),
    /// The segment is over; the wheels are commanded to stop.
    Finished(SegmentOutcome),
}

/// The controller's internal terms after a step, for the flight recorder and its replay: what
/// the step computed on its way to the command, read back without changing the step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControllerTerms {
    /// E of eq. 3 (cross-coupled modes; 0 otherwise), in nominal pulses of travel.
    pub e: f64,
    /// Kp·E, the proportional part of M.
    pub p: f64,
    /// Kc·ΣE, the integral part of M.
    pub i: f64,
    /// The common reference speed of the ramp (mm/s).
    pub reference_mm_s: f64,
    /// Each wheel's drive reference before its direction and the clamp (drive fraction): the
    /// ramp's reference less M on the faster wheel, or the independent loops' outputs.
    pub wheel_reference: WheelPair<f64>,
}

/// Runs one segment.
#[derive(Debug, Clone)]
pub struct SegmentController {
    p: ControllerConfig,
    tpc: WheelPair<i64>,
    /// ±1 per wheel: the direction its TPC lies in.
    direction: WheelPair<f64>,
    phase: Phase,
    reference_mm_s: f64,
    /// ΣE of eq. 5, in pulse·samples.
    error_sum: f64,
    /// Independent mode: Σ of each wheel's speed error, in pulses.
    velocity_error_sum: WheelPair<f64>,
    /// Independent mode: the counts of the last samples (slot `k % len` holds sample k; sample 0
    /// is the segment start), for the speed over the window.
    recent_counts: [WheelPair<i64>; MAX_SPEED_WINDOW_SAMPLES],
    last_counts: WheelPair<i64>,
    /// Consecutive ramp samples in which neither wheel moved while the reference was not rising.
    stalled_samples: u32,
    /// The last ramp step raised the reference: the command grows every sample, so a wheel that
    /// has not turned yet (a start from rest against friction) is no stall.
    accelerating: bool,
    /// Consecutive samples in which each wheel's count did not change.
    unchanged_samples: WheelPair<u32>,
    /// The time-based windows of this period: [`ControllerConfig::stall_samples`],
    /// [`ControllerConfig::stuck_samples`], [`ControllerConfig::breakaway_step`].
    stall_samples: u32,
    stuck_samples: u32,
    breakaway_step: f64,
    /// Overshoot correction: extra drive per wheel, grown while the wheel is stuck short of its
    /// TPC (friction or a load larger than the creep command), so the phase cannot stall.
    breakaway: WheelPair<f64>,
    samples: u32,
    correction_samples: u32,
    settled_samples: u32,
    last_e: f64,
    last_m: f64,
    /// What the last step computed (see [`ControllerTerms`]).
    terms: ControllerTerms,
}

impl SegmentController {
    /// `tpc` is each wheel's signed target in pulses relative to the counts at the segment start.
    pub fn new(params: ControllerConfig, tpc: WheelPair<i64>) -> Self {
        Self {
            p: params,
            tpc,
            direction: tpc.map(|t| if t < 0 { -1.0 } else { 1.0 }),
            phase: Phase::Ramp,
            reference_mm_s: params.creep_speed_mm_s,
            error_sum: 0.0,
            velocity_error_sum: WheelPair::splat(0.0),
            recent_counts: [WheelPair::splat(0); MAX_SPEED_WINDOW_SAMPLES],
            last_counts: WheelPair::splat(0),
            stalled_samples: 0,
            accelerating: true,
            unchanged_samples: WheelPair::splat(0),
            stall_samples: params.stall_samples(),
            stuck_samples: params.stuck_samples(),
            breakaway_step: params.breakaway_step(),
            breakaway: WheelPair::splat(0.0),
            samples: 0,
            correction_samples: 0,
            settled_samples: 0,
            last_e: 0.0,
            last_m: 0.0,
            terms: ControllerTerms::default(),
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    pub fn tpc(&self) -> WheelPair<i64> {
        self.tpc
    }

    /// E of the last cruise step (|N1| − |N2| in nominal pulses of travel), for logs and plots.
    pub fn last_error(&self) -> f64 {
        self.last_e
    }

    /// M of the last cruise step.
    pub fn last_correction(&self) -> f64 {
        self.last_m
    }

    /// The terms of the last step (the ramp's; a correction step leaves them as they were,
    /// with the reference at creep speed).
    pub fn terms(&self) -> ControllerTerms {
        self.terms
    }

    /// Ends the segment early with a controlled stop (a pause): both wheels' targets move to
    /// where the ramp, braking at the configured deceleration from the speed it has reached,
    /// brings them to creep speed, plus the correction window — so the wheels decelerate along
    /// the same line, still coupled, and settle at rest on equal counts. A segment already in its
    /// overshoot correction is at creep speed within the window of its target and ends there.
    /// Never moves a target further than it was.
    pub fn stop_short(&mut self, counts: WheelPair<i64>) {
        if self.phase != Phase::Ramp {
            return;
        }
        let p = self.p;
        let brake_mm = (self.reference_mm_s.powi(2) - p.creep_speed_mm_s.powi(2)).max(0.0)
            / (2.0 * p.accel_mm_s2);
        let brake_pulses =
            (brake_mm / p.mm_per_pulse).ceil() as i64 + i64::from(p.correction_window_pulses);
        let progress = counts.zip_with(self.direction, |n, d| n as f64 * d);
        let reached = ((progress.left + progress.right) / 2.0).round() as i64;
        self.tpc = self.tpc.zip_with(self.direction, |t, d| {
            let magnitude = (reached + brake_pulses).clamp(0, t.abs());
            magnitude * d as i64
        });
    }

    /// One sample: `counts` are the software counters N1, N2 (pulses since the segment began).
    pub fn step(&mut self, counts: WheelPair<i64>) -> Step {
        self.samples += 1;
        let step = self.step_phases(counts);
        self.recent_counts[self.samples as usize % MAX_SPEED_WINDOW_SAMPLES] = counts;
        step
    }

    fn step_phases(&mut self, counts: WheelPair<i64>) -> Step {
        self.unchanged_samples = self.unchanged_samples.zip_with(
            counts.zip_with(self.last_counts, |n, last| n == last),
            |u, same| {
                if same { u + 1 } else { 0 }
            },
        );
        // Progress of each wheel along its own direction, and pulses still to go.
        let progress = counts.zip_with(self.direction, |n, d| n as f64 * d);
        let remaining = self.tpc.zip_with(progress, |t, p| t.abs() as f64 - p);

        if self.phase == Phase::Ramp {
            let mean_remaining = (remaining.left + remaining.right) / 2.0;
            self.stalled_samples =
                if counts == self.last_counts && self.samples > 1 && !self.accelerating {
                    self.stalled_samples + 1
                } else {
                    0
                };
            if mean_remaining <= self.p.correction_window_pulses as f64
                || remaining.left <= 0.0
                || remaining.right <= 0.0
                || self.stalled_samples >= self.stall_samples
            {
                self.phase = Phase::OvershootCorrection;
            } else {
                let command = self.ramp_step(counts, progress, mean_remaining);
                self.last_counts = counts;
                return Step::Drive(command);
            }
        }

        if self.phase == Phase::OvershootCorrection {
            let step = self.correction_step(counts);
            self.last_counts = counts;
            return step;
        }
        Step::Finished(self.outcome(counts, true))
    }

    fn ramp_step(
        &mut self,
        counts: WheelPair<i64>,
        progress: WheelPair<f64>,
        mean_remaining: f64,
    ) -> WheelPair<DriveCommand> {
        let p = self.p;
        // Trapezoid: accelerate at `accel` up to the maximum allowed speed, and decelerate so the
        // speed reaches creep speed at the correction window.
        let to_window_mm =
            (mean_remaining - p.correction_window_pulses as f64).max(0.0) * p.mm_per_pulse;
        let braking = (p.creep_speed_mm_s.powi(2) + 2.0 * p.accel_mm_s2 * to_window_mm).sqrt();
        let before = self.reference_mm_s;
        self.reference_mm_s = (self.reference_mm_s + p.accel_mm_s2 * p.period_s)
            .min(p.max_speed_mm_s)
            .min(braking)
            .max(p.creep_speed_mm_s);
        self.accelerating = self.reference_mm_s > before;
        let reference = p.drive_fraction(self.reference_mm_s);

        let magnitudes = match p.mode {
            ControllerMode::CrossCoupledP | ControllerMode::CrossCoupledPi => {
                let e = counts.left.abs() as f64 * p.wheel_scale.left
                    - counts.right.abs() as f64 * p.wheel_scale.right;
                self.last_e = e;
                let mut integral = 0.0;
                if p.mode == ControllerMode::CrossCoupledPi && p.kc > 0.0 {
                    self.error_sum += e;
                    // Anti-windup: the integral term can never ask for more than stopping the
                    // faster wheel at the highest reference.
                    let limit = p.drive_fraction(p.max_speed_mm_s) / p.kc;
                    self.error_sum = self.error_sum.clamp(-limit, limit);
                    integral = p.kc * self.error_sum;
                }
                let m = integral + p.kp * e;
                self.last_m = m;
                self.terms.e = e;
                self.terms.p = p.kp * e;
                self.terms.i = integral;
                if m > 0.0 {
                    // Left (N1) is ahead: slow it.
                    WheelPair::new(reference - m, reference)
                } else {
                    WheelPair::new(reference, reference + m)
                }
            }
            ControllerMode::Independent => {
                // Speed in pulses per sample over the window (or since the start, if shorter).
                let window = (p
                    .speed_window_samples
                    .clamp(1, MAX_SPEED_WINDOW_SAMPLES as u32))
                .min(self.samples);
                let then = self.recent_counts
                    [(self.samples - window) as usize % MAX_SPEED_WINDOW_SAMPLES]
                    .zip_with(self.direction, |n, d| n as f64 * d);
                let speed = progress.zip_with(then, |now, before| (now - before) / window as f64);
                let reference_pulses = self.reference_mm_s * p.period_s / p.mm_per_pulse;
                let error = speed.map(|v| reference_pulses - v);
                // Σ over samples of (reference − speed) per sample: the position lag in pulses.
                let last_progress = self
                    .last_counts
                    .zip_with(self.direction, |n, d| n as f64 * d);
                let step_error = progress.zip_with(last_progress, |now, before| {
                    reference_pulses - (now - before)
                });
                self.velocity_error_sum =
                    self.velocity_error_sum.zip_with(step_error, |s, e| s + e);
                let window_error = error.map(|e| e * window as f64);
                let sums = self.velocity_error_sum;
                WheelPair::new(
                    reference + p.velocity_kp * window_error.left + p.velocity_ki * sums.left,
                    reference + p.velocity_kp * window_error.right + p.velocity_ki * sums.right,
                )
            }
        };
        self.terms.reference_mm_s = self.reference_mm_s;
        self.terms.wheel_reference = magnitudes;
        magnitudes.zip_with(self.direction, |m, d| {
            DriveCommand::new(m.clamp(0.0, 1.0) * d)
        })
    }

    fn correction_step(&mut self, counts: WheelPair<i64>) -> Step {
        let creep = self.p.drive_fraction(self.p.creep_speed_mm_s);
        let ceiling = self.p.drive_fraction(self.p.max_speed_mm_s);
        let step = creep * self.breakaway_step;
        let band = i64::from(self.p.terminal_band_pulses);
        let to_go = self.tpc.since(counts);
        let on = to_go.map(|d| d.abs() <= band);
        for wheel in crate::wheels::Wheel::BOTH {
            let boost = self.breakaway.get_mut(wheel);
            if *on.get(wheel) {
                *boost = 0.0;
            } else if *self.unchanged_samples.get(wheel) >= self.stuck_samples {
                *boost = (*boost + step).min(ceiling - creep);
            }
        }
        let on_target = on.left && on.right;
        let still = counts == self.last_counts;
        self.settled_samples = if on_target && still {
            self.settled_samples + 1
        } else {
            0
        };
        if self.settled_samples >= self.p.settle_samples {
            return Step::Finished(self.outcome(counts, true));
        }
        self.correction_samples += 1;
        if self.correction_samples > self.p.correction_timeout_samples {
            return Step::Finished(self.outcome(counts, false));
        }
        let p = self.p;
        Step::Drive(to_go.zip_with(self.breakaway, |d, boost| {
            if d.abs() <= band {
                DriveCommand::STOP
            } else {
                let speed = p.drive_fraction(p.approach_speed_mm_s(d));
                DriveCommand::new((speed + boost) * d.signum() as f64)
            }
        }))
    }

    fn outcome(&mut self, counts: WheelPair<i64>, settled: bool) -> SegmentOutcome {
        self.phase = Phase::Done;
        SegmentOutcome {
            counts,
            tpc: self.tpc,
            samples: self.samples,
            settled,
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A small plant for controller tests: each wheel a first-order motor with Coulomb friction
    /// and a per-wheel load, counted at 2 mm per pulse. (The real physics is `bedside-sim`.)
    struct Plant {
        speed: WheelPair<f64>,
        travel: WheelPair<f64>,
        load: WheelPair<f64>,
        tau_s: f64,
        full_mm_s: f64,
        friction: f64,
    }

    impl Plant {
        fn new(load: WheelPair<f64>) -> Self {
            Self {
                speed: WheelPair::splat(0.0),
                travel: WheelPair::splat(0.0),
                load,
                tau_s: 0.08,
                full_mm_s: 500.0,
                friction: 0.02,
            }
        }

        fn counts(&self) -> WheelPair<i64> {
            self.travel.map(|t| (t / 2.0).floor() as i64)
        }

        fn run(&mut self, cmd: WheelPair<DriveCommand>, seconds: f64) {
            let dt = 0.001;
            for _ in 0..(seconds / dt).round() as usize {
                for w in crate::wheels::Wheel::BOTH {
                    let u = cmd.get(w).fraction();
                    let f = self.friction + self.load.get(w);
                    let target = self.full_mm_s * u.signum() * (u.abs() - f).max(0.0);
                    let v = self.speed.get_mut(w);
                    *v += (target - *v) * (1.0 - (-dt / self.tau_s).exp());
                    let v = *v;
                    *self.travel.get_mut(w) += v * dt;
                }
            }
        }
    }

    /// Parameters for unit tests of the core (the paper's platform at 50 ms, modest gains).
    pub(crate) fn params(mode: ControllerMode) -> ControllerConfig {
        ControllerConfig {
            mode,
            period_s: 0.05,
            mm_per_pulse: 2.0,
            wheel_scale: WheelPair::splat(1.0),
            full_command_speed_mm_s: 500.0,
            max_speed_mm_s: 300.0,
            accel_mm_s2: 300.0,
            creep_speed_mm_s: 30.0,
            correction_window_pulses: 2,
            terminal_band_pulses: 0,
            kp: 0.01,
            kc: 0.004,
            velocity_kp: 0.01,
            velocity_ki: 0.01,
            speed_window_samples: 1,
            settle_samples: 2,
            correction_timeout_samples: 60,
        }
    }

    /// Runs a segment on the plant; returns the outcome and each sample's count difference.
    fn run(
        mode: ControllerMode,
        tpc: WheelPair<i64>,
        load: WheelPair<f64>,
    ) -> (SegmentOutcome, Vec<i64>) {
        run_with(params(mode), tpc, load)
    }

    fn run_with(
        p: ControllerConfig,
        tpc: WheelPair<i64>,
        load: WheelPair<f64>,
    ) -> (SegmentOutcome, Vec<i64>) {
        let mut plant = Plant::new(load);
        let mut ctl = SegmentController::new(p, tpc);
        let mut diffs = Vec::new();
        for _ in 0..200_000 {
            let n = plant.counts();
            diffs.push(n.left.abs() - n.right.abs());
            match ctl.step(n) {
                Step::Drive(cmd) => plant.run(cmd, p.period_s),
                Step::Finished(outcome) => return (outcome, diffs),
            }
        }
        panic!("segment never finished");
    }

    const LOAD: WheelPair<f64> = WheelPair::new(0.0, 0.06);

    /// Steady count difference: the mean over the cruise part (second and third quarter).
    fn steady(diffs: &[i64]) -> f64 {
        let q = diffs.len() / 4;
        diffs[q..3 * q].iter().sum::<i64>() as f64 / (2 * q) as f64
    }

    #[test]
    fn p_controller_leaves_a_constant_count_difference_under_a_constant_load() {
        let (outcome, diffs) = run(ControllerMode::CrossCoupledP, WheelPair::splat(2000), LOAD);
        assert!(outcome.settled);
        // Δu = 0.06 needs E = Δu / Kp = 6 pulses of standing difference.
        let e = steady(&diffs);
        assert!(e > 3.0, "P should hold a count difference, got {e}");
    }

    #[test]
    fn pi_controller_drives_the_count_difference_to_zero() {
        let (outcome, diffs) = run(ControllerMode::CrossCoupledPi, WheelPair::splat(2000), LOAD);
        assert!(outcome.settled);
        let e = steady(&diffs);
        assert!(e.abs() <= 1.0, "PI must equalise the counts, got {e}");
    }

    /// A pause mid-cruise: the segment stops within the braking distance of the speed it had (at
    /// the configured deceleration, not at once and not at the end of the leg), on equal counts.
    #[test]
    fn stopping_short_brakes_at_the_deceleration_and_ends_at_rest_on_equal_counts() {
        let p = params(ControllerMode::CrossCoupledPi);
        let mut plant = Plant::new(LOAD);
        let mut ctl = SegmentController::new(p, WheelPair::splat(2000));
        let mut stopped_at = None;
        let mut fastest_after = 0.0_f64;
        for sample in 0..20_000 {
            let n = plant.counts();
            if sample == 40 {
                stopped_at = Some(n);
                ctl.stop_short(n);
            }
            match ctl.step(n) {
                Step::Drive(cmd) => {
                    if stopped_at.is_some() {
                        fastest_after = fastest_after.max(plant.speed.left.max(plant.speed.right));
                    }
                    plant.run(cmd, p.period_s);
                }
                Step::Finished(outcome) => {
                    let from = stopped_at.expect("stopped short before the end");
                    let travelled = outcome.counts.since(from).map(|n| n as f64 * 2.0);
                    // From cruise (300 mm/s) at 300 mm/s²: 150 mm to creep, then the window.
                    let braking = 300.0_f64.powi(2) / (2.0 * 300.0);
                    assert!(outcome.settled, "{outcome:?}");
                    assert!(
                        travelled.left < braking + 40.0 && travelled.left > braking * 0.5,
                        "{travelled:?} mm after the stop"
                    );
                    assert!(outcome.counts.left < 1000, "stopped long before the 2000");
                    assert!((outcome.counts.left - outcome.counts.right).abs() <= 1);
                    assert!(fastest_after <= 300.0 + 1.0, "{fastest_after}");
                    return;
                }
            }
        }
        panic!("never finished");
    }

    #[test]
    fn segments_end_exactly_on_their_terminal_pulse_counts() {
        for mode in [
            ControllerMode::Independent,
            ControllerMode::CrossCoupledP,
            ControllerMode::CrossCoupledPi,
        ] {
            for tpc in [
                WheelPair::splat(700),
                WheelPair::new(-236, 236),
                WheelPair::new(118, -117),
                WheelPair::splat(3),
            ] {
                let (outcome, _) = run(mode, tpc, LOAD);
                assert!(outcome.settled, "{mode} {tpc:?}: {outcome:?}");
                assert_eq!(outcome.residual(), WheelPair::splat(0), "{mode} {tpc:?}");
            }
        }
    }

    /// The same segment at the paper's period and at faster loops: the windows that judge a stall,
    /// a stuck wheel and a settled one are times, so a faster loop neither mistakes the slow
    /// start at creep speed for a stall (which once sent whole segments into the correction
    /// phase at 20 ms, ending them short at its timeout) nor ends a segment early.
    #[test]
    fn a_segment_ends_on_its_tpc_in_the_same_time_at_every_period() {
        let at = |period_s: f64| {
            let mut p = params(ControllerMode::CrossCoupledPi);
            p.period_s = period_s;
            p.kc = 0.08 * period_s; // the same integral gain per second
            p.settle_samples = samples_covering(0.1, period_s);
            p.correction_timeout_samples = samples_covering(3.0, period_s);
            p
        };
        for tpc in [WheelPair::splat(150), WheelPair::new(-384, 384)] {
            let (paper, _) = run_with(at(0.05), tpc, LOAD);
            let paper_s = f64::from(paper.samples) * 0.05;
            for period_s in [0.02, 0.01, 0.001] {
                let p = at(period_s);
                let (outcome, _) = run_with(p, tpc, LOAD);
                assert!(outcome.settled, "{period_s} s, {tpc:?}: {outcome:?}");
                assert_eq!(outcome.residual(), WheelPair::splat(0), "{period_s} s");
                let seconds = f64::from(outcome.samples) * period_s;
                assert!(
                    (seconds - paper_s).abs() < 0.25 * paper_s,
                    "{period_s} s, {tpc:?}: {seconds:.2} s against {paper_s:.2} s at 50 ms"
                );
            }
        }
    }

    #[test]
    fn stall_and_stuck_windows_are_times() {
        let mut p = params(ControllerMode::CrossCoupledPi);
        // At 50 ms: the rules as tuned (3 samples; 1 sample; a quarter of creep per sample).
        assert_eq!(
            (p.stall_samples(), p.stuck_samples(), p.breakaway_step()),
            (3, 1, 0.25)
        );
        p.period_s = 0.001;
        // Two pulse intervals at 30 mm/s: 133.3 ms; 50 ms; the same growth per second.
        assert_eq!((p.stall_samples(), p.stuck_samples()), (134, 50));
        assert!((p.breakaway_step() - 0.005).abs() < 1e-12);
        // A fast creep never makes a stall of fewer than three samples.
        p.period_s = 0.05;
        p.creep_speed_mm_s = 100.0;
        assert_eq!(p.stall_samples(), MIN_STALL_SAMPLES);
    }

    #[test]
    fn cruise_runs_at_the_maximum_allowed_speed_and_only_slows_the_faster_wheel() {
        let p = params(ControllerMode::CrossCoupledP);
        let mut ctl = SegmentController::new(p, WheelPair::splat(5000));
        // Let the ramp reach the maximum speed with equal counts.
        let mut cmd = WheelPair::splat(DriveCommand::STOP);
        for i in 0..40 {
            if let Step::Drive(c) = ctl.step(WheelPair::splat(i * 7)) {
                cmd = c;
            }
        }
        assert!((cmd.left.fraction() - 0.6).abs() < 1e-9 && cmd.left == cmd.right);
        // Left ahead by 4 pulses: only the left is reduced, by Kp·E.
        let Step::Drive(c) = ctl.step(WheelPair::new(40 * 7 + 4, 40 * 7)) else {
            panic!()
        };
        assert!((c.left.fraction() - (0.6 - 0.04)).abs() < 1e-9, "{c:?}");
        assert_eq!(c.right.fraction(), 0.6);
        // Right ahead: only the right is reduced.
        let Step::Drive(c) = ctl.step(WheelPair::new(41 * 7, 41 * 7 + 3)) else {
            panic!()
        };
        assert_eq!(c.left.fraction(), 0.6);
        assert!((c.right.fraction() - (0.6 - 0.03)).abs() < 1e-9, "{c:?}");
    }

    #[test]
    fn rotation_drives_the_wheels_in_opposite_directions() {
        let mut ctl = SegmentController::new(
            params(ControllerMode::CrossCoupledPi),
            WheelPair::new(-200, 200),
        );
        let Step::Drive(c) = ctl.step(WheelPair::splat(0)) else {
            panic!()
        };
        assert!(c.left.fraction() < 0.0 && c.right.fraction() > 0.0);
        assert_eq!(c.left.fraction(), -c.right.fraction());
    }

    #[test]
    fn correction_reverses_a_wheel_that_overshot() {
        let mut ctl = SegmentController::new(
            params(ControllerMode::CrossCoupledPi),
            WheelPair::splat(100),
        );
        let Step::Drive(c) = ctl.step(WheelPair::new(102, 100)) else {
            panic!()
        };
        assert_eq!(ctl.phase(), Phase::OvershootCorrection);
        assert!(c.left.fraction() < 0.0, "overshot wheel backs up");
        assert!(c.right.is_stop(), "wheel on target holds");
    }

    #[test]
    fn correction_gives_up_after_its_timeout_without_settling() {
        let mut p = params(ControllerMode::CrossCoupledPi);
        p.correction_timeout_samples = 5;
        let mut ctl = SegmentController::new(p, WheelPair::splat(10));
        let mut finished = None;
        for _ in 0..10 {
            if let Step::Finished(o) = ctl.step(WheelPair::new(10, 9)) {
                finished = Some(o);
                break;
            }
        }
        let o = finished.expect("must give up");
        assert!(!o.settled);
        assert_eq!(o.residual(), WheelPair::new(0, -1));
    }

    #[test]
    fn the_recorded_terms_are_the_ones_the_ramp_commanded_with() {
        // A PI segment under a load on one wheel: E, the P and I parts and the per-wheel
        // references read back after each ramp step are what made its command.
        let p = params(ControllerMode::CrossCoupledPi);
        let mut plant = Plant::new(LOAD);
        let mut ctl = SegmentController::new(p, WheelPair::splat(400));
        let mut checked = 0;
        while let Step::Drive(cmd) = ctl.step(plant.counts()) {
            if ctl.phase() == Phase::Ramp {
                let t = ctl.terms();
                assert_eq!(t.e, ctl.last_error());
                assert_eq!(t.p + t.i, ctl.last_correction());
                assert_eq!(t.p, p.kp * t.e);
                let slower_reference = p.drive_fraction(t.reference_mm_s);
                let expected = if t.p + t.i > 0.0 {
                    WheelPair::new(slower_reference - (t.p + t.i), slower_reference)
                } else {
                    WheelPair::new(slower_reference, slower_reference + (t.p + t.i))
                };
                assert_eq!(t.wheel_reference, expected);
                assert_eq!(
                    cmd,
                    t.wheel_reference
                        .map(|m| DriveCommand::new(m.clamp(0.0, 1.0)))
                );
                checked += 1;
            }
            plant.run(cmd, p.period_s);
        }
        assert!(checked > 20, "{checked} ramp steps");
        assert!(ctl.terms().i != 0.0, "the load built up an integral part");
    }
}
