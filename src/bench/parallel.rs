//! Running independent jobs on a few threads. Each scenario builds its own paused-clock runtime
//! and its own simulator, so the Monte Carlo runs share nothing and can run on every core; the
//! results come back in the jobs' order, so the report does not depend on the scheduling.

use std::sync::atomic::{AtomicUsize, Ordering};

/// Threads to use when none is asked for: the cores the process may run on.
pub fn default_workers() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Applies `f` to every job on `workers` threads (at least one, at most one per job) and returns
/// the results in the order of `jobs`. Threads take the next job when they finish one, so a slow
/// job (a figure-eight) does not hold up a fixed share of fast ones.
pub fn map<J, R, F>(jobs: &[J], workers: usize, f: F) -> Vec<R>
where
    J: Sync,
    R: Send,
    F: Fn(&J) -> R + Sync,
{
    let next = AtomicUsize::new(0);
    let workers = workers.clamp(1, jobs.len().max(1));
    let mut done: Vec<(usize, R)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(job) = jobs.get(i) else { break mine };
                        mine.push((i, f(job)));
                    }
                })
            })
            .collect();
        handles
            .into_iter()
            // A worker only panics if `f` does; pass the panic on rather than lose results.
            .flat_map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    });
    done.sort_by_key(|(i, _)| *i);
    done.into_iter().map(|(_, r)| r).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_job_runs_once_and_results_keep_the_jobs_order() {
        let jobs: Vec<u64> = (0..50).collect();
        for workers in [0, 1, 2, 7, 100] {
            // Uneven work, so threads finish out of order.
            let out = map(&jobs, workers, |&j| {
                std::thread::sleep(std::time::Duration::from_micros((j % 5) * 100));
                j * j
            });
            assert_eq!(out, jobs.iter().map(|j| j * j).collect::<Vec<_>>());
        }
    }

    #[test]
    fn no_jobs_no_results() {
        let out: Vec<u8> = map(&[] as &[u8], 4, |&j| j);
        assert!(out.is_empty());
    }
}
