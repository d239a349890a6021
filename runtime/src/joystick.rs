//! Joystick input, device-independent: raw input events mapped to what they mean for the
//! runtime ([`JoystickMapper`], pure), and a scripted joystick that replays recorded events on
//! tokio time (for the simulator and tests).
//!
//! A recording is JSON lines, one event per line with its time from the start:
//! `{"at_ms": 1200, "event": {"Button": {"button": 311, "pressed": true}}}`
//! (`bedside joystick record` writes them from a real device).

use crate::hal::{DeviceRole, ErrorKind, HalError, HalResult, Joystick, JoystickEvent};
use crate::manual::StickMapping;
use crate::settings::JoystickSettings;
use async_trait::async_trait;
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// What a joystick event asks of the runtime (the motion authority carries it out).
#[derive(Debug, Clone, PartialEq)]
pub enum JoystickIntent {
    /// The dead-man was pressed: take control and drive.
    Press,
    /// The dead-man was released, or the device vanished: stop now.
    LetGo,
    /// The stick moved; the setpoint is the wheel speeds it asks for (mm/s).
    Stick { left_mm_s: f64, right_mm_s: f64 },
    /// "At home now": re-localise.
    AtHome,
    /// Give control back to the missions.
    GiveBack,
    /// Reset a latched stop.
    Reset,
}

/// Turns raw events into intents: keeps the axes' positions, maps the buttons of
/// `[joystick]`.
#[derive(Debug, Clone)]
pub struct JoystickMapper {
    settings: JoystickSettings,
    mapping: StickMapping,
    forward: f64,
    turn: f64,
}

impl JoystickMapper {
    pub fn new(settings: JoystickSettings, wheel_base_mm: f64) -> Self {
        Self {
            mapping: settings.mapping(wheel_base_mm),
            settings,
            forward: 0.0,
            turn: 0.0,
        }
    }

    pub fn on(&mut self, event: JoystickEvent) -> Option<JoystickIntent> {
        let s = &self.settings;
        match event {
            JoystickEvent::Axis { axis, value } => {
                let value = if value.is_finite() {
                    value.clamp(-1.0, 1.0)
                } else {
                    0.0
                };
                if axis == s.forward_axis {
                    self.forward = if s.invert_forward { -value } else { value };
                } else if axis == s.turn_axis {
                    self.turn = if s.invert_turn { -value } else { value };
                } else {
                    return None;
                }
                let speeds = self.mapping.wheel_speeds(self.forward, self.turn);
                Some(JoystickIntent::Stick {
                    left_mm_s: speeds.left,
                    right_mm_s: speeds.right,
                })
            }
            JoystickEvent::Button { button, pressed } if button == s.deadman_button => {
                Some(if pressed {
                    JoystickIntent::Press
                } else {
                    JoystickIntent::LetGo
                })
            }
            JoystickEvent::Button { pressed: false, .. } => None,
            JoystickEvent::Button { button, .. } if button == s.at_home_button => {
                Some(JoystickIntent::AtHome)
            }
            JoystickEvent::Button { button, .. } if button == s.release_button => {
                Some(JoystickIntent::GiveBack)
            }
            JoystickEvent::Button { button, .. } if button == s.reset_button => {
                Some(JoystickIntent::Reset)
            }
            JoystickEvent::Button { .. } => None,
            // A vanished device is a released dead-man: stop.
            JoystickEvent::Disconnected => {
                self.forward = 0.0;
                self.turn = 0.0;
                Some(JoystickIntent::LetGo)
            }
        }
    }
}

/// One recorded event.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimedEvent {
    /// Time from the start of the recording.
    pub at_ms: u64,
    pub event: JoystickEvent,
}

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
#[error("joystick recording line {line}: {message}")]
pub struct ScriptError {
    pub line: usize,
    pub message: String,
}

/// Parses JSON lines of [`TimedEvent`]; blank lines and `#` comments are skipped. Times must not
/// go backwards.
pub fn parse_script(text: &str) -> Result<Vec<TimedEvent>, ScriptError> {
    let mut events: Vec<TimedEvent> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let event: TimedEvent = serde_json::from_str(line).map_err(|e| ScriptError {
            line: line_no,
            message: e.to_string(),
        })?;
        if events.last().is_some_and(|last| event.at_ms < last.at_ms) {
            return Err(ScriptError {
                line: line_no,
                message: format!("time {} ms is before the previous event's", event.at_ms),
            });
        }
        events.push(event);
    }
    Ok(events)
}

/// Replays events at their times (from when it is created), then reports the device gone.
#[derive(Debug)]
pub struct ScriptedJoystick {
    start: tokio::time::Instant,
    events: std::collections::VecDeque<TimedEvent>,
    finished: bool,
}

impl ScriptedJoystick {
    pub fn new(events: Vec<TimedEvent>) -> Self {
        Self {
            start: tokio::time::Instant::now(),
            events: events.into(),
            finished: false,
        }
    }
}

#[async_trait]
impl Joystick for ScriptedJoystick {
    async fn next_event(&mut self) -> HalResult<JoystickEvent> {
        match self.events.pop_front() {
            Some(e) => {
                tokio::time::sleep_until(self.start + Duration::from_millis(e.at_ms)).await;
                Ok(e.event)
            }
            None if !self.finished => {
                self.finished = true;
                Ok(JoystickEvent::Disconnected)
            }
            None => Err(HalError::new(
                DeviceRole::Joystick,
                "script",
                ErrorKind::NotConnected,
                "the recording has ended",
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> JoystickSettings {
        crate::settings::joystick::tests::defaults()
    }

    #[test]
    fn stick_up_drives_forward_and_buttons_map_to_intents() {
        let mut m = JoystickMapper::new(settings(), 600.0);
        assert_eq!(
            m.on(JoystickEvent::Axis {
                axis: 1,
                value: -1.0
            }),
            Some(JoystickIntent::Stick {
                left_mm_s: 200.0,
                right_mm_s: 200.0
            })
        );
        // Stick right (positive) with invert_turn: clockwise, the left wheel faster.
        let Some(JoystickIntent::Stick {
            left_mm_s,
            right_mm_s,
        }) = m.on(JoystickEvent::Axis {
            axis: 0,
            value: 0.5,
        })
        else {
            panic!("a stick event")
        };
        assert!(left_mm_s > right_mm_s, "{left_mm_s} {right_mm_s}");
        let press = |button, pressed| JoystickEvent::Button { button, pressed };
        assert_eq!(m.on(press(311, true)), Some(JoystickIntent::Press));
        assert_eq!(m.on(press(311, false)), Some(JoystickIntent::LetGo));
        assert_eq!(m.on(press(304, true)), Some(JoystickIntent::AtHome));
        assert_eq!(m.on(press(304, false)), None);
        assert_eq!(m.on(press(307, true)), Some(JoystickIntent::Reset));
        assert_eq!(m.on(press(305, true)), Some(JoystickIntent::GiveBack));
        assert_eq!(m.on(press(999, true)), None);
        assert_eq!(
            m.on(JoystickEvent::Axis {
                axis: 5,
                value: 1.0
            }),
            None
        );
        assert_eq!(
            m.on(JoystickEvent::Disconnected),
            Some(JoystickIntent::LetGo)
        );
    }

    #[test]
    fn recordings_parse_and_bad_lines_are_named() {
        let text = "# recorded\n{\"at_ms\": 0, \"event\": {\"Button\": {\"button\": 311, \"pressed\": true}}}\n\n{\"at_ms\": 50, \"event\": {\"Axis\": {\"axis\": 1, \"value\": -0.5}}}\n";
        let events = parse_script(text).unwrap();
        assert_eq!(events.len(), 2);
        assert_eq!(
            events[1].event,
            JoystickEvent::Axis {
                axis: 1,
                value: -0.5
            }
        );
        let err = parse_script("{\"at_ms\": 10, \"event\": \"Disconnected\"}\n{\"at_ms\": 5, \"event\": \"Disconnected\"}").unwrap_err();
        assert_eq!(err.line, 2);
        assert_eq!(parse_script("{nope").unwrap_err().line, 1);
    }

    #[tokio::test(start_paused = true)]
    async fn a_script_replays_on_time_then_disconnects() {
        let start = tokio::time::Instant::now();
        let mut j = ScriptedJoystick::new(vec![TimedEvent {
            at_ms: 300,
            event: JoystickEvent::Button {
                button: 1,
                pressed: true,
            },
        }]);
        assert_eq!(
            j.next_event().await.unwrap(),
            JoystickEvent::Button {
                button: 1,
                pressed: true
            }
        );
        assert_eq!(start.elapsed(), Duration::from_millis(300));
        assert_eq!(j.next_event().await.unwrap(), JoystickEvent::Disconnected);
        assert!(j.next_event().await.is_err());
    }
}
