//! Opening the joystick, and `bedside joystick record`: a real device's events written as the
//! JSON lines the script backend replays (README: recording a joystick).

use bedside_input::EvdevJoystick;
use bedside_runtime::hal::{Joystick, JoystickEvent};
use bedside_runtime::joystick::TimedEvent;
use bedside_runtime::settings::JoystickSettings;
use std::io::Write;
use std::path::Path;

/// Opens the evdev joystick `[joystick]` names (or finds one by capability).
pub fn open_evdev(settings: &JoystickSettings) -> Result<Box<dyn Joystick>, String> {
    let device = EvdevJoystick::open(
        settings.device.as_deref().map(Path::new),
        [settings.forward_axis, settings.turn_axis],
        settings.deadman_button,
    )
    .map_err(|e| e.to_string())?;
    Ok(Box::new(device))
}

/// Writes every event of the joystick to `out`, one JSON line each, until the device goes away.
pub async fn record(settings: &JoystickSettings, out: &mut dyn Write) -> Result<usize, String> {
    let mut device = open_evdev(settings)?;
    let start = tokio::time::Instant::now();
    let mut count = 0;
    loop {
        let event = device.next_event().await.map_err(|e| e.to_string())?;
        let line = TimedEvent {
            at_ms: start.elapsed().as_millis() as u64,
            event,
        };
        let text = serde_json::to_string(&line).map_err(|e| e.to_string())?;
        writeln!(out, "{text}").map_err(|e| e.to_string())?;
        out.flush().map_err(|e| e.to_string())?;
        count += 1;
        if event == JoystickEvent::Disconnected {
            return Ok(count);
        }
    }
}
