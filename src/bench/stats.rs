//! Summary statistics of a metric over the Monte Carlo runs: pure functions on samples.
//!
//! Percentiles use linear interpolation between closest ranks (Hyndman & Fan's type 7, the
//! default of R, NumPy and spreadsheets): for `n` sorted values `x[0..n]` the `p`-th percentile is
//! at fractional rank `h = p/100 · (n − 1)`, `x[⌊h⌋] + (h − ⌊h⌋)(x[⌊h⌋+1] − x[⌊h⌋])`. It needs no
//! minimum sample size (one value is every percentile of itself); at 100 runs the p95 lies
//! between the 95th and 96th smallest value, so one outlier seed moves it only part of the way.

use serde::Serialize;

/// Why samples could not be summarised.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatsError {
    #[error("no samples")]
    Empty,
    #[error("sample {index} is not a finite number ({value})")]
    NotFinite { index: usize, value: f64 },
    #[error("percentile {0} is outside [0, 100]")]
    Percentile(f64),
}

fn check(samples: &[f64]) -> Result<(), StatsError> {
    if samples.is_empty() {
        return Err(StatsError::Empty);
    }
    match samples.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(StatsError::NotFinite {
            index,
            value: samples[index],
        }),
        None => Ok(()),
    }
}

/// Arithmetic mean.
pub fn mean(samples: &[f64]) -> Result<f64, StatsError> {
    check(samples)?;
    Ok(samples.iter().sum::<f64>() / samples.len() as f64)
}

/// Sample standard deviation (divisor `n − 1`: the runs are a sample of the seeds' population);
/// 0 for a single sample, which has no spread to estimate.
pub fn standard_deviation(samples: &[f64]) -> Result<f64, StatsError> {
    let m = mean(samples)?;
    if samples.len() < 2 {
        return Ok(0.0);
    }
    let squares: f64 = samples.iter().map(|v| (v - m).powi(2)).sum();
    Ok((squares / (samples.len() - 1) as f64).sqrt())
}

/// The `p`-th percentile (0 ≤ p ≤ 100) by linear interpolation between closest ranks (module
/// docs).
pub fn percentile(samples: &[f64], p: f64) -> Result<f64, StatsError> {
    check(samples)?;
    if !(0.0..=100.0).contains(&p) {
        return Err(StatsError::Percentile(p));
    }
    let mut sorted = samples.to_vec();
    sorted.sort_by(f64::total_cmp);
    let h = p / 100.0 * (sorted.len() - 1) as f64;
    let (lo, frac) = (h.floor() as usize, h.fract());
    let hi = (lo + 1).min(sorted.len() - 1);
    Ok(sorted[lo] + frac * (sorted[hi] - sorted[lo]))
}

/// A metric over the runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    pub n: usize,
    pub mean: f64,
    pub sd: f64,
    pub p5: f64,
    pub median: f64,
    pub p95: f64,
}

impl Summary {
    pub fn of(samples: &[f64]) -> Result<Self, StatsError> {
        Ok(Summary {
            n: samples.len(),
            mean: mean(samples)?,
            sd: standard_deviation(samples)?,
            p5: percentile(samples, 5.0)?,
            median: percentile(samples, 50.0)?,
            p95: percentile(samples, 95.0)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_sample_standard_deviation() {
        let v = [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0];
        assert_eq!(mean(&v), Ok(5.0));
        // Σ(x − 5)² = 32; the sample variance divides by n − 1 = 7 (the population one by 8,
        // which would give exactly 2).
        let sd = standard_deviation(&v).unwrap();
        assert!((sd - (32.0f64 / 7.0).sqrt()).abs() < 1e-12, "{sd}");
    }

    #[test]
    fn one_sample_has_no_spread_and_is_its_own_percentiles() {
        assert_eq!(standard_deviation(&[3.5]), Ok(0.0));
        for p in [0.0, 5.0, 50.0, 95.0, 100.0] {
            assert_eq!(percentile(&[3.5], p), Ok(3.5));
        }
    }

    #[test]
    fn percentiles_interpolate_between_closest_ranks() {
        // Unsorted on purpose: the order of the runs must not matter.
        let v = [40.0, 10.0, 30.0, 20.0, 50.0];
        assert_eq!(percentile(&v, 0.0), Ok(10.0));
        assert_eq!(percentile(&v, 50.0), Ok(30.0));
        assert_eq!(percentile(&v, 100.0), Ok(50.0));
        // h = 0.95 · 4 = 3.8: 40 + 0.8 · (50 − 40).
        assert!((percentile(&v, 95.0).unwrap() - 48.0).abs() < 1e-12);
        // h = 0.05 · 4 = 0.2: 10 + 0.2 · (20 − 10).
        assert!((percentile(&v, 5.0).unwrap() - 12.0).abs() < 1e-12);
        // Matches numpy.percentile(range(1, 31), 95) = 28.55.
        let thirty: Vec<f64> = (1..=30).map(f64::from).collect();
        assert!((percentile(&thirty, 95.0).unwrap() - 28.55).abs() < 1e-12);
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        assert_eq!(mean(&[]), Err(StatsError::Empty));
        assert_eq!(Summary::of(&[]), Err(StatsError::Empty));
        assert!(matches!(
            standard_deviation(&[1.0, f64::NAN]),
            Err(StatsError::NotFinite { index: 1, .. })
        ));
        assert!(matches!(
            percentile(&[1.0, f64::INFINITY], 50.0),
            Err(StatsError::NotFinite { index: 1, .. })
        ));
        assert_eq!(
            percentile(&[1.0], 101.0),
            Err(StatsError::Percentile(101.0))
        );
        assert_eq!(percentile(&[1.0], -1.0), Err(StatsError::Percentile(-1.0)));
    }

    #[test]
    fn summary_gathers_every_statistic() {
        let s = Summary::of(&[1.0, 2.0, 3.0]).unwrap();
        assert_eq!(s.n, 3);
        assert_eq!(s.mean, 2.0);
        assert_eq!(s.sd, 1.0);
        assert_eq!(s.median, 2.0);
        assert!(
            (s.p5 - 1.1).abs() < 1e-12 && (s.p95 - 2.9).abs() < 1e-12,
            "{s:?}"
        );
    }
}
