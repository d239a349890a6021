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
use crate::authority::Claim;
use crate::hal::RangeFinders;
use crate::planner::Goal;
use crate::pose::{Pose, wrap_angle};
use crate::range_fix::{
    FixBounds, FixInputs, Inconsistent, Observation, Rejected, SensorMount, SolveError, Wall,
    fix_from, predicted_range, reduce_readings,
};
use serde::{Deserialize, Serialize};
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, oneshot};
use tokio::task::JoinHandle;
use tokio::time::Instant;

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
    /// A stop (a pause, an e-stop, a take-over) ended the fix's turn: the fix did not fail, and the
    /// pose is what it was.
    #[error("interrupted: {0}")]
    Interrupted(String),
    #[error(transparent)]
    Solve(#[from] SolveError),
    #[error("fix rejected: {0}")]
    Inconsistent(#[from] Inconsistent),
    #[error("the relocaliser or the odometer is not running")]
    Stopped,
}

impl From<Rejected> for FixError {
    fn from(rejected: Rejected) -> Self {
        match rejected {
            Rejected::Solve(e) => FixError::Solve(e),
            Rejected::Inconsistent(e) => FixError::Inconsistent(e),
        }
    }
}

/// One ultrasonic reading a fix took, as the flight recorder writes it (`/ranges`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RangeReading {
    /// The fix attempt it belongs to (from 1, one per request that got to ranging).
    pub attempt: u64,
    /// The view's index in `views_rad`, and the turn from the reference heading that odometry
    /// measured there.
    pub view: usize,
    pub view_rad: f64,
    pub sensor: usize,
    pub mount: SensorMount,
    /// Its number among the sensor's readings at this view (from 0).
    pub reading: u32,
    /// The range, when the sensor answered in time.
    pub distance_mm: Option<f64>,
    /// Why there is no range: the sensor's error, or the read timeout.
    pub error: Option<String>,
}

/// A fix's inputs as the flight recorder writes them (`/relocaliser/inputs`): the readings'
/// reduction settings and what [`fix_from`] computes the fix from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FixAttempt {
    pub attempt: u64,
    pub prior: Prior,
    /// Readings wanted per sensor and view, and the outlier bound of their reduction.
    pub readings: u32,
    pub outlier_mm: f64,
    #[serde(flatten)]
    pub inputs: FixInputs,
}

/// What the relocaliser tells the flight recorder, as it happens: each reading, then the
/// inputs of the fix computed from them (the outcome follows as a [`FixEvent`]).
#[derive(Debug, Clone, PartialEq)]
pub enum RangeEvent {
    Reading { reading: RangeReading, at: Instant },
    Inputs(FixAttempt),
}

/// How many range events a slow subscriber may fall behind by before it misses some (it is
/// told how many): a fix of six views of four sensors at five readings each fits.
const RANGE_EVENTS: usize = 256;

/// What the relocaliser did, for the mode machine and the status stream.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "fix", rename_all = "kebab-case")]
pub enum FixEvent {
    Started,
    Succeeded(FixReport),
    /// No fix: the robot is lost.
    Failed {
        reason: String,
    },
    /// A stop ended the fix before it could decide: the pose is what it was.
    Interrupted {
        reason: String,
    },
}

/// What the fix is checked against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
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
    ranges: broadcast::Sender<RangeEvent>,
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

    /// Every range reading and every fix's inputs (for the flight recorder). Sent without
    /// waiting: a subscriber that falls behind misses events and is told how many.
    pub fn subscribe_ranges(&self) -> broadcast::Receiver<RangeEvent> {
        self.ranges.subscribe()
    }
}

pub fn spawn_relocaliser(
    config: RelocaliserConfig,
    mut rangers: Box<dyn RangeFinders>,
    navigator: Navigator,
) -> (RelocaliserHandle, JoinHandle<()>) {
    let (request_tx, mut requests) = mpsc::channel::<(Prior, Reply)>(4);
    let (events, _) = broadcast::channel(16);
    let (ranges, _) = broadcast::channel(RANGE_EVENTS);
    let unavailable = config.unavailable.clone();
    let publish = events.clone();
    let mut tell = Told {
        ranges: ranges.clone(),
        attempt: 0,
    };
    let task = tokio::spawn(async move {
        while let Some((prior, reply)) = requests.recv().await {
            let _ = publish.send(FixEvent::Started);
            tell.attempt += 1;
            // A fix someone asked for ("at home now") turns as that fix, under the authority's
            // permit for it; a home mission's fix turns as the missions.
            let navigator = match prior {
                Prior::Home => navigator.as_claim(Claim::FixPlan),
                Prior::Odometry => navigator.clone(),
            };
            let result = relocalise(&config, prior, rangers.as_mut(), &navigator, &tell).await;
            let _ = publish.send(match &result {
                Ok(report) => {
                    tracing::info!(before = %report.before, after = %report.after, "re-localised");
                    FixEvent::Succeeded(report.clone())
                }
                Err(FixError::Interrupted(reason)) => {
                    tracing::info!(%reason, "re-localisation interrupted");
                    FixEvent::Interrupted {
                        reason: reason.clone(),
                    }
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
            ranges,
            unavailable,
        },
        task,
    )
}

/// Where a fix tells what it reads: the range events' sender and the attempt under way.
struct Told {
    ranges: broadcast::Sender<RangeEvent>,
    attempt: u64,
}

impl Told {
    fn send(&self, event: RangeEvent) {
        // No subscriber (no recording): nobody to tell.
        let _ = self.ranges.send(event);
    }
}

/// Waits until the wheels have not moved for `settle` (up to ten settle times).
async fn settle(navigator: &Navigator, settle: Duration) -> Result<(), FixError> {
    if navigator.plans.motion().status().state != MotionState::Idle {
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
        .map_err(|e: MotionError| match e {
            MotionError::Revoked(why) | MotionError::NotPermitted(why) => {
                FixError::Interrupted(why)
            }
            e => FixError::Turn(e.to_string()),
        })
}

async fn relocalise(
    config: &RelocaliserConfig,
    prior: Prior,
    rangers: &mut dyn RangeFinders,
    navigator: &Navigator,
    tell: &Told,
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
    for (view_index, &view) in config.views_rad.iter().enumerate() {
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
            for reading in 0..config.readings {
                let (distance_mm, error, at) =
                    match tokio::time::timeout(config.read_timeout, rangers.read(sensor)).await {
                        Ok(Ok(range)) => {
                            readings.push(range.distance_mm);
                            (Some(range.distance_mm), None, range.taken_at)
                        }
                        Ok(Err(error)) => {
                            tracing::debug!(%error, sensor, "range reading lost");
                            (None, Some(error.to_string()), Instant::now())
                        }
                        Err(_) => {
                            tracing::debug!(sensor, "range reading timed out");
                            let why = format!("no answer within {:?}", config.read_timeout);
                            (None, Some(why), Instant::now())
                        }
                    };
                tell.send(RangeEvent::Reading {
                    reading: RangeReading {
                        attempt: tell.attempt,
                        view: view_index,
                        view_rad,
                        sensor,
                        mount: *mount,
                        reading,
                        distance_mm,
                        error,
                    },
                    at,
                });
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
    let inputs = FixInputs {
        walls: config.walls,
        observations,
        believed,
        reference,
        // The robot may have moved a little since the reference (turning back): the fix
        // carries that over.
        now: navigator.odometer.pose(),
        bounds: config.bounds,
    };
    tell.send(RangeEvent::Inputs(FixAttempt {
        attempt: tell.attempt,
        prior,
        readings: config.readings,
        outlier_mm: config.outlier_mm,
        inputs: inputs.clone(),
    }));
    let fixed = fix_from(&inputs)?;
    let (after, now) = (fixed.after, inputs.now);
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
        observations: inputs.observations.len(),
        max_residual_mm: fixed.max_residual_mm,
    })
}
