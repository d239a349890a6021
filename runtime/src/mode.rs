//! Who drives the robot, as a small explicit state machine: the missions (autonomous), nobody
//! because it is lost, or the patient with the joystick (manual). A latched fault overrides all
//! of them in what is published (stopped on fault) but does not erase where the machine was: after
//! a reset it is back in the same mode.
//!
//! The machine is pure: [`ModeMachine::on`] takes an event and returns what the runtime must do.
//! The mission queue watches the published [`Mode`] and holds its missions while the robot is
//! lost or in manual control.

use serde::Serialize;

/// The runtime's mode, as published.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "mode", rename_all = "kebab-case")]
pub enum Mode {
    /// Missions run.
    Autonomous,
    /// Ranges are being taken at home; the result decides between autonomous and lost.
    Relocalising,
    /// The pose is not trusted: the robot stays stopped and missions are held until it is steered
    /// home and re-localised.
    Lost { reason: String },
    /// The joystick has control; missions are held. `lost` says whether the pose was trusted when
    /// control was taken (if not, only a re-localisation gives control back to the missions).
    Manual { lost: bool },
    /// A fault is latched: the motors are stopped until it is reset. `lost` says why the pose is
    /// not trusted either, if it is not (the fault hides no other condition: after the reset
    /// the robot is still lost).
    StoppedOnFault {
        fault: String,
        #[serde(skip_serializing_if = "Option::is_none")]
        lost: Option<String>,
    },
}

impl Mode {
    /// Whether missions may start in this mode.
    pub fn allows_missions(&self) -> bool {
        matches!(self, Mode::Autonomous | Mode::Relocalising)
    }

    /// Whether the mission queue must hold its missions (and give back an active one).
    pub fn holds_missions(&self) -> bool {
        matches!(self, Mode::Lost { .. } | Mode::Manual { .. })
    }
}

/// Who has authority, regardless of faults.
#[derive(Debug, Clone, PartialEq)]
enum Authority {
    Autonomous,
    Lost { reason: String },
    Manual { lost: bool },
}

/// What happened.
#[derive(Debug, Clone, PartialEq)]
pub enum ModeEvent {
    /// The dead-man button was pressed: the joystick takes control (at any time).
    DeadmanPressed,
    /// The dead-man button was released, or the joystick disappeared: stop now.
    DeadmanReleased,
    /// The stick moved; the setpoint is the wheel speeds it asks for (mm/s).
    Stick {
        left_mm_s: f64,
        right_mm_s: f64,
    },
    /// "At home now" (a joystick button or the API): re-localise.
    AtHome,
    /// Give control back to the missions without re-localising (only if the pose is trusted).
    Release,
    /// A re-localisation started (a home mission's, or one asked for with [`ModeEvent::AtHome`]).
    FixStarted,
    FixSucceeded,
    FixFailed {
        reason: String,
    },
    /// The watchdog latched a fault (`Some`) or it was reset (`None`).
    Safety(Option<String>),
}

/// What the runtime must do in response.
#[derive(Debug, Clone, PartialEq)]
pub enum ModeAction {
    /// Abort any running plan and stop the motors.
    Halt,
    /// Drive the wheels at these speeds under manual control.
    Drive { left_mm_s: f64, right_mm_s: f64 },
    /// Stop manual driving now.
    StopManual,
    /// Take ranges at home and fix the pose.
    Relocalise,
}

/// Why an event was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ModeRefused {
    #[error("a re-localisation is already running")]
    AlreadyRelocalising,
    #[error("the pose is not trusted: steer the robot home and say it is at home")]
    Lost,
    #[error("the joystick does not have control")]
    NotManual,
}

#[derive(Debug, Clone)]
pub struct ModeMachine {
    authority: Authority,
    relocalising: bool,
    fault: Option<String>,
    deadman: bool,
}

impl Default for ModeMachine {
    fn default() -> Self {
        Self::new()
    }
}

impl ModeMachine {
    pub fn new() -> Self {
        Self {
            authority: Authority::Autonomous,
            relocalising: false,
            fault: None,
            deadman: false,
        }
    }

    pub fn mode(&self) -> Mode {
        if let Some(fault) = &self.fault {
            return Mode::StoppedOnFault {
                fault: fault.clone(),
                lost: self.lost_reason(),
            };
        }
        if self.relocalising {
            return Mode::Relocalising;
        }
        match &self.authority {
            Authority::Autonomous => Mode::Autonomous,
            Authority::Lost { reason } => Mode::Lost {
                reason: reason.clone(),
            },
            Authority::Manual { lost } => Mode::Manual { lost: *lost },
        }
    }

    pub fn deadman_held(&self) -> bool {
        self.deadman
    }

    /// Why the pose is not trusted, if it is not.
    fn lost_reason(&self) -> Option<String> {
        match &self.authority {
            Authority::Lost { reason } => Some(reason.clone()),
            Authority::Manual { lost: true } => {
                Some("taken over by the joystick while lost".to_string())
            }
            _ => None,
        }
    }

    fn is_lost(&self) -> bool {
        matches!(
            self.authority,
            Authority::Lost { .. } | Authority::Manual { lost: true }
        )
    }

    pub fn on(&mut self, event: ModeEvent) -> Result<Vec<ModeAction>, ModeRefused> {
        use ModeAction::*;
        Ok(match event {
            ModeEvent::DeadmanPressed => {
                self.deadman = true;
                if matches!(self.authority, Authority::Manual { .. }) {
                    Vec::new()
                } else {
                    self.authority = Authority::Manual {
                        lost: self.is_lost(),
                    };
                    vec![Halt]
                }
            }
            ModeEvent::DeadmanReleased => {
                self.deadman = false;
                vec![StopManual]
            }
            ModeEvent::Stick {
                left_mm_s,
                right_mm_s,
            } => {
                let driving = self.deadman
                    && self.fault.is_none()
                    && !self.relocalising
                    && matches!(self.authority, Authority::Manual { .. });
                if driving {
                    vec![Drive {
                        left_mm_s,
                        right_mm_s,
                    }]
                } else {
                    Vec::new()
                }
            }
            ModeEvent::AtHome => {
                if self.relocalising {
                    return Err(ModeRefused::AlreadyRelocalising);
                }
                self.relocalising = true;
                vec![StopManual, Relocalise]
            }
            ModeEvent::Release => match self.authority {
                Authority::Manual { lost: false } => {
                    self.authority = Authority::Autonomous;
                    vec![StopManual]
                }
                Authority::Manual { lost: true } | Authority::Lost { .. } => {
                    return Err(ModeRefused::Lost);
                }
                Authority::Autonomous => return Err(ModeRefused::NotManual),
            },
            ModeEvent::FixStarted => {
                self.relocalising = true;
                Vec::new()
            }
            ModeEvent::FixSucceeded => {
                self.relocalising = false;
                self.authority = Authority::Autonomous;
                Vec::new()
            }
            ModeEvent::FixFailed { reason } => {
                self.relocalising = false;
                self.authority = match self.authority {
                    // Still in the patient's hands, now known to be lost.
                    Authority::Manual { .. } if self.deadman => Authority::Manual { lost: true },
                    _ => Authority::Lost { reason },
                };
                vec![Halt]
            }
            ModeEvent::Safety(fault) => {
                self.fault = fault;
                Vec::new()
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lost() -> ModeMachine {
        let mut m = ModeMachine::new();
        m.on(ModeEvent::FixStarted).unwrap();
        m.on(ModeEvent::FixFailed {
            reason: "box".into(),
        })
        .unwrap();
        m
    }

    #[test]
    fn a_failed_fix_makes_the_robot_lost_and_holds_missions() {
        let m = lost();
        assert_eq!(
            m.mode(),
            Mode::Lost {
                reason: "box".into()
            }
        );
        assert!(m.mode().holds_missions());
        assert!(!m.mode().allows_missions());
    }

    #[test]
    fn lost_robot_is_steered_home_and_relocalised() {
        let mut m = lost();
        assert_eq!(m.on(ModeEvent::DeadmanPressed), Ok(vec![ModeAction::Halt]));
        assert_eq!(m.mode(), Mode::Manual { lost: true });
        let stick = ModeEvent::Stick {
            left_mm_s: 100.0,
            right_mm_s: 120.0,
        };
        assert_eq!(
            m.on(stick.clone()),
            Ok(vec![ModeAction::Drive {
                left_mm_s: 100.0,
                right_mm_s: 120.0
            }])
        );
        // Giving control back without a fix is refused: the pose is not trusted.
        assert_eq!(m.on(ModeEvent::Release), Err(ModeRefused::Lost));
        assert_eq!(
            m.on(ModeEvent::DeadmanReleased),
            Ok(vec![ModeAction::StopManual])
        );
        // Released: the stick does nothing.
        assert_eq!(m.on(stick), Ok(vec![]));
        assert_eq!(
            m.on(ModeEvent::AtHome),
            Ok(vec![ModeAction::StopManual, ModeAction::Relocalise])
        );
        assert_eq!(m.mode(), Mode::Relocalising);
        assert_eq!(
            m.on(ModeEvent::AtHome),
            Err(ModeRefused::AlreadyRelocalising)
        );
        m.on(ModeEvent::FixSucceeded).unwrap();
        assert_eq!(m.mode(), Mode::Autonomous);
    }

    #[test]
    fn takeover_on_demand_keeps_the_pose_trusted() {
        let mut m = ModeMachine::new();
        m.on(ModeEvent::DeadmanPressed).unwrap();
        assert_eq!(m.mode(), Mode::Manual { lost: false });
        assert!(m.mode().holds_missions());
        m.on(ModeEvent::DeadmanReleased).unwrap();
        assert_eq!(m.on(ModeEvent::Release), Ok(vec![ModeAction::StopManual]));
        assert_eq!(m.mode(), Mode::Autonomous);
        assert_eq!(m.on(ModeEvent::Release), Err(ModeRefused::NotManual));
    }

    #[test]
    fn a_fault_overrides_the_mode_until_reset_and_blocks_the_stick() {
        let mut m = ModeMachine::new();
        m.on(ModeEvent::DeadmanPressed).unwrap();
        m.on(ModeEvent::Safety(Some("bumper closed".into())))
            .unwrap();
        assert_eq!(
            m.mode(),
            Mode::StoppedOnFault {
                fault: "bumper closed".into(),
                lost: None,
            }
        );
        let stick = ModeEvent::Stick {
            left_mm_s: 50.0,
            right_mm_s: 50.0,
        };
        assert_eq!(m.on(stick.clone()), Ok(vec![]));
        m.on(ModeEvent::Safety(None)).unwrap();
        assert_eq!(m.mode(), Mode::Manual { lost: false });
        assert_eq!(m.on(stick).map(|a| a.len()), Ok(1));
    }

    /// Issue 14 item 13: a fault latched while the robot is lost does not hide that it is lost.
    #[test]
    fn a_fault_over_a_lost_robot_still_says_it_is_lost() {
        let mut m = lost();
        m.on(ModeEvent::Safety(Some("bumper closed".into())))
            .unwrap();
        assert_eq!(
            m.mode(),
            Mode::StoppedOnFault {
                fault: "bumper closed".into(),
                lost: Some("box".into()),
            }
        );
        m.on(ModeEvent::Safety(None)).unwrap();
        assert_eq!(
            m.mode(),
            Mode::Lost {
                reason: "box".into()
            }
        );
    }

    #[test]
    fn a_fix_failing_while_the_patient_drives_keeps_manual_control() {
        let mut m = ModeMachine::new();
        m.on(ModeEvent::FixStarted).unwrap();
        m.on(ModeEvent::DeadmanPressed).unwrap();
        m.on(ModeEvent::FixFailed {
            reason: "halted".into(),
        })
        .unwrap();
        assert_eq!(m.mode(), Mode::Manual { lost: true });
    }
}
