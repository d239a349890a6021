//! The joystick, chosen apart from the other roles by `[backend] joystick` because each of its
//! sources takes parameters of its own.

use bedside_runtime::hal::Joystick;

use super::BackendError;
use crate::settings::{BedsideSettings, JoystickBackend};

/// The configured joystick, if any.
pub fn open(config: &BedsideSettings) -> Result<Option<Box<dyn Joystick>>, BackendError> {
    Ok(match &config.backend.joystick {
        None => None,
        Some(JoystickBackend::Script { path }) => Some(script(path)?),
        Some(JoystickBackend::Evdev) => {
            Some(crate::joystick::open_evdev(&config.joystick).map_err(BackendError::Joystick)?)
        }
    })
}

fn script(path: &str) -> Result<Box<dyn Joystick>, BackendError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| BackendError::JoystickScript(format!("cannot read {path}: {e}")))?;
    let events = bedside_runtime::joystick::parse_script(&text)
        .map_err(|e| BackendError::JoystickScript(format!("{path}: {e}")))?;
    Ok(Box::new(bedside_runtime::joystick::ScriptedJoystick::new(
        events,
    )))
}
