//! The `[linux]` configuration section: which parts serve the counters, motors and bumpers (and
//! the range finders), on which SPI device, GPIO line, PWM channel or IIO device.
//!
//! Each part has its own subsection, required only when the `[backend]` role that uses it is
//! `"linux"`; the board profiles (`config/raspberry-pi.toml`, `config/beaglebone.toml`) document
//! the pinouts.

use bedside_runtime::settings::Checker;
use bedside_runtime::wheels::WheelPair;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use crate::mcp4802::DacChannel;

/// `[linux]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinuxSettings {
    /// Where sysfs is mounted (`/sys`); tests and dry runs point it elsewhere.
    #[serde(default = "default_sysfs")]
    pub sysfs_root: PathBuf,
    #[serde(default)]
    pub counters: Option<CounterSettings>,
    #[serde(default)]
    pub motors: Option<MotorSettings>,
    #[serde(default)]
    pub bumpers: Option<BumperSettings>,
    #[serde(default)]
    pub range_finders: Option<RangeFinderSettings>,
}

fn default_sysfs() -> PathBuf {
    PathBuf::from("/sys")
}

/// Where the wheel counts come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CounterSource {
    /// Two LS7366R chips on SPI.
    Ls7366r,
    /// The kernel's counter subsystem (e.g. BeagleBone eQEP).
    Sysfs,
}

/// `[linux.counters]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CounterSettings {
    pub source: CounterSource,
    #[serde(default)]
    pub ls7366r: Option<Ls7366rSettings>,
    #[serde(default)]
    pub sysfs: Option<SysfsCounterSettings>,
}

/// `[linux.counters.ls7366r]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ls7366rSettings {
    /// SPI clock; 1 MHz keeps a pair read around 100 µs of bus time.
    #[serde(default = "default_spi_hz")]
    pub spi_hz: u32,
    pub left: SpiCounter,
    pub right: SpiCounter,
}

fn default_spi_hz() -> u32 {
    1_000_000
}

/// One wheel's LS7366R.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpiCounter {
    /// The chip's spidev node, e.g. `/dev/spidev0.0` (bus 0, chip select 0).
    pub spi: PathBuf,
    /// `1` when the count rises as the wheel drives forward, `-1` when the encoder is mirrored.
    pub direction: i8,
}

/// `[linux.counters.sysfs]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SysfsCounterSettings {
    pub left: SysfsCount,
    pub right: SysfsCount,
}

/// One wheel's count: `counterN/countM`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SysfsCount {
    pub counter: u32,
    pub count: u32,
    pub direction: i8,
}

/// What drives the speed input of the H-bridges.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MotorOutput {
    Pwm,
    Mcp4802,
}

/// `[linux.motors]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorSettings {
    pub output: MotorOutput,
    /// The GPIO chip of the direction lines, e.g. `/dev/gpiochip0`.
    pub gpio_chip: PathBuf,
    pub left: MotorLine,
    pub right: MotorLine,
    #[serde(default)]
    pub pwm: Option<PwmSettings>,
    #[serde(default)]
    pub mcp4802: Option<Mcp4802Settings>,
}

/// One wheel's direction line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorLine {
    /// The line offset on `gpio_chip` (on a Raspberry Pi, the BCM GPIO number).
    pub direction_line: u32,
    /// `1` when motor-forward (line high) drives the wheel forward, `-1` when mirrored.
    pub direction: i8,
}

/// `[linux.motors.pwm]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PwmSettings {
    /// PWM period; 50 000 ns is 20 kHz, above hearing.
    pub period_ns: u64,
    pub left: PwmChannelSettings,
    pub right: PwmChannelSettings,
}

/// `pwmchipN/pwmM`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PwmChannelSettings {
    pub chip: u32,
    pub channel: u32,
}

/// `[linux.motors.mcp4802]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mcp4802Settings {
    pub spi: PathBuf,
    #[serde(default = "default_dac_spi_hz")]
    pub spi_hz: u32,
    /// 1 (full scale 2.048 V) or 2 (4.096 V).
    #[serde(default = "one")]
    pub gain: u8,
    pub left_channel: DacChannel,
    pub right_channel: DacChannel,
}

fn default_dac_spi_hz() -> u32 {
    4_000_000
}

fn one() -> u8 {
    1
}

/// `[linux.bumpers]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BumperSettings {
    pub gpio_chip: PathBuf,
    /// Line offsets, one per switch: switch `i` is bit `i` of the bumper state.
    pub lines: Vec<u32>,
    /// `true` for switches to ground with pull-ups (a closed switch reads low).
    pub active_low: bool,
    /// How long a switch must stay open before it counts as released (a press counts at once).
    pub debounce_ms: u64,
}

/// `[linux.range_finders]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangeFinderSettings {
    /// Longest a read may take (the driver itself gives up after ~40 ms).
    pub read_timeout_ms: u64,
    pub min_mm: f64,
    pub max_mm: f64,
    pub sensors: Vec<RangeSensor>,
}

/// One sensor: the `instance`-th IIO device called `name`, in `iio:deviceN` order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangeSensor {
    #[serde(default = "srf04")]
    pub name: String,
    #[serde(default)]
    pub instance: usize,
}

fn srf04() -> String {
    "srf04".into()
}

/// Which device roles the `[backend]` section gives to this backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Roles {
    pub counters: bool,
    pub motors: bool,
    pub bumpers: bool,
}

fn direction(c: &mut Checker, key: &str, value: i8) {
    if value != 1 && value != -1 {
        c.invalid(key, value, "1 (counts/drives forward) or -1 (mirrored)");
    }
}

fn spidev(c: &mut Checker, key: &str, path: &std::path::Path) {
    let ok = path
        .to_str()
        .and_then(|p| p.strip_prefix("/dev/spidev"))
        .and_then(|rest| rest.split_once('.'))
        .is_some_and(|(bus, cs)| bus.parse::<u32>().is_ok() && cs.parse::<u32>().is_ok());
    if !ok {
        c.invalid(
            key,
            format!("{:?}", path.display().to_string()),
            "a spidev node /dev/spidevB.C (bus B, chip select C)",
        );
    }
}

fn gpiochip(c: &mut Checker, key: &str, path: &std::path::Path) {
    let ok = path
        .to_str()
        .and_then(|p| p.strip_prefix("/dev/gpiochip"))
        .is_some_and(|n| n.parse::<u32>().is_ok());
    if !ok {
        c.invalid(
            key,
            format!("{:?}", path.display().to_string()),
            "a GPIO character device /dev/gpiochipN",
        );
    }
}

fn spi_hz(c: &mut Checker, key: &str, hz: u32) {
    if !(10_000..=20_000_000).contains(&hz) {
        c.invalid(key, hz, "10000 to 20000000 Hz");
    }
}

/// Checks a role's subsection, or names it missing when `[backend]` gives the role to `linux`.
fn role_section<T>(
    c: &mut Checker,
    role: &str,
    section: Option<&T>,
    required: bool,
    check: fn(&T, &mut Checker),
) {
    match section {
        Some(s) => check(s, c),
        None if required => c.invalid(
            format!("linux.{role}"),
            "(missing)",
            format!("a [linux.{role}] section: backend.{role} is \"linux\""),
        ),
        None => {}
    }
}

impl LinuxSettings {
    /// Checks the parts the given roles use; `roles` says which are required.
    pub fn check(&self, roles: Roles, c: &mut Checker) {
        if !self.sysfs_root.is_absolute() {
            c.invalid(
                "linux.sysfs_root",
                format!("{:?}", self.sysfs_root.display().to_string()),
                "an absolute path (/sys)",
            );
        }
        role_section(
            c,
            "counters",
            self.counters.as_ref(),
            roles.counters,
            CounterSettings::check,
        );
        role_section(
            c,
            "motors",
            self.motors.as_ref(),
            roles.motors,
            MotorSettings::check,
        );
        role_section(
            c,
            "bumpers",
            self.bumpers.as_ref(),
            roles.bumpers,
            BumperSettings::check,
        );
        if let Some(r) = &self.range_finders {
            r.check(c);
        }
        // One SPI node serves one chip.
        let mut spis: Vec<(String, &PathBuf)> = Vec::new();
        if let Some(CounterSettings {
            source: CounterSource::Ls7366r,
            ls7366r: Some(l),
            ..
        }) = &self.counters
        {
            spis.push(("linux.counters.ls7366r.left.spi".into(), &l.left.spi));
            spis.push(("linux.counters.ls7366r.right.spi".into(), &l.right.spi));
        }
        if let Some(MotorSettings {
            output: MotorOutput::Mcp4802,
            mcp4802: Some(d),
            ..
        }) = &self.motors
        {
            spis.push(("linux.motors.mcp4802.spi".into(), &d.spi));
        }
        for (i, (key, path)) in spis.iter().enumerate() {
            if let Some((other, _)) = spis[..i].iter().find(|(_, p)| p == path) {
                c.invalid(
                    key.as_str(),
                    format!("{:?}", path.display().to_string()),
                    format!("a spidev node other than {other}'s"),
                );
            }
        }
        // A line is either a bumper input or a direction output.
        if let (Some(m), Some(b)) = (&self.motors, &self.bumpers)
            && m.gpio_chip == b.gpio_chip
        {
            for (key, line) in [
                ("linux.motors.left.direction_line", m.left.direction_line),
                ("linux.motors.right.direction_line", m.right.direction_line),
            ] {
                if b.lines.contains(&line) {
                    c.invalid(key, line, "a GPIO line that is not also a bumper line");
                }
            }
        }
    }
}

impl CounterSettings {
    fn check(&self, c: &mut Checker) {
        match self.source {
            CounterSource::Ls7366r => match &self.ls7366r {
                Some(l) => {
                    spi_hz(c, "linux.counters.ls7366r.spi_hz", l.spi_hz);
                    for (key, w) in [("left", &l.left), ("right", &l.right)] {
                        spidev(c, &format!("linux.counters.ls7366r.{key}.spi"), &w.spi);
                        direction(
                            c,
                            &format!("linux.counters.ls7366r.{key}.direction"),
                            w.direction,
                        );
                    }
                }
                None => c.invalid(
                    "linux.counters.ls7366r",
                    "(missing)",
                    "a [linux.counters.ls7366r] section: linux.counters.source is \"ls7366r\"",
                ),
            },
            CounterSource::Sysfs => match &self.sysfs {
                Some(s) => {
                    for (key, w) in [("left", &s.left), ("right", &s.right)] {
                        direction(
                            c,
                            &format!("linux.counters.sysfs.{key}.direction"),
                            w.direction,
                        );
                    }
                    if (s.left.counter, s.left.count) == (s.right.counter, s.right.count) {
                        c.invalid(
                            "linux.counters.sysfs.right",
                            format!("counter{}/count{}", s.right.counter, s.right.count),
                            "a count other than the left wheel's",
                        );
                    }
                }
                None => c.invalid(
                    "linux.counters.sysfs",
                    "(missing)",
                    "a [linux.counters.sysfs] section: linux.counters.source is \"sysfs\"",
                ),
            },
        }
    }
}

impl MotorSettings {
    fn check(&self, c: &mut Checker) {
        gpiochip(c, "linux.motors.gpio_chip", &self.gpio_chip);
        direction(c, "linux.motors.left.direction", self.left.direction);
        direction(c, "linux.motors.right.direction", self.right.direction);
        if self.left.direction_line == self.right.direction_line {
            c.invalid(
                "linux.motors.right.direction_line",
                self.right.direction_line,
                "a line other than linux.motors.left.direction_line",
            );
        }
        match self.output {
            MotorOutput::Pwm => match &self.pwm {
                Some(p) => {
                    if !(1_000..=100_000_000).contains(&p.period_ns) {
                        c.invalid(
                            "linux.motors.pwm.period_ns",
                            p.period_ns,
                            "1000 to 100000000 ns (1 MHz to 10 Hz)",
                        );
                    }
                    if (p.left.chip, p.left.channel) == (p.right.chip, p.right.channel) {
                        c.invalid(
                            "linux.motors.pwm.right",
                            format!("pwmchip{}/pwm{}", p.right.chip, p.right.channel),
                            "a PWM channel other than the left wheel's",
                        );
                    }
                }
                None => c.invalid(
                    "linux.motors.pwm",
                    "(missing)",
                    "a [linux.motors.pwm] section: linux.motors.output is \"pwm\"",
                ),
            },
            MotorOutput::Mcp4802 => match &self.mcp4802 {
                Some(d) => {
                    spidev(c, "linux.motors.mcp4802.spi", &d.spi);
                    spi_hz(c, "linux.motors.mcp4802.spi_hz", d.spi_hz);
                    if d.gain != 1 && d.gain != 2 {
                        c.invalid(
                            "linux.motors.mcp4802.gain",
                            d.gain,
                            "1 (2.048 V full scale) or 2 (4.096 V)",
                        );
                    }
                    if d.left_channel == d.right_channel {
                        c.invalid(
                            "linux.motors.mcp4802.right_channel",
                            format!("{:?}", d.right_channel),
                            "the DAC channel the left wheel does not use",
                        );
                    }
                }
                None => c.invalid(
                    "linux.motors.mcp4802",
                    "(missing)",
                    "a [linux.motors.mcp4802] section: linux.motors.output is \"mcp4802\"",
                ),
            },
        }
    }

    pub fn directions(&self) -> WheelPair<i8> {
        WheelPair::new(self.left.direction, self.right.direction)
    }
}

impl BumperSettings {
    fn check(&self, c: &mut Checker) {
        gpiochip(c, "linux.bumpers.gpio_chip", &self.gpio_chip);
        if self.lines.is_empty() || self.lines.len() > 32 {
            c.invalid(
                "linux.bumpers.lines",
                format!("{:?}", self.lines),
                "1 to 32 GPIO line offsets (one bit each in the bumper state)",
            );
        }
        let mut seen = Vec::new();
        for &line in &self.lines {
            if seen.contains(&line) {
                c.invalid(
                    "linux.bumpers.lines",
                    format!("{:?}", self.lines),
                    format!("each line once ({line} is given twice)"),
                );
            }
            seen.push(line);
        }
        if self.debounce_ms > 200 {
            c.invalid(
                "linux.bumpers.debounce_ms",
                self.debounce_ms,
                "0 to 200 milliseconds",
            );
        }
    }
}

impl RangeFinderSettings {
    fn check(&self, c: &mut Checker) {
        if !(1..=1000).contains(&self.read_timeout_ms) {
            c.invalid(
                "linux.range_finders.read_timeout_ms",
                self.read_timeout_ms,
                "1 to 1000 milliseconds",
            );
        }
        c.non_negative("linux.range_finders.min_mm", self.min_mm, "millimetres");
        if !(self.max_mm.is_finite() && self.max_mm > self.min_mm) {
            c.invalid(
                "linux.range_finders.max_mm",
                self.max_mm,
                "more millimetres than linux.range_finders.min_mm",
            );
        }
        if self.sensors.is_empty() {
            c.invalid(
                "linux.range_finders.sensors",
                "[]",
                "at least one sensor, e.g. { name = \"srf04\" }",
            );
        }
        for (i, s) in self.sensors.iter().enumerate() {
            if self.sensors[..i].contains(s) {
                c.invalid(
                    format!("linux.range_finders.sensors[{i}]"),
                    format!("{:?} instance {}", s.name, s.instance),
                    "a sensor not listed before",
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pi_like() -> LinuxSettings {
        toml_settings(
            r#"
            [counters]
            source = "ls7366r"
            [counters.ls7366r]
            left = { spi = "/dev/spidev0.0", direction = 1 }
            right = { spi = "/dev/spidev0.1", direction = -1 }
            [motors]
            output = "pwm"
            gpio_chip = "/dev/gpiochip0"
            left = { direction_line = 23, direction = 1 }
            right = { direction_line = 24, direction = -1 }
            [motors.pwm]
            period_ns = 50000
            left = { chip = 0, channel = 0 }
            right = { chip = 0, channel = 1 }
            [bumpers]
            gpio_chip = "/dev/gpiochip0"
            lines = [5, 6, 16, 26]
            active_low = true
            debounce_ms = 20
            [range_finders]
            read_timeout_ms = 100
            min_mm = 20
            max_mm = 3000
            sensors = [{ name = "srf04" }]
            "#,
        )
    }

    fn toml_settings(text: &str) -> LinuxSettings {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn unknown_keys_and_sources_are_refused_when_parsing() {
        assert!(toml::from_str::<LinuxSettings>("[counters]\nsource = \"quadrature\"\n").is_err());
        assert!(toml::from_str::<LinuxSettings>("gpio = 1\n").is_err());
        let s: LinuxSettings = toml::from_str("").unwrap();
        assert_eq!(s.sysfs_root, PathBuf::from("/sys"));
    }

    const ALL: Roles = Roles {
        counters: true,
        motors: true,
        bumpers: true,
    };

    fn keys(s: &LinuxSettings, roles: Roles) -> Vec<String> {
        let mut c = Checker::new();
        s.check(roles, &mut c);
        c.issues().iter().map(|i| i.key.clone()).collect()
    }

    #[test]
    fn a_complete_section_is_valid() {
        assert_eq!(keys(&pi_like(), ALL), Vec::<String>::new());
    }

    #[test]
    fn a_role_without_its_subsection_is_named() {
        let s = LinuxSettings {
            counters: None,
            motors: None,
            bumpers: None,
            ..pi_like()
        };
        assert_eq!(
            keys(&s, ALL),
            ["linux.counters", "linux.motors", "linux.bumpers"]
        );
        assert_eq!(keys(&s, Roles::default()), Vec::<String>::new());
        let mut s = pi_like();
        s.motors.as_mut().unwrap().output = MotorOutput::Mcp4802;
        assert_eq!(keys(&s, ALL), ["linux.motors.mcp4802"]);
    }

    #[test]
    fn bad_values_are_each_named() {
        let mut s = pi_like();
        s.sysfs_root = "sys".into();
        let l = s.counters.as_mut().unwrap().ls7366r.as_mut().unwrap();
        l.right.spi = "/dev/spidev0.0".into();
        l.left.direction = 0;
        l.spi_hz = 100;
        let m = s.motors.as_mut().unwrap();
        m.gpio_chip = "/dev/gpio0".into();
        m.right.direction_line = 5; // a bumper line
        m.pwm.as_mut().unwrap().period_ns = 10;
        let b = s.bumpers.as_mut().unwrap();
        b.lines = vec![5, 6, 5];
        b.debounce_ms = 1000;
        b.gpio_chip = "/dev/gpio0".into(); // same (bad) chip as the motors': overlap is checked
        let r = s.range_finders.as_mut().unwrap();
        r.max_mm = 10.0;
        r.sensors.push(RangeSensor {
            name: "srf04".into(),
            instance: 0,
        });
        assert_eq!(
            keys(&s, ALL),
            [
                "linux.sysfs_root",
                "linux.counters.ls7366r.spi_hz",
                "linux.counters.ls7366r.left.direction",
                "linux.motors.gpio_chip",
                "linux.motors.pwm.period_ns",
                "linux.bumpers.gpio_chip",
                "linux.bumpers.lines",
                "linux.bumpers.debounce_ms",
                "linux.range_finders.max_mm",
                "linux.range_finders.sensors[1]",
                "linux.counters.ls7366r.right.spi",
                "linux.motors.right.direction_line",
            ]
        );
    }

    #[test]
    fn spidev_and_gpiochip_paths_are_checked_for_shape() {
        let mut c = Checker::new();
        spidev(&mut c, "k", std::path::Path::new("/dev/spidev1.2"));
        gpiochip(&mut c, "k", std::path::Path::new("/dev/gpiochip4"));
        assert!(c.issues().is_empty());
        spidev(&mut c, "a", std::path::Path::new("/dev/spidev1"));
        spidev(&mut c, "b", std::path::Path::new("/tmp/spidev0.0"));
        gpiochip(&mut c, "c", std::path::Path::new("/dev/gpiochip"));
        assert_eq!(c.issues().len(), 3);
    }
}
