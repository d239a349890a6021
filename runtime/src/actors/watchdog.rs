//! The collision watchdog: latches a fault — and so stops the motors through the motion actor —
//! when a bumper closes, when any actor reports a backend error, or when samples stop arriving.
//!
//! Other actors detect the faults they are placed to see — the sampler a failing or implausible
//! counter read, the motion actor a stalled wheel or a silent drive — and report them here.
//!
//! A latched fault is cleared only by an explicit [`WatchdogHandle::reset`], and not while its
//! cause is still present (a bumper still closed, samples still missing, a condition another
//! actor still observes).

use super::{Condition, Fault, FaultReporter, Safety, Sample};
use crate::hal::{BumperState, Bumpers};
use std::time::Duration;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::task::JoinHandle;
use tokio::time::Instant;

/// Why a reset was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ResetRefused {
    #[error("the cause is still present: {0}")]
    CauseStillPresent(Fault),
    #[error("the watchdog is not running")]
    Stopped,
}

enum Request {
    Reset(oneshot::Sender<Result<(), ResetRefused>>),
}

#[derive(Debug, Clone)]
pub struct WatchdogHandle {
    safety: watch::Receiver<Safety>,
    reporter: FaultReporter,
    requests: mpsc::Sender<Request>,
}

impl std::fmt::Debug for Request {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Reset")
    }
}

impl WatchdogHandle {
    pub fn safety(&self) -> Safety {
        self.safety.borrow().clone()
    }

    pub fn subscribe(&self) -> watch::Receiver<Safety> {
        self.safety.clone()
    }

    /// For actors and backends that detect a fault themselves.
    pub fn reporter(&self) -> FaultReporter {
        self.reporter.clone()
    }

    /// Latches an emergency stop (API, CLI, shutdown).
    pub fn emergency_stop(&self, reason: impl Into<String>) {
        self.reporter.report(Fault::EmergencyStop {
            reason: reason.into(),
        });
    }

    /// Clears a latched fault if its cause has gone.
    pub async fn reset(&self) -> Result<(), ResetRefused> {
        let (tx, rx) = oneshot::channel();
        self.requests
            .send(Request::Reset(tx))
            .await
            .map_err(|_| ResetRefused::Stopped)?;
        rx.await.map_err(|_| ResetRefused::Stopped)?
    }
}

/// When samples count as stale.
#[derive(Debug, Clone, Copy)]
pub struct WatchdogConfig {
    pub stale_after: Duration,
}

/// `conditions`: the causes other actors observe (the sampler's counters, the motion actor's
/// drives), consulted before a reset.
/// How stale the samples are: the time since the last one, or the gap before it if longer.
fn sample_age(last_sample_at: Instant, last_gap: Duration) -> Duration {
    Instant::now()
        .saturating_duration_since(last_sample_at)
        .max(last_gap)
}

pub fn spawn_watchdog(
    config: WatchdogConfig,
    mut bumpers: Box<dyn Bumpers>,
    mut samples: watch::Receiver<Option<Sample>>,
    conditions: Vec<watch::Receiver<Condition>>,
) -> (WatchdogHandle, JoinHandle<()>) {
    let (safety_tx, safety_rx) = watch::channel(Safety::Clear);
    let (fault_tx, mut fault_rx) = mpsc::channel::<Fault>(16);
    let (request_tx, mut request_rx) = mpsc::channel::<Request>(4);
    let task = tokio::spawn(async move {
        let latch = |fault: Fault| {
            safety_tx.send_if_modified(|safety| {
                if matches!(safety, Safety::Clear) {
                    tracing::error!(%fault, "fault latched: stopping");
                    *safety = Safety::Faulted {
                        fault,
                        since: Instant::now(),
                    };
                    true
                } else {
                    tracing::warn!(%fault, "further fault while already stopped");
                    false
                }
            });
        };
        let mut bumper_state = match bumpers.state().await {
            Ok(state) => state,
            Err(error) => {
                latch(Fault::Backend(error));
                BumperState::default()
            }
        };
        if bumper_state.any_closed() {
            latch(Fault::Bumper {
                switches: bumper_state,
            });
        }
        let mut last_sample_at = Instant::now();
        // The gap before the latest sample: a sampler that delivers, but late every time, is
        // still stale even just after a sample arrived.
        let mut last_gap = Duration::ZERO;
        // Re-armed after each stale report so a dead sampler does not spin this loop.
        // One timer, moved on each sample rather than made anew every loop: the watchdog wakes
        // once per sample and this is on that path.
        let stale_check = tokio::time::sleep_until(last_sample_at + config.stale_after);
        tokio::pin!(stale_check);
        let mut bumpers_failed = false;
        loop {
            tokio::select! {
                biased;
                change = bumpers.next_change(), if !bumpers_failed => match change {
                    Ok(state) => {
                        bumper_state = state;
                        if state.any_closed() {
                            latch(Fault::Bumper { switches: state });
                        }
                    }
                    Err(error) => {
                        // A broken bumper backend is a fault; stop polling it so a dead device
                        // cannot spin this loop.
                        bumpers_failed = true;
                        latch(Fault::Backend(error));
                    }
                },
                fault = fault_rx.recv() => match fault {
                    Some(fault) => latch(fault),
                    None => break,
                },
                changed = samples.changed() => {
                    if changed.is_err() { break; }
                    if let Some(sample) = *samples.borrow_and_update() {
                        last_gap = sample.taken_at.saturating_duration_since(last_sample_at);
                        last_sample_at = sample.taken_at.max(last_sample_at);
                        stale_check.as_mut().reset(last_sample_at + config.stale_after);
                    }
                }
                () = &mut stale_check => {
                    let age = Instant::now().saturating_duration_since(last_sample_at);
                    latch(Fault::StaleSamples { age_ms: age.as_millis() as u64 });
                    stale_check.as_mut().reset(Instant::now() + config.stale_after);
                }
                request = request_rx.recv() => match request {
                    Some(Request::Reset(reply)) => {
                        let cause = if bumper_state.any_closed() {
                            Some(Fault::Bumper { switches: bumper_state })
                        } else if bumpers_failed {
                            Some(Fault::Backend(crate::hal::HalError::new(
                                crate::hal::DeviceRole::Bumpers,
                                "watchdog",
                                crate::hal::ErrorKind::NotConnected,
                                "the bumper backend failed and is no longer read",
                            )))
                        } else if sample_age(last_sample_at, last_gap) > config.stale_after {
                            let age = sample_age(last_sample_at, last_gap);
                            Some(Fault::StaleSamples { age_ms: age.as_millis() as u64 })
                        } else {
                            conditions.iter().find_map(|c| c.borrow().clone())
                        };
                        let answer = match cause {
                            Some(fault) => Err(ResetRefused::CauseStillPresent(fault)),
                            None => {
                                tracing::info!("fault reset");
                                safety_tx.send_replace(Safety::Clear);
                                Ok(())
                            }
                        };
                        let _ = reply.send(answer);
                    }
                    None => break,
                },
            }
        }
    });
    (
        WatchdogHandle {
            safety: safety_rx,
            reporter: FaultReporter::new(fault_tx),
            requests: request_tx,
        },
        task,
    )
}
