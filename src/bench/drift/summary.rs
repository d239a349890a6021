//! The drift bench's figures: statistics over seeds, the target, and the Markdown table the CLI
//! prints and `docs/drift/README.md` keeps.

use super::{Arm, Report};
use std::fmt::Write as _;

/// After this many fetch missions with home fixes, the p95 true position error must be within
/// this: a bedside delivery must still find the bed's edge after a day.
pub const TARGET_MM: f64 = 10.0;

/// The fetch counts the table reports, where the day is that long (the day's end is added).
const CHECKPOINTS: [u32; 3] = [10, 25, 50];

/// Statistics of one quantity over seeds (or over fixes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stats {
    pub count: usize,
    pub mean: f64,
    pub p5: f64,
    pub p50: f64,
    pub p95: f64,
    pub max: f64,
}

impl Stats {
    /// `None` for no values. Percentiles interpolate linearly between the closest ranks, so few
    /// seeds give a p95 between the two largest values rather than the largest alone.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Option<Stats> {
        let mut sorted: Vec<f64> = values.into_iter().collect();
        if sorted.is_empty() {
            return None;
        }
        sorted.sort_by(f64::total_cmp);
        let at = |q: f64| {
            let rank = q * (sorted.len() - 1) as f64;
            let (low, high) = (rank.floor() as usize, rank.ceil() as usize);
            sorted[low] + (sorted[high] - sorted[low]) * (rank - low as f64)
        };
        Some(Stats {
            count: sorted.len(),
            mean: sorted.iter().sum::<f64>() / sorted.len() as f64,
            p5: at(0.05),
            p50: at(0.5),
            p95: at(0.95),
            max: sorted[sorted.len() - 1],
        })
    }
}

impl Report {
    /// True position error over seeds after `mission` fetches of `arm` (0: the start).
    pub fn error_after(&self, arm: Arm, mission: u32) -> Option<Stats> {
        self.position_errors(arm, mission, |p| p.position_error_mm)
    }

    /// Absolute true heading error over seeds after `mission` fetches of `arm`.
    pub fn heading_error_after(&self, arm: Arm, mission: u32) -> Option<Stats> {
        self.position_errors(arm, mission, |p| p.heading_error_deg.abs())
    }

    fn position_errors(
        &self,
        arm: Arm,
        mission: u32,
        value: impl Fn(&super::MissionPoint) -> f64,
    ) -> Option<Stats> {
        Stats::of(
            self.missions
                .iter()
                .filter(|p| p.arm == arm && p.mission == mission && p.kind != "home")
                .map(value),
        )
    }

    /// The position error over seeds at every fetch count of the day, for the plot.
    pub fn series(&self, arm: Arm) -> Vec<(u32, Stats)> {
        (0..=self.options.missions)
            .filter_map(|m| self.error_after(arm, m).map(|s| (m, s)))
            .collect()
    }

    /// The target, judged at the day's end.
    pub fn verdict(&self) -> Verdict {
        let end = self.options.missions;
        let p95 = |arm| self.error_after(arm, end).map_or(f64::NAN, |s| s.p95);
        let ended = |arm| self.ended.iter().filter(|d| d.arm == arm).count();
        Verdict {
            mission: end,
            with_fixes_p95_mm: p95(Arm::WithFixes),
            without_fixes_p95_mm: p95(Arm::WithoutFixes),
            with_fixes_ended: ended(Arm::WithFixes),
            without_fixes_ended: ended(Arm::WithoutFixes),
        }
    }
}

/// The p95 true position error at the end of the day, of both arms, over the days that got
/// there, and how many did not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    pub mission: u32,
    pub with_fixes_p95_mm: f64,
    pub without_fixes_p95_mm: f64,
    pub with_fixes_ended: usize,
    pub without_fixes_ended: usize,
}

impl Verdict {
    /// Not met when the figure is missing (NaN) or a day with fixes stopped early either: the
    /// days that stopped would be the worst ones.
    pub fn met(&self) -> bool {
        self.with_fixes_p95_mm <= TARGET_MM && self.with_fixes_ended == 0
    }
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "target: after {} missions with home fixes, p95 true position error ≤ {TARGET_MM} mm: \
             {:.1} mm{}, {} (without fixes: {:.1} mm{})",
            self.mission,
            self.with_fixes_p95_mm,
            stopped(self.with_fixes_ended),
            if self.met() { "MET" } else { "MISSED" },
            self.without_fixes_p95_mm,
            stopped(self.without_fixes_ended),
        )
    }
}

fn stopped(days: usize) -> String {
    match days {
        0 => String::new(),
        n => format!(" over the days that got there; {n} stopped early"),
    }
}

fn checkpoints(missions: u32) -> Vec<u32> {
    let mut at: Vec<u32> = CHECKPOINTS.into_iter().filter(|&m| m < missions).collect();
    at.push(missions);
    at
}

/// The tables (error after missions, errors at the fixes) and the verdict, in Markdown.
pub fn render(report: &Report) -> String {
    let o = report.options;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "True pose error of the believed (odometry) pose against the simulator's truth, over {} \
         seed(s) ({}..={}), {} fetch missions a day.\n",
        o.runs,
        o.seed,
        o.seed.saturating_add(u64::from(o.runs.saturating_sub(1))),
        o.missions
    );
    let _ = writeln!(
        s,
        "| arm | after mission | days | distance (m) | mean (mm) | p95 (mm) | max (mm) | heading p95 (°) |"
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|---:|");
    for arm in Arm::BOTH {
        for m in checkpoints(o.missions) {
            let (Some(e), Some(h)) = (
                report.error_after(arm, m),
                report.heading_error_after(arm, m),
            ) else {
                continue;
            };
            let distance = Stats::of(
                report
                    .missions
                    .iter()
                    .filter(|p| p.arm == arm && p.mission == m && p.kind == "fetch")
                    .map(|p| p.distance_m),
            )
            .map_or(f64::NAN, |d| d.mean);
            let _ = writeln!(
                s,
                "| {arm} | {m} | {} | {distance:.0} | {:.1} | {:.1} | {:.1} | {:.2} |",
                e.count, e.mean, e.p95, e.max, h.p95
            );
        }
    }
    if !report.ended.is_empty() {
        let _ = writeln!(
            s,
            "\nDays that stopped early (their points up to there are kept):\n"
        );
        for d in &report.ended {
            let _ = writeln!(
                s,
                "- {}, seed {}: in fetch {}: {}",
                d.arm, d.seed, d.mission, d.reason
            );
        }
    }
    let before = Stats::of(report.fixes.iter().map(|f| f.before_position_error_mm));
    let after = Stats::of(report.fixes.iter().map(|f| f.after_position_error_mm));
    let before_deg = Stats::of(
        report
            .fixes
            .iter()
            .map(|f| f.before_heading_error_deg.abs()),
    );
    let after_deg = Stats::of(report.fixes.iter().map(|f| f.after_heading_error_deg.abs()));
    let _ = writeln!(
        s,
        "\nHome fixes of the arm with fixes: {} over {} day(s).\n",
        report.fixes.len(),
        o.runs
    );
    let _ = writeln!(
        s,
        "| true error | p50 (mm) | p95 (mm) | max (mm) | heading p50 (°) | heading p95 (°) |"
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|");
    for (what, e, h) in [
        ("before the fix", before, before_deg),
        ("after the fix", after, after_deg),
    ] {
        if let (Some(e), Some(h)) = (e, h) {
            let _ = writeln!(
                s,
                "| {what} | {:.1} | {:.1} | {:.1} | {:.2} | {:.2} |",
                e.p50, e.p95, e.max, h.p50, h.p95
            );
        }
    }
    let _ = writeln!(s, "\n{}", report.verdict());
    s
}

/// A Markdown page: what was run, the profiles it layered, the tables, and the wall time.
pub fn markdown(report: &Report, command: &str, profiles: &[String], wall_s: f64) -> String {
    let mut s = String::from("# Odometry drift over a day, with and without the home fix\n\n");
    let _ = writeln!(s, "Made with:\n\n```\n{command}\n```\n");
    let _ = writeln!(s, "Profiles layered over `config/default.toml`:\n");
    for p in profiles {
        let _ = writeln!(s, "- {p}");
    }
    let _ = writeln!(s, "\n{}", render(report).trim_end());
    let _ = writeln!(
        s,
        "\nWall time: {wall_s:.1} s. Points: `drift-missions.csv`, fixes: `drift-fixes.csv`, \
         plot: `drift.svg` in the output directory."
    );
    s
}

#[cfg(test)]
mod tests {
    use super::super::{MissionPoint, Options};
    use super::*;

    #[test]
    fn percentiles_interpolate_between_ranks() {
        let s = Stats::of([4.0, 1.0, 3.0, 2.0, 5.0]).unwrap();
        assert_eq!((s.count, s.mean, s.p50, s.max), (5, 3.0, 3.0, 5.0));
        assert!((s.p95 - 4.8).abs() < 1e-12, "{s:?}");
        assert!((s.p5 - 1.2).abs() < 1e-12, "{s:?}");
        assert_eq!(Stats::of([7.0]).unwrap().p95, 7.0);
        assert_eq!(Stats::of(std::iter::empty()), None);
    }

    fn point(arm: Arm, run: u32, mission: u32, kind: &'static str, error: f64) -> MissionPoint {
        MissionPoint {
            arm,
            run,
            seed: u64::from(run),
            mission,
            kind,
            sim_time_s: 0.0,
            distance_m: 0.0,
            position_error_mm: error,
            heading_error_deg: -0.5,
        }
    }

    fn report(with_end: [f64; 2]) -> Report {
        let mut missions = Vec::new();
        for run in 0..2 {
            missions.push(point(
                Arm::WithFixes,
                run,
                2,
                "fetch",
                with_end[run as usize],
            ));
            missions.push(point(Arm::WithoutFixes, run, 2, "fetch", 50.0));
            // A home visit after the same mission count is not the fetch's error.
            missions.push(point(Arm::WithFixes, run, 2, "home", 1000.0));
        }
        Report {
            options: Options {
                missions: 2,
                runs: 2,
                seed: 1,
            },
            missions,
            fixes: Vec::new(),
            ended: Vec::new(),
        }
    }

    #[test]
    fn the_verdict_is_the_p95_at_the_end_of_the_arm_with_fixes() {
        let met = report([4.0, 9.0]).verdict();
        assert!(met.met(), "{met}");
        assert!((met.with_fixes_p95_mm - 8.75).abs() < 1e-12);
        assert_eq!(met.without_fixes_p95_mm, 50.0);
        let missed = report([4.0, 12.0]).verdict();
        assert!(!missed.met(), "{missed}");
        assert!(missed.to_string().contains("MISSED"));
        let empty = Report {
            missions: Vec::new(),
            ..report([0.0, 0.0])
        };
        assert!(!empty.verdict().met(), "no figure is no pass");
        let mut stopped = report([4.0, 9.0]);
        stopped.ended.push(super::super::EndedDay {
            arm: Arm::WithFixes,
            run: 2,
            seed: 3,
            mission: 1,
            reason: "bumper closed".into(),
        });
        assert!(
            !stopped.verdict().met(),
            "a stopped day with fixes is no pass"
        );
        assert!(render(&stopped).contains("- with home fixes, seed 3: in fetch 1: bumper closed"));
    }

    #[test]
    fn the_table_names_each_arm_at_the_checkpoints_within_the_day() {
        assert_eq!(checkpoints(50), [10, 25, 50]);
        assert_eq!(checkpoints(16), [10, 16]);
        assert_eq!(checkpoints(5), [5]);
        let table = render(&report([4.0, 9.0]));
        assert!(
            table.contains("| with home fixes | 2 | 2 | 0 | 6.5 | 8.8 | 9.0 | 0.50 |"),
            "{table}"
        );
        assert!(table.contains("| without fixes | 2 |"), "{table}");
    }
}
