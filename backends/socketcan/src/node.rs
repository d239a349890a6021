//! What the host knows about one drive axis, as a plain state machine: the last heartbeat, the
//! last encoder estimate, and the checks that turn them into a [`NodeFault`]. The silence checks
//! ([`silence`]) look at both axes at once, so that one fault names every silent axis.
//!
//! Time is passed in, never read, so the checks are unit-tested without a clock or a bus.

use crate::protocol::{AxisError, AxisState, Heartbeat, Message};
use bedside_runtime::hal::ErrorKind;
use bedside_runtime::wheels::Wheel;
use std::fmt;
use std::time::Duration;
use tokio::time::Instant;

/// One encoder estimate and when it was received.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub pos_turns: f32,
    pub vel_turns_s: f32,
    pub received_at: Instant,
}

/// Which axis: its node id and the wheel it drives. Named in every fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Axis {
    pub node: u8,
    pub wheel: Wheel,
}

impl fmt::Display for Axis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "node {} ({} wheel)", self.node, self.wheel)
    }
}

/// One axis that has been silent too long: how long, and when it last sent a heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Silent {
    pub axis: Axis,
    pub silent_ms: u64,
    /// How long ago its last heartbeat came (`None`: none since monitoring began).
    pub heartbeat_ms: Option<u64>,
}

/// "node 0 (left wheel) for 310 ms and node 1 (right wheel) for 305 ms".
fn list(axes: &[Silent], with_heartbeat: bool) -> String {
    let one = |s: &Silent| {
        let heartbeat = match (with_heartbeat, s.heartbeat_ms) {
            (false, _) => String::new(),
            (true, Some(ms)) => format!(", last heartbeat {ms} ms ago"),
            (true, None) => ", no heartbeat yet".into(),
        };
        format!("{} for {} ms{heartbeat}", s.axis, s.silent_ms)
    };
    let parts: Vec<String> = axes.iter().map(one).collect();
    parts.join(" and ")
}

/// Why an axis can no longer be driven.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NodeFault {
    /// No heartbeat from these axes within the allowed time (the drives are off, unplugged or
    /// hung): every axis past its deadline at the same check is named.
    #[error("heartbeat lost on {} ({allowed_ms} ms allowed)", list(.axes, false))]
    HeartbeatLost { axes: Vec<Silent>, allowed_ms: u64 },
    /// No encoder estimate from these axes within the allowed time although they are expected
    /// every few milliseconds (`encoder_estimates = "cyclic"`): a drive gone silent, seen long
    /// before its heartbeat deadline.
    #[error("encoder estimates lost on {} ({allowed_ms} ms allowed)", list(.axes, true))]
    EstimatesLost { axes: Vec<Silent>, allowed_ms: u64 },
    #[error("{axis}: axis error {error} (state {state})")]
    AxisError {
        axis: Axis,
        error: AxisError,
        state: AxisState,
    },
    #[error("{axis}: left closed-loop control: state {state}")]
    NotClosedLoop { axis: Axis, state: AxisState },
    #[error("{axis}: encoder estimate is not a number ({pos_turns} turns)")]
    BadEstimate { axis: Axis, pos_turns: f32 },
}

impl NodeFault {
    /// The HAL kind the watchdog sees.
    pub fn kind(&self) -> ErrorKind {
        match self {
            NodeFault::HeartbeatLost { .. } | NodeFault::EstimatesLost { .. } => ErrorKind::Timeout,
            NodeFault::AxisError { .. } | NodeFault::NotClosedLoop { .. } => ErrorKind::DeviceFault,
            NodeFault::BadEstimate { .. } => ErrorKind::InvalidData,
        }
    }
}

/// When one axis was last heard from: all the silence checks need, cheap to copy and publish.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Heard {
    pub axis: Axis,
    /// When monitoring began (re-armed): deadlines count from here until something arrives.
    pub since: Instant,
    pub heartbeat: Option<Instant>,
    pub estimate: Option<Instant>,
}

/// How long an axis may be silent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SilenceLimits {
    /// Without a heartbeat (missed heartbeats × heartbeat period).
    pub heartbeat: Duration,
    /// The drives' heartbeat period.
    pub heartbeat_period: Duration,
    /// Without an encoder estimate, when the drives send them by themselves; `None` when they
    /// are asked for (each read then has its own timeout).
    pub estimates: Option<Duration>,
}

/// The silence fault at `now`, or `None`. A lost heartbeat is the stronger statement (nothing
/// at all comes from the axis) and is reported over lost estimates; an estimate older than the
/// limit counts (`>=`) so that a read exactly at the limit already names the cause.
///
/// Every silent axis is named, not only the first past its deadline: two drives' messages are
/// not in step (heartbeats up to a period apart), so when a bus goes quiet one axis reaches its
/// deadline first. An axis is named along with it once it has been silent for half the limit —
/// or, for heartbeats, one and a half heartbeat periods if that is longer — which an axis that
/// is still talking never is (up to the limit itself, so with a single allowed heartbeat only
/// axes past the deadline are named).
pub fn silence(heard: &[Heard], limits: SilenceLimits, now: Instant) -> Option<NodeFault> {
    let ms = |d: Duration| d.as_millis() as u64;
    let ago = |t: Option<Instant>, since: Instant| {
        now.saturating_duration_since(t.unwrap_or(since).max(since))
    };
    let silent = |h: &Heard, last: Option<Instant>| Silent {
        axis: h.axis,
        silent_ms: ms(ago(last, h.since)),
        heartbeat_ms: h.heartbeat.map(|t| ms(ago(Some(t), h.since))),
    };
    // The axes silent past `along`, if any is past `limit` (`inclusive`: `>=` rather than `>`).
    let named = |last: fn(&Heard) -> Option<Instant>,
                 limit: Duration,
                 along: Duration,
                 inclusive: bool| {
        let past = |d: Duration| if inclusive { d >= limit } else { d > limit };
        let any_past = heard.iter().any(|h| past(ago(last(h), h.since)));
        let axes: Vec<Silent> = heard
            .iter()
            .filter(|h| any_past && (past(ago(last(h), h.since)) || ago(last(h), h.since) >= along))
            .map(|h| silent(h, last(h)))
            .collect();
        (!axes.is_empty()).then_some(axes)
    };
    let heartbeat_along = (limits.heartbeat / 2)
        .max(limits.heartbeat_period * 3 / 2)
        .min(limits.heartbeat);
    if let Some(axes) = named(|h| h.heartbeat, limits.heartbeat, heartbeat_along, false) {
        return Some(NodeFault::HeartbeatLost {
            axes,
            allowed_ms: ms(limits.heartbeat),
        });
    }
    let allowed = limits.estimates?;
    named(|h| h.estimate, allowed, allowed / 2, true).map(|axes| NodeFault::EstimatesLost {
        axes,
        allowed_ms: ms(allowed),
    })
}

/// The host's view of one axis.
#[derive(Debug, Clone)]
pub struct NodeMonitor {
    pub axis: Axis,
    /// When monitoring began: the heartbeat deadline counts from here until one arrives.
    since: Instant,
    last_heartbeat: Option<(Heartbeat, Instant)>,
    estimate: Option<Estimate>,
}

impl NodeMonitor {
    pub fn new(axis: Axis, now: Instant) -> Self {
        Self {
            axis,
            since: now,
            last_heartbeat: None,
            estimate: None,
        }
    }

    pub fn heartbeat(&self) -> Option<Heartbeat> {
        self.last_heartbeat.map(|(h, _)| h)
    }

    pub fn estimate(&self) -> Option<Estimate> {
        self.estimate
    }

    /// Takes in a message from this axis. With `armed` (the axis is expected to be driving), a
    /// heartbeat with an axis error or a state other than closed-loop is a fault; before that
    /// (during start-up) it is only recorded.
    pub fn on_message(
        &mut self,
        message: &Message,
        now: Instant,
        armed: bool,
    ) -> Result<(), NodeFault> {
        match *message {
            Message::Heartbeat(h) => {
                self.last_heartbeat = Some((h, now));
                if armed {
                    self.check_heartbeat(&h)?;
                }
            }
            Message::EncoderEstimates {
                pos_turns,
                vel_turns_s,
            } => {
                if !pos_turns.is_finite() {
                    return Err(NodeFault::BadEstimate {
                        axis: self.axis,
                        pos_turns,
                    });
                }
                self.estimate = Some(Estimate {
                    pos_turns,
                    vel_turns_s,
                    received_at: now,
                });
            }
            _ => {}
        }
        Ok(())
    }

    fn check_heartbeat(&self, h: &Heartbeat) -> Result<(), NodeFault> {
        if !h.axis_error.is_none() {
            return Err(NodeFault::AxisError {
                axis: self.axis,
                error: h.axis_error,
                state: h.state,
            });
        }
        if h.state != AxisState::CLOSED_LOOP_CONTROL {
            return Err(NodeFault::NotClosedLoop {
                axis: self.axis,
                state: h.state,
            });
        }
        Ok(())
    }

    /// When this axis was last heard from, for [`silence`].
    pub fn heard(&self) -> Heard {
        Heard {
            axis: self.axis,
            since: self.since,
            heartbeat: self.last_heartbeat.map(|(_, at)| at),
            estimate: self.estimate.map(|e| e.received_at),
        }
    }

    /// Whether the last heartbeat says closed-loop control without an error (start-up's goal).
    pub fn is_closed_loop(&self) -> bool {
        self.heartbeat()
            .is_some_and(|h| h.axis_error.is_none() && h.state == AxisState::CLOSED_LOOP_CONTROL)
    }

    /// Starts the heartbeat deadline afresh (when the host starts relying on the axis).
    pub fn rearm(&mut self, now: Instant) {
        self.since = now;
        if let Some((_, at)) = self.last_heartbeat.as_mut() {
            *at = (*at).max(now);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const AXIS: Axis = Axis {
        node: 1,
        wheel: Wheel::Right,
    };

    fn heartbeat(error: u32, state: AxisState) -> Message {
        Message::Heartbeat(Heartbeat {
            axis_error: AxisError(error),
            state,
            motor_error: false,
            encoder_error: false,
            controller_error: false,
            trajectory_done: false,
        })
    }

    fn monitor(t0: Instant) -> NodeMonitor {
        NodeMonitor::new(AXIS, t0)
    }

    const LEFT: Axis = Axis {
        node: 0,
        wheel: Wheel::Left,
    };

    const LIMITS: SilenceLimits = SilenceLimits {
        heartbeat: Duration::from_millis(300),
        heartbeat_period: Duration::from_millis(100),
        estimates: Some(Duration::from_millis(100)),
    };

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    fn estimate(pos: f32) -> Message {
        Message::EncoderEstimates {
            pos_turns: pos,
            vel_turns_s: 0.0,
        }
    }

    #[test]
    fn three_missed_heartbeats_are_a_fault_naming_the_node() {
        let t0 = Instant::now();
        let mut m = monitor(t0);
        let ok = heartbeat(0, AxisState::CLOSED_LOOP_CONTROL);
        m.on_message(&ok, t0, true).unwrap();
        let limits = SilenceLimits {
            estimates: None,
            ..LIMITS
        };
        assert_eq!(silence(&[m.heard()], limits, t0 + ms(300)), None);
        let fault = silence(&[m.heard()], limits, t0 + ms(301)).unwrap();
        assert_eq!(fault.kind(), ErrorKind::Timeout);
        assert_eq!(
            fault.to_string(),
            "heartbeat lost on node 1 (right wheel) for 301 ms (300 ms allowed)"
        );
        // A heartbeat in time resets the deadline.
        m.on_message(&ok, t0 + ms(250), true).unwrap();
        assert_eq!(silence(&[m.heard()], limits, t0 + ms(500)), None);
    }

    #[test]
    fn a_node_never_heard_times_out_from_when_monitoring_began() {
        let t0 = Instant::now();
        let m = monitor(t0);
        assert_eq!(silence(&[m.heard()], LIMITS, t0 + ms(50)), None);
        assert!(matches!(
            silence(&[m.heard()], LIMITS, t0 + ms(400)),
            Some(NodeFault::HeartbeatLost { .. })
        ));
    }

    /// Issue 14 (14): the CAN cause named only one node. Both axes silent at the same check are
    /// both named, in one fault.
    /// A bus gone quiet: the drives' heartbeats were 60 ms apart, so one axis reaches its
    /// deadline first; the other, silent for 240 ms by then, is named with it. An axis still
    /// talking (its heartbeat 90 ms old) is not.
    #[test]
    fn an_axis_silent_nearly_as_long_is_named_with_the_first() {
        let t0 = Instant::now();
        let ok = heartbeat(0, AxisState::CLOSED_LOOP_CONTROL);
        let limits = SilenceLimits {
            estimates: None,
            ..LIMITS
        };
        let mut left = NodeMonitor::new(LEFT, t0);
        let mut right = monitor(t0);
        left.on_message(&ok, t0, true).unwrap();
        right.on_message(&ok, t0 + ms(60), true).unwrap();
        let fault = silence(&[left.heard(), right.heard()], limits, t0 + ms(301)).unwrap();
        assert_eq!(
            fault.to_string(),
            "heartbeat lost on node 0 (left wheel) for 301 ms and node 1 (right wheel) for 241 ms \
             (300 ms allowed)"
        );
        right.on_message(&ok, t0 + ms(211), true).unwrap();
        let fault = silence(&[left.heard(), right.heard()], limits, t0 + ms(301)).unwrap();
        assert_eq!(
            fault.to_string(),
            "heartbeat lost on node 0 (left wheel) for 301 ms (300 ms allowed)"
        );
    }

    #[test]
    fn every_axis_past_its_deadline_is_named_in_one_fault() {
        let t0 = Instant::now();
        let ok = heartbeat(0, AxisState::CLOSED_LOOP_CONTROL);
        let mut left = NodeMonitor::new(LEFT, t0);
        let mut right = monitor(t0);
        left.on_message(&ok, t0, true).unwrap();
        right.on_message(&ok, t0 + ms(20), true).unwrap();
        let fault = silence(&[left.heard(), right.heard()], LIMITS, t0 + ms(330)).unwrap();
        assert_eq!(
            fault.to_string(),
            "heartbeat lost on node 0 (left wheel) for 330 ms and node 1 (right wheel) for 310 ms \
             (300 ms allowed)"
        );
    }

    /// Issue 14 (14): a drive that went silent was reported as "no counter sample for 151 ms".
    /// With cyclic estimates the silent axis is named as soon as its estimates are overdue — long
    /// before its heartbeat deadline — and the healthy one is not.
    #[test]
    fn overdue_estimates_name_the_silent_axis_before_its_heartbeat_deadline() {
        let t0 = Instant::now();
        let ok = heartbeat(0, AxisState::CLOSED_LOOP_CONTROL);
        let mut left = NodeMonitor::new(LEFT, t0);
        let mut right = monitor(t0);
        for m in [&mut left, &mut right] {
            m.on_message(&ok, t0, true).unwrap();
            m.on_message(&estimate(1.0), t0, true).unwrap();
        }
        // The left axis goes on; the right one sends nothing after t0.
        for t in (10..=100).step_by(10) {
            left.on_message(&estimate(1.0), t0 + ms(t), true).unwrap();
        }
        assert_eq!(
            silence(&[left.heard(), right.heard()], LIMITS, t0 + ms(99)),
            None
        );
        let fault = silence(&[left.heard(), right.heard()], LIMITS, t0 + ms(100)).unwrap();
        assert_eq!(fault.kind(), ErrorKind::Timeout);
        assert_eq!(
            fault.to_string(),
            "encoder estimates lost on node 1 (right wheel) for 100 ms, last heartbeat 100 ms ago \
             (100 ms allowed)"
        );
        // Requested estimates have no such deadline.
        let requested = SilenceLimits {
            estimates: None,
            ..LIMITS
        };
        assert_eq!(
            silence(&[left.heard(), right.heard()], requested, t0 + ms(200)),
            None
        );
    }

    #[test]
    fn an_armed_axis_faults_on_an_axis_error_or_leaving_closed_loop() {
        let t0 = Instant::now();
        let mut m = monitor(t0);
        let e = m
            .on_message(&heartbeat(0x40, AxisState::IDLE), t0, true)
            .unwrap_err();
        assert_eq!(e.kind(), ErrorKind::DeviceFault);
        assert!(e.to_string().contains("MOTOR_FAILED"), "{e}");
        let e = m
            .on_message(&heartbeat(0, AxisState::IDLE), t0, true)
            .unwrap_err();
        assert!(matches!(e, NodeFault::NotClosedLoop { .. }));
        // Not armed (start-up): recorded, not a fault.
        assert!(
            m.on_message(&heartbeat(0, AxisState::IDLE), t0, false)
                .is_ok()
        );
        assert!(!m.is_closed_loop());
        m.on_message(&heartbeat(0, AxisState::CLOSED_LOOP_CONTROL), t0, false)
            .unwrap();
        assert!(m.is_closed_loop());
    }

    #[test]
    fn a_non_finite_estimate_is_invalid_data_and_not_kept() {
        let t0 = Instant::now();
        let mut m = monitor(t0);
        let bad = Message::EncoderEstimates {
            pos_turns: f32::NAN,
            vel_turns_s: 0.0,
        };
        assert_eq!(
            m.on_message(&bad, t0, true).unwrap_err().kind(),
            ErrorKind::InvalidData
        );
        assert!(m.estimate().is_none());
        let good = Message::EncoderEstimates {
            pos_turns: 2.5,
            vel_turns_s: 1.0,
        };
        m.on_message(&good, t0, true).unwrap();
        assert_eq!(m.estimate().unwrap().pos_turns, 2.5);
    }
}
