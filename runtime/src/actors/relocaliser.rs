//! The home re-localisation actor: at rest in the home corner, takes ultrasonic ranges to the two
//! walls, computes the pose with [`crate::range_fix`], checks it, and sends the fix to the
//! odometer. Ranging runs here, off the control path: a sensor that never answers costs this
//! task its read timeout and nothing else.
//!
//! With several views (a robot with one sensor), it turns on the spot to each view through the
//! navigator — an ordinary turn, watched by the watchdog — and back to the heading it started
//! from.

use crate::actors::motion::{MotionError, MotionState};
use crate::actors::navigator::Navigator;
use crate::hal::RangeFinders;
use crate::planner::Goal;
use crate::pose::{Pose, wrap_angle};
use crate::range_fix::{
    FixBounds, Inconsistent, Observation, SensorMount, SolveError, Wall, check_fix,
    predicted_range, reduce_readings, solve,
};
use serde::Serialize;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, oneshot};
use tokio::task::JoinHandle;

/// How re-localisation is done.
#[derive(Debug, Clone)]
pub struct RelocaliserConfig {
    /// The home pose: the prior when someone says the robot is at home.
    pub home: Pose,
    pub walls: [Wall; 2],
    pub sensors: Vec<SensorMount>,
    pub views_rad: Vec<f64>,
    pub readings: u32,
    pub outlier_mm: f64,
    pub bounds: FixBounds,
    pub read_timeout: Duration,
    pub settle: Duration,
    pub max_range_mm: f64,
    /// Why no fix from these range finders can be trusted, if so: none are configured, or they
    /// are the simulator's on a robot whose motors do not move the simulated world (its ranges
    /// would always "fix" the pose to the simulated home). Then every request is refused with
    /// this reason, without turning or taking a range: nothing is faked.
    pub unavailable: Option<String>,
}

/// A fix that was applied.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FixReport {
    /// The odometry pose the fix replaced, and the pose it was replaced with.
    pub before: Pose,
    pub after: Pose,
    pub observations: usize,
    pub max_residual_mm: f64,
}

/// Why there is no fix. Any of these leaves the robot lost.
#[derive(Debug, Clone, PartialEq, thiserror::Error, Serialize)]
#[serde(tag = "error", rename_all = "kebab-case")]
pub enum FixError {
    #[error("the robot is not at rest")]
    NotAtRest,
    #[error("no range finders are configured")]
    NoRangeFinders,
    #[error("the home fix is unavailable: {0}")]
    Unavailable(String),
    /// The motion error as text: `FixError` is serialised for the status stream and
    /// `MotionError` has no serialised form.
    #[error("turning to a view failed: {0}")]
    Turn(String),
    #[error(transparent)]
    Solve(#[from] SolveError),
    #[error("fix rejected: {0}")]
    Inconsistent(#[from] Inconsistent),
    #[error("the relocaliser or the odometer is not running")]
    Stopped,
}

/// What the relocaliser did, for the mode machine and the status stream.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "fix", rename_all = "kebab-case")]
pub enum FixEvent {
    Started,
    Succeeded(FixReport),
    Failed { reason: String },
}

/// What the fix is checked against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Prior {
    /// The odometry pose (a home mission: the robot drove home and believes it is there).
    Odometry,
    /// The home pose (someone says the robot is at home now: odometry may be anything).
    Home,
}

type Reply = oneshot::Sender<Result<FixReport, FixError>>;

#[derive(Debug, Clone)]
pub struct RelocaliserHandle {
    requests: mpsc::Sender<(Prior, Reply)>,
    events: broadcast::Sender<FixEvent>,
    unavailable: Option<String>,
}

impl RelocaliserHandle {
    /// Why this robot cannot fix its pose at home, if it cannot
    /// ([`RelocaliserConfig::unavailable`]).
    pub fn unavailable(&self) -> Option<&str> {
        self.unavailable.as_deref()
    }

    /// Takes ranges and fixes the pose, checked against `prior`. Dropping the future does not
    /// stop a fix under way. Refused at once, with no fix event (so nobody is made lost by
    /// it), when the fix is [unavailable](RelocaliserHandle::unavailable).
    pub async fn relocalise(&self, prior: Prior) -> Result<FixReport, FixError> {
        if let Some(reason) = &self.unavailable {
            return Err(FixError::Unavailable(reason.clone()));
        }
        let (reply, rx) = oneshot::channel();
        self.requests
            .send((prior, reply))
            .await
            .map_err(|_| FixError::Stopped)?;
        rx.await.map_err(|_| FixError::Stopped)?
    }

    pub fn subscribe(&self) -> broadcast::Receiver<FixEvent> {
        self.events.subscribe()
    }
}

pub fn spawn_relocaliser(
    config: RelocaliserConfig,
    mut rangers: Box<dyn RangeFinders>,
    navigator: Navigator,
) -> (RelocaliserHandle, JoinHandle<()>) {
    let (request_tx, mut requests) = mpsc::channel::<(Prior, Reply)>(4);
    let (events, _) = broadcast::channel(16);
    let unavailable = config.unavailable.clone();
    let publish = events.clone();
    let task = tokio::spawn(async move {
        while let Some((prior, reply)) = requests.recv().await {
            let _ = publish.send(FixEvent::Started);
            let result = relocalise(&config, prior, rangers.as_mut(), &navigator).await;
            let _ = publish.send(match &result {
                Ok(report) => {
                    tracing::info!(before = %report.before, after = %report.after, "re-localised");
                    FixEvent::Succeeded(report.clone())
                }
                Err(error) => {
                    tracing::warn!(%error, "re-localisation failed: lost");
                    FixEvent::Failed {
                        reason: error.to_string(),
                    }
                }
            });
            let _ = reply.send(result);
        }
    });
    (
        RelocaliserHandle {
            requests: request_tx,
            events,
            unavailable,
        },
        task,
    )
}

/// Waits until the wheels have not moved for `settle` (up to ten settle times).
async fn settle(navigator: &Navigator, settle: Duration) -> Result<(), FixError> {
    if navigator.motion.status().state != MotionState::Idle {
        return Err(FixError::NotAtRest);
    }
    let mut estimate = navigator.odometer.subscribe();
    for _ in 0..10 {
        let before = estimate.borrow_and_update().pose;
        tokio::time::sleep(settle).await;
        if estimate.borrow().pose == before {
            return Ok(());
        }
    }
    Err(FixError::NotAtRest)
}

async fn turn_to(navigator: &Navigator, heading_rad: f64) -> Result<(), FixError> {
    let pose = navigator.odometer.pose();
    if wrap_angle(pose.heading_rad - heading_rad).abs() < 1e-4 {
        return Ok(());
    }
    let goal = Goal {
        x_mm: pose.x_mm,
        y_mm: pose.y_mm,
        heading_rad: Some(heading_rad),
    };
    navigator
        .drive(std::slice::from_ref(&goal))
        .await
        .map(|_| ())
        .map_err(|e: MotionError| FixError::Turn(e.to_string()))
}

async fn relocalise(
    config: &RelocaliserConfig,
    prior: Prior,
    rangers: &mut dyn RangeFinders,
    navigator: &Navigator,
) -> Result<FixReport, FixError> {
    let count = rangers.sensor_count().min(config.sensors.len());
    if count == 0 {
        return Err(FixError::NoRangeFinders);
    }
    settle(navigator, config.settle).await?;
    let reference = navigator.odometer.pose();
    // Where the robot is believed to be: the odometry pose, or the home pose when someone says
    // it is at home. Views are rotations measured by odometry either way.
    let believed = match prior {
        Prior::Odometry => reference,
        Prior::Home => Pose {
            heading_rad: config.home.heading_rad,
            ..config.home
        },
    };
    let mut observations = Vec::new();
    for &view in &config.views_rad {
        turn_to(navigator, reference.heading_rad + view).await?;
        settle(navigator, config.settle).await?;
        let at = navigator.odometer.pose();
        let view_rad = wrap_angle(at.heading_rad - reference.heading_rad);
        for (sensor, mount) in config.sensors.iter().enumerate().take(count) {
            // A sensor whose ray misses the corner's walls from here has nothing to say.
            let expected = predicted_range(&config.walls, &believed, mount, view_rad);
            if expected.is_none_or(|d| d > config.max_range_mm) {
                continue;
            }
            let mut readings = Vec::new();
            for _ in 0..config.readings {
                match tokio::time::timeout(config.read_timeout, rangers.read(sensor)).await {
                    Ok(Ok(range)) => readings.push(range.distance_mm),
                    Ok(Err(error)) => tracing::debug!(%error, sensor, "range reading lost"),
                    Err(_) => tracing::debug!(sensor, "range reading timed out"),
                }
            }
            match reduce_readings(&readings, config.readings as usize, config.outlier_mm) {
                Ok(range_mm) => observations.push(Observation {
                    sensor: *mount,
                    view_rad,
                    range_mm,
                }),
                Err(error) => tracing::warn!(%error, sensor, "range finder left out"),
            }
        }
    }
    turn_to(navigator, reference.heading_rad).await?;
    let solution = solve(&config.walls, &observations, believed)?;
    check_fix(&solution, &believed, &config.bounds)?;
    // The robot may have moved a little since the reference (turning back): carry that over.
    let now = navigator.odometer.pose();
    let after = Pose::new(
        solution.pose.x_mm + (now.x_mm - reference.x_mm),
        solution.pose.y_mm + (now.y_mm - reference.y_mm),
        solution.pose.heading_rad + wrap_angle(now.heading_rad - reference.heading_rad),
    );
    let mut estimate = navigator.odometer.subscribe();
    estimate.borrow_and_update();
    navigator
        .odometer
        .fix(after)
        .await
        .map_err(|_| FixError::Stopped)?;
    // Whoever plans next must start from the fix: wait until the odometer has published it.
    let applied = estimate
        .wait_for(|e| e.distance_since_fix_mm == 0.0 && (e.pose.x_mm - after.x_mm).abs() < 1e-6);
    if !matches!(
        tokio::time::timeout(Duration::from_secs(1), applied).await,
        Ok(Ok(_))
    ) {
        return Err(FixError::Stopped);
    }
    Ok(FixReport {
        before: now,
        after,
        observations: observations.len(),
        max_residual_mm: solution.max_residual_mm(),
    })
}
