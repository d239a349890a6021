//! The CLI commands that talk to a running runtime through its API.

use bedside::BedsideSettings;
use bedside::client::{Client, ClientError, Persistence};
use bedside_runtime::text::Escaped;
use clap::{Args, Subcommand, ValueEnum};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::process::ExitCode;

/// Where the runtime is.
#[derive(Args, Debug, Clone)]
pub struct Target {
    /// The runtime's API address (default: `api.listen` from the configuration).
    #[arg(long, global = true)]
    api: Option<String>,
    /// Configuration to read `api.listen` and `api.token` from (layered over the defaults;
    /// repeatable as for `run`).
    #[arg(long, global = true)]
    config: Vec<PathBuf>,
}

#[derive(Subcommand, Debug)]
pub enum MissionCommand {
    /// Queue a mission.
    Add {
        #[command(subcommand)]
        mission: NewMission,
        /// Run it before every normal mission still queued.
        #[arg(long, global = true)]
        urgent: bool,
    },
    /// List every mission.
    List,
    /// Show one mission in full.
    Show { id: u64 },
    /// Cancel a queued mission, or the active one (the robot stops).
    Cancel { id: u64 },
    /// Confirm the load or unload the active fetch waits for.
    Confirm {
        id: u64,
        #[arg(long, value_enum)]
        what: Option<What>,
    },
    /// Forget finished missions.
    Clear,
}

#[derive(Subcommand, Debug)]
pub enum NewMission {
    /// Fetch an item from a place to another (the bedside by default).
    Fetch {
        /// At most 80 characters, no control or bidi characters (refused before sending).
        #[arg(long, value_parser = parse_item)]
        item: bedside_mission::ItemName,
        #[arg(long)]
        from: String,
        #[arg(long)]
        to: Option<String>,
    },
    /// Go to a named place.
    GoTo {
        #[arg(long)]
        place: String,
    },
    /// Go home (and renew the absolute position there).
    Home,
}

#[derive(ValueEnum, Clone, Copy, Debug)]
pub enum What {
    Load,
    Unload,
}

#[derive(Subcommand, Debug)]
pub enum QueueCommand {
    Pause {
        #[arg(long)]
        reason: Option<String>,
    },
    Resume,
}

#[derive(Subcommand, Debug)]
pub enum PoseCommand {
    /// Confirm the pose: the given one, or where odometry says. The pose is trusted again;
    /// nothing moves until a resume.
    Confirm {
        #[arg(long, requires_all = ["y", "heading"])]
        x: Option<f64>,
        #[arg(long, requires_all = ["x", "heading"])]
        y: Option<f64>,
        #[arg(long, requires_all = ["x", "y"])]
        heading: Option<f64>,
    },
}

/// What to ask the runtime.
#[derive(Debug)]
pub enum Call {
    Mission(MissionCommand),
    Queue(QueueCommand),
    Pose(PoseCommand),
    Status,
    Estop { reason: Option<String> },
    Reset,
    AtHome,
    ReleaseManual,
}

/// The runtime refused the request or could not be reached.
const EXIT_REFUSED: u8 = super::EXIT_FAILED;

/// Makes `call` to the runtime `target` names and prints its answer; exits 2 on a bad
/// configuration, 1 if the runtime refused or could not be reached.
pub fn run(target: &Target, call: Call) -> ExitCode {
    let config = match BedsideSettings::load(&target.config) {
        Ok(config) => config,
        Err(e) => return super::config_error(&e),
    };
    let address = target
        .api
        .clone()
        .unwrap_or_else(|| config.api.listen.clone());
    let client = Client::new(&address, config.api.token().map(str::to_string));
    match ask(&client, call) {
        Ok(text) => {
            say!("{text}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("bedside: {e}");
            ExitCode::from(EXIT_REFUSED)
        }
    }
}

/// `--item`, checked by the same rules the runtime applies.
fn parse_item(name: &str) -> Result<bedside_mission::ItemName, String> {
    bedside_mission::ItemName::parse(name).map_err(|e| format!("the item name {e}"))
}

fn pretty(v: &Value) -> String {
    serde_json::to_string_pretty(v).unwrap_or_else(|_| v.to_string())
}

fn ask(client: &Client, call: Call) -> Result<String, ClientError> {
    let reason = |r: Option<String>| r.map(|reason| json!({ "reason": reason }));
    match call {
        Call::Mission(MissionCommand::Add { mission, urgent }) => {
            let mission = match mission {
                NewMission::Fetch { item, from, to } => {
                    json!({ "kind": "fetch", "item": item, "from": from, "to": to })
                }
                NewMission::GoTo { place } => json!({ "kind": "go-to", "place": place }),
                NewMission::Home => json!({ "kind": "home" }),
            };
            let mut mission = mission;
            if let Some(m) = mission.as_object_mut() {
                m.retain(|_, v| !v.is_null());
            }
            let priority = if urgent { "urgent" } else { "normal" };
            let body = json!({ "mission": mission, "priority": priority });
            let record = submit_once(client, &body)?;
            Ok(format!("queued mission #{}", record["id"]))
        }
        Call::Mission(MissionCommand::List) => {
            let list = client.get("/missions")?;
            Ok(list
                .as_array()
                .map(|records| records.iter().map(line).collect::<Vec<_>>().join("\n"))
                .unwrap_or_default())
        }
        Call::Mission(MissionCommand::Show { id }) => {
            Ok(pretty(&client.get(&format!("/missions/{id}"))?))
        }
        Call::Mission(MissionCommand::Cancel { id }) => {
            let record = client.post(&format!("/missions/{id}/cancel"), None)?;
            Ok(line(&record))
        }
        Call::Mission(MissionCommand::Confirm { id, what }) => {
            let body = what.map(
                |w| json!({ "what": match w { What::Load => "load", What::Unload => "unload" } }),
            );
            Ok(pretty(
                &client.post(&format!("/missions/{id}/confirm"), body.as_ref())?,
            ))
        }
        Call::Mission(MissionCommand::Clear) => {
            Ok(pretty(&client.post("/queue/clear-finished", None)?))
        }
        Call::Queue(QueueCommand::Pause { reason: r }) => {
            Ok(pretty(&client.post("/queue/pause", reason(r).as_ref())?))
        }
        Call::Queue(QueueCommand::Resume) => Ok(pretty(&client.post("/queue/resume", None)?)),
        Call::Pose(PoseCommand::Confirm { x, y, heading }) => {
            let body = match (x, y, heading) {
                (Some(x), Some(y), Some(h)) => {
                    Some(json!({ "x_mm": x, "y_mm": y, "heading_deg": h }))
                }
                _ => None,
            };
            Ok(pretty(&client.post("/pose/confirm", body.as_ref())?))
        }
        Call::Status => Ok(status_in_words(&client.get("/status")?)),
        Call::Estop { reason: r } => {
            let through = client.post_until_through(
                "the emergency stop",
                "/estop",
                reason(r).as_ref(),
                Persistence::EMERGENCY_STOP,
            )?;
            if through.tries > 1 {
                eprintln!(
                    "bedside: the emergency stop got through on try {}, {:.2} s after the first",
                    through.tries,
                    through.took.as_secs_f64()
                );
            }
            Ok(pretty(&through.answer))
        }
        Call::Reset => Ok(pretty(&client.post("/faults/reset", None)?)),
        // The API answers after the fix's outcome (bounded: `AT_HOME_WAIT`), so a failed or
        // unfinished fix is an error here and the exit code says so.
        Call::AtHome => {
            let answer = client.post("/home/arrived", None)?;
            let fixed = &answer["fixed"];
            Ok(format!(
                "re-localised at home: {} ({} ranges, largest residual {:.0} mm)",
                pose_in_words(&fixed["after"]),
                fixed["observations"],
                fixed["max_residual_mm"].as_f64().unwrap_or(f64::NAN)
            ))
        }
        Call::ReleaseManual => Ok(pretty(&client.post("/manual/release", None)?)),
    }
}

/// Submits a mission with an `Idempotency-Key`, and retries once with the same key if the
/// connection dropped: the runtime may have stored the mission before the answer was lost, and
/// the key makes the retry return that mission instead of queuing a second one.
fn submit_once(client: &Client, body: &Value) -> Result<Value, ClientError> {
    let key = idempotency_key();
    let headers = [("Idempotency-Key", key.as_str())];
    match client.post_with_headers("/missions", Some(body), &headers) {
        Err(e @ (ClientError::Unreachable { .. } | ClientError::Unreadable(_)))
            if !e.never_sent() =>
        {
            eprintln!("bedside: the connection dropped; asking again with the same key");
            client.post_with_headers("/missions", Some(body), &headers)
        }
        answer => answer,
    }
}

/// A key no other submission has: this host's process id and the time to the nanosecond (one
/// submission per process).
fn idempotency_key() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    format!("bedside-cli-{}-{nanos}", std::process::id())
}

/// Text from the runtime as it may be printed: reasons are free text someone sent, so control
/// and bidi-override characters are shown escaped rather than acted on by the terminal.
fn shown(text: &str) -> String {
    let unsafe_here = |c: char| {
        c.is_control()
            || ('\u{202a}'..='\u{202e}').contains(&c)
            || ('\u{2066}'..='\u{2069}').contains(&c)
    };
    text.chars()
        .map(|c| {
            if unsafe_here(c) {
                c.escape_unicode().to_string()
            } else {
                c.to_string()
            }
        })
        .collect()
}

fn pose_in_words(p: &Value) -> String {
    let n = |k: &str| p[k].as_f64().unwrap_or(f64::NAN);
    format!(
        "x {:.0} mm, y {:.0} mm, heading {:.1}°",
        n("x_mm"),
        n("y_mm"),
        n("heading_deg")
    )
}

/// `GET /status` in words: the one-word mode, then every condition that holds, who has control,
/// whether the position is known, the pose, the queue and the motion.
fn status_in_words(s: &Value) -> String {
    let text = |v: &Value| shown(v.as_str().unwrap_or("?"));
    let mut lines = vec![format!("mode: {}", text(&s["mode"]))];
    let conditions = s["conditions"].as_array().cloned().unwrap_or_default();
    if conditions.is_empty() {
        lines.push("conditions: none".into());
    }
    for c in &conditions {
        let line = match c["condition"].as_str() {
            Some("e-stopped") => format!(
                "emergency stop latched: {} (by {}): reset, then resume",
                text(&c["reason"]),
                text(&c["by"])
            ),
            Some("faulted") => format!(
                "protective stop latched: {}: reset once its cause is gone, then resume",
                text(&c["fault"])
            ),
            Some("lost") => format!("lost: {}", text(&c["reason"])),
            Some("manual") => "the joystick has control".to_string(),
            Some("relocalising") => "re-localising at home".to_string(),
            Some("paused") if c["cause"] == "waiting" => {
                format!("waiting for a resume: {}", text(&c["reason"]))
            }
            Some("paused") => format!("paused: {}", text(&c["reason"])),
            _ => c.to_string(),
        };
        lines.push(format!("  - {line}"));
    }
    let control = &s["control"];
    let control_words = match control["mode"].as_str() {
        Some("autonomous") => "the missions".to_string(),
        Some("relocalising") => "nobody (re-localising)".to_string(),
        Some("lost") => format!("nobody: lost ({})", text(&control["reason"])),
        Some("manual") if control["lost"] == true => "the joystick (lost)".to_string(),
        Some("manual") => "the joystick".to_string(),
        Some("stopped-on-fault") => {
            format!("nobody: stopped ({})", text(&control["fault"]))
        }
        _ => control.to_string(),
    };
    lines.push(format!("control: {control_words}"));
    let position = &s["position"];
    lines.push(format!(
        "position: {} (by {})",
        text(&position["state"]),
        text(&position["by"])
    ));
    lines.push(format!(
        "pose: {} ({:.0} mm on odometry since the last fix)",
        pose_in_words(&s["pose"]),
        s["distance_since_fix_mm"].as_f64().unwrap_or(f64::NAN)
    ));
    let active = match s["active"]["id"].as_u64() {
        Some(id) => format!(", active: #{id}"),
        None => String::new(),
    };
    lines.push(format!(
        "queue: {}, {} queued{active}",
        text(&s["queue"]["queue"]),
        s["queued"]
    ));
    lines.push(format!("motion: {}", text(&s["motion"]["state"])));
    lines.join("\n")
}

/// One mission on one line: id, state, priority, what.
fn line(r: &Value) -> String {
    let m = &r["mission"];
    // Names and reasons come from users (and older databases): printed escaped.
    let text = |v: &Value| Escaped(v.as_str().unwrap_or("?")).to_string();
    let what = match m["kind"].as_str() {
        Some("fetch") => format!(
            "fetch {} from {} to {}",
            text(&m["item"]),
            text(&m["from"]),
            Escaped(m["to"].as_str().unwrap_or("bedside"))
        ),
        Some("go-to") => match m["place"].as_str() {
            Some(place) => format!("go to {}", Escaped(place)),
            None => format!("go to {}", m["pose"]),
        },
        Some(kind) => Escaped(kind).to_string(),
        None => m.to_string(),
    };
    let state = &r["state"];
    let detail = ["description", "reason", "during"]
        .iter()
        .find_map(|k| state[k].as_str())
        .map(|d| format!(" ({})", Escaped(d)))
        .unwrap_or_default();
    format!(
        "{:<5} {:<11} {:<7} {what}{detail}",
        format!("#{}", r["id"]),
        text(&state["state"]),
        text(&r["priority"])
    )
}
