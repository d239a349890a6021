//! Parts on an embedded Linux board (`backends/linux`), configured in `[linux]`: LS7366R or
//! counter-subsystem counters, PWM or MCP4802 motor outputs, GPIO bumpers, IIO range finders.

use bedside_runtime::hal::HalError;
use bedside_runtime::settings::Checker;

use super::{Backend, BackendError, Parts};
use crate::settings::{BedsideSettings, Role};

pub struct Linux;

impl Backend for Linux {
    fn name(&self) -> &'static str {
        "linux"
    }

    fn serves(&self) -> &'static [Role] {
        &Role::ALL
    }

    /// `[linux]` with a subsection for each role it serves; range finders need
    /// `[linux.range_finders]`, one IIO device per sensor mount of `[ranging]` (the mounts say
    /// where each sits; the IIO list says which device it is).
    fn check(&self, config: &BedsideSettings, roles: &[Role], c: &mut Checker) {
        let linux = config.linux.as_ref();
        let wants = |role| roles.contains(&role);
        let subsections = bedside_linux::settings::Roles {
            counters: wants(Role::Counters),
            motors: wants(Role::Motors),
            bumpers: wants(Role::Bumpers),
        };
        match linux {
            Some(settings) => settings.check(subsections, c),
            None if !roles.is_empty() => c.invalid(
                "linux",
                "(missing)",
                "a [linux] section: a device role uses the Linux backend",
            ),
            None => {}
        }
        if !wants(Role::RangeFinders) {
            return;
        }
        let mounts = config.ranging.sensors.len();
        match linux.and_then(|l| l.range_finders.as_ref()) {
            None => c.invalid(
                "linux.range_finders",
                "(missing)",
                "a [linux.range_finders] section: backend.range_finders is \"linux\"",
            ),
            Some(r) if r.sensors.len() != mounts => c.invalid(
                "linux.range_finders.sensors",
                format!("{} device(s)", r.sensors.len()),
                format!("one IIO device per mount in ranging.sensors ({mounts})"),
            ),
            Some(_) => {}
        }
    }

    fn open(&self, config: &BedsideSettings, roles: &[Role]) -> Result<Parts, BackendError> {
        let linux = config.linux.as_ref().ok_or(BackendError::NoLinuxSection)?;
        let mut parts = Parts::default();
        for &role in roles {
            match role {
                Role::Counters => parts.counters = Some(bedside_linux::open_counters(linux)?),
                Role::Motors => parts.motors = Some(bedside_linux::open_motors(linux)?),
                Role::Bumpers => parts.bumpers = Some(bedside_linux::open_bumpers(linux)?),
                Role::RangeFinders => {
                    parts.range_finders = Some(Box::new(bedside_linux::open_range_finders(linux)?))
                }
            }
        }
        Ok(parts)
    }

    /// Its PWM channels or DAC keep their last value when the process dies.
    fn outputs_off(&self, config: &BedsideSettings) -> Vec<HalError> {
        config
            .linux
            .as_ref()
            .map(bedside_linux::outputs_off)
            .unwrap_or_default()
    }
}
