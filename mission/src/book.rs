//! The mission book: every mission the queue knows, and which one runs next.
//!
//! Plain data with no I/O and no async, so the ordering rules are tested on their own: queued
//! missions run urgent first, then in the order they were accepted; the active mission is never
//! pre-empted. The queue actor keeps the book and the store in step (store first).

use crate::mission::{Mission, MissionId, MissionState, Priority};
use bedside_runtime::arrival::Arrival;
use bedside_runtime::pose::Pose;
use serde::{Deserialize, Serialize};
use std::time::{SystemTime, UNIX_EPOCH};

/// A mission and what became of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionRecord {
    pub id: MissionId,
    pub mission: Mission,
    #[serde(default)]
    pub priority: Priority,
    pub state: MissionState,
    /// Why the queue added it by itself (the home policy), if it did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inserted_by_policy: Option<String>,
    /// Wall-clock milliseconds since the Unix epoch.
    pub created_ms: u64,
    #[serde(default)]
    pub started_ms: Option<u64>,
    /// When it finished. For a mission a crash interrupted: the last time the runtime was known
    /// alive (its last write to the store, or its heartbeat while the mission ran), so at most a
    /// heartbeat before the real end and never the restart's time; `None` when the store did
    /// not know (a database from before the heartbeat).
    #[serde(default)]
    pub finished_ms: Option<u64>,
    /// The pose the last drive step aimed at, and the odometry pose when the mission ended.
    #[serde(default)]
    pub commanded: Option<Pose>,
    #[serde(default)]
    pub odometry: Option<Pose>,
    /// Drives that ended off target while `navigation.off_target = "warn"` let the mission go
    /// on (with "fail", the first one fails it and is its reason).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub off_target: Vec<OffTargetDrive>,
    /// The `Idempotency-Key` it was submitted with: a retry with the same key gets this record
    /// back instead of a second mission, also after a restart.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub idempotency_key: Option<String>,
    /// A stop took it off the robot while it was active (a pause, an e-stop, a protective stop, a
    /// take-over): it is queued again at the head of the queue and goes on from step `step`,
    /// re-planned from where the robot stands, once the missions may move.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held: Option<HeldAt>,
}

/// Where a held mission goes on, and what held it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeldAt {
    pub step: usize,
    pub reason: String,
}

/// A drive that ended off target: where to, and by how much.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OffTargetDrive {
    pub place: String,
    pub arrival: Arrival,
}

impl std::fmt::Display for OffTargetDrive {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "drive to {} ended off target: {}",
            self.place, self.arrival
        )
    }
}

impl MissionRecord {
    pub fn new(id: MissionId, mission: Mission, priority: Priority) -> Self {
        MissionRecord {
            id,
            mission,
            priority,
            state: MissionState::Queued,
            inserted_by_policy: None,
            created_ms: now_ms(),
            started_ms: None,
            finished_ms: None,
            commanded: None,
            odometry: None,
            off_target: Vec::new(),
            idempotency_key: None,
            held: None,
        }
    }

    /// Moves to `state`, stamping the start or the end. A mission that ends (or starts again)
    /// is no longer held.
    pub fn set_state(&mut self, state: MissionState) {
        if !matches!(state, MissionState::Queued) {
            self.held = None;
        }
        if matches!(state, MissionState::Active { .. }) && self.started_ms.is_none() {
            self.started_ms = Some(now_ms());
        }
        if state.is_finished() && self.finished_ms.is_none() {
            self.finished_ms = Some(now_ms());
        }
        self.state = state;
    }
}

/// Wall-clock time for the records' timestamps (people read them; nothing is timed by them).
pub fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// All missions in acceptance order.
#[derive(Debug, Clone, Default)]
pub struct MissionBook {
    records: Vec<MissionRecord>,
}

impl MissionBook {
    /// A book of restored records; any that was active is marked interrupted, finished at
    /// `last_alive_ms` (the last time the runtime was known alive; `None`: unknown, and so left
    /// unset rather than invented). Returns the book and the records it changed (to be written
    /// back).
    pub fn restore(
        mut records: Vec<MissionRecord>,
        last_alive_ms: Option<u64>,
    ) -> (Self, Vec<MissionRecord>) {
        records.sort_by_key(|r| r.id);
        let mut changed = Vec::new();
        for r in &mut records {
            if let MissionState::Active { description, .. } = &r.state {
                let during = description.clone();
                r.state = MissionState::Interrupted { during };
                r.finished_ms = last_alive_ms.map(|alive| alive.max(r.started_ms.unwrap_or(0)));
                changed.push(r.clone());
            }
        }
        (MissionBook { records }, changed)
    }

    pub fn records(&self) -> &[MissionRecord] {
        &self.records
    }

    pub fn get(&self, id: MissionId) -> Option<&MissionRecord> {
        self.records.iter().find(|r| r.id == id)
    }

    pub fn get_mut(&mut self, id: MissionId) -> Option<&mut MissionRecord> {
        self.records.iter_mut().find(|r| r.id == id)
    }

    pub fn push(&mut self, record: MissionRecord) {
        self.records.push(record);
    }

    /// The queued mission to run next: one a stop held (it was active: it goes on first), then
    /// the most urgent, then the earliest accepted.
    pub fn next_queued(&self) -> Option<MissionId> {
        self.queued().next().map(|r| r.id)
    }

    /// Queued missions in the order they will run.
    pub fn queued(&self) -> impl Iterator<Item = &MissionRecord> {
        let mut queued: Vec<&MissionRecord> = self
            .records
            .iter()
            .filter(|r| r.state == MissionState::Queued)
            .collect();
        queued.sort_by_key(|r| (r.held.is_none(), std::cmp::Reverse(r.priority), r.id));
        queued.into_iter()
    }

    /// Forgets every finished mission; returns their ids.
    pub fn clear_finished(&mut self) -> Vec<MissionId> {
        let ids = self
            .records
            .iter()
            .filter(|r| r.state.is_finished())
            .map(|r| r.id)
            .collect();
        self.records.retain(|r| !r.state.is_finished());
        ids
    }

    /// Whether any mission is queued or active.
    pub fn has_unfinished(&self) -> bool {
        self.records.iter().any(|r| !r.state.is_finished())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(id: u64, priority: Priority) -> MissionRecord {
        MissionRecord::new(MissionId(id), Mission::Home, priority)
    }

    #[test]
    fn urgent_missions_run_first_then_in_acceptance_order() {
        let mut book = MissionBook::default();
        book.push(record(1, Priority::Normal));
        book.push(record(2, Priority::Normal));
        book.push(record(3, Priority::Urgent));
        book.push(record(4, Priority::Urgent));
        let order: Vec<_> = book.queued().map(|r| r.id.0).collect();
        assert_eq!(order, vec![3, 4, 1, 2]);
        book.get_mut(MissionId(3))
            .unwrap()
            .set_state(MissionState::Done);
        assert_eq!(book.next_queued(), Some(MissionId(4)));
    }

    #[test]
    fn a_held_mission_goes_on_before_the_urgent_ones() {
        let mut book = MissionBook::default();
        book.push(record(1, Priority::Urgent));
        let mut held = record(2, Priority::Normal);
        held.held = Some(HeldAt {
            step: 2,
            reason: "paused".into(),
        });
        book.push(held);
        assert_eq!(book.next_queued(), Some(MissionId(2)));
        book.get_mut(MissionId(2))
            .unwrap()
            .set_state(MissionState::Active {
                step: 2,
                description: "drive to bedside".into(),
            });
        assert_eq!(book.get(MissionId(2)).unwrap().held, None);
        assert_eq!(book.next_queued(), Some(MissionId(1)));
    }

    #[test]
    fn restoring_marks_the_active_mission_interrupted_and_keeps_the_order() {
        let mut active = record(2, Priority::Normal);
        active.set_state(MissionState::Active {
            step: 1,
            description: "drive to shelf".into(),
        });
        let started = active.started_ms.unwrap();
        let alive = started + 42_000;
        let (book, changed) = MissionBook::restore(
            vec![
                record(3, Priority::Normal),
                active,
                record(1, Priority::Normal),
            ],
            Some(alive),
        );
        assert_eq!(changed.len(), 1);
        let ids: Vec<_> = book.records().iter().map(|r| r.id.0).collect();
        assert_eq!(ids, vec![1, 2, 3]);
        let restored = book.get(MissionId(2)).unwrap();
        assert_eq!(
            restored.state,
            MissionState::Interrupted {
                during: "drive to shelf".into()
            }
        );
        assert_eq!(
            restored.finished_ms,
            Some(alive),
            "the last time known alive, not the restart's time"
        );
        assert_eq!(book.next_queued(), Some(MissionId(1)));
    }

    #[test]
    fn an_interruption_of_unknown_time_has_no_finish_time() {
        let mut active = record(1, Priority::Normal);
        active.set_state(MissionState::Active {
            step: 0,
            description: "drive to fridge".into(),
        });
        let (book, _) = MissionBook::restore(vec![active], None);
        let r = book.get(MissionId(1)).unwrap();
        assert!(matches!(r.state, MissionState::Interrupted { .. }));
        assert_eq!(r.finished_ms, None);
    }

    #[test]
    fn clearing_history_keeps_unfinished_missions() {
        let mut book = MissionBook::default();
        for id in 1..=3 {
            book.push(record(id, Priority::Normal));
        }
        book.get_mut(MissionId(1))
            .unwrap()
            .set_state(MissionState::Done);
        book.get_mut(MissionId(2))
            .unwrap()
            .set_state(MissionState::Cancelled);
        assert_eq!(book.clear_finished(), vec![MissionId(1), MissionId(2)]);
        assert_eq!(book.records().len(), 1);
        assert!(book.has_unfinished());
    }
}
