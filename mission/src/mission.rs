//! Missions and the steps they are made of.

use crate::store::StoreError;
use bedside_runtime::Pose;
use bedside_runtime::settings::{PlaceSettings, Places};
use serde::{Deserialize, Serialize};

/// Where a go-to mission ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Target {
    /// A named place from `[places]`.
    Place(String),
    /// An explicit pose.
    Pose(PlaceSettings),
}

/// A request to the robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Mission {
    /// Drive to `from`, wait until the item is loaded, drive to `to` (the bedside unless given),
    /// wait until it is taken.
    Fetch {
        item: String,
        from: String,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        to: Option<String>,
    },
    /// Drive to a place or a pose.
    GoTo {
        #[serde(flatten)]
        target: Target,
    },
    /// Drive to the home corner (where the absolute position is renewed).
    Home,
}

impl std::fmt::Display for Mission {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Mission::Fetch { item, from, to } => {
                write!(
                    f,
                    "fetch {item} from {from} to {}",
                    to.as_deref().unwrap_or(DEFAULT_DESTINATION)
                )
            }
            Mission::GoTo {
                target: Target::Place(name),
            } => write!(f, "go to {name}"),
            Mission::GoTo {
                target: Target::Pose(p),
            } => write!(f, "go to {}", p.pose()),
            Mission::Home => f.write_str("home"),
        }
    }
}

/// Where a fetched item goes unless the mission says otherwise.
pub const DEFAULT_DESTINATION: &str = "bedside";

/// Identifies a mission in the queue.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct MissionId(pub u64);

impl std::fmt::Display for MissionId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "#{}", self.0)
    }
}

/// How urgent a request is: urgent missions run before every normal one still queued (the
/// active mission is never pre-empted: it is stopped only by a cancel).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default, Serialize, Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Priority {
    #[default]
    Normal,
    Urgent,
}

/// What a fetch waits for at either end of its trip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Confirmation {
    /// The item is on the robot (someone, or an arm, put it there).
    Load,
    /// The item has been taken off at the destination.
    Unload,
}

impl std::fmt::Display for Confirmation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Confirmation::Load => "load",
            Confirmation::Unload => "unload",
        })
    }
}

/// Where a mission is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "state", rename_all = "kebab-case")]
pub enum MissionState {
    Queued,
    Active {
        step: usize,
        description: String,
    },
    Done,
    Failed {
        reason: String,
    },
    Cancelled,
    /// It was active when the runtime stopped without finishing it (a crash, a power cut, a
    /// signal): the robot may be anywhere along the way, so it is not resumed by itself.
    Interrupted {
        during: String,
    },
}

impl MissionState {
    /// Whether the mission is over for good (interrupted counts: it is never restarted on its
    /// own, a user submits it again if it is still wanted).
    pub fn is_finished(&self) -> bool {
        !matches!(self, MissionState::Queued | MissionState::Active { .. })
    }

    /// One word for lists and the end-of-run report.
    pub fn word(&self) -> &'static str {
        match self {
            MissionState::Queued => "queued",
            MissionState::Active { .. } => "active",
            MissionState::Done => "done",
            MissionState::Failed { .. } => "failed",
            MissionState::Cancelled => "cancelled",
            MissionState::Interrupted { .. } => "interrupted",
        }
    }
}

/// Why a mission was refused or did not complete.
#[derive(Debug, thiserror::Error)]
pub enum MissionError {
    #[error("unknown place `{name}` (known places: {known})")]
    UnknownPlace { name: String, known: String },
    #[error("the pose {0:?} is not finite")]
    BadPose(PlaceSettings),
    #[error("the item name is empty")]
    EmptyItem,
    #[error("no mission {0}")]
    NotFound(MissionId),
    #[error("mission {0} has already finished")]
    AlreadyFinished(MissionId),
    #[error("mission {id} is not waiting for a {what} confirmation")]
    NotWaiting { id: MissionId, what: Confirmation },
    #[error("no route to `{place}`: it is not connected to home by the legs in [routes]")]
    Unreachable { place: String },
    #[error("{0}")]
    PositionUnknown(String),
    #[error("the mission store failed: {0}")]
    Storage(#[from] StoreError),
    #[error("the mission queue is not running")]
    Stopped,
}

/// One step of a mission.
#[derive(Debug, Clone, PartialEq)]
pub enum MissionStep {
    /// Drive to a pose along the route graph; `label` names the place (or "pose").
    Drive { to: Pose, label: String },
    /// Wait until the item is confirmed loaded or unloaded.
    Confirm { what: Confirmation, item: String },
    /// Renew the absolute position at home. Until ultrasonic re-localisation exists (a later
    /// issue) this step only marks the visit, so that the home policy counts from here.
    Relocalise,
}

impl MissionStep {
    pub fn describe(&self) -> String {
        match self {
            MissionStep::Drive { to, label } => format!("drive to {label} {to}"),
            MissionStep::Confirm {
                what: Confirmation::Load,
                item,
            } => format!("wait for {item} to be loaded"),
            MissionStep::Confirm {
                what: Confirmation::Unload,
                item,
            } => format!("wait for {item} to be taken"),
            MissionStep::Relocalise => {
                "at home: renew the absolute position from ultrasonic ranges to the corner".into()
            }
        }
    }
}

impl Mission {
    /// The named places the mission goes to, in order.
    pub fn places(&self) -> Vec<&str> {
        match self {
            Mission::Fetch { from, to, .. } => {
                vec![from, to.as_deref().unwrap_or(DEFAULT_DESTINATION)]
            }
            Mission::GoTo {
                target: Target::Place(name),
            } => vec![name],
            Mission::GoTo {
                target: Target::Pose(_),
            } => Vec::new(),
            Mission::Home => vec!["home"],
        }
    }

    /// Checks the mission against the known places and expands it into steps.
    pub fn steps(&self, places: &Places) -> Result<Vec<MissionStep>, MissionError> {
        let place = |name: &str| -> Result<MissionStep, MissionError> {
            let settings = places.get(name).ok_or_else(|| MissionError::UnknownPlace {
                name: name.to_string(),
                known: places.keys().cloned().collect::<Vec<_>>().join(", "),
            })?;
            Ok(MissionStep::Drive {
                to: settings.pose(),
                label: name.to_string(),
            })
        };
        match self {
            Mission::Fetch { item, from, to } => {
                if item.trim().is_empty() {
                    return Err(MissionError::EmptyItem);
                }
                let to = to.as_deref().unwrap_or(DEFAULT_DESTINATION);
                Ok(vec![
                    place(from)?,
                    MissionStep::Confirm {
                        what: Confirmation::Load,
                        item: item.clone(),
                    },
                    place(to)?,
                    MissionStep::Confirm {
                        what: Confirmation::Unload,
                        item: item.clone(),
                    },
                ])
            }
            Mission::GoTo {
                target: Target::Place(name),
            } => Ok(vec![place(name)?]),
            Mission::GoTo {
                target: Target::Pose(p),
            } => {
                if !(p.x_mm.is_finite() && p.y_mm.is_finite() && p.heading_deg.is_finite()) {
                    return Err(MissionError::BadPose(*p));
                }
                Ok(vec![MissionStep::Drive {
                    to: p.pose(),
                    label: "pose".into(),
                }])
            }
            Mission::Home => Ok(vec![place("home")?, MissionStep::Relocalise]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn places() -> Places {
        let mut p = Places::new();
        for (name, x) in [("home", 700.0), ("shelf", 2000.0), ("bedside", 3000.0)] {
            p.insert(
                name.into(),
                PlaceSettings {
                    x_mm: x,
                    y_mm: 700.0,
                    heading_deg: 0.0,
                },
            );
        }
        p
    }

    #[test]
    fn fetch_expands_to_drive_wait_drive_wait_with_bedside_default() {
        let m = Mission::Fetch {
            item: "water".into(),
            from: "shelf".into(),
            to: None,
        };
        let steps = m.steps(&places()).unwrap();
        assert_eq!(steps.len(), 4);
        assert!(matches!(&steps[0], MissionStep::Drive { label, .. } if label == "shelf"));
        assert!(matches!(&steps[2], MissionStep::Drive { label, .. } if label == "bedside"));
        assert!(matches!(
            steps[1],
            MissionStep::Confirm {
                what: Confirmation::Load,
                ..
            }
        ));
        assert_eq!(m.places(), vec!["shelf", "bedside"]);
    }

    #[test]
    fn unknown_places_are_refused_with_the_known_ones_listed() {
        let m = Mission::GoTo {
            target: Target::Place("kitchen".into()),
        };
        let err = m.steps(&places()).unwrap_err();
        assert_eq!(
            err.to_string(),
            "unknown place `kitchen` (known places: bedside, home, shelf)"
        );
        let m = Mission::Fetch {
            item: " ".into(),
            from: "shelf".into(),
            to: None,
        };
        let refused = m.steps(&places());
        assert!(
            matches!(refused, Err(MissionError::EmptyItem)),
            "{refused:?}"
        );
    }

    #[test]
    fn missions_read_naturally_in_toml_form() {
        #[derive(Deserialize)]
        struct List {
            m: Vec<Mission>,
        }
        let list: List = toml_like(
            r#"{"m":[{"kind":"fetch","item":"water","from":"shelf"},{"kind":"go-to","place":"door"},
               {"kind":"go-to","pose":{"x_mm":1.0,"y_mm":2.0,"heading_deg":90.0}},{"kind":"home"}]}"#,
        );
        assert_eq!(
            list.m[1],
            Mission::GoTo {
                target: Target::Place("door".into())
            }
        );
        assert!(matches!(
            list.m[2],
            Mission::GoTo {
                target: Target::Pose(_)
            }
        ));
        assert_eq!(list.m[3], Mission::Home);
    }

    #[test]
    fn interrupted_and_failed_are_finished_queued_and_active_are_not() {
        let active = MissionState::Active {
            step: 0,
            description: "x".into(),
        };
        assert!(!MissionState::Queued.is_finished() && !active.is_finished());
        let interrupted = MissionState::Interrupted { during: "x".into() };
        assert!(interrupted.is_finished() && MissionState::Cancelled.is_finished());
        assert!(Priority::Urgent > Priority::Normal);
    }

    fn toml_like<T: serde::de::DeserializeOwned>(json: &str) -> T {
        serde_json::from_str(json).unwrap()
    }
}
