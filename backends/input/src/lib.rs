//! `bedside-input`: a Linux joystick or gamepad as the runtime's [`Joystick`], through evdev
//! (the `evdev` crate's tokio event stream).
//!
//! Absolute axes are normalised to [−1, 1] with the device's own range (its `absinfo`), keys
//! become button events with their Linux code. A read error — the device unplugged, `ENODEV` —
//! becomes [`JoystickEvent::Disconnected`], which the runtime treats as a released dead-man.

use async_trait::async_trait;
use bedside_runtime::hal::{DeviceRole, ErrorKind, HalError, HalResult, Joystick, JoystickEvent};
use evdev::{AbsoluteAxisCode, Device, EventStream, EventSummary, KeyCode};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

fn error(kind: ErrorKind, message: impl Into<String>) -> HalError {
    HalError::new(DeviceRole::Joystick, "evdev", kind, message)
}

/// Maps an axis value into [−1, 1] over the device's `[min, max]`.
pub fn normalise(value: i32, min: i32, max: i32) -> f64 {
    if max <= min {
        return 0.0;
    }
    let span = f64::from(max) - f64::from(min);
    ((f64::from(value) - f64::from(min)) / span * 2.0 - 1.0).clamp(-1.0, 1.0)
}

/// Whether a device can steer the robot: the two axes and the dead-man button.
pub fn is_suitable(device: &Device, axes: [u16; 2], deadman: u16) -> bool {
    let has_axes = device
        .supported_absolute_axes()
        .is_some_and(|a| axes.iter().all(|code| a.contains(AbsoluteAxisCode(*code))));
    let has_deadman = device
        .supported_keys()
        .is_some_and(|k| k.contains(KeyCode::new(deadman)));
    has_axes && has_deadman
}

/// A joystick read through evdev.
pub struct EvdevJoystick {
    path: PathBuf,
    stream: EventStream,
    ranges: HashMap<u16, (i32, i32)>,
    gone: bool,
}

impl std::fmt::Debug for EvdevJoystick {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EvdevJoystick")
            .field("path", &self.path)
            .finish()
    }
}

impl EvdevJoystick {
    /// Opens `path`, or else the first device with `axes` and the `deadman` button. Must be
    /// called inside a tokio runtime (the stream registers with its reactor).
    pub fn open(path: Option<&Path>, axes: [u16; 2], deadman: u16) -> HalResult<Self> {
        let (path, device) = match path {
            Some(path) => {
                let device = Device::open(path).map_err(|e| {
                    let kind = match e.kind() {
                        std::io::ErrorKind::NotFound => ErrorKind::NotConnected,
                        _ => ErrorKind::Io,
                    };
                    error(kind, format!("cannot open {}: {e}", path.display()))
                })?;
                if !is_suitable(&device, axes, deadman) {
                    return Err(error(
                        ErrorKind::InvalidData,
                        format!(
                            "{} ({}) lacks axes {axes:?} or button {deadman}",
                            path.display(),
                            device.name().unwrap_or("unnamed")
                        ),
                    ));
                }
                (path.to_path_buf(), device)
            }
            None => evdev::enumerate()
                .find(|(_, d)| is_suitable(d, axes, deadman))
                .ok_or_else(|| {
                    error(
                        ErrorKind::NotConnected,
                        format!("no input device has axes {axes:?} and button {deadman}"),
                    )
                })?,
        };
        let ranges = device
            .get_absinfo()
            .map_err(|e| {
                error(
                    ErrorKind::Io,
                    format!("{}: cannot read axis ranges: {e}", path.display()),
                )
            })?
            .map(|(code, info)| (code.0, (info.minimum(), info.maximum())))
            .collect();
        tracing::info!(path = %path.display(), name = device.name().unwrap_or("unnamed"), "joystick opened");
        let stream = device
            .into_event_stream()
            .map_err(|e| error(ErrorKind::Io, format!("{}: {e}", path.display())))?;
        Ok(Self {
            path,
            stream,
            ranges,
            gone: false,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[async_trait]
impl Joystick for EvdevJoystick {
    async fn next_event(&mut self) -> HalResult<JoystickEvent> {
        if self.gone {
            return Err(error(
                ErrorKind::NotConnected,
                format!("{} is gone", self.path.display()),
            ));
        }
        loop {
            let event = match self.stream.next_event().await {
                Ok(event) => event,
                Err(e) => {
                    tracing::warn!(path = %self.path.display(), error = %e, "joystick read failed");
                    self.gone = true;
                    return Ok(JoystickEvent::Disconnected);
                }
            };
            match event.destructure() {
                EventSummary::AbsoluteAxis(_, code, value) => {
                    let (min, max) = self.ranges.get(&code.0).copied().unwrap_or((-32768, 32767));
                    return Ok(JoystickEvent::Axis {
                        axis: code.0,
                        value: normalise(value, min, max),
                    });
                }
                // 1 pressed, 0 released; 2 (autorepeat) is not a change.
                EventSummary::Key(_, code, value @ (0 | 1)) => {
                    return Ok(JoystickEvent::Button {
                        button: code.code(),
                        pressed: value == 1,
                    });
                }
                _ => {}
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_values_are_normalised_over_the_device_range() {
        assert_eq!(normalise(0, 0, 255), -1.0);
        assert_eq!(normalise(255, 0, 255), 1.0);
        assert!(normalise(128, 0, 255).abs() < 0.01);
        assert_eq!(normalise(-32768, -32768, 32767), -1.0);
        // A device reporting a broken range gives a centred stick, never a full deflection.
        assert_eq!(normalise(100, 5, 5), 0.0);
        assert_eq!(normalise(9999, 0, 255), 1.0);
    }

    #[tokio::test]
    async fn a_missing_device_is_a_named_error() {
        let e =
            EvdevJoystick::open(Some(Path::new("/nonexistent/event9")), [1, 0], 311).unwrap_err();
        assert_eq!(e.kind, ErrorKind::NotConnected);
        assert!(e.message.contains("/nonexistent/event9"), "{e}");
    }
}
