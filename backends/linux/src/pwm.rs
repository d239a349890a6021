//! Speed outputs on Linux PWM channels through sysfs (Documentation/ABI/testing/sysfs-class-pwm):
//! `/sys/class/pwm/pwmchipN/export` takes a channel number and creates `pwmM/` with `period` and
//! `duty_cycle` (nanoseconds, decimal) and `enable` (`0`/`1`). The kernel refuses a duty cycle
//! longer than the period, so the duty cycle goes to 0 before the period is set.

use bedside_runtime::hal::{DeviceRole, ErrorKind, HalError, HalResult};
use bedside_runtime::wheels::WheelPair;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::BACKEND;
use crate::motors::{SpeedOutput, quantise};
use crate::sysfs::{SysfsIo, write};

/// Which channel of which PWM chip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PwmId {
    pub chip: u32,
    pub channel: u32,
}

/// `root/class/pwm/pwmchipN`.
pub fn chip_dir(root: &Path, id: PwmId) -> PathBuf {
    root.join("class/pwm").join(format!("pwmchip{}", id.chip))
}

/// `root/class/pwm/pwmchipN/pwmM`.
pub fn channel_dir(root: &Path, id: PwmId) -> PathBuf {
    chip_dir(root, id).join(format!("pwm{}", id.channel))
}

/// How long an export may take to appear (udev also changes the new files' group).
pub const EXPORT_WAIT: Duration = Duration::from_millis(500);

/// One exported, enabled PWM channel.
pub struct PwmChannel {
    io: Arc<dyn SysfsIo>,
    dir: PathBuf,
    period_ns: u64,
}

impl PwmChannel {
    /// Exports the channel if needed, sets the period with duty 0, and enables it.
    pub fn open(io: Arc<dyn SysfsIo>, root: &Path, id: PwmId, period_ns: u64) -> HalResult<Self> {
        let dir = channel_dir(root, id);
        if !dir.is_dir() {
            let export = chip_dir(root, id).join("export");
            write(
                io.as_ref(),
                DeviceRole::Motors,
                &export,
                &id.channel.to_string(),
            )?;
            let start = Instant::now();
            while !dir.join("enable").exists() {
                if start.elapsed() > EXPORT_WAIT {
                    return Err(HalError::new(
                        DeviceRole::Motors,
                        BACKEND,
                        ErrorKind::NotConnected,
                        format!(
                            "{} did not appear after exporting channel {}",
                            dir.display(),
                            id.channel
                        ),
                    ));
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        let channel = Self { io, dir, period_ns };
        channel.attr("duty_cycle", "0")?;
        channel.attr("period", &period_ns.to_string())?;
        channel.attr("duty_cycle", "0")?;
        channel.attr("enable", "1")?;
        Ok(channel)
    }

    fn attr(&self, name: &str, value: &str) -> HalResult<()> {
        write(
            self.io.as_ref(),
            DeviceRole::Motors,
            &self.dir.join(name),
            value,
        )
    }

    /// Sets the duty cycle for a magnitude in [0, 1].
    pub fn set(&self, magnitude: f64) -> HalResult<()> {
        self.attr(
            "duty_cycle",
            &quantise(magnitude, self.period_ns).to_string(),
        )
    }

    /// Duty 0, then disabled.
    pub fn off(&self) -> HalResult<()> {
        let zero = self.set(0.0);
        self.attr("enable", "0").and(zero)
    }
}

/// Both wheels' PWM channels.
pub struct PwmOutput {
    channels: WheelPair<PwmChannel>,
}

impl PwmOutput {
    pub fn new(channels: WheelPair<PwmChannel>) -> Self {
        Self { channels }
    }
}

impl SpeedOutput for PwmOutput {
    /// Writes both wheels even when the first write fails (a zero must reach both); returns the
    /// first error.
    fn set(&mut self, magnitude: WheelPair<f64>) -> HalResult<()> {
        let left = self.channels.left.set(magnitude.left);
        let right = self.channels.right.set(magnitude.right);
        left.and(right)
    }

    fn shutdown(&mut self) -> HalResult<()> {
        let left = self.channels.left.off();
        let right = self.channels.right.off();
        left.and(right)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sysfs::{EIO, FaultInjector, RealSysfs};

    const LEFT: PwmId = PwmId {
        chip: 0,
        channel: 0,
    };
    const RIGHT: PwmId = PwmId {
        chip: 0,
        channel: 1,
    };

    /// A pwmchip0 with both channels exported, as after `echo 0 > export; echo 1 > export`, the
    /// attributes as the kernel leaves them (period 0, disabled).
    fn sysfs() -> tempfile::TempDir {
        let root = tempfile::tempdir().unwrap();
        for id in [LEFT, RIGHT] {
            let dir = channel_dir(root.path(), id);
            std::fs::create_dir_all(&dir).unwrap();
            for (name, value) in [("period", "0\n"), ("duty_cycle", "0\n"), ("enable", "0\n")] {
                std::fs::write(dir.join(name), value).unwrap();
            }
        }
        std::fs::write(chip_dir(root.path(), LEFT).join("export"), "").unwrap();
        root
    }

    fn read(root: &Path, id: PwmId, name: &str) -> String {
        std::fs::read_to_string(channel_dir(root, id).join(name)).unwrap()
    }

    fn open(io: Arc<dyn SysfsIo>, root: &Path) -> HalResult<PwmOutput> {
        Ok(PwmOutput::new(WheelPair::new(
            PwmChannel::open(io.clone(), root, LEFT, 50_000)?,
            PwmChannel::open(io, root, RIGHT, 50_000)?,
        )))
    }

    #[test]
    fn open_sets_the_period_at_zero_duty_and_enables() {
        let root = sysfs();
        let mut out = open(Arc::new(RealSysfs), root.path()).unwrap();
        assert_eq!(read(root.path(), LEFT, "period"), "50000");
        assert_eq!(read(root.path(), LEFT, "duty_cycle"), "0");
        assert_eq!(read(root.path(), RIGHT, "enable"), "1");
        out.set(WheelPair::new(0.5, 1.0)).unwrap();
        assert_eq!(read(root.path(), LEFT, "duty_cycle"), "25000");
        assert_eq!(read(root.path(), RIGHT, "duty_cycle"), "50000");
        out.shutdown().unwrap();
        assert_eq!(read(root.path(), LEFT, "duty_cycle"), "0");
        assert_eq!(read(root.path(), RIGHT, "enable"), "0");
    }

    #[test]
    fn a_missing_chip_is_not_connected() {
        let root = tempfile::tempdir().unwrap();
        let err = PwmChannel::open(Arc::new(RealSysfs), root.path(), LEFT, 50_000)
            .err()
            .unwrap();
        assert_eq!(err.kind, ErrorKind::NotConnected);
        assert_eq!(err.role, DeviceRole::Motors);
        assert!(
            err.message.contains("pwmchip0/export does not exist"),
            "{err}"
        );
    }

    #[test]
    fn an_unexported_channel_is_exported_and_waited_for() {
        let root = sysfs();
        std::fs::remove_dir_all(channel_dir(root.path(), RIGHT)).unwrap();
        // No kernel here creates pwm1/ in answer; the export is written and the wait times out.
        let err = PwmChannel::open(Arc::new(RealSysfs), root.path(), RIGHT, 50_000)
            .err()
            .unwrap();
        assert_eq!(err.kind, ErrorKind::NotConnected);
        assert!(
            err.message
                .contains("did not appear after exporting channel 1"),
            "{err}"
        );
        assert_eq!(
            std::fs::read_to_string(chip_dir(root.path(), RIGHT).join("export")).unwrap(),
            "1"
        );
    }

    #[test]
    fn a_failing_write_still_zeroes_the_other_wheel() {
        let root = sysfs();
        let io = FaultInjector::new();
        let mut out = open(io.clone(), root.path()).unwrap();
        out.set(WheelPair::new(0.5, 0.5)).unwrap();
        io.fail(channel_dir(root.path(), LEFT).join("duty_cycle"), EIO);
        let err = out.zero().unwrap_err();
        assert_eq!(err.kind, ErrorKind::Io);
        assert_eq!(read(root.path(), RIGHT, "duty_cycle"), "0");
    }
}
