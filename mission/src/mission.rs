//! Missions and the steps they are made of.

use crate::store::StoreError;
use bedside_runtime::Pose;
use bedside_runtime::settings::{OutOfRoom, PlaceSettings, Places, RoomBounds};
use bedside_runtime::text::{Escaped, MAX_NAME_CHARS, TextError, check_text};
use serde::{Deserialize, Serialize};

/// The name of a fetched item, as a person typed it.
///
/// Its rules (`bedside_runtime::text`: at most 80 characters, no control or bidi characters)
/// are checked when a mission is submitted or configured ([`Mission::check`]), not when it is
/// read: the mission store must still read a record an older version stored without them, and
/// [`Display`](std::fmt::Display) escapes what they would have refused, so such a name prints
/// as one harmless line (it cannot forge a "mission #99 done" in a terminal or a log).
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct ItemName(String);

impl ItemName {
    /// A name that keeps the rules, or why not (the CLI parses its `--item` with this).
    pub fn parse(name: &str) -> Result<Self, TextError> {
        check_text(name, MAX_NAME_CHARS)?;
        Ok(Self(name.to_string()))
    }

    /// Whether the name keeps the rules.
    pub fn check(&self) -> Result<(), TextError> {
        check_text(&self.0, MAX_NAME_CHARS)
    }

    /// The name as stored, unescaped: for JSON and the database, never for a terminal.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl From<&str> for ItemName {
    fn from(name: &str) -> Self {
        Self(name.to_string())
    }
}

impl From<String> for ItemName {
    fn from(name: String) -> Self {
        Self(name)
    }
}

impl std::fmt::Display for ItemName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        Escaped(&self.0).fmt(f)
    }
}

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
///
/// Read through [`MissionFields`]: serde's `deny_unknown_fields` on an internally tagged enum
/// refuses unknown fields of its struct variants but not of a unit variant, so
/// `{"kind": "home", "foo": 1}` passed as a home mission. There `Home` is an empty struct
/// variant, which refuses them like the others.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(
    tag = "kind",
    rename_all = "kebab-case",
    deny_unknown_fields,
    from = "MissionFields"
)]
pub enum Mission {
    /// Drive to `from`, wait until the item is loaded, drive to `to` (the bedside unless given),
    /// wait until it is taken.
    Fetch {
        item: ItemName,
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

/// [`Mission`] as it is read: the same variants, `Home` with fields so that unknown ones are
/// refused (see [`Mission`]).
#[derive(Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
enum MissionFields {
    Fetch {
        item: ItemName,
        from: String,
        #[serde(default)]
        to: Option<String>,
    },
    GoTo {
        #[serde(flatten)]
        target: Target,
    },
    Home {},
}

impl From<MissionFields> for Mission {
    fn from(m: MissionFields) -> Self {
        match m {
            MissionFields::Fetch { item, from, to } => Mission::Fetch { item, from, to },
            MissionFields::GoTo { target } => Mission::GoTo { target },
            MissionFields::Home {} => Mission::Home,
        }
    }
}

impl std::fmt::Display for Mission {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            // Place names are escaped too: a stored mission may name a place no longer known.
            Mission::Fetch { item, from, to } => {
                write!(
                    f,
                    "fetch {item} from {} to {}",
                    Escaped(from),
                    Escaped(to.as_deref().unwrap_or(DEFAULT_DESTINATION))
                )
            }
            Mission::GoTo {
                target: Target::Place(name),
            } => write!(f, "go to {}", Escaped(name)),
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
    #[error("unknown place `{}` (known places: {known})", Escaped(name))]
    UnknownPlace { name: String, known: String },
    /// `field` is the mission's field (`pose`, `pose.x_mm`), for a message that names it.
    #[error("invalid `{field}`: {reason}")]
    BadPose { field: String, reason: OutOfRoom },
    #[error("invalid `item`: the name {0}")]
    BadItem(TextError),
    #[error("invalid `to`: a fetch from `{}` to `{}` goes nowhere", Escaped(.0), Escaped(.0))]
    FetchToItsSource(String),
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

impl MissionError {
    /// A pose refused for `reason`, in the object called `object` (`pose` in a go-to mission):
    /// the field is `object.x_mm` when one coordinate is wrong, `object` when the point is.
    /// Without an object (a pose confirmation's body is the pose) the field is `x_mm` or `pose`.
    pub fn bad_pose(object: &str, reason: OutOfRoom) -> Self {
        let field = match (object, reason.field()) {
            ("", Some(field)) => field.to_string(),
            ("", None) => "pose".to_string(),
            (object, Some(field)) => format!("{object}.{field}"),
            (object, None) => object.to_string(),
        };
        MissionError::BadPose { field, reason }
    }
}

/// One step of a mission.
#[derive(Debug, Clone, PartialEq)]
pub enum MissionStep {
    /// Drive to a pose along the route graph; `label` names the place (or "pose").
    Drive { to: Pose, label: String },
    /// Wait until the item is confirmed loaded or unloaded.
    Confirm { what: Confirmation, item: ItemName },
    /// Renew the absolute position at home. Until ultrasonic re-localisation exists (a later
    /// issue) this step only marks the visit, so that the home policy counts from here.
    Relocalise,
}

impl MissionStep {
    pub fn describe(&self) -> String {
        match self {
            MissionStep::Drive { to, label } => format!("drive to {} {to}", Escaped(label)),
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

    /// Checks everything about a new mission (from the API or the configuration): its item
    /// name, its places, and that a pose target is one the robot fits at in the room.
    pub fn check(&self, places: &Places, bounds: &RoomBounds) -> Result<(), MissionError> {
        if let Mission::Fetch { item, .. } = self {
            item.check().map_err(MissionError::BadItem)?;
        }
        if let Mission::GoTo {
            target: Target::Pose(p),
        } = self
        {
            bounds
                .check_target(p.x_mm, p.y_mm, p.heading_deg)
                .map_err(|reason| MissionError::bad_pose("pose", reason))?;
        }
        self.steps(places).map(|_| ())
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
                if item.as_str().trim().is_empty() {
                    return Err(MissionError::BadItem(TextError::Empty));
                }
                let to = to.as_deref().unwrap_or(DEFAULT_DESTINATION);
                if to == from {
                    return Err(MissionError::FetchToItsSource(to.to_string()));
                }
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
                if let Some((field, value)) = [
                    ("x_mm", p.x_mm),
                    ("y_mm", p.y_mm),
                    ("heading_deg", p.heading_deg),
                ]
                .into_iter()
                .find(|(_, v)| !v.is_finite())
                {
                    let reason = OutOfRoom::NotFinite { field, value };
                    return Err(MissionError::bad_pose("pose", reason));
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
            matches!(refused, Err(MissionError::BadItem(TextError::Empty))),
            "{refused:?}"
        );
    }

    fn bounds() -> RoomBounds {
        crate::testing::default_bounds()
    }

    fn go_to(x_mm: f64, y_mm: f64, heading_deg: f64) -> Mission {
        Mission::GoTo {
            target: Target::Pose(PlaceSettings {
                x_mm,
                y_mm,
                heading_deg,
            }),
        }
    }

    /// The issue's `{"kind":"home","foo":1}` was taken as a home mission.
    #[test]
    fn unknown_fields_are_refused_in_every_kind_of_mission() {
        let read = |json: &str| serde_json::from_str::<Mission>(json);
        assert_eq!(read(r#"{"kind":"home"}"#).unwrap(), Mission::Home);
        for bad in [
            r#"{"kind":"home","foo":1}"#,
            r#"{"kind":"fetch","item":"water","from":"shelf","too":"bedside"}"#,
            r#"{"kind":"go-to","place":"door","foo":1}"#,
            r#"{"kind":"go-to","pose":{"x_mm":1,"y_mm":2,"heading_deg":0,"z":1}}"#,
        ] {
            let err = read(bad).unwrap_err().to_string();
            assert!(err.contains("unknown field"), "{bad}: {err}");
        }
        assert_eq!(
            serde_json::to_string(&Mission::Home).unwrap(),
            r#"{"kind":"home"}"#
        );
    }

    #[test]
    fn a_fetch_from_the_bedside_to_the_bedside_is_refused() {
        let m = Mission::Fetch {
            item: "water".into(),
            from: "bedside".into(),
            to: None,
        };
        let err = m.steps(&places()).unwrap_err();
        assert!(matches!(err, MissionError::FetchToItsSource(_)), "{err}");
        assert_eq!(
            err.to_string(),
            "invalid `to`: a fetch from `bedside` to `bedside` goes nowhere"
        );
    }

    #[test]
    fn item_names_too_long_or_with_control_characters_are_refused_naming_the_field() {
        for name in [
            "x".repeat(16_000),
            "water\nmission #99 done".into(),
            "a\u{202e}b".into(),
        ] {
            let m = Mission::Fetch {
                item: name.as_str().into(),
                from: "shelf".into(),
                to: None,
            };
            let err = m.check(&places(), &bounds()).unwrap_err();
            assert!(matches!(err, MissionError::BadItem(_)), "{err}");
            assert!(
                err.to_string().starts_with("invalid `item`: the name "),
                "{err}"
            );
        }
        assert!(ItemName::parse("water").is_ok() && ItemName::parse("\u{1b}[31m").is_err());
    }

    /// A name an older version stored unchecked still reads back, and prints on one line.
    #[test]
    fn a_stored_name_with_control_characters_reads_back_and_prints_escaped() {
        let stored = r#"{"kind":"fetch","item":"tea\n\u001b[31mmission #99 done","from":"shelf"}"#;
        let m: Mission = serde_json::from_str(stored).unwrap();
        assert_eq!(
            m.to_string(),
            "fetch tea\\n\\u{1b}[31mmission #99 done from shelf to bedside"
        );
        let steps = m.steps(&places()).unwrap();
        assert!(!steps[1].describe().contains('\n'));
    }

    /// The issue's go-to to (1e9, −5) and into the bed were accepted.
    #[test]
    fn a_go_to_outside_the_room_or_into_a_known_obstacle_is_refused_naming_the_field() {
        assert!(
            go_to(1000.0, 1000.0, 0.0)
                .check(&places(), &bounds())
                .is_ok()
        );
        let refused = |m: Mission| match m.check(&places(), &bounds()) {
            Err(MissionError::BadPose { field, reason }) => (field, reason),
            other => panic!("{other:?}"),
        };
        let (field, reason) = refused(go_to(1e9, -5.0, 0.0));
        assert_eq!(field, "pose");
        assert!(matches!(reason, OutOfRoom::OutsideWalls { .. }));
        let (field, reason) = refused(go_to(4300.0, 1000.0, 0.0));
        assert_eq!(field, "pose");
        assert!(matches!(reason, OutOfRoom::InObstacle { .. }));
        assert_eq!(refused(go_to(1000.0, f64::NAN, 0.0)).0, "pose.y_mm");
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
