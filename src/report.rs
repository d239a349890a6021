//! The end-of-run table: every mission of the run with its final state — done, failed, or never
//! finished (still queued, active when the run stopped) — and for each, the commanded pose
//! against the odometry pose and, in the simulator, the true pose. For a mission that renewed its position at home, the
//! odometry pose is the one *before* the fix: after it, the "odometry error" would be the range
//! finders' noise, not odometry's.

use bedside_mission::{MissionRecord, MissionState};
use bedside_runtime::pose::Pose;
use bedside_runtime::text::Escaped;

/// One mission of the run with the simulator's ground truth when it finished, if any.
#[derive(Debug, Clone)]
pub struct MissionReport {
    pub record: MissionRecord,
    pub true_pose: Option<Pose>,
    /// The odometry pose the home fix started from, for a mission that made one.
    pub odometry_before_fix: Option<Pose>,
}

fn pose_cell(p: Option<Pose>) -> String {
    p.map_or_else(
        || "—".to_string(),
        |p| format!("{:7.1} {:7.1} {:7.2}°", p.x_mm, p.y_mm, p.heading_deg()),
    )
}

fn error_cell(commanded: Option<Pose>, actual: Option<Pose>) -> String {
    match (commanded, actual) {
        (Some(c), Some(a)) => {
            let e = c.error_of(&a);
            format!(
                "{:6.1} mm {:+6.2}°",
                e.distance_mm,
                e.heading_rad.to_degrees()
            )
        }
        _ => "—".to_string(),
    }
}

fn state_cell(record: &bedside_mission::MissionRecord) -> String {
    if let (MissionState::Queued, Some(held)) = (&record.state, &record.held) {
        return format!(
            "held at step {} by a stop ({}): it goes on after a resume",
            held.step + 1,
            Escaped(&held.reason)
        );
    }
    match &record.state {
        MissionState::Done => "done".into(),
        MissionState::Failed { reason } => format!("FAILED: {}", Escaped(reason)),
        MissionState::Cancelled => "cancelled".into(),
        MissionState::Queued => "not started: still queued when the run ended".into(),
        MissionState::Active { step, description } => format!(
            "not finished: the run ended during step {}: {}",
            step + 1,
            Escaped(description)
        ),
        MissionState::Interrupted { during } => {
            format!("interrupted during: {}", Escaped(during))
        }
    }
}

/// Renders the table.
pub fn render(reports: &[MissionReport]) -> String {
    if reports.is_empty() {
        return "no missions in this run\n".into();
    }
    let mut out = String::new();
    out.push_str(&format!(
        "{:<4} {:<36} {:<25} {:<25} {:<25} {:<18} {}\n",
        "id",
        "mission",
        "commanded x y θ",
        "odometry x y θ",
        "true x y θ",
        "odometry error",
        "true error"
    ));
    for r in reports {
        let m = &r.record;
        let odometry = r.odometry_before_fix.or(m.odometry);
        let line = format!(
            "{:<4} {:<36} {:<25} {:<25} {:<25} {:<18} {}",
            m.id.to_string(),
            truncate(&m.mission.to_string(), 36),
            pose_cell(m.commanded),
            pose_cell(odometry),
            pose_cell(r.true_pose),
            error_cell(m.commanded, odometry),
            error_cell(m.commanded, r.true_pose),
        );
        out.push_str(line.trim_end());
        out.push('\n');
        if r.odometry_before_fix.is_some() {
            out.push_str(&format!(
                "     └─ odometry before the home fix; after it {} ({} from the commanded pose)\n",
                pose_cell(m.odometry).trim(),
                error_cell(m.commanded, m.odometry).trim()
            ));
        }
        for miss in &m.off_target {
            out.push_str(&format!("     └─ {miss}\n"));
        }
        if !matches!(m.state, MissionState::Done) {
            out.push_str(&format!("     └─ {}\n", state_cell(m)));
        }
    }
    out
}

fn truncate(s: &str, n: usize) -> String {
    if s.chars().count() <= n {
        s.to_string()
    } else {
        s.chars().take(n - 1).chain(std::iter::once('…')).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bedside_mission::{Mission, MissionId, Priority};

    #[test]
    fn table_shows_errors_and_failures() {
        let commanded = Pose::from_degrees(1000.0, 2000.0, 90.0);
        let done = MissionReport {
            record: MissionRecord {
                state: MissionState::Done,
                commanded: Some(commanded),
                odometry: Some(Pose::from_degrees(1003.0, 2004.0, 90.5)),
                ..MissionRecord::new(MissionId(1), Mission::Home, Priority::Normal)
            },
            true_pose: Some(commanded),
            odometry_before_fix: None,
        };
        let failed = MissionReport {
            record: MissionRecord {
                state: MissionState::Failed {
                    reason: "bumper".into(),
                },
                ..MissionRecord::new(MissionId(2), Mission::Home, Priority::Normal)
            },
            true_pose: None,
            odometry_before_fix: None,
        };
        let table = render(&[done, failed]);
        assert!(table.contains("   5.0 mm  +0.50°"), "{table}");
        assert!(table.contains("   0.0 mm  +0.00°"), "{table}");
        assert!(table.contains("FAILED: bumper"), "{table}");
    }

    /// A mission that never started and one the run ended in have a row and say so.
    #[test]
    fn unfinished_missions_have_rows_that_say_so() {
        let row = |id, state| MissionReport {
            record: MissionRecord {
                state,
                ..MissionRecord::new(MissionId(id), Mission::Home, Priority::Normal)
            },
            true_pose: None,
            odometry_before_fix: None,
        };
        let table = render(&[
            row(
                4,
                MissionState::Active {
                    step: 0,
                    description: "drive to home".into(),
                },
            ),
            row(5, MissionState::Queued),
        ]);
        assert_eq!(table.lines().count(), 5, "{table}");
        assert!(
            table.contains("not finished: the run ended during step 1: drive to home"),
            "{table}"
        );
        assert!(
            table.contains("not started: still queued when the run ended"),
            "{table}"
        );
    }

    #[test]
    fn a_home_fix_shows_odometry_before_it_and_off_target_drives_are_listed() {
        let commanded = Pose::from_degrees(700.0, 700.0, 180.0);
        let mut record = MissionRecord {
            state: MissionState::Done,
            commanded: Some(commanded),
            odometry: Some(Pose::from_degrees(700.5, 700.0, 180.0)),
            ..MissionRecord::new(MissionId(3), Mission::Home, Priority::Normal)
        };
        record.off_target.push(bedside_mission::OffTargetDrive {
            place: "home".into(),
            arrival: bedside_runtime::arrival::Arrival {
                miss_mm: 4.0,
                heading_miss_rad: 0.0,
                unsettled_segments: 1,
                within_tolerance: false,
            },
        });
        let table = render(&[MissionReport {
            record,
            true_pose: None,
            odometry_before_fix: Some(Pose::from_degrees(704.0, 700.0, 180.0)),
        }]);
        assert!(table.contains("   4.0 mm  +0.00°"), "{table}");
        assert!(table.contains("after it 700.5"), "{table}");
        assert!(
            table.contains("drive to home ended off target: 4.0 mm"),
            "{table}"
        );
    }

    #[test]
    fn a_run_without_missions_says_so_instead_of_a_bare_header() {
        assert_eq!(render(&[]), "no missions in this run\n");
    }
}
