//! `GET /status` and the `GET /status/stream` server-sent events for a dashboard.

use super::ApiState;
use super::error::ApiError;
use axum::Json;
use axum::extract::State;
use axum::response::sse::{Event, KeepAlive, Sse};
use bedside_mission::{MissionEvent, MissionRecord, MissionState, QueueState};
use bedside_runtime::WheelPair;
use bedside_runtime::actors::Fault;
use bedside_runtime::actors::Sample;
use bedside_runtime::actors::authority::AuthorityView;
use bedside_runtime::actors::motion::MotionState;
use bedside_runtime::authority::{Latch, Lease, Mover, PoseTrust};
use bedside_runtime::pose::Pose;
use bedside_runtime::timing::TimingSnapshot;
use futures_util::Stream;
use serde::Serialize;
use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{OwnedSemaphorePermit, broadcast, watch};
use tokio::time::Instant;

/// A pose as people read it (degrees).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PoseView {
    pub x_mm: f64,
    pub y_mm: f64,
    pub heading_deg: f64,
}

impl From<Pose> for PoseView {
    fn from(p: Pose) -> Self {
        PoseView {
            x_mm: p.x_mm,
            y_mm: p.y_mm,
            heading_deg: p.heading_deg(),
        }
    }
}

/// What the robot is doing, in one word, most pressing first. The one word hides what else
/// holds: `conditions` lists all of it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// An e-stop or a protective stop is latched: the motors are stopped until it is reset.
    Faulted,
    /// The pose is not trusted: nothing moves by itself until it is fixed or confirmed.
    Lost,
    /// A mission is driving.
    Driving,
    /// A mission is active but not driving (waiting for a load, say).
    Working,
    /// The queue is paused (by request, after a failure, or with the position unknown).
    Paused,
    Idle,
}

/// The parts of the status the one-word mode is chosen from.
#[derive(Debug, Clone, Copy)]
pub struct ModeParts {
    pub faulted: bool,
    pub lost: bool,
    pub motion: MotionState,
    pub active: bool,
    pub paused: bool,
}

/// The mode from the parts of the status, most pressing first.
pub fn mode(parts: ModeParts) -> Mode {
    if parts.faulted {
        Mode::Faulted
    } else if matches!(parts.motion, MotionState::Running { .. }) {
        // Driving (a joystick while lost, say) is what someone beside the robot must know.
        Mode::Driving
    } else if parts.lost {
        Mode::Lost
    } else if parts.active {
        Mode::Working
    } else if parts.paused {
        Mode::Paused
    } else {
        Mode::Idle
    }
}

/// One condition that holds now. Several hold at once — a stop, a lost pose and a pause, say —
/// and each is listed, so none hides behind another.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "condition", rename_all = "kebab-case")]
pub enum Condition {
    /// An e-stop is latched (reset with `POST /faults/reset`, then resume).
    EStopped { reason: String, by: String },
    /// A protective stop is latched (reset once its cause is gone, or resume).
    Faulted { fault: String },
    /// The pose is not trusted.
    Lost { reason: String },
    /// The joystick has control.
    Manual,
    /// A home fix is being taken.
    Relocalising,
    /// The missions are held: by a pause (`cause: pause`, lifted by a resume, kept across a
    /// restart) or waiting for a person after a stop, a take-over or a restart (`cause: waiting`).
    Paused { cause: PauseCause, reason: String },
}

/// Why the missions are held, in [`Condition::Paused`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PauseCause {
    Pause,
    Waiting,
}

/// Every condition that holds, from the motion authority's view.
pub fn conditions(view: &AuthorityView) -> Vec<Condition> {
    let mut out = Vec::new();
    if let Some(e) = &view.estop {
        out.push(Condition::EStopped {
            reason: e.reason.clone(),
            by: e.by.clone(),
        });
    }
    if let Some(p) = &view.protective {
        out.push(Condition::Faulted {
            fault: p.latch.reason.clone(),
        });
    }
    if let PoseTrust::Unknown { reason, .. } = &view.pose {
        out.push(Condition::Lost {
            reason: reason.clone(),
        });
    }
    if view.manual {
        out.push(Condition::Manual);
    }
    if view.relocalising {
        out.push(Condition::Relocalising);
    }
    if let Some(p) = &view.pause {
        out.push(Condition::Paused {
            cause: PauseCause::Pause,
            reason: p.reason.clone(),
        });
    }
    if let Some(w) = &view.waiting {
        out.push(Condition::Paused {
            cause: PauseCause::Waiting,
            reason: format!("{w}: resume to go on"),
        });
    }
    out
}

/// Whether the pose is known, since when and by what.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Position {
    /// `unknown`, `confirmed` (someone said where it is, or the start pose) or `fixed` (a home
    /// re-localisation measured it).
    pub state: &'static str,
    /// Wall-clock ms since the Unix epoch.
    pub since_ms: u64,
    pub by: String,
}

impl From<&AuthorityView> for Position {
    fn from(view: &AuthorityView) -> Self {
        let since_ms = view.pose_since_ms;
        match &view.pose {
            PoseTrust::Unknown { reason, .. } => Position {
                state: "unknown",
                since_ms,
                by: reason.clone(),
            },
            PoseTrust::Trusted { by } => Position {
                state: if by == "the home fix" {
                    "fixed"
                } else {
                    "confirmed"
                },
                since_ms,
                by: by.clone(),
            },
        }
    }
}

/// The stops and who may move, as the motion authority holds them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stops {
    pub estop: Option<Latch>,
    pub protective: Option<Latch>,
    pub pause: Option<Latch>,
    /// Why the missions wait for a person's resume (`null`: they do not).
    pub waiting: Option<String>,
    /// Why the missions do not move now (`null`: they may).
    pub missions_held_by: Option<String>,
    /// Who may command motion now.
    pub mover: Mover,
    /// The manual lease: who holds it, and whether the dead-man is down.
    pub lease: Option<Lease>,
}

impl From<&AuthorityView> for Stops {
    fn from(view: &AuthorityView) -> Self {
        Stops {
            estop: view.estop.clone(),
            protective: view.protective.as_ref().map(|p| p.latch.clone()),
            pause: view.pause.clone(),
            waiting: view.waiting.clone(),
            missions_held_by: view.missions_held_by.clone(),
            mover: view.permit.mover.clone(),
            lease: view.lease.clone(),
        }
    }
}

/// Everything a dashboard shows at a glance.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Status {
    /// The most pressing condition in one word.
    pub mode: Mode,
    /// Every condition that holds now (empty: all well), most pressing first.
    pub conditions: Vec<Condition>,
    /// Who drives: the missions, nobody (lost), the joystick, or stopped on a fault.
    pub control: bedside_runtime::mode::Mode,
    /// The stops, and who may move ([the stops](../stops.md)).
    pub stops: Stops,
    /// Whether the pose is known (unknown, confirmed or fixed), and by what.
    pub position: Position,
    /// Odometry's pose.
    pub pose: PoseView,
    pub distance_since_fix_mm: f64,
    pub queue: QueueState,
    pub motion: MotionState,
    /// Wheel speeds measured from the last two counter samples.
    pub wheel_speed_mm_s: WheelPair<f64>,
    /// The drive commands last written, as fractions of full drive.
    pub command: WheelPair<f64>,
    /// The watchdog's latched fault (also a protective stop in `stops`).
    pub fault: Option<Fault>,
    pub active: Option<MissionRecord>,
    pub queued: usize,
    /// The control loop's timing since the start: lateness, sample → command latency, overruns.
    pub timing: TimingSnapshot,
    /// What `bedside listen` last heard and did with it; none until it reports.
    pub voice: Option<super::voice::VoiceReport>,
}

/// Wheel speeds between two samples; zero for samples with no time between them.
pub fn wheel_speeds(prev: &Sample, cur: &Sample, mm_per_pulse: f64) -> WheelPair<f64> {
    let dt = cur
        .taken_at
        .saturating_duration_since(prev.taken_at)
        .as_secs_f64();
    if dt <= 0.0 {
        return WheelPair::splat(0.0);
    }
    cur.counts
        .since(prev.counts)
        .map(|pulses| pulses as f64 * mm_per_pulse / dt)
}

/// Keeps the latest wheel speeds from the sampler (a task that only moves data).
pub fn track_speeds(
    mut samples: watch::Receiver<Option<Sample>>,
    mm_per_pulse: f64,
) -> watch::Receiver<WheelPair<f64>> {
    let (tx, rx) = watch::channel(WheelPair::splat(0.0));
    tokio::spawn(async move {
        let mut prev: Option<Sample> = None;
        while samples.changed().await.is_ok() {
            let Some(cur) = *samples.borrow_and_update() else {
                continue;
            };
            if let Some(p) = prev
                && tx.send(wheel_speeds(&p, &cur, mm_per_pulse)).is_err()
            {
                break;
            }
            prev = Some(cur);
        }
    });
    rx
}

pub async fn snapshot(api: &ApiState) -> Result<Status, ApiError> {
    let missions = api.missions.list().await?;
    let estimate = api.odometer.estimate();
    let motion = api.motion.status();
    let fault = api.watchdog.safety().fault().cloned();
    let active = missions
        .iter()
        .find(|r| matches!(r.state, MissionState::Active { .. }))
        .cloned();
    let queue = api.missions.state();
    let view = api.authority.view();
    let conditions = conditions(&view);
    Ok(Status {
        mode: mode(ModeParts {
            faulted: view.estop.is_some() || view.protective.is_some(),
            lost: matches!(view.pose, PoseTrust::Unknown { .. }),
            motion: motion.state,
            active: active.is_some(),
            paused: matches!(queue, QueueState::Paused { .. }),
        }),
        conditions,
        control: view.control.clone(),
        stops: Stops::from(&view),
        position: Position::from(&view),
        pose: estimate.pose.into(),
        distance_since_fix_mm: estimate.distance_since_fix_mm,
        queue,
        motion: motion.state,
        wheel_speed_mm_s: *api.speeds.borrow(),
        command: motion.command.map(|c| c.fraction()),
        fault,
        active,
        queued: missions
            .iter()
            .filter(|r| r.state == MissionState::Queued)
            .count(),
        timing: api.timing.snapshot(),
        voice: super::voice::last(api),
    })
}

pub async fn status(State(api): State<ApiState>) -> Result<Json<Status>, ApiError> {
    Ok(Json(snapshot(&api).await?))
}

/// Pose changes arrive with every sample; a status event goes out at most this often: 10 Hz,
/// what the web app's live map needs to follow the robot smoothly.
const STATUS_EVERY: Duration = Duration::from_millis(100);

/// With nothing changing, a status event still goes out this often: a page tells a live
/// stream from a dead one by these (SSE's keep-alive comments never reach a page's script), and
/// says "disconnected" when none has come for a few of them (the issue asks within 2 s).
const HEARTBEAT: Duration = Duration::from_millis(500);

struct Feed {
    api: ApiState,
    missions: broadcast::Receiver<MissionEvent>,
    pose: watch::Receiver<bedside_runtime::actors::odometer::PoseEstimate>,
    queue: watch::Receiver<QueueState>,
    authority: watch::Receiver<AuthorityView>,
    next_status: Instant,
    /// When the last status event went out (the heartbeat counts from it).
    last_status: Instant,
    started: bool,
    /// This stream's place under `api.max_status_streams`, given back when the stream ends.
    _slot: OwnedSemaphorePermit,
}

impl Feed {
    /// The next event: a mission event as it happens, or a status snapshot when the pose, the
    /// queue or the safety state changed (rate-limited). `None` ends the stream.
    async fn next(&mut self) -> Option<Event> {
        if !self.started {
            self.started = true;
            return self.status_event(false).await;
        }
        loop {
            tokio::select! {
                event = self.missions.recv() => match event {
                    Ok(event) => {
                        match Event::default().event("mission").json_data(&event) {
                            Ok(e) => return Some(e),
                            Err(e) => tracing::warn!(error = %e, "cannot encode a mission event"),
                        }
                    }
                    Err(broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(broadcast::error::RecvError::Closed) => return None,
                },
                changed = self.pose.changed() => {
                    changed.ok()?;
                    tokio::time::sleep_until(self.next_status).await;
                    self.pose.borrow_and_update();
                    return self.status_event(true).await;
                }
                changed = self.queue.changed() => {
                    changed.ok()?;
                    self.queue.borrow_and_update();
                    return self.status_event(false).await;
                }
                changed = self.authority.changed() => {
                    changed.ok()?;
                    self.authority.borrow_and_update();
                    return self.status_event(false).await;
                }
                () = tokio::time::sleep_until(self.last_status + HEARTBEAT) => {
                    return self.status_event(true).await;
                }
            }
        }
    }

    /// A status event: `shared` takes one another stream made for the same sample (a pose
    /// change or a heartbeat); a queue or safety change is always taken afresh, so that no
    /// stream shows the state from before it.
    async fn status_event(&mut self, shared: bool) -> Option<Event> {
        let now = Instant::now();
        self.next_status = now + STATUS_EVERY;
        self.last_status = now;
        let json = match self.api.shared_status.recent(now).filter(|_| shared) {
            Some(json) => json,
            None => {
                let status = snapshot(&self.api).await.ok()?;
                let json: Arc<str> = serde_json::to_string(&status).ok()?.into();
                self.api.shared_status.keep(Instant::now(), json.clone());
                json
            }
        };
        Some(Event::default().event("status").data(&*json))
    }
}

/// How close in time two streams' status events may share one snapshot: well within one
/// sample period, so a shared one is of the same sample.
const SHARE_WITHIN: Duration = Duration::from_millis(20);

/// The last status serialised, shared by the streams woken by the same sample: ten open pages
/// then cost one snapshot (a round trip to the mission queue, the JSON) per sample, not ten.
#[derive(Debug, Default)]
pub struct SharedStatus {
    last: std::sync::Mutex<Option<(Instant, Arc<str>)>>,
}

impl SharedStatus {
    fn recent(&self, now: Instant) -> Option<Arc<str>> {
        let last = self.last.lock().ok()?;
        last.as_ref()
            .filter(|(at, _)| now.saturating_duration_since(*at) <= SHARE_WITHIN)
            .map(|(_, json)| json.clone())
    }

    fn keep(&self, at: Instant, json: Arc<str>) {
        if let Ok(mut last) = self.last.lock() {
            *last = Some((at, json));
        }
    }
}

pub async fn stream(
    State(api): State<ApiState>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    let slot = api
        .status_streams
        .clone()
        .try_acquire_owned()
        .map_err(|_| {
            ApiError::new(
                axum::http::StatusCode::SERVICE_UNAVAILABLE,
                "as many status streams are open as api.max_status_streams allows; try again later",
            )
        })?;
    let feed = Feed {
        _slot: slot,
        missions: api.missions.subscribe(),
        pose: api.odometer.subscribe(),
        queue: api.missions.subscribe_state(),
        authority: api.authority.subscribe(),
        next_status: Instant::now(),
        last_status: Instant::now(),
        started: false,
        api,
    };
    let events = futures_util::stream::unfold(feed, |mut feed| async move {
        feed.next().await.map(|e| (Ok(e), feed))
    });
    Ok(Sse::new(events).keep_alive(KeepAlive::default()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mode_names_the_most_pressing_state() {
        let running = MotionState::Running { segment: 0, of: 3 };
        let parts = |faulted, lost, motion, active, paused| ModeParts {
            faulted,
            lost,
            motion,
            active,
            paused,
        };
        let idle = MotionState::Idle;
        assert_eq!(mode(parts(true, true, running, true, true)), Mode::Faulted);
        assert_eq!(mode(parts(false, true, running, true, true)), Mode::Driving);
        assert_eq!(mode(parts(false, true, idle, true, true)), Mode::Lost);
        assert_eq!(mode(parts(false, false, idle, true, false)), Mode::Working);
        assert_eq!(mode(parts(false, false, idle, false, true)), Mode::Paused);
        assert_eq!(mode(parts(false, false, idle, false, false)), Mode::Idle);
    }

    /// Issue 14 item 13: a stop, a lost pose and a pause all show, none behind another.
    #[test]
    fn every_condition_that_holds_is_listed() {
        use bedside_runtime::authority::{Event, MotionAuthority, StopStyle};
        let mut a = MotionAuthority::new();
        let mut on = |e| a.on(e, 0).unwrap();
        on(Event::Pause {
            reason: "patient asleep".into(),
            by: "a nurse".into(),
        });
        on(Event::FixFailed {
            reason: "ranges disagree".into(),
        });
        on(Event::EStop {
            reason: "STOP".into(),
            by: "the patient's screen".into(),
        });
        on(Event::Protective {
            reason: "bumper closed".into(),
            by: "the watchdog".into(),
            style: StopStyle::Now,
            contact: None,
        });
        let listed = conditions(&AuthorityView::of(&a));
        assert_eq!(
            listed[..4],
            [
                Condition::EStopped {
                    reason: "STOP".into(),
                    by: "the patient's screen".into()
                },
                Condition::Faulted {
                    fault: "bumper closed".into()
                },
                Condition::Lost {
                    reason: "ranges disagree".into()
                },
                Condition::Paused {
                    cause: PauseCause::Pause,
                    reason: "patient asleep".into()
                },
            ]
        );
        assert!(matches!(
            listed[4],
            Condition::Paused {
                cause: PauseCause::Waiting,
                ..
            }
        ));
        assert!(conditions(&AuthorityView::of(&MotionAuthority::new())).is_empty());
    }

    #[test]
    fn a_status_is_shared_only_within_a_sample() {
        let shared = SharedStatus::default();
        let t0 = Instant::now();
        assert!(shared.recent(t0).is_none());
        shared.keep(t0, Arc::from("{}"));
        assert_eq!(shared.recent(t0 + SHARE_WITHIN).as_deref(), Some("{}"));
        assert!(
            shared
                .recent(t0 + SHARE_WITHIN + Duration::from_millis(1))
                .is_none()
        );
    }

    #[test]
    fn speeds_come_from_the_count_difference_over_the_time_between_samples() {
        let t0 = Instant::now();
        let s = |seq, l, r, ms| Sample {
            seq,
            counts: WheelPair::new(l, r),
            taken_at: t0 + Duration::from_millis(ms),
            since_previous: Duration::from_millis(50),
            missed_ticks: 0,
            speed_bound_mm_s: 0.0,
        };
        let v = wheel_speeds(&s(1, 100, 100, 0), &s(2, 110, 95, 50), 2.0);
        assert_eq!(v, WheelPair::new(400.0, -200.0));
        assert_eq!(
            wheel_speeds(&s(1, 0, 0, 50), &s(2, 10, 10, 50), 2.0),
            WheelPair::splat(0.0)
        );
    }
}
