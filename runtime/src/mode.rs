//! Who drives the robot, in one word: the missions (autonomous), nobody because it is lost, the
//! joystick (manual), a home fix, or nobody because a stop is latched. The API's `control` and the
//! web app show it; the motion authority ([`crate::authority`]) decides it and derives this
//! view ([`crate::actors::authority::AuthorityView`]).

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
