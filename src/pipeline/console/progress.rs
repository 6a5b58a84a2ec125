//! `Progress`: what a run is doing while it does it. On a terminal, indicatif bars: one for the whole run (jobs
//! done of those to run, with an ETA) and one line per running job saying what it is at. Anywhere else (pipes, CI
//! logs, tests) plain timestamped lines, since bars hide themselves there and swallow what is printed through them.
//! Jobs make the same calls in both modes; `Progress` is cheap to clone and shared by the rayon workers.

use std::io::IsTerminal;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::pipeline::console::log::{clear_terminal, log, show_above};

/// In plain mode a running job's progress is printed at most this often, so that a log gets a line per job start
/// and end and a few in between, not one per epoch.
const PLAIN_EVERY: Duration = Duration::from_secs(10);

/// The progress of one run; clones share it.
#[derive(Clone)]
pub struct Progress {
    inner: Arc<Inner>,
}

struct Inner {
    bars: Option<Bars>,
    jobs: Mutex<Jobs>,
    /// How often a plain-mode job line repeats.
    every: Duration,
    /// Plain lines are collected here instead of printed (tests).
    #[cfg(test)]
    captured: Option<Mutex<Vec<String>>>,
}

/// The terminal mode's bars.
struct Bars {
    multi: MultiProgress,
    overall: ProgressBar,
}

/// The overall count: jobs finished of those to run (a reused job leaves the count instead of adding to it, so
/// that the ETA is not fooled by jobs that took no time).
struct Jobs {
    done: u64,
    total: u64,
    reused: u64,
}

impl Progress {
    /// Progress of a run of about `total` jobs: bars when stderr is a terminal, plain lines otherwise.
    pub fn new(total: u64) -> Self {
        if std::io::stderr().is_terminal() {
            Self::bars(total, ProgressDrawTarget::stderr())
        } else {
            Self::plain(total)
        }
    }

    /// Plain timestamped lines.
    pub fn plain(total: u64) -> Self {
        Self::with(None, total, PLAIN_EVERY)
    }

    /// Bars drawn on `target`; `log()` prints above them while they live.
    fn bars(total: u64, target: ProgressDrawTarget) -> Self {
        let multi = MultiProgress::with_draw_target(target);
        let overall = multi.add(ProgressBar::new(total));
        overall.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30.cyan/blue}] {pos}/{len} jobs, ETA {eta} {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        show_above(multi.clone());
        Self::with(Some(Bars { multi, overall }), total, PLAIN_EVERY)
    }

    fn with(bars: Option<Bars>, total: u64, every: Duration) -> Self {
        let inner = Inner {
            bars,
            jobs: Mutex::new(Jobs { done: 0, total, reused: 0 }),
            every,
            #[cfg(test)]
            captured: None,
        };
        Self { inner: Arc::new(inner) }
    }

    /// A line of its own: above the bars, or a plain timestamped line.
    pub fn log(&self, message: impl AsRef<str>) {
        if !self.captures(message.as_ref()) {
            log(message);
        }
    }

    #[cfg(test)]
    fn captures(&self, line: &str) -> bool {
        let Some(lines) = &self.inner.captured else { return false };
        lines.lock().unwrap_or_else(PoisonError::into_inner).push(line.to_string());
        true
    }

    #[cfg(not(test))]
    fn captures(&self, _: &str) -> bool {
        false
    }

    /// Job `name` (`train loss=mse/tuned`) starts `steps` steps of work. Plain mode prints `name: start`; the
    /// terminal gets a line for the job until it ends.
    pub fn job(&self, name: impl Into<String>, steps: u64, start: &str) -> JobBar {
        let name = name.into();
        let bar = match &self.inner.bars {
            Some(b) => {
                // Inserted above the overall bar, which stays at the bottom.
                let bar = b.multi.insert_before(&b.overall, ProgressBar::new(steps.max(1)));
                bar.set_style(
                    ProgressStyle::with_template("  {spinner} {prefix} [{bar:20}] {wide_msg}")
                        .unwrap_or_else(|_| ProgressStyle::default_bar())
                        .progress_chars("=> "),
                );
                bar.set_prefix(name.clone());
                bar.set_message(start.to_string());
                bar.enable_steady_tick(Duration::from_millis(200));
                Some(bar)
            }
            None => {
                if !start.is_empty() {
                    self.log(format!("{name}: {start}"));
                }
                None
            }
        };
        JobBar { progress: self.clone(), name, bar, last_line: Mutex::new(Instant::now()), ended: false, counts: true }
    }

    /// A part of a job that the count of jobs holds already (a tuning group of a study sent to Slurm): a line of
    /// its own, which leaves the count alone when it ends.
    pub fn part(&self, name: impl Into<String>, start: &str) -> JobBar {
        let mut bar = self.job(name, 1, start);
        bar.counts = false;
        bar
    }

    /// `n` jobs were already done (or cannot run): they leave the count of jobs to run.
    pub fn reused(&self, n: u64) {
        let mut jobs = self.jobs();
        jobs.reused += n;
        jobs.total = jobs.total.saturating_sub(n).max(jobs.done);
        self.draw(&jobs);
    }

    /// The run is over: the bars go (what was printed above them stays).
    pub fn finish(&self) {
        if let Some(b) = &self.inner.bars {
            b.overall.finish_and_clear();
            let _ = b.multi.clear();
        }
    }

    /// Jobs done and jobs to run.
    #[cfg(test)]
    fn counts(&self) -> (u64, u64) {
        let jobs = self.jobs();
        (jobs.done, jobs.total)
    }

    fn jobs(&self) -> std::sync::MutexGuard<'_, Jobs> {
        self.inner.jobs.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn job_ended(&self) {
        let mut jobs = self.jobs();
        // The total is an estimate made before the run: never let the bar pass 100 %.
        if jobs.done < jobs.total {
            jobs.done += 1;
        }
        self.draw(&jobs);
    }

    fn draw(&self, jobs: &Jobs) {
        if let Some(b) = &self.inner.bars {
            b.overall.set_length(jobs.total);
            b.overall.set_position(jobs.done);
            if jobs.reused > 0 {
                b.overall.set_message(format!("({} reused)", jobs.reused));
            }
        }
    }
}

impl Drop for Inner {
    fn drop(&mut self) {
        if self.bars.is_some() {
            clear_terminal();
        }
    }
}

/// One running job's line. Dropped without `finish` (the job failed or was interrupted, and says so elsewhere),
/// it still counts as ended.
pub struct JobBar {
    progress: Progress,
    name: String,
    bar: Option<ProgressBar>,
    last_line: Mutex<Instant>,
    ended: bool,
    /// Whether its end counts as a job of the run done.
    counts: bool,
}

impl JobBar {
    /// The job is at `step` of its steps, doing `message` (`epoch 7/20 val 0.0123`). Plain mode prints it only
    /// when the last line of this job is older than the repeat interval.
    pub fn set(&self, step: u64, message: impl AsRef<str>) {
        match &self.bar {
            Some(bar) => {
                bar.set_position(step);
                bar.set_message(message.as_ref().to_string());
            }
            None => {
                let mut last = self.last_line.lock().unwrap_or_else(PoisonError::into_inner);
                if last.elapsed() >= self.progress.inner.every {
                    *last = Instant::now();
                    self.progress.log(format!("{}: {}", self.name, message.as_ref()));
                }
            }
        }
    }

    /// Makes room for `steps` more steps (work that turned out longer than announced, e.g. another group of
    /// ensemble members).
    pub fn extend(&self, steps: u64) {
        if let Some(bar) = &self.bar {
            bar.inc_length(steps);
        }
    }

    /// The job ended: `name: message` is printed in both modes and the job's line goes.
    pub fn finish(mut self, message: impl AsRef<str>) {
        self.progress.log(format!("{}: {}", self.name, message.as_ref()));
        self.end();
    }

    /// The job turned out to be done already: its line goes silently and it leaves the count.
    pub fn reused(mut self) {
        self.ended = true;
        self.clear();
        self.progress.reused(1);
    }

    fn clear(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
            if let Some(b) = &self.progress.inner.bars {
                b.multi.remove(bar);
            }
        }
    }

    fn end(&mut self) {
        if !self.ended {
            self.ended = true;
            self.clear();
            if self.counts {
                self.progress.job_ended();
            }
        }
    }
}

impl Drop for JobBar {
    fn drop(&mut self) {
        self.end();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::console::log::TERMINAL;

    fn captured(total: u64, every: Duration) -> Progress {
        let mut p = Progress::with(None, total, every);
        Arc::get_mut(&mut p.inner).unwrap().captured = Some(Mutex::new(Vec::new()));
        p
    }

    fn lines(p: &Progress) -> Vec<String> {
        p.inner.captured.as_ref().unwrap().lock().unwrap().clone()
    }

    #[test]
    fn plain_mode_prints_a_line_per_start_and_end_and_rate_limits_the_rest() {
        let p = captured(3, Duration::from_secs(3600));
        let bar = p.job("train loss=mse/tuned", 20, "2 seeds × 20 epochs");
        for epoch in 1..=20 {
            bar.set(epoch, format!("epoch {epoch}/20"));
        }
        bar.finish("done in 1.0 s");
        assert_eq!(lines(&p), ["train loss=mse/tuned: 2 seeds × 20 epochs", "train loss=mse/tuned: done in 1.0 s"]);

        let p = captured(3, Duration::ZERO);
        let bar = p.job("tune loss=mae", 8, "");
        bar.set(3, "trial 3/8");
        drop(bar);
        assert_eq!(lines(&p), ["tune loss=mae: trial 3/8"], "no start line when there is nothing to say");
        assert_eq!(p.counts(), (1, 3), "a dropped job counts as ended");
    }

    #[test]
    fn the_overall_count_never_passes_the_total_and_reused_jobs_leave_it() {
        let p = Progress::bars(4, ProgressDrawTarget::hidden());
        p.reused(1);
        assert_eq!(p.counts(), (0, 3));
        let workers: Vec<_> = (0..6)
            .map(|k| {
                let p = p.clone();
                std::thread::spawn(move || {
                    let bar = p.job(format!("job {k}"), 5, "starting");
                    bar.set(2, "half way");
                    bar.extend(5);
                    bar.finish("done");
                })
            })
            .collect();
        for w in workers {
            w.join().unwrap();
        }
        assert_eq!(p.counts(), (3, 3), "six jobs ended of an estimated three");
        p.reused(2);
        assert_eq!(p.counts(), (3, 3));
        p.finish();
        drop(p);
        assert!(TERMINAL.lock().unwrap().is_none(), "the bars unregister when the run's progress goes");
    }
}
