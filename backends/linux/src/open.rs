//! Opening the devices a `[linux]` section describes: the thin shell around the drivers.

use bedside_runtime::hal::{
    Bumpers, DeviceRole, ErrorKind, HalError, HalResult, WheelCounters, WheelMotors,
};
use bedside_runtime::wheels::{Wheel, WheelPair};
use gpio_cdev::{Chip, LineRequestFlags};
use linux_embedded_hal::spidev::{SpiModeFlags, SpidevOptions};
use linux_embedded_hal::{CdevPin, SpidevDevice};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use crate::BACKEND;
use crate::counter_sysfs::{CountId, SysfsCounters};
use crate::iio::{IioRangeFinders, SensorId};
use crate::ls7366r::Ls7366rCounters;
use crate::mcp4802::{Gain, Mcp4802};
use crate::motors::{DirectionalMotors, SpeedOutput};
use crate::pwm::{PwmChannel, PwmId, PwmOutput, channel_dir};
use crate::settings::{CounterSource, LinuxSettings, Mcp4802Settings, MotorOutput, MotorSettings};
use crate::sysfs::{RealSysfs, SysfsIo, write};

/// Why a Linux device could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// Validation requires the subsection; reaching this is a caller's bug, said plainly.
    #[error("the configuration has no [linux.{0}] section")]
    Missing(&'static str),
    #[error(transparent)]
    Device(#[from] HalError),
}

fn missing(section: &'static str) -> OpenError {
    OpenError::Missing(section)
}

/// Opens a spidev node in mode 0, MSB first, 8-bit words, at `hz`.
fn spi(role: DeviceRole, path: &Path, hz: u32) -> HalResult<SpidevDevice> {
    let fail = |e: &std::io::Error| crate::sysfs::io_error(role, path, e);
    let mut dev = SpidevDevice::open(path).map_err(|e| fail(e.inner()))?;
    let options = SpidevOptions::new()
        .bits_per_word(8)
        .max_speed_hz(hz)
        .lsb_first(false)
        .mode(SpiModeFlags::SPI_MODE_0)
        .build();
    dev.configure(&options).map_err(|e| fail(&e))?;
    Ok(dev)
}

/// The wheel counters of `[linux.counters]`.
pub fn open_counters(s: &LinuxSettings) -> Result<Box<dyn WheelCounters>, OpenError> {
    let c = s.counters.as_ref().ok_or(missing("counters"))?;
    Ok(match c.source {
        CounterSource::Ls7366r => {
            let l = c.ls7366r.as_ref().ok_or(missing("counters.ls7366r"))?;
            let left = spi(DeviceRole::Counters, &l.left.spi, l.spi_hz)?;
            let right = spi(DeviceRole::Counters, &l.right.spi, l.spi_hz)?;
            Box::new(Ls7366rCounters::new(
                left,
                right,
                WheelPair::new(l.left.direction, l.right.direction),
            )?)
        }
        CounterSource::Sysfs => {
            let f = c.sysfs.as_ref().ok_or(missing("counters.sysfs"))?;
            let id = |w: &crate::settings::SysfsCount| CountId {
                counter: w.counter,
                count: w.count,
            };
            Box::new(SysfsCounters::open(
                Arc::new(RealSysfs),
                &s.sysfs_root,
                WheelPair::new(id(&f.left), id(&f.right)),
                WheelPair::new(f.left.direction, f.right.direction),
            )?)
        }
    })
}

fn direction_pins(m: &MotorSettings) -> HalResult<WheelPair<CdevPin>> {
    let shown = m.gpio_chip.display();
    let fail = |what: String, e: gpio_cdev::Error| {
        let kind = if m.gpio_chip.exists() {
            ErrorKind::Io
        } else {
            ErrorKind::NotConnected
        };
        HalError::new(DeviceRole::Motors, BACKEND, kind, format!("{what}: {e}"))
    };
    let mut chip = Chip::new(&m.gpio_chip).map_err(|e| fail(shown.to_string(), e))?;
    let mut pin = |wheel: Wheel, line: u32| {
        let what = format!("{shown} line {line} ({wheel} direction)");
        chip.get_line(line)
            .and_then(|l| l.request(LineRequestFlags::OUTPUT, 0, "bedside-direction"))
            .and_then(CdevPin::new)
            .map_err(|e| fail(what, e))
    };
    Ok(WheelPair::new(
        pin(Wheel::Left, m.left.direction_line)?,
        pin(Wheel::Right, m.right.direction_line)?,
    ))
}

fn pwm_ids(p: &crate::settings::PwmSettings) -> WheelPair<PwmId> {
    let id = |c: &crate::settings::PwmChannelSettings| PwmId {
        chip: c.chip,
        channel: c.channel,
    };
    WheelPair::new(id(&p.left), id(&p.right))
}

fn mcp4802(d: &Mcp4802Settings) -> HalResult<Mcp4802<SpidevDevice>> {
    let dev = spi(DeviceRole::Motors, &d.spi, d.spi_hz)?;
    let gain = if d.gain == 2 { Gain::X2 } else { Gain::X1 };
    Mcp4802::new(dev, WheelPair::new(d.left_channel, d.right_channel), gain)
}

fn boxed<O: SpeedOutput + 'static>(
    output: O,
    m: &MotorSettings,
) -> HalResult<Box<dyn WheelMotors>> {
    // The speed outputs are at zero before any direction line is requested.
    Ok(Box::new(DirectionalMotors::new(
        output,
        direction_pins(m)?,
        m.directions(),
    )?))
}

/// The wheel motors of `[linux.motors]`: speed outputs at zero first, then the direction lines.
pub fn open_motors(s: &LinuxSettings) -> Result<Box<dyn WheelMotors>, OpenError> {
    let m = s.motors.as_ref().ok_or(missing("motors"))?;
    Ok(match m.output {
        MotorOutput::Pwm => {
            let p = m.pwm.as_ref().ok_or(missing("motors.pwm"))?;
            let io: Arc<dyn SysfsIo> = Arc::new(RealSysfs);
            let ids = pwm_ids(p);
            let left = PwmChannel::open(io.clone(), &s.sysfs_root, ids.left, p.period_ns)?;
            let right = PwmChannel::open(io, &s.sysfs_root, ids.right, p.period_ns)?;
            boxed(PwmOutput::new(WheelPair::new(left, right)), m)?
        }
        MotorOutput::Mcp4802 => {
            let d = m.mcp4802.as_ref().ok_or(missing("motors.mcp4802"))?;
            boxed(mcp4802(d)?, m)?
        }
    })
}

/// The bumpers of `[linux.bumpers]`. Must run inside a tokio runtime (one task per line).
pub fn open_bumpers(s: &LinuxSettings) -> Result<Box<dyn Bumpers>, OpenError> {
    let b = s.bumpers.as_ref().ok_or(missing("bumpers"))?;
    Ok(Box::new(crate::bumpers::open(
        &b.gpio_chip,
        &b.lines,
        b.active_low,
        Duration::from_millis(b.debounce_ms),
    )?))
}

/// The range finders of `[linux.range_finders]`, for the runtime's range-finder role.
pub fn open_range_finders(s: &LinuxSettings) -> Result<IioRangeFinders, OpenError> {
    let r = s.range_finders.as_ref().ok_or(missing("range_finders"))?;
    let ids: Vec<SensorId> = r
        .sensors
        .iter()
        .map(|x| SensorId {
            name: x.name.clone(),
            instance: x.instance,
        })
        .collect();
    Ok(IioRangeFinders::open(
        Arc::new(RealSysfs),
        &s.sysfs_root,
        &ids,
        Duration::from_millis(r.read_timeout_ms),
        r.min_mm,
        r.max_mm,
    )?)
}

/// Drives the motor outputs of `[linux.motors]` to zero and disables them, without exporting or
/// requesting anything: what `bedside outputs-off` (the systemd unit's `ExecStopPost`) runs after
/// the runtime has stopped, however it stopped. Tries every output and returns every failure.
pub fn outputs_off(s: &LinuxSettings) -> Vec<HalError> {
    outputs_off_with(s, &RealSysfs)
}

/// As [`outputs_off`], through `io` for the PWM files.
pub fn outputs_off_with(s: &LinuxSettings, io: &dyn SysfsIo) -> Vec<HalError> {
    let Some(m) = &s.motors else {
        return Vec::new();
    };
    let mut errors = Vec::new();
    match (m.output, &m.pwm, &m.mcp4802) {
        (MotorOutput::Pwm, Some(p), _) => {
            let ids = pwm_ids(p);
            for id in [ids.left, ids.right] {
                let dir = channel_dir(&s.sysfs_root, id);
                if !dir.is_dir() {
                    continue; // not exported: the kernel is not driving it
                }
                for (name, value) in [("duty_cycle", "0"), ("enable", "0")] {
                    if let Err(e) = write(io, DeviceRole::Motors, &dir.join(name), value) {
                        errors.push(e);
                    }
                }
            }
        }
        (MotorOutput::Mcp4802, _, Some(d)) => {
            if let Err(e) = mcp4802(d).and_then(|mut dac| dac.shutdown()) {
                errors.push(e);
            }
        }
        _ => {}
    }
    errors
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::{MotorLine, PwmChannelSettings, PwmSettings};

    fn settings(root: &Path) -> LinuxSettings {
        LinuxSettings {
            sysfs_root: root.to_path_buf(),
            counters: None,
            motors: Some(MotorSettings {
                output: MotorOutput::Pwm,
                gpio_chip: root.join("gpiochip0"),
                left: MotorLine {
                    direction_line: 23,
                    direction: 1,
                },
                right: MotorLine {
                    direction_line: 24,
                    direction: -1,
                },
                pwm: Some(PwmSettings {
                    period_ns: 50_000,
                    left: PwmChannelSettings {
                        chip: 0,
                        channel: 0,
                    },
                    right: PwmChannelSettings {
                        chip: 0,
                        channel: 1,
                    },
                }),
                mcp4802: None,
            }),
            bumpers: None,
            range_finders: None,
        }
    }

    #[test]
    fn outputs_off_zeroes_and_disables_exported_channels_only() {
        let root = tempfile::tempdir().unwrap();
        let left = channel_dir(
            root.path(),
            PwmId {
                chip: 0,
                channel: 0,
            },
        );
        std::fs::create_dir_all(&left).unwrap();
        std::fs::write(left.join("duty_cycle"), "40000\n").unwrap();
        std::fs::write(left.join("enable"), "1\n").unwrap();
        // pwm1 was never exported.
        let errors = outputs_off(&settings(root.path()));
        assert!(errors.is_empty(), "{errors:?}");
        assert_eq!(
            std::fs::read_to_string(left.join("duty_cycle")).unwrap(),
            "0"
        );
        assert_eq!(std::fs::read_to_string(left.join("enable")).unwrap(), "0");
    }

    #[test]
    fn motors_refuse_to_open_without_their_direction_chip_and_leave_pwm_at_zero() {
        let root = tempfile::tempdir().unwrap();
        for ch in 0..2 {
            let dir = channel_dir(
                root.path(),
                PwmId {
                    chip: 0,
                    channel: ch,
                },
            );
            std::fs::create_dir_all(&dir).unwrap();
            for name in ["period", "duty_cycle", "enable"] {
                std::fs::write(dir.join(name), "0\n").unwrap();
            }
        }
        let err = open_motors(&settings(root.path())).err().unwrap();
        let OpenError::Device(err) = err else {
            panic!("{err}")
        };
        assert_eq!(err.kind, ErrorKind::NotConnected);
        assert!(err.message.contains("gpiochip0"), "{err}");
        // The PWM channels were opened (enabled at duty 0) before the lines failed: still at 0.
        let left = channel_dir(
            root.path(),
            PwmId {
                chip: 0,
                channel: 0,
            },
        );
        assert_eq!(
            std::fs::read_to_string(left.join("duty_cycle")).unwrap(),
            "0"
        );
    }

    #[test]
    fn a_missing_spidev_is_not_connected() {
        let err = spi(
            DeviceRole::Counters,
            Path::new("/dev/spidev97.3"),
            1_000_000,
        )
        .err()
        .unwrap();
        assert_eq!(err.kind, ErrorKind::NotConnected);
        assert_eq!(err.role, DeviceRole::Counters);
    }
}
