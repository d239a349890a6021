//! Fault injection: what the simulated hardware does wrong, on purpose, so that the watchdog's
//! every reaction can be tested. Faults are injected at run time through
//! [`crate::SimHandle::inject`], or scheduled from `[[sim.faults]]` in config.
//!
//! Encoder faults act between the world's true wheel angle and the counter the runtime reads, so
//! the physics stays untouched: a *stuck* encoder stops counting, a *slipping* wheel counts more
//! than its contact point travels (the body moves less than odometry believes), *garbage* returns
//! random values, a *dropout* fails the read. The counter a fault leaves behind stays continuous:
//! after a stuck spell it resumes from where it froze.

use bedside_runtime::hal::{DeviceRole, ErrorKind, HalError, HalResult};
use bedside_runtime::wheels::{Wheel, WheelPair};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// One injectable fault.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum SimFault {
    /// The wheel's encoder stops counting (a dead encoder, a cut wire).
    Stuck { wheel: Wheel },
    /// Reads of the counters fail while this wheel's encoder is out.
    Dropout { wheel: Wheel },
    /// The wheel's counter reads random values.
    Garbage { wheel: Wheel },
    /// The wheel slips: its encoder counts `1 + fraction` times the pulses of its ground travel.
    Slip { wheel: Wheel, fraction: f64 },
    /// Every counter read takes this long (a slow bus, an overloaded backend).
    DelayedCounters { delay_ms: u64 },
    /// The motor drives stop answering; like a drive with its own command watchdog, they go to
    /// zero drive by themselves.
    SilentDrive,
    /// Bumper switches held closed (one bit per sector) without any obstacle.
    BumperPress { mask: u32 },
}

impl SimFault {
    /// Which slot the fault occupies: injecting a fault replaces one in the same slot.
    fn slot(&self) -> Slot {
        match *self {
            SimFault::Stuck { wheel }
            | SimFault::Dropout { wheel }
            | SimFault::Garbage { wheel }
            | SimFault::Slip { wheel, .. } => Slot::Encoder(wheel),
            SimFault::DelayedCounters { .. } => Slot::Delay,
            SimFault::SilentDrive => Slot::Drive,
            SimFault::BumperPress { .. } => Slot::Bumpers,
        }
    }

    /// The same fault's slot, for clearing: `SimFault::Stuck { wheel: Left }` clears any encoder
    /// fault on the left wheel.
    pub fn clears(&self, other: &SimFault) -> bool {
        self.slot() == other.slot()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Slot {
    Encoder(Wheel),
    Delay,
    Drive,
    Bumpers,
}

/// `[[sim.faults]]`: a fault injected `after_ms` into the run, for `for_ms` (for ever without),
/// e.g. `{ fault = { kind = "stuck", wheel = "left" }, after_ms = 2000, for_ms = 500 }`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduledFault {
    pub fault: SimFault,
    #[serde(default)]
    pub after_ms: u64,
    pub for_ms: Option<u64>,
}

impl ScheduledFault {
    pub fn check(&self, key: &str, c: &mut bedside_runtime::settings::Checker) {
        match self.fault {
            SimFault::Slip { fraction, .. } => c.within(
                &format!("{key}.fraction"),
                fraction,
                -0.5,
                0.5,
                "of the ground travel",
            ),
            SimFault::DelayedCounters { delay_ms } if delay_ms > 60_000 => c.invalid(
                format!("{key}.delay_ms"),
                delay_ms,
                "at most 60000 milliseconds",
            ),
            _ => {}
        }
    }

    /// Whether the fault is in force at sim time `t`.
    fn active_at(&self, t: Duration) -> bool {
        let start = Duration::from_millis(self.after_ms);
        t >= start
            && self
                .for_ms
                .is_none_or(|d| t < start + Duration::from_millis(d))
    }
}

/// The encoder as the runtime sees it: a counter fed by the true wheel angle.
#[derive(Debug, Clone, Copy, Default)]
struct Encoder {
    /// True count at the last read.
    last_true: i64,
    /// What this encoder has counted, before flooring.
    counted: f64,
}

/// The faults in force and the encoders they act on.
#[derive(Debug, Clone)]
pub(crate) struct Faults {
    injected: Vec<SimFault>,
    scheduled: Vec<ScheduledFault>,
    encoders: WheelPair<Encoder>,
    rng: ChaCha8Rng,
}

fn error(role: DeviceRole, kind: ErrorKind, message: impl Into<String>) -> HalError {
    HalError::new(role, "sim", kind, message)
}

impl Faults {
    pub fn new(scheduled: Vec<ScheduledFault>, start_counts: WheelPair<i64>) -> Self {
        Self {
            injected: Vec::new(),
            scheduled,
            encoders: start_counts.map(|c| Encoder {
                last_true: c,
                counted: c as f64,
            }),
            rng: ChaCha8Rng::seed_from_u64(0x5eed),
        }
    }

    pub fn inject(&mut self, fault: SimFault) {
        self.injected.retain(|f| !f.clears(&fault));
        self.injected.push(fault);
    }

    pub fn clear(&mut self, fault: &SimFault) {
        self.injected.retain(|f| !f.clears(fault));
    }

    pub fn clear_all(&mut self) {
        self.injected.clear();
    }

    /// The faults in force at sim time `t`.
    pub fn active(&self, t: Duration) -> impl Iterator<Item = SimFault> + '_ {
        self.scheduled
            .iter()
            .filter(move |s| s.active_at(t))
            .map(|s| s.fault)
            .chain(self.injected.iter().copied())
    }

    fn encoder_fault(&self, wheel: Wheel, t: Duration) -> Option<SimFault> {
        self.active(t).find(|f| f.slot() == Slot::Encoder(wheel))
    }

    pub fn counter_delay(&self, t: Duration) -> Duration {
        self.active(t)
            .filter_map(|f| match f {
                SimFault::DelayedCounters { delay_ms } => Some(Duration::from_millis(delay_ms)),
                _ => None,
            })
            .max()
            .unwrap_or_default()
    }

    pub fn drive_silent(&self, t: Duration) -> bool {
        self.active(t).any(|f| f == SimFault::SilentDrive)
    }

    pub fn pressed_bumpers(&self, t: Duration) -> u32 {
        self.active(t)
            .filter_map(|f| match f {
                SimFault::BumperPress { mask } => Some(mask),
                _ => None,
            })
            .fold(0, |a, m| a | m)
    }

    /// The counters the runtime reads, given the world's true counts at sim time `t`.
    pub fn read_counters(
        &mut self,
        truth: WheelPair<i64>,
        t: Duration,
    ) -> HalResult<WheelPair<i64>> {
        let mut out = WheelPair::splat(0_i64);
        let mut failure = None;
        for wheel in Wheel::BOTH {
            let fault = self.encoder_fault(wheel, t);
            let encoder = self.encoders.get_mut(wheel);
            let moved = (*truth.get(wheel) - encoder.last_true) as f64;
            encoder.last_true = *truth.get(wheel);
            encoder.counted += match fault {
                Some(SimFault::Stuck { .. }) => 0.0,
                Some(SimFault::Slip { fraction, .. }) => moved * (1.0 + fraction),
                _ => moved,
            };
            *out.get_mut(wheel) = match fault {
                Some(SimFault::Garbage { .. }) => self.rng.random_range(-1_000_000..1_000_000),
                _ => encoder.counted.floor() as i64,
            };
            if let Some(SimFault::Dropout { .. }) = fault {
                failure = Some(error(
                    DeviceRole::Counters,
                    ErrorKind::Timeout,
                    format!("the {wheel} encoder does not answer (injected dropout)"),
                ));
            }
        }
        match failure {
            Some(e) => Err(e),
            None => Ok(out),
        }
    }

    pub fn silent_drive_error() -> HalError {
        error(
            DeviceRole::Motors,
            ErrorKind::Timeout,
            "the drives do not answer (injected silent drive)",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: Duration = Duration::ZERO;

    #[test]
    fn a_stuck_encoder_freezes_then_resumes_from_where_it_froze() {
        let mut f = Faults::new(Vec::new(), WheelPair::splat(0));
        assert_eq!(
            f.read_counters(WheelPair::new(10, 10), T),
            Ok(WheelPair::new(10, 10))
        );
        f.inject(SimFault::Stuck { wheel: Wheel::Left });
        assert_eq!(
            f.read_counters(WheelPair::new(30, 30), T),
            Ok(WheelPair::new(10, 30))
        );
        f.clear(&SimFault::Stuck { wheel: Wheel::Left });
        assert_eq!(
            f.read_counters(WheelPair::new(35, 35), T),
            Ok(WheelPair::new(15, 35))
        );
    }

    #[test]
    fn a_slipping_wheel_counts_more_than_it_travels() {
        let mut f = Faults::new(Vec::new(), WheelPair::splat(0));
        f.inject(SimFault::Slip {
            wheel: Wheel::Right,
            fraction: 0.1,
        });
        assert_eq!(
            f.read_counters(WheelPair::new(100, 100), T),
            Ok(WheelPair::new(100, 110))
        );
    }

    #[test]
    fn dropout_fails_the_read_and_garbage_is_random() {
        let mut f = Faults::new(Vec::new(), WheelPair::splat(0));
        f.inject(SimFault::Dropout { wheel: Wheel::Left });
        let e = f.read_counters(WheelPair::splat(5), T).unwrap_err();
        assert_eq!((e.role, e.kind), (DeviceRole::Counters, ErrorKind::Timeout));
        // Injecting another fault on the same wheel replaces the dropout.
        f.inject(SimFault::Garbage { wheel: Wheel::Left });
        let a = f.read_counters(WheelPair::splat(5), T).unwrap();
        let b = f.read_counters(WheelPair::splat(5), T).unwrap();
        assert_ne!(a.left, b.left);
        assert_eq!((a.right, b.right), (5, 5));
        // Cleared: the true count, continuous with before.
        f.clear_all();
        assert_eq!(
            f.read_counters(WheelPair::splat(7), T),
            Ok(WheelPair::splat(7))
        );
    }

    #[test]
    fn scheduled_faults_are_in_force_only_in_their_window() {
        let press = ScheduledFault {
            fault: SimFault::BumperPress { mask: 0b1 },
            after_ms: 100,
            for_ms: Some(50),
        };
        let f = Faults::new(vec![press], WheelPair::splat(0));
        let ms = Duration::from_millis;
        assert_eq!(f.pressed_bumpers(ms(99)), 0);
        assert_eq!(f.pressed_bumpers(ms(100)), 1);
        assert_eq!(f.pressed_bumpers(ms(150)), 0);
    }

    #[test]
    fn scheduled_faults_parse_from_config() {
        let text = r#"
            [[faults]]
            fault = { kind = "stuck", wheel = "left" }
            after_ms = 2000
            [[faults]]
            fault = { kind = "delayed-counters", delay_ms = 300 }
            [[faults]]
            fault = { kind = "bumper-press", mask = 1, extra = 2 }
        "#;
        #[derive(Deserialize)]
        struct File {
            faults: Vec<ScheduledFault>,
        }
        let file: Result<File, _> = toml_like(text);
        let error = file.err().expect("an unknown key is refused").to_string();
        assert!(error.contains("extra"), "{error}");
        let text = text.replace(", extra = 2", "");
        let file: File = toml_like(&text).unwrap();
        assert_eq!(file.faults[0].fault, SimFault::Stuck { wheel: Wheel::Left });
        assert_eq!(file.faults[0].after_ms, 2000);
        assert_eq!(
            file.faults[1].fault,
            SimFault::DelayedCounters { delay_ms: 300 }
        );
    }

    fn toml_like<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, config::ConfigError> {
        config::Config::builder()
            .add_source(config::File::from_str(text, config::FileFormat::Toml))
            .build()?
            .try_deserialize()
    }
}
