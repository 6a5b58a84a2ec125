//! The stages of `moldy run`, in order, each a file with one entry point `run(cx, store, outputs, trouble)`:
//! what it did as a `StageOutcome`, with its failed jobs filed in `trouble` (the run goes on without them). Their
//! job keys are `pipeline::keys`'; the job code they share with the Slurm worker is `pipeline::work`'s.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, PoisonError};

use crate::pipeline::jobs::{unless_interrupted, Context, Stop};

pub(super) mod control;
pub(super) mod dataset;
pub(super) mod figures;
pub(super) mod train;
pub(super) mod tune;
pub(super) mod validate;

/// Runs `job` on each of `items` on the run's worker pool, each unless Ctrl-C came first (no job starts after it):
/// what every stage with parallel jobs does first. The results keep the items' order.
fn in_parallel<I: Sync, T: Send>(
    cx: &Context,
    items: &[I],
    job: impl Fn(&I) -> Result<T, crate::Error> + Sync,
) -> Vec<Result<T, Stop>> {
    in_parallel_by_cost(cx, items, |_| 1.0, job)
}

/// `in_parallel`, with the jobs started in the order of their `cost`, the costliest first, each worker taking the
/// next one as it finishes its last (longest-processing-time order). A stage lasts as long as its busiest worker:
/// left to the end, one heavy job runs alone while the other workers idle. Ties keep the items' order.
fn in_parallel_by_cost<I: Sync, T: Send>(
    cx: &Context,
    items: &[I],
    cost: impl Fn(&I) -> f64,
    job: impl Fn(&I) -> Result<T, crate::Error> + Sync,
) -> Vec<Result<T, Stop>> {
    heaviest_first(&cx.pool, items, cost, job)
}

/// The queue of `in_parallel_by_cost`, on every thread of `pool`.
fn heaviest_first<I: Sync, T: Send>(
    pool: &rayon::ThreadPool,
    items: &[I],
    cost: impl Fn(&I) -> f64,
    job: impl Fn(&I) -> Result<T, crate::Error> + Sync,
) -> Vec<Result<T, Stop>> {
    let costs: Vec<f64> = items.iter().map(cost).collect();
    let mut order: Vec<usize> = (0..items.len()).collect();
    order.sort_by(|&a, &b| costs[b].total_cmp(&costs[a]));
    let next = AtomicUsize::new(0);
    let done = Mutex::new(Vec::with_capacity(items.len()));
    pool.scope(|s| {
        for _ in 0..pool.current_num_threads().min(items.len()) {
            s.spawn(|_| {
                while let Some(&i) = order.get(next.fetch_add(1, Ordering::Relaxed)) {
                    let result = unless_interrupted(|| job(&items[i]));
                    done.lock().unwrap_or_else(PoisonError::into_inner).push((i, result));
                }
            });
        }
    });
    let mut done = done.into_inner().unwrap_or_else(PoisonError::into_inner);
    done.sort_by_key(|(i, _)| *i);
    done.into_iter().map(|(_, r)| r).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pool(threads: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a thread pool")
    }

    #[test]
    fn jobs_start_costliest_first_and_their_results_keep_the_items_order() {
        let costs = [2.0, 9.0, 1.0, 9.0, 5.0];
        let started = Mutex::new(Vec::new());
        let results = heaviest_first(
            &pool(1),
            &[0usize, 1, 2, 3, 4],
            |&i| costs[i],
            |&i| {
                started.lock().unwrap().push(i);
                Ok(i * 10)
            },
        );
        // One worker: exactly the longest-processing-time order, ties in the items' order.
        assert_eq!(started.into_inner().unwrap(), vec![1, 3, 4, 0, 2]);
        let values: Vec<usize> = results.into_iter().map(|r| r.ok().expect("every job ran")).collect();
        assert_eq!(values, vec![0, 10, 20, 30, 40]);
    }

    #[test]
    fn on_two_workers_every_job_runs_once_and_the_results_keep_the_items_order() {
        // Jobs that finish out of order (the costliest start first and sleep longest).
        let costs = [1.0, 3.0, 2.0, 1.0, 6.0, 4.0, 0.5];
        let ran = Mutex::new(Vec::new());
        let results = heaviest_first(
            &pool(2),
            &[0usize, 1, 2, 3, 4, 5, 6],
            |&i| costs[i],
            |&i| {
                std::thread::sleep(std::time::Duration::from_millis((costs[i] * 3.0) as u64));
                ran.lock().unwrap().push(i);
                Ok(i)
            },
        );
        let mut ran = ran.into_inner().unwrap();
        ran.sort();
        assert_eq!(ran, (0..7).collect::<Vec<_>>());
        assert!(results.iter().enumerate().all(|(k, r)| matches!(r, Ok(i) if *i == k)));
    }

    #[test]
    fn no_items_no_jobs() {
        let results: Vec<Result<(), Stop>> = heaviest_first(&pool(2), &[] as &[usize], |_| 1.0, |_| Ok(()));
        assert!(results.is_empty());
    }
}
