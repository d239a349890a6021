//! Opening the joystick, and `bedside joystick record`: a real device's events written as the
//! JSON lines the script backend replays (README: recording a joystick).

use bedside_input::EvdevJoystick;
use bedside_runtime::hal::{HalError, HalResult, Joystick, JoystickEvent};
use bedside_runtime::joystick::TimedEvent;
use bedside_runtime::settings::JoystickSettings;
use std::io::Write;
use std::path::Path;

/// Why `bedside joystick record` stopped before the device went away.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// Opening the device or reading an event failed.
    #[error(transparent)]
    Device(#[from] HalError),
    #[error("cannot encode an event: {0}")]
    Encode(#[from] serde_json::Error),
    #[error("cannot write the recording: {0}")]
    Write(#[from] std::io::Error),
}

fn open(settings: &JoystickSettings) -> HalResult<EvdevJoystick> {
    EvdevJoystick::open(
        settings.device.as_deref().map(Path::new),
        [settings.forward_axis, settings.turn_axis],
        settings.deadman_button,
    )
}

/// Opens the evdev joystick `[joystick]` names (or finds one by capability).
///
/// The error is text because its caller, `BackendError::Joystick` in `src/backends.rs` (owned
/// by the backends work), holds it as text; make both typed together.
pub fn open_evdev(settings: &JoystickSettings) -> Result<Box<dyn Joystick>, String> {
    let device = open(settings).map_err(|e| e.to_string())?;
    Ok(Box::new(device))
}

/// Writes every event of the joystick to `out`, one JSON line each, until the device goes away.
pub async fn record(
    settings: &JoystickSettings,
    out: &mut dyn Write,
) -> Result<usize, RecordError> {
    let mut device = open(settings)?;
    let start = tokio::time::Instant::now();
    let mut count = 0;
    loop {
        let event = device.next_event().await?;
        let line = TimedEvent {
            at_ms: start.elapsed().as_millis() as u64,
            event,
        };
        let text = serde_json::to_string(&line)?;
        writeln!(out, "{text}")?;
        out.flush()?;
        count += 1;
        if event == JoystickEvent::Disconnected {
            return Ok(count);
        }
    }
}
