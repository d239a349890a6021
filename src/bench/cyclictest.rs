//! `cyclictest` (rt-tests), where it is installed: the real-time Linux community's own wake-up
//! latency measurement, run beside `bench timing`'s floor loop so that the floor itself can be
//! checked against the standard tool.

use bedside_runtime::timing::Percentiles;
use std::process::Command;
use std::time::Duration;

/// How cyclictest is run: the bench's own conditions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Setup {
    pub period: Duration,
    pub duration: Duration,
    pub cpu: usize,
    /// SCHED_FIFO priority; 0 leaves cyclictest's normal scheduling.
    pub priority: u8,
    pub lock_memory: bool,
}

/// Histogram buckets asked for (1 µs each): a wake-up later than this is an overflow, whose
/// value only the maximum keeps.
const HISTOGRAM_US: u64 = 20_000;

impl Setup {
    /// The arguments: one thread pinned to `cpu`, quiet, with a histogram to read percentiles
    /// from (cyclictest's summary line has only min, average and max).
    pub fn args(&self) -> Vec<String> {
        let mut args = vec![
            "-q".to_string(),
            "-t".into(),
            "1".into(),
            "-a".into(),
            self.cpu.to_string(),
            "-i".into(),
            self.period.as_micros().to_string(),
            "-D".into(),
            format!("{}s", self.duration.as_secs().max(1)),
            "-h".into(),
            HISTOGRAM_US.to_string(),
        ];
        if self.priority > 0 {
            args.extend(["-p".into(), self.priority.to_string()]);
        }
        if self.lock_memory {
            args.push("-m".into());
        }
        args
    }
}

/// Runs cyclictest; `Ok(None)` when it is not on PATH.
pub fn run(setup: Setup) -> Result<Option<Percentiles>, String> {
    let output = match Command::new("cyclictest").args(setup.args()).output() {
        Ok(output) => output,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("cannot run cyclictest: {e}")),
    };
    let stdout = String::from_utf8_lossy(&output.stdout);
    if !output.status.success() {
        return Err(format!(
            "cyclictest failed ({}): {}",
            output.status,
            String::from_utf8_lossy(&output.stderr).trim()
        ));
    }
    parse_histogram(&stdout).map(Some)
}

/// Percentiles from cyclictest's `-h` output: `bucket count` lines (µs, one thread) and the
/// `# Total:` and `# Max Latencies:` lines. A percentile that falls among the overflows (later
/// than the histogram reaches) is given as the maximum.
pub fn parse_histogram(text: &str) -> Result<Percentiles, String> {
    let mut buckets = Vec::new();
    let mut total = None;
    let mut max = None;
    let number = |field: &str| field.trim().parse::<u64>().ok();
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# Total:") {
            total = number(rest);
        } else if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            max = number(rest);
        } else if !line.starts_with('#') {
            let mut fields = line.split_whitespace();
            if let (Some(bucket), Some(count), None) = (
                fields.next().and_then(number),
                fields.next().and_then(number),
                fields.next(),
            ) {
                buckets.push((bucket, count));
            }
        }
    }
    let (Some(total), Some(max)) = (total, max) else {
        return Err("cyclictest's output has no `# Total:` or `# Max Latencies:` line".into());
    };
    if total == 0 {
        return Err("cyclictest recorded no wake-ups".into());
    }
    let at = |q: f64| {
        let rank = (q * total as f64).ceil() as u64;
        let mut seen = 0;
        for &(bucket, count) in &buckets {
            seen += count;
            if seen >= rank {
                return bucket as f64;
            }
        }
        max as f64
    };
    Ok(Percentiles {
        count: total,
        p50_us: at(0.5),
        p99_us: at(0.99),
        p999_us: at(0.999),
        max_us: max as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_come_from_the_histogram_and_overflows_from_the_max() {
        // 1000 wake-ups: 500 at 10 µs, 490 at 20 µs, 9 at 30 µs, 1 overflow (max 25000 µs).
        let text = "# /dev/cpu_dma_latency set to 0us\n# Histogram\n000010 000500\n\
                    000020 000490\n000030 000009\n# Total: 000001000\n# Min Latencies: 00010\n\
                    # Avg Latencies: 00015\n# Max Latencies: 25000\n# Histogram Overflows: 00001\n";
        let p = parse_histogram(text).expect("parsed");
        assert_eq!(p.count, 1000);
        assert_eq!(p.p50_us, 10.0);
        assert_eq!(p.p99_us, 20.0);
        assert_eq!(p.p999_us, 30.0);
        assert_eq!(p.max_us, 25000.0);
        assert!(parse_histogram("# Histogram\n").is_err());
    }

    #[test]
    fn the_arguments_carry_the_bench_conditions() {
        let setup = Setup {
            period: Duration::from_millis(1),
            duration: Duration::from_secs(5),
            cpu: 0,
            priority: 80,
            lock_memory: true,
        };
        let args = setup.args().join(" ");
        assert_eq!(args, "-q -t 1 -a 0 -i 1000 -D 5s -h 20000 -p 80 -m");
        let plain = Setup {
            priority: 0,
            lock_memory: false,
            ..setup
        };
        assert!(!plain.args().iter().any(|a| a == "-p" || a == "-m"));
    }
}
