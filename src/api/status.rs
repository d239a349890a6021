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
use bedside_runtime::actors::motion::MotionState;
use bedside_runtime::pose::Pose;
use bedside_runtime::timing::TimingSnapshot;
use futures_util::Stream;
use serde::Serialize;
use std::convert::Infallible;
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

/// What the robot is doing, in one word, most pressing first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// A fault is latched: the motors are stopped until it is reset.
    Faulted,
    /// A mission is driving.
    Driving,
    /// A mission is active but not driving (waiting for a load, say).
    Working,
    /// The queue is paused (by request, after a failure, or with the position unknown).
    Paused,
    Idle,
}

/// The mode from the parts of the status.
pub fn mode(faulted: bool, motion: MotionState, active: bool, paused: bool) -> Mode {
    match (faulted, motion, active, paused) {
        (true, ..) => Mode::Faulted,
        (_, MotionState::Running { .. }, ..) => Mode::Driving,
        (_, _, true, _) => Mode::Working,
        (_, _, _, true) => Mode::Paused,
        _ => Mode::Idle,
    }
}

/// Everything a dashboard shows at a glance.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Status {
    pub mode: Mode,
    /// Who drives: the missions, nobody (lost), the joystick, or stopped on a fault.
    pub control: bedside_runtime::mode::Mode,
    /// Odometry's pose.
    pub pose: PoseView,
    pub distance_since_fix_mm: f64,
    pub queue: QueueState,
    pub motion: MotionState,
    /// Wheel speeds measured from the last two counter samples.
    pub wheel_speed_mm_s: WheelPair<f64>,
    /// The drive commands last written, as fractions of full drive.
    pub command: WheelPair<f64>,
    pub fault: Option<Fault>,
    pub active: Option<MissionRecord>,
    pub queued: usize,
    /// The control loop's timing since the start: lateness, sample → command latency, overruns.
    pub timing: TimingSnapshot,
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
    Ok(Status {
        mode: mode(
            fault.is_some(),
            motion.state,
            active.is_some(),
            matches!(queue, QueueState::Paused { .. }),
        ),
        control: api.modes.mode(),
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
    })
}

pub async fn status(State(api): State<ApiState>) -> Result<Json<Status>, ApiError> {
    Ok(Json(snapshot(&api).await?))
}

/// Pose changes arrive with every sample; a status event goes out at most this often.
const STATUS_EVERY: Duration = Duration::from_millis(200);

struct Feed {
    api: ApiState,
    missions: broadcast::Receiver<MissionEvent>,
    pose: watch::Receiver<bedside_runtime::actors::odometer::PoseEstimate>,
    queue: watch::Receiver<QueueState>,
    safety: watch::Receiver<bedside_runtime::actors::Safety>,
    next_status: Instant,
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
            return self.status_event().await;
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
                    return self.status_event().await;
                }
                changed = self.queue.changed() => {
                    changed.ok()?;
                    self.queue.borrow_and_update();
                    return self.status_event().await;
                }
                changed = self.safety.changed() => {
                    changed.ok()?;
                    self.safety.borrow_and_update();
                    return self.status_event().await;
                }
            }
        }
    }

    async fn status_event(&mut self) -> Option<Event> {
        self.next_status = Instant::now() + STATUS_EVERY;
        let status = snapshot(&self.api).await.ok()?;
        Event::default().event("status").json_data(&status).ok()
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
        safety: api.watchdog.subscribe(),
        next_status: Instant::now(),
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
        assert_eq!(mode(true, running, true, false), Mode::Faulted);
        assert_eq!(mode(false, running, true, true), Mode::Driving);
        assert_eq!(mode(false, MotionState::Idle, true, false), Mode::Working);
        assert_eq!(mode(false, MotionState::Idle, false, true), Mode::Paused);
        assert_eq!(mode(false, MotionState::Idle, false, false), Mode::Idle);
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
        };
        let v = wheel_speeds(&s(1, 100, 100, 0), &s(2, 110, 95, 50), 2.0);
        assert_eq!(v, WheelPair::new(400.0, -200.0));
        assert_eq!(
            wheel_speeds(&s(1, 0, 0, 50), &s(2, 10, 10, 50), 2.0),
            WheelPair::splat(0.0)
        );
    }
}
