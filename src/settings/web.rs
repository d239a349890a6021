//! `[[items]]` (what the patient can ask for) and `[web]` (the web app's patient view: where
//! things are brought, and its words in the household's language).
//!
//! The words are a table of known keys with English defaults: a profile overrides the ones it
//! translates, and a key the page does not know is refused by name (`web.text.brng`), so a typo
//! does not silently leave the English in place.

use bedside_runtime::settings::{Checker, Places};
use bedside_runtime::text::{MAX_NAME_CHARS, check_text};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One thing the patient view offers as a big button: "Bring water".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ItemSettings {
    /// The item's name as the mission carries it (`fetch --item`).
    pub name: String,
    /// The place it is fetched from (`[places]`).
    pub from: String,
    /// Where it is brought; default `web.patient_place`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub to: Option<String>,
    /// The button's words; default `web.text.bring` with the name ("Bring water").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    /// A short symbol shown beside the words (an emoji, say); decorative, never the only label.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub icon: Option<String>,
}

/// `[web]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WebSettings {
    /// The place the patient is at: where items are brought unless an item says otherwise.
    pub patient_place: String,
    /// Overrides of the patient view's words (keys: [`DEFAULT_TEXT`]); `{item}`, `{place}`,
    /// `{seconds}`, `{reason}`, `{text}`, `{what}` and `{error}` are filled in where the default has
    /// them.
    pub text: BTreeMap<String, String>,
}

impl Default for WebSettings {
    fn default() -> Self {
        WebSettings {
            patient_place: "bedside".into(),
            text: BTreeMap::new(),
        }
    }
}

/// The patient view's words in English: (key, text).
pub const DEFAULT_TEXT: &[(&str, &str)] = &[
    ("title", "Bedside robot"),
    ("stop", "STOP"),
    ("stopped", "Stopped"),
    (
        "stopped_help",
        "The robot is stopped and will not move. When it is safe, press Continue.",
    ),
    ("continue", "Continue"),
    (
        "stop_failed",
        "STOP did not reach the robot ({error}). Press it again, or hold the robot back by hand.",
    ),
    ("bumped", "The robot touched something and stopped"),
    (
        "bumped_help",
        "A caregiver can back it away. If nothing touches it now, press Continue.",
    ),
    ("halted", "The robot stopped itself"),
    ("paused_help", "Press Continue when the robot may go on."),
    ("waiting", "Waiting to go on"),
    (
        "waiting_help",
        "The robot waits for someone to say it may go on. Press Continue when it may.",
    ),
    ("bring", "Bring {item}"),
    ("go_home", "Go home"),
    ("urgent", "Urgent"),
    ("ask_title", "What would you like?"),
    ("idle", "Ready"),
    ("to_source", "On the way to the {place}"),
    ("loading", "Waiting for the {item} to be loaded"),
    ("coming", "Coming to you with the {item}"),
    ("here", "Here — take the {item}"),
    ("going_home", "Going home"),
    ("fixing", "Checking where it is"),
    ("going_to", "Going to the {place}"),
    ("loaded_button", "Loaded"),
    ("taken_button", "I've taken it"),
    ("queue_title", "Your requests"),
    ("queue_empty", "No requests waiting"),
    ("cancel", "Cancel"),
    ("time_left", "About {seconds} s left"),
    ("disconnected", "No connection to the robot — trying again"),
    ("connected", "Connected"),
    ("paused", "Paused: {reason}"),
    ("needs_help", "The robot needs a caregiver's help"),
    ("heard", "Last heard: {text}"),
    ("asked", "Asked for: {what}"),
];

/// The longest button label or symbol taken: a label is read from a bed, not a paragraph.
const MAX_LABEL_CHARS: usize = 40;
const MAX_ICON_CHARS: usize = 8;
/// The longest text for one key.
const MAX_TEXT_CHARS: usize = 200;

impl WebSettings {
    /// The patient view's words: the defaults with this profile's overrides.
    pub fn text(&self) -> BTreeMap<String, String> {
        let mut text: BTreeMap<String, String> = DEFAULT_TEXT
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        for (key, value) in &self.text {
            text.insert(key.clone(), value.clone());
        }
        text
    }

    pub fn check(&self, items: &[ItemSettings], places: &Places, c: &mut Checker) {
        let needs_patient_place = items.iter().any(|i| i.to.is_none());
        if needs_patient_place && !places.contains_key(&self.patient_place) {
            c.invalid(
                "web.patient_place",
                format!("{:?}", self.patient_place),
                format!("one of [places] ({})", known(places)),
            );
        }
        for (key, value) in &self.text {
            if !DEFAULT_TEXT.iter().any(|(k, _)| k == key) {
                c.invalid(
                    format!("web.text.{key}"),
                    format!("{value:?}"),
                    format!(
                        "a key the page shows: {}",
                        DEFAULT_TEXT
                            .iter()
                            .map(|(k, _)| *k)
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                );
            } else if let Err(e) = check_text(value, MAX_TEXT_CHARS) {
                c.invalid(
                    format!("web.text.{key}"),
                    format!("{value:?}"),
                    e.to_string(),
                );
            }
        }
        for (i, item) in items.iter().enumerate() {
            let key = |field: &str| format!("items[{i}].{field}");
            if let Err(e) = check_text(&item.name, MAX_NAME_CHARS) {
                c.invalid(key("name"), format!("{:?}", item.name), e.to_string());
            }
            for (field, place) in [("from", Some(&item.from)), ("to", item.to.as_ref())] {
                if let Some(place) = place
                    && !places.contains_key(place)
                {
                    c.invalid(
                        key(field),
                        format!("{place:?}"),
                        format!("one of [places] ({})", known(places)),
                    );
                }
            }
            if item.to.as_deref().unwrap_or(&self.patient_place) == item.from {
                c.invalid(
                    key("from"),
                    format!("{:?}", item.from),
                    "a place other than where it is brought",
                );
            }
            for (field, text, max) in [
                ("label", item.label.as_ref(), MAX_LABEL_CHARS),
                ("icon", item.icon.as_ref(), MAX_ICON_CHARS),
            ] {
                if let Some(text) = text
                    && let Err(e) = check_text(text, max)
                {
                    c.invalid(key(field), format!("{text:?}"), e.to_string());
                }
            }
        }
    }
}

fn known(places: &Places) -> String {
    places.keys().cloned().collect::<Vec<_>>().join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use bedside_runtime::settings::PlaceSettings;

    fn places() -> Places {
        ["home", "shelf", "bedside"]
            .into_iter()
            .map(|n| {
                let at = PlaceSettings {
                    x_mm: 0.0,
                    y_mm: 0.0,
                    heading_deg: 0.0,
                };
                (n.to_string(), at)
            })
            .collect()
    }

    fn item(name: &str, from: &str) -> ItemSettings {
        ItemSettings {
            name: name.into(),
            from: from.into(),
            to: None,
            label: None,
            icon: None,
        }
    }

    fn problems(web: &WebSettings, items: &[ItemSettings]) -> Vec<String> {
        let mut c = Checker::new();
        web.check(items, &places(), &mut c);
        c.issues().iter().map(|i| i.key.clone()).collect()
    }

    #[test]
    fn overrides_replace_only_their_keys() {
        let web = WebSettings {
            text: [("bring".to_string(), "Bring mir {item}".to_string())].into(),
            ..WebSettings::default()
        };
        let text = web.text();
        assert_eq!(text["bring"], "Bring mir {item}");
        assert_eq!(text["go_home"], "Go home");
        assert_eq!(text.len(), DEFAULT_TEXT.len());
        assert!(problems(&web, &[item("water", "shelf")]).is_empty());
    }

    #[test]
    fn each_bad_value_is_named_by_its_key() {
        let web = WebSettings {
            patient_place: "sofa".into(),
            text: [("brng".to_string(), "x".to_string())].into(),
        };
        let mut long = item("book", "attic");
        long.label = Some("x".repeat(41));
        long.to = Some("bedside".into());
        let mut same = item("cup", "bedside");
        same.to = Some("bedside".into());
        assert_eq!(
            problems(&web, &[item("water", "shelf"), long, same]),
            [
                "web.patient_place",
                "web.text.brng",
                "items[1].from",
                "items[1].label",
                "items[2].from",
            ]
        );
    }
}
