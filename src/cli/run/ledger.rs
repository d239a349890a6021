//! Every mission a run knew of, with the latest state it was seen in, for the end-of-run table:
//! the missions that finished and those that never did (still queued behind a fault, or active
//! when a signal stopped the run), so the table never leaves a mission out.
//!
//! Kept from the mission events rather than asked of the queue at the end: after the stop the
//! queue has ended, and asking it before the stop would put a round trip between the reason to
//! stop and the motors stopping.

use bedside::report::MissionReport;
use bedside_mission::{Mission, MissionId, MissionRecord, MissionState, Priority};
use std::collections::BTreeMap;

#[derive(Debug, Default)]
pub struct Ledger {
    missions: BTreeMap<MissionId, MissionReport>,
}

impl Ledger {
    /// Starts from the missions the queue held when the run started (restored or queued at
    /// start); the finished ones of an earlier run are left out.
    pub fn new(known: impl IntoIterator<Item = MissionRecord>) -> Self {
        let mut ledger = Self::default();
        for record in known.into_iter().filter(|r| !r.state.is_finished()) {
            ledger.missions.insert(record.id, unfinished(record));
        }
        ledger
    }

    /// A mission was queued (by a client, at start, or by the home policy).
    pub fn queued(&mut self, id: MissionId, mission: Mission) {
        self.missions
            .entry(id)
            .or_insert_with(|| unfinished(MissionRecord::new(id, mission, Priority::Normal)));
    }

    /// A mission started a step: if the run ends now, it ends active in this step.
    pub fn step_started(&mut self, id: MissionId, step: usize, description: &str) {
        if let Some(report) = self.missions.get_mut(&id) {
            report.record.state = MissionState::Active {
                step,
                description: description.to_string(),
            };
        }
    }

    /// A stop held a mission: queued again, at the step it was at.
    pub fn held(&mut self, record: MissionRecord) {
        self.missions.insert(record.id, unfinished(record));
    }

    /// A mission finished: its final record replaces what was known.
    pub fn finished(&mut self, report: MissionReport) {
        self.missions.insert(report.record.id, report);
    }

    /// Every mission, in id order (the order they were queued).
    pub fn into_reports(self) -> Vec<MissionReport> {
        self.missions.into_values().collect()
    }
}

fn unfinished(record: MissionRecord) -> MissionReport {
    MissionReport {
        record,
        true_pose: None,
        odometry_before_fix: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(id: u64, state: MissionState) -> MissionRecord {
        MissionRecord {
            state,
            ..MissionRecord::new(MissionId(id), Mission::Home, Priority::Normal)
        }
    }

    /// The defect of issue 14 (17): after a fault the table had a header and no rows. Every
    /// mission seen is listed — finished, active, and queued but never started — and a mission
    /// finished in an earlier run is not.
    #[test]
    fn every_mission_is_listed_with_its_latest_state() {
        let mut ledger = Ledger::new([
            record(1, MissionState::Done),
            record(2, MissionState::Queued),
        ]);
        ledger.queued(MissionId(3), Mission::Home);
        ledger.queued(MissionId(2), Mission::Home);
        ledger.step_started(MissionId(2), 0, "drive to home");
        ledger.finished(MissionReport {
            record: record(
                3,
                MissionState::Failed {
                    reason: "bumper".into(),
                },
            ),
            true_pose: None,
            odometry_before_fix: None,
        });
        ledger.queued(MissionId(4), Mission::Home);
        let states: Vec<_> = ledger
            .into_reports()
            .into_iter()
            .map(|r| (r.record.id.0, r.record.state))
            .collect();
        assert_eq!(
            states,
            [
                (
                    2,
                    MissionState::Active {
                        step: 0,
                        description: "drive to home".into()
                    }
                ),
                (
                    3,
                    MissionState::Failed {
                        reason: "bumper".into()
                    }
                ),
                (4, MissionState::Queued),
            ]
        );
    }
}
