//! The simulator profiles under `config/` that code-built scenarios are made of, compiled in: the
//! paper's robot and its disturbances are profiles, so the magnitudes live in one place (the
//! file a user can also layer with `--config`) and never as constants in code.

use crate::ConfigError;
use crate::settings::Profile;
use bedside_sim::{LoadSettings, SimSettings, SlipSettings};
use serde::Deserialize;

/// The simulator with its non-systematic error sources and the paper-sized systematic errors
/// (docs/simulator-errors.md): the benches' default robot.
pub const REALISTIC: Profile = Profile {
    name: "config/sim-realistic.toml",
    toml: include_str!("../../config/sim-realistic.toml"),
};
/// The odometry corrections `bedside calibrate umbmark --config config/sim-realistic.toml` wrote
/// for that robot.
pub const REALISTIC_UMBMARK: Profile = Profile {
    name: "config/sim-realistic-umbmark.toml",
    toml: include_str!("../../config/sim-realistic-umbmark.toml"),
};
/// UMBmark's textbook systematic errors: E_d = 1.002, a wheel base 1 % off.
pub const MECHANICAL_ERRORS: Profile = Profile {
    name: "config/sim-mechanical-errors.toml",
    toml: include_str!("../../config/sim-mechanical-errors.toml"),
};
/// Random wheel slip.
pub const SLIP: Profile = Profile {
    name: "config/sim-slip.toml",
    toml: include_str!("../../config/sim-slip.toml"),
};
/// The paper's asymmetric load on the right wheel.
pub const ASYMMETRIC_LOAD: Profile = Profile {
    name: "config/sim-asymmetric-load.toml",
    toml: include_str!("../../config/sim-asymmetric-load.toml"),
};

/// The part of `[sim]` these profiles set; each key present replaces the one it is laid over,
/// as the configuration's layering would.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimOverlay {
    pub left_wheel_diameter_mm: Option<f64>,
    pub right_wheel_diameter_mm: Option<f64>,
    pub wheel_base_mm: Option<f64>,
    pub slip: Option<SlipSettings>,
    #[serde(default)]
    pub loads: Vec<LoadSettings>,
}

/// A profile file as these overlays read it: its `[sim]` only.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SimOnly {
    sim: SimOverlay,
}

impl SimOverlay {
    /// Reads one of the compiled-in profiles.
    pub fn parse(profile: Profile) -> Result<Self, ConfigError> {
        toml::from_str::<SimOnly>(profile.toml)
            .map(|p| p.sim)
            .map_err(|e| ConfigError::Load(format!("{}: {e}", profile.name)))
    }

    pub fn apply(&self, sim: &mut SimSettings) {
        let keep = |new: Option<f64>, old: &mut Option<f64>| {
            if new.is_some() {
                *old = new;
            }
        };
        keep(self.left_wheel_diameter_mm, &mut sim.left_wheel_diameter_mm);
        keep(
            self.right_wheel_diameter_mm,
            &mut sim.right_wheel_diameter_mm,
        );
        keep(self.wheel_base_mm, &mut sim.wheel_base_mm);
        if self.slip.is_some() {
            sim.slip = self.slip;
        }
        if !self.loads.is_empty() {
            sim.loads = self.loads.clone();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bedside_runtime::wheels::Wheel;
    use bedside_sim::LoadKind;

    #[test]
    fn the_compiled_in_profiles_say_what_their_comments_say() {
        let m = SimOverlay::parse(MECHANICAL_ERRORS).unwrap();
        let ratio = m.right_wheel_diameter_mm.unwrap() / m.left_wheel_diameter_mm.unwrap();
        assert!((ratio - 1.002).abs() < 1e-6, "E_d {ratio}");
        assert_eq!(m.wheel_base_mm, Some(606.0));
        let slip = SimOverlay::parse(SLIP).unwrap().slip.unwrap();
        assert!(slip.stddev > 0.0);
        let load = SimOverlay::parse(ASYMMETRIC_LOAD).unwrap().loads;
        assert_eq!(load.len(), 1);
        assert_eq!(load[0].wheel, Wheel::Right);
        assert_eq!(load[0].kind, LoadKind::Constant);
        assert!(load[0].fraction > 0.0 && load[0].fraction < 1.0);
    }

    #[test]
    fn an_overlay_replaces_only_what_it_sets() {
        let mut sim = crate::bench::hermetic_defaults().unwrap().sim.unwrap();
        sim.wheel_base_mm = Some(601.0);
        let before = sim.clone();
        SimOverlay::parse(SLIP).unwrap().apply(&mut sim);
        assert_eq!(sim.wheel_base_mm, Some(601.0));
        assert!(sim.slip.is_some() && before.slip.is_none());
        SimOverlay::parse(MECHANICAL_ERRORS)
            .unwrap()
            .apply(&mut sim);
        assert_eq!(sim.wheel_base_mm, Some(606.0));
        assert_eq!(sim.loads, before.loads);
    }

    #[test]
    fn a_bad_profile_is_an_error_naming_the_file_and_key() {
        let e = SimOverlay::parse(Profile {
            name: "x.toml",
            toml: "[sim]\nwheel_bsae_mm = 1.0\n",
        })
        .unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("x.toml") && text.contains("wheel_bsae_mm"),
            "{text}"
        );
    }
}
