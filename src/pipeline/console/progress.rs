//! `Progress`: what a run is doing while it does it. On a terminal, indicatif bars: one for the whole run (jobs
//! done of those to run, with an ETA) and one line per running job saying what it is at. Anywhere else (pipes, CI
//! logs, tests) plain timestamped lines, since bars hide themselves there and swallow what is printed through them.
//! Jobs make the same calls in both modes; `Progress` is cheap to clone and shared by the rayon workers.
//!
//! Each job's line carries an ETA measured on the job itself (its elapsed time over the steps it has done), and in
//! plain mode a job's first step is printed at once, later ones at most every 10 s; when nothing at all has been
//! printed for a minute while jobs run, a heartbeat line says which run and the whole run's ETA. The run's ETA is
//! the dry run's cost model once the run has handed it in (`cost_model`): each stage's pending jobs times their
//! measured cost, less what the running jobs have done, over the workers. Until then it is jobs done over elapsed
//! time.

use std::io::IsTerminal;
use std::sync::{Arc, Mutex, PoisonError, Weak};
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::pipeline::console::log::{clear_terminal, log, show_above, since_last_line};

/// In plain mode a running job's progress is printed at most this often, so that a log gets a line per job start
/// and end and a few in between, not one per epoch.
const PLAIN_EVERY: Duration = Duration::from_secs(10);

/// In plain mode, a silence this long while jobs run gets a heartbeat line.
const HEARTBEAT: Duration = Duration::from_secs(60);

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
    started: Instant,
    /// When this progress last printed a line (the heartbeat's silence is this and every other line's).
    last_line: Mutex<Option<Instant>>,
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
    /// The jobs running now, by name, each with the share of its steps done.
    running: Vec<(String, f64)>,
    /// The cost model's pending work, once handed in.
    model: Option<CostModel>,
}

/// The dry run's cost model of the jobs pending when it was made: per stage, the jobs not yet ended and the
/// worker-seconds each takes, and the workers they share.
struct CostModel {
    stages: Vec<(&'static str, usize, f64)>,
    workers: usize,
}

impl CostModel {
    /// The wall-clock time left: every pending job's cost, less the share the running ones have done, over the
    /// workers.
    fn left(&self, running: &[(String, f64)]) -> Duration {
        let pending: f64 = self.stages.iter().map(|&(_, jobs, each)| jobs as f64 * each).sum();
        let done: f64 = running
            .iter()
            .filter_map(|(name, share)| {
                let (_, jobs, each) = self.stages.iter().find(|s| s.0 == stage_of(name))?;
                (*jobs > 0).then_some(share * each)
            })
            .sum();
        Duration::from_secs_f64(((pending - done) / self.workers.max(1) as f64).max(0.0))
    }
}

/// The stage a job of this name belongs to (its first word; a baseline is a control job).
fn stage_of(job: &str) -> &str {
    match job.split(' ').next().unwrap_or_default() {
        "baseline" => "control",
        first => first,
    }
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

    /// Plain timestamped lines, with a heartbeat after a minute's silence.
    pub fn plain(total: u64) -> Self {
        let progress = Self::with(None, total, PLAIN_EVERY);
        progress.beat_every(HEARTBEAT);
        progress
    }

    /// Starts the heartbeat: a thread that, while the run's progress lives, prints `heartbeat_line` whenever
    /// nothing has been printed for `silence` and a job runs. It holds the progress weakly and ends with it.
    fn beat_every(&self, silence: Duration) {
        let weak: Weak<Inner> = Arc::downgrade(&self.inner);
        let tick = (silence / 10).clamp(Duration::from_millis(5), Duration::from_secs(1));
        let spawned = std::thread::Builder::new().name("moldy-heartbeat".into()).spawn(move || loop {
            std::thread::sleep(tick);
            let Some(inner) = weak.upgrade() else { return };
            let progress = Progress { inner };
            let own = progress.inner.last_line.lock().unwrap_or_else(PoisonError::into_inner).map(|t| t.elapsed());
            let quiet = [own, since_last_line()].iter().all(|t| t.is_none_or(|t| t >= silence));
            if quiet {
                if let Some(line) = progress.heartbeat_line() {
                    progress.log(line);
                }
            }
        });
        // Without the thread the run only loses its heartbeat lines.
        drop(spawned);
    }

    /// `run: 3/12 jobs done, running: train loss=mse/tuned, tune loss=mae; ETA 4m 10s`, or None when nothing
    /// runs.
    fn heartbeat_line(&self) -> Option<String> {
        let jobs = self.jobs();
        if jobs.running.is_empty() {
            return None;
        }
        let names: Vec<&str> = jobs.running.iter().map(|(n, _)| n.as_str()).collect();
        let eta = self.run_eta(&jobs);
        Some(format!("run: {}/{} jobs done, running: {}; {eta}", jobs.done, jobs.total, names.join(", ")))
    }

    /// The whole run's ETA in words, and what it comes from.
    fn run_eta(&self, jobs: &Jobs) -> String {
        match &jobs.model {
            Some(model) => format!("ETA {} (cost model)", duration_words(model.left(&jobs.running))),
            None => eta(self.inner.started.elapsed(), jobs.done, jobs.total)
                .map_or_else(|| "ETA once a job is done".to_string(), |d| format!("ETA {}", duration_words(d))),
        }
    }

    /// Hands in the dry run's cost model of the jobs pending now: per stage (`tune`, `train`, …), how many and the
    /// worker-seconds each takes; `workers` run at once. From here on the run's ETA is the model's.
    pub fn cost_model(&self, stages: Vec<(&'static str, usize, f64)>, workers: usize) {
        let mut jobs = self.jobs();
        let pending: usize = stages.iter().map(|s| s.1).sum();
        jobs.model = Some(CostModel { stages, workers });
        self.draw(&jobs);
        let line = format!("run: {pending} jobs pending; {}", self.run_eta(&jobs));
        drop(jobs);
        self.log(line);
    }

    /// Bars drawn on `target`; `log()` prints above them while they live.
    fn bars(total: u64, target: ProgressDrawTarget) -> Self {
        let multi = MultiProgress::with_draw_target(target);
        let overall = multi.add(ProgressBar::new(total));
        overall.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30.cyan/blue}] {pos}/{len} jobs, {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        show_above(multi.clone());
        Self::with(Some(Bars { multi, overall }), total, PLAIN_EVERY)
    }

    fn with(bars: Option<Bars>, total: u64, every: Duration) -> Self {
        let inner = Inner {
            bars,
            jobs: Mutex::new(Jobs { done: 0, total, reused: 0, running: Vec::new(), model: None }),
            every,
            started: Instant::now(),
            last_line: Mutex::new(None),
            #[cfg(test)]
            captured: None,
        };
        Self { inner: Arc::new(inner) }
    }

    /// A line of its own: above the bars, or a plain timestamped line.
    pub fn log(&self, message: impl AsRef<str>) {
        *self.inner.last_line.lock().unwrap_or_else(PoisonError::into_inner) = Some(Instant::now());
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
                    ProgressStyle::with_template("  {spinner} {prefix} [{bar:20}] ETA {eta} {wide_msg}")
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
        self.jobs().running.push((name.clone(), 0.0));
        JobBar {
            progress: self.clone(),
            name,
            bar,
            last_line: Mutex::new(None),
            started: Instant::now(),
            length: std::sync::atomic::AtomicU64::new(steps.max(1)),
            at_most: false,
            moved: std::sync::atomic::AtomicBool::new(false),
            ended: false,
            counts: true,
        }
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

    fn job_ended(&self, name: &str, counts: bool) {
        let mut jobs = self.jobs();
        if let Some(at) = jobs.running.iter().position(|(n, _)| n == name) {
            jobs.running.remove(at);
        }
        if !counts {
            return;
        }
        // A job the model counted as pending is no longer.
        if let Some(model) = &mut jobs.model {
            if let Some(stage) = model.stages.iter_mut().find(|s| s.0 == stage_of(name)) {
                stage.1 = stage.1.saturating_sub(1);
            }
        }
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
            let reused = if jobs.reused > 0 { format!(" ({} reused)", jobs.reused) } else { String::new() };
            b.overall.set_message(format!("{}{reused}", self.run_eta(jobs)));
        }
    }

    /// Job `name` has done `share` of its steps.
    fn job_at(&self, name: &str, share: f64) {
        let mut jobs = self.jobs();
        if let Some(job) = jobs.running.iter_mut().find(|(n, _)| n == name) {
            job.1 = share.clamp(0.0, 1.0);
        }
        if jobs.model.is_some() {
            self.draw(&jobs);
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
    /// When plain mode last printed this job's progress (`None`: not yet, so its first step prints at once).
    last_line: Mutex<Option<Instant>>,
    started: Instant,
    /// The steps announced (grown by `extend`), for the ETA.
    length: std::sync::atomic::AtomicU64,
    /// The steps are at most (a tuning level's trials may be pruned early): the ETA is an upper bound.
    at_most: bool,
    /// Whether a step past 0 was set.
    moved: std::sync::atomic::AtomicBool,
    ended: bool,
    /// Whether its end counts as a job of the run done.
    counts: bool,
}

impl JobBar {
    /// The job is at `step` of its steps, doing `message` (`epoch 7/20 val 0.0123`). Plain mode prints the first
    /// call and the first step past 0 at once, later ones only when the last line of this job is older than the
    /// repeat interval, each with the job's ETA.
    pub fn set(&self, step: u64, message: impl AsRef<str>) {
        if self.counts {
            let length = self.length.load(std::sync::atomic::Ordering::Relaxed);
            self.progress.job_at(&self.name, step as f64 / length.max(1) as f64);
        }
        match &self.bar {
            Some(bar) => {
                bar.set_position(step);
                // The bar's own ETA is the steps' pace; a job whose steps are a bound says the model's beside it.
                bar.set_message(format!("{}{}", message.as_ref(), self.model_note()));
            }
            None => {
                let mut last = self.last_line.lock().unwrap_or_else(PoisonError::into_inner);
                // The first step of real progress is news too, even right after a line at step 0.
                let first_progress = step > 0 && !self.moved.swap(true, std::sync::atomic::Ordering::Relaxed);
                if first_progress || last.is_none_or(|t| t.elapsed() >= self.progress.inner.every) {
                    *last = Some(Instant::now());
                    let length = self.length.load(std::sync::atomic::Ordering::Relaxed);
                    let bound = if self.at_most { "≤ " } else { "" };
                    let eta = eta(self.started.elapsed(), step, length)
                        .map_or_else(String::new, |d| format!(", ETA {bound}{}", duration_words(d)));
                    self.progress.log(format!("{}: {}{eta}{}", self.name, message.as_ref(), self.model_note()));
                }
            }
        }
    }

    /// For a job whose steps are only a bound (a tuning level, whose trials may be pruned), the time the cost model
    /// gives its kind of job, less the time it has run; `None` without a model.
    fn model_eta(&self) -> Option<Duration> {
        if !self.at_most {
            return None;
        }
        let jobs = self.progress.jobs();
        let model = jobs.model.as_ref()?;
        let &(_, _, each) = model.stages.iter().find(|s| s.0 == stage_of(&self.name))?;
        Some(Duration::from_secs_f64(each).saturating_sub(self.started.elapsed()))
    }

    /// `model_eta` as the job's line says it (` (≈ 9h 37m by the cost model)`), or nothing.
    fn model_note(&self) -> String {
        self.model_eta().map_or(String::new(), |d| format!(" (≈ {} by the cost model)", duration_words(d)))
    }

    /// The job's steps are an upper bound on its work (trials that may stop early): its ETA says `≤`.
    pub fn at_most(mut self) -> Self {
        self.at_most = true;
        self
    }

    /// Makes room for `steps` more steps (work that turned out longer than announced, e.g. another group of
    /// ensemble members).
    pub fn extend(&self, steps: u64) {
        self.length.fetch_add(steps, std::sync::atomic::Ordering::Relaxed);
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
        self.progress.job_ended(&self.name, false);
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
            self.progress.job_ended(&self.name, self.counts);
        }
    }
}

/// The time left after `done` of `total` units took `elapsed`, at the same rate; None before the first unit.
fn eta(elapsed: Duration, done: u64, total: u64) -> Option<Duration> {
    (done > 0 && total >= done).then(|| elapsed.mul_f64((total - done) as f64 / done as f64))
}

/// `45 s`, `4m 10s`, `2h 05m`.
fn duration_words(d: Duration) -> String {
    let s = d.as_secs();
    match s {
        0..=59 => format!("{s} s"),
        60..=3599 => format!("{}m {:02}s", s / 60, s % 60),
        _ => format!("{}h {:02}m", s / 3600, (s / 60) % 60),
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
        let got = lines(&p);
        assert_eq!(got.len(), 3, "{got:?}");
        assert_eq!(got[0], "train loss=mse/tuned: 2 seeds × 20 epochs");
        // The first step at once, with the ETA its own pace gives (19 more steps at its rate: well under a minute).
        assert!(got[1].starts_with("train loss=mse/tuned: epoch 1/20, ETA ") && got[1].ends_with(" s"), "{got:?}");
        assert_eq!(got[2], "train loss=mse/tuned: done in 1.0 s");

        // A line at step 0 does not hold back the first real step.
        let p = captured(3, Duration::from_secs(3600));
        let bar = p.job("tune loss=cosine", 10, "");
        bar.set(0, "trial 0 of 10");
        bar.set(1, "trial 0: epoch 1/1");
        bar.set(2, "trial 1: epoch 1/1");
        let got = lines(&p);
        assert_eq!(got.len(), 2, "{got:?}");
        assert_eq!(got[0], "tune loss=cosine: trial 0 of 10");
        assert!(got[1].starts_with("tune loss=cosine: trial 0: epoch 1/1, ETA "), "{got:?}");
        drop(bar);

        let p = captured(3, Duration::ZERO);
        let bar = p.job("tune loss=mae", 8, "").at_most();
        bar.set(3, "trial 3/8");
        drop(bar);
        assert_eq!(lines(&p), ["tune loss=mae: trial 3/8, ETA ≤ 0 s"], "no start line when there is nothing to say");
        assert_eq!(p.counts(), (1, 3), "a dropped job counts as ended");
    }

    #[test]
    fn a_silence_while_jobs_run_gets_a_heartbeat_with_the_runs_eta_and_none_when_idle() {
        let p = captured(4, Duration::from_secs(3600));
        p.beat_every(Duration::from_millis(40));
        let done = p.job("train a", 1, "");
        done.finish("done");
        let bar = p.job("tune loss=mse", 10, "");
        let deadline = Instant::now() + Duration::from_secs(5);
        let beat = loop {
            std::thread::sleep(Duration::from_millis(20));
            if let Some(line) = lines(&p).into_iter().find(|l| l.starts_with("run: ")) {
                break line;
            }
            assert!(Instant::now() < deadline, "no heartbeat within 5 s: {:?}", lines(&p));
        };
        assert!(beat.starts_with("run: 1/4 jobs done, running: tune loss=mse; ETA "), "{beat}");
        drop(bar);
        // Idle: nothing runs, so nothing more is said.
        std::thread::sleep(Duration::from_millis(100));
        let count = lines(&p).iter().filter(|l| l.starts_with("run: ")).count();
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(lines(&p).iter().filter(|l| l.starts_with("run: ")).count(), count);
    }

    #[test]
    fn the_cost_model_sets_the_runs_eta_less_what_ended_and_what_the_running_jobs_did() {
        let p = captured(8, Duration::from_secs(3600));
        // Two tuning levels of 100 worker-seconds each and four trainings of 50, on two workers: 200 s.
        p.cost_model(vec![("tune", 2, 100.0), ("train", 4, 50.0)], 2);
        assert_eq!(lines(&p), ["run: 6 jobs pending; ETA 3m 20s (cost model)"]);
        let left = || {
            let jobs = p.jobs();
            jobs.model.as_ref().unwrap().left(&jobs.running).as_secs_f64()
        };
        let tune = p.job("tune loss=mse", 10, "").at_most();
        tune.set(5, "half its steps");
        assert!((left() - 175.0).abs() < 1e-9, "{}", left());
        // The model gives a tuning level (whose steps are only a bound) its own ETA: its cost less its time so far.
        let eta = tune.model_eta().unwrap();
        assert!(eta <= Duration::from_secs(100) && eta > Duration::from_secs(90), "{eta:?}");
        p.job("train loss=mse/tuned", 3, "").finish("done");
        assert!((left() - 150.0).abs() < 1e-9, "{}", left());
        // A baseline is a control job, which the model does not hold here: it changes nothing.
        p.job("baseline pid", 1, "").finish("done");
        assert!((left() - 150.0).abs() < 1e-9, "{}", left());
        assert!(p.heartbeat_line().unwrap().ends_with("; ETA 2m 30s (cost model)"), "{:?}", p.heartbeat_line());
        drop(tune);
        assert!((left() - 125.0).abs() < 1e-9, "an ended tuning level leaves the model: {}", left());
        assert_eq!(stage_of("baseline analytical_mppi"), "control");
        assert_eq!(stage_of("tune loss=mae trials 3,4"), "tune");
    }

    #[test]
    fn etas_extrapolate_the_measured_pace_and_read_in_words() {
        assert_eq!(eta(Duration::from_secs(10), 0, 5), None, "no pace before the first unit");
        assert_eq!(eta(Duration::from_secs(10), 2, 5), Some(Duration::from_secs(15)));
        assert_eq!(eta(Duration::from_secs(10), 5, 5), Some(Duration::ZERO));
        assert_eq!(eta(Duration::from_secs(10), 6, 5), None, "past an estimated total");
        assert_eq!(duration_words(Duration::from_secs(45)), "45 s");
        assert_eq!(duration_words(Duration::from_secs(250)), "4m 10s");
        assert_eq!(duration_words(Duration::from_secs(7500)), "2h 05m");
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
