//! The dry run's text: a pure function of what the other modules worked out (the header's facts, the table, the
//! cost notes and the assumptions), wrapped to 80 columns, with the table's work column wrapping under itself.

use std::fmt::Write as _;
use std::path::PathBuf;

use crate::spec::ControllerChoice;
use crate::util::numbers::significant;

use super::costs::{Assumption, Cost, CostOrigin, Note, TuneMeasure};
use super::layout::{Pruning, TuneEpochs};
use super::recorded::Database;
use super::shape::{Dims, Shape};
use super::table::{CostTable, PendingWork};

/// Lines of the report are wrapped to this width.
pub(super) const WIDTH: usize = 80;
/// The table's columns before the pending work: stage, jobs, done, pending, CPU-hours.
const TABLE_PREFIX: usize = 40;

/// Everything the report says.
pub(super) struct DryRun {
    pub(super) experiment: String,
    pub(super) executor: ExecutorLine,
    /// The CPU's description and cores.
    pub(super) cpu: (String, usize),
    pub(super) database: Database,
    pub(super) dataset: DatasetLine,
    pub(super) measured: Measured,
    pub(super) table: CostTable,
    /// The networks' inputs and outputs, to describe a shape.
    pub(super) dims: Dims,
    pub(super) notes: Vec<Note>,
    pub(super) assumptions: Vec<Assumption>,
    pub(super) closing: Closing,
}

/// Where the jobs run.
pub(super) enum ExecutorLine {
    Local { workers: usize, threads: usize, device: String },
    Slurm { partition: String, cpus_per_task: usize, max_jobs: usize, device: String },
}

/// The dataset the run would use.
pub(super) struct DatasetLine {
    pub(super) train_rows: usize,
    pub(super) validation_rows: usize,
    pub(super) key: String,
    /// Its directory, when it is in the results directory already.
    pub(super) cached_at: Option<PathBuf>,
    /// Seconds it took to build in memory (when not cached).
    pub(super) seconds: f64,
}

/// How the costs were measured here.
pub(super) struct Measured {
    pub(super) seconds: f64,
    pub(super) threads: usize,
    pub(super) debug_build: bool,
}

/// The last line: the CPU-hours, the wall-clock hours on `workers`, and on Slurm the sbatch jobs.
pub(super) struct Closing {
    pub(super) workers: usize,
    /// (sbatch jobs, `--cpus-per-task`) on Slurm.
    pub(super) slurm: Option<(usize, usize)>,
}

/// The dry run's report.
pub(super) fn render(r: &DryRun) -> String {
    let mut out = String::new();
    for line in header(r) {
        push_wrapped(&mut out, &line);
    }
    out.push('\n');
    write_table(&mut out, &r.table);
    out.push('\n');
    if !r.notes.is_empty() {
        push_wrapped(&mut out, &format!("per-unit costs (worker-seconds on {} thread(s)):", r.measured.threads));
        for n in &r.notes {
            push_wrapped(&mut out, &format!("  {}", note(n, r.dims)));
        }
    }
    push_wrapped(&mut out, "assumptions:");
    for a in &r.assumptions {
        push_wrapped(&mut out, &format!("  - {}", assumption(a)));
    }
    out.push('\n');
    push_wrapped(&mut out, &closing(&r.closing, &r.table));
    out
}

/// `text` wrapped to the report's width, each line ended.
fn push_wrapped(out: &mut String, text: &str) {
    for l in wrap(text, WIDTH) {
        out.push_str(&l);
        out.push('\n');
    }
}

/// The lines above the table: what runs where, the database, the dataset, where the numbers come from.
fn header(r: &DryRun) -> Vec<String> {
    let executor = match &r.executor {
        ExecutorLine::Local { workers, threads, device } => {
            format!("executor: local, {workers} workers × {threads} thread(s) on {device}")
        }
        ExecutorLine::Slurm { partition, cpus_per_task, max_jobs, device } => format!(
            "executor: slurm, partition {}, --cpus-per-task {cpus_per_task}, at most {max_jobs} jobs at once, \
             device {device}",
            if partition.is_empty() { "(the cluster's default)" } else { partition.as_str() },
        ),
    };
    let d = &r.dataset;
    let m = &r.measured;
    vec![
        format!("dry run of experiment `{}`: nothing is run or written", r.experiment),
        executor,
        format!("cpu: {} ({} cores)", r.cpu.0, r.cpu.1),
        format!("database: {}", database(&r.database)),
        format!(
            "dataset: {} train / {} validation samples, key {}, {}",
            d.train_rows,
            d.validation_rows,
            d.key,
            match &d.cached_at {
                Some(dir) => format!("cached at {}", dir.display()),
                None => format!("built in memory in {:.2} s (not saved)", d.seconds),
            }
        ),
        format!(
            "numbers: per-unit costs measured here just now ({:.2} s, {} thread(s), {} build{}), or recorded by \
             earlier runs in the database where marked",
            m.seconds,
            m.threads,
            if m.debug_build { "a debug" } else { "this release" },
            if m.debug_build { ": slower than release" } else { "" }
        ),
    ]
}

fn database(d: &Database) -> String {
    match d {
        Database::Missing(file) => format!("{} does not exist: no job is done", file.display()),
        Database::TooOld { file, found, supported } => format!(
            "{} has schema version {found} (this build: {supported}; a run migrates it first): not read, so no job \
             counts as done",
            file.display()
        ),
        Database::Empty(file) => format!("{} holds no results yet: no job is done", file.display()),
        Database::NoExperiment { file, experiment } => {
            format!("{} (read-only) has no experiment `{experiment}`: no job is done", file.display())
        }
        Database::Read(file) => format!("{} (opened read-only)", file.display()),
    }
}

/// The table; its work column wraps under itself, so that the table fits 80 columns.
fn write_table(out: &mut String, table: &CostTable) {
    let _ = writeln!(out, "{:<9} {:>5} {:>5} {:>5} {:>10}  pending work", "stage", "jobs", "done", "pend", "CPU-h");
    let margin = " ".repeat(TABLE_PREFIX);
    for r in &table.rows {
        let hours = r.cpu_hours.map_or("-".to_string(), hours_text);
        let prefix = format!("{:<9} {:>5} {:>5} {:>5} {:>10}  ", r.stage, r.jobs, r.done, r.jobs - r.done, hours);
        for (k, l) in wrap(&work(&r.work), WIDTH - TABLE_PREFIX).iter().enumerate() {
            let row = format!("{}{}", if k == 0 { &prefix } else { &margin }, l.trim_start());
            let _ = writeln!(out, "{}", row.trim_end());
        }
    }
    let (jobs, done) = table.rows.iter().fold((0, 0), |(j, d), r| (j + r.jobs, d + r.done));
    let total = hours_text(table.cpu_hours);
    let _ = writeln!(out, "{:<9} {:>5} {:>5} {:>5} {:>10}", "total", jobs, done, jobs - done, total);
}

/// A stage's pending work, as its row says it.
fn work(w: &PendingWork) -> String {
    match w {
        PendingWork::Nothing => String::new(),
        PendingWork::DatasetBuilt { samples } => format!("{samples} samples, built as measured here"),
        PendingWork::DatasetCached => "found in the results directory: recorded only".into(),
        PendingWork::Tune { levels, trials, epochs, rows, units } => format!(
            "{levels} lv × {trials} trials × {} ep × {rows} smp = {}",
            significant(*epochs, 3),
            significant(*units, 3)
        ),
        PendingWork::Train { configs, each: Some((seeds, epochs)), rows, units } => {
            format!("{configs} cfg × {seeds} seeds × {epochs} ep × {rows} smp = {}", significant(*units, 3))
        }
        PendingWork::Train { configs, each: None, units, .. } => {
            format!("{configs} cfg: {} member-sample-epochs", significant(*units, 3))
        }
        PendingWork::NoOpenLoopTruth { source } => format!("none: no open-loop truth for `data.source: {source}`"),
        PendingWork::Validate { models, steps, units } => {
            format!("{models} models × {steps} steps = {}", significant(*units, 3))
        }
        PendingWork::NoSimulator => "skipped: the plant has no simulator".into(),
        PendingWork::Control { configs, trials, steps, baselines } => {
            let mut work =
                if *configs > 0 { format!("{configs} cfg, {trials} trials × {steps} steps") } else { String::new() };
            if !baselines.is_empty() {
                if !work.is_empty() {
                    work.push_str(" + ");
                }
                work.push_str(&baselines.join(", "));
            }
            work
        }
        PendingWork::Figures { count } => format!("{count} figures, redrawn on every run"),
        PendingWork::NoFigures => "none listed under `figures:`".into(),
    }
}

/// `12→256×2→8 batch 512`: a network of the run's inputs and outputs.
fn shape(s: &Shape, dims: Dims) -> String {
    let layers = if s.extra == 0 { String::new() } else { format!("×{}", s.extra + 1) };
    format!("{}→{}{layers}→{} batch {}", dims.inputs, s.hidden, dims.outputs, s.batch)
}

fn origin(o: CostOrigin) -> &'static str {
    match o {
        CostOrigin::Measured => "measured",
        CostOrigin::Recorded => "recorded",
    }
}

/// One per-unit cost line: the number used, and where it came from.
fn note(n: &Note, dims: Dims) -> String {
    match n {
        Note::Tune { here, recorded: Some((per_unit, trials)) } => format!(
            "tune: {} s per trial-sample-epoch, the mean of {trials} recorded trials (used); here: {}",
            sci(*per_unit),
            tune_measure(here, dims)
        ),
        Note::Tune { here, recorded: None } => format!("tune: per trial-sample-epoch: {}", tune_measure(here, dims)),
        Note::Train { shape: s, used, here, members } => format!(
            "train: {} s per member-sample-epoch, {} ({}{})",
            sci(used.seconds),
            shape(s, dims),
            origin(used.origin),
            match used.origin {
                CostOrigin::Recorded => format!("; here {} s with {members} members", sci(*here)),
                CostOrigin::Measured => format!(", {members} members"),
            }
        ),
        Note::TrainAsTuning(Cost { seconds, origin: o }) => format!(
            "train: {} s per member-sample-epoch where tuning has not chosen the shape yet: tuning's ({})",
            sci(*seconds),
            origin(*o)
        ),
        Note::Validate { seconds, shape: s } => {
            format!("validate: {} s per model-step, {} (measured)", sci(*seconds), shape(s, dims))
        }
        Note::Nempc { used, here, recorded_trials: Some(rows), shape: s, planners, .. } => format!(
            "{}: {} s per step per lock-step trial, the median of {rows} recorded trials with these settings \
             (used); here {} s, {}, {}",
            planner_names(planners),
            sci(used.seconds),
            sci(*here),
            planner_shapes(planners),
            shape(s, dims)
        ),
        Note::Nempc { here, trials, recorded_trials: None, shape: s, planners, .. } => format!(
            "{}: {} s per step per trial: {trials} trials in lock-step, {}, {} (measured)",
            planner_names(planners),
            sci(*here),
            planner_shapes(planners),
            shape(s, dims)
        ),
        Note::Pid { seconds, tuned, cut } => format!(
            "pid: {} s for the whole baseline: {} on a {cut}-step cut of the task, scaled by its steps (measured)",
            significant(*seconds, 3),
            if *tuned { "gains tuned and run" } else { "run" },
        ),
        Note::Analytical { planner, used, here } => format!(
            "analytical: {} s per step: {} on the true plant ({}{})",
            sci(used.seconds),
            planner.label(),
            origin(used.origin),
            if used.origin == CostOrigin::Recorded { format!("; here {} s", sci(*here)) } else { String::new() }
        ),
    }
}

/// `nempc`, or a controller study's planners: `nempc + mppi + cem`.
fn planner_names(planners: &[(ControllerChoice, usize, usize)]) -> String {
    planners.iter().map(|p| p.0.name()).collect::<Vec<_>>().join(" + ")
}

/// `P 200 H 25`, or each planner's: `nempc P 200 H 20, mppi P 1000 H 20`.
fn planner_shapes(planners: &[(ControllerChoice, usize, usize)]) -> String {
    match planners {
        [(_, p, h)] => format!("P {p} H {h}"),
        _ => planners.iter().map(|(k, p, h)| format!("{k} P {p} H {h}")).collect::<Vec<_>>().join(", "),
    }
}

fn tune_measure(m: &TuneMeasure, dims: Dims) -> String {
    match m {
        TuneMeasure::One { shape: s, seconds } => {
            format!("{} s, {} (measured, 1 trial)", sci(*seconds), shape(s, dims))
        }
        TuneMeasure::AtMean { seconds, mean_macs, small, large } => format!(
            "{} s at the space's mean of {} MACs per sample, linear between {} ({} s) and {} ({} s), both measured \
             with 1 trial",
            sci(*seconds),
            significant(*mean_macs, 3),
            shape(&small.0, dims),
            sci(small.1),
            shape(&large.0, dims),
            sci(large.1),
        ),
    }
}

fn assumption(a: &Assumption) -> String {
    match a {
        Assumption::DoneByKey => "done: a job whose own key the database records done, as the run decides; the keys \
             of a configuration's training, validation and control hold its tuning's and training's results, so \
             they count as pending until those are done"
            .into(),
        Assumption::OtherSpec => "the database's latest run of this experiment had another spec: only the jobs this \
             spec shares with it count as done"
            .into(),
        Assumption::Forced(first) => format!(
            "--force {first}: the done jobs of {first} and of every later stage count as pending (they are redone)"
        ),
        Assumption::TuneEpochs(e) => tune_epochs(e),
        Assumption::TuneUnpruned { max_epochs, cpu_hours } => format!(
            "tune: without pruning every trial trains {max_epochs} epochs: {} CPU-h (upper bound)",
            hours_text(*cpu_hours)
        ),
        Assumption::TuneUniformDraws => "tune: each parameter drawn uniformly over its values (TPE draws so for its \
             startup trials, then concentrates on good ones); one trial per ensemble"
            .into(),
        Assumption::TuneBatch(batch) => format!(
            "tune: batch {batch}: trials that differ only in learning_rate train as one ensemble, costed as if alone \
             (conservative)"
        ),
        Assumption::TuneBatchSizeSearched(batch) => {
            format!("tune: batch_size is searched; measured at the train section's {batch}")
        }
        Assumption::TuneObjectiveUncounted => {
            "tune: the objective's rollouts or control trials at each rung are not counted".into()
        }
        Assumption::TrainAtSpaceMean => {
            "train: shapes that tuning has not chosen yet are costed at the space's mean, as tuning".into()
        }
        Assumption::ControlLockstep { trials } => format!(
            "control: a configuration's models run in lock-step, one solve per step for all of them, costed as \
             {trials} trials' time scaled linearly to its model count (conservative: lock-step shares fixed costs), \
             and by multiply-adds for other shapes; no model diverges"
        ),
        Assumption::SlurmThreads { job, here } => {
            format!("a Slurm job computes on {job} threads; here {here} were used (this machine's cores): nodes differ")
        }
        Assumption::FiguresNotEstimated => {
            "figures: drawn from the database on every run, in seconds: not estimated".into()
        }
        Assumption::WallClock { workers } => format!(
            "wall-clock: a stage's jobs share the {workers} workers perfectly, never faster than its longest job; \
             stages run one after another, the baselines before the configurations' control jobs"
        ),
    }
}

/// The epochs of a tuning trial, and how they were worked out.
fn tune_epochs(e: &TuneEpochs) -> String {
    let max = e.max_epochs;
    match &e.pruning {
        Pruning::Asha { grace, eta, rungs, halving, trials } => {
            let list: Vec<String> = rungs.iter().map(usize::to_string).collect();
            format!(
                "tune: ASHA grace {grace}, η {eta}, max {max} epochs, rungs at {}: successive halving (a fraction \
                 η^-k of trials reaching rung k) gives {} epochs per trial; the real scheduler over {trials} trials \
                 of i.i.d. quality (curves that never cross; the first trials at a rung always go on) gives {} \
                 (used); TPE's later, better trials go on more often than i.i.d. ones",
                if list.is_empty() { "none".to_string() } else { list.join(", ") },
                significant(*halving, 3),
                significant(e.used, 3),
            )
        }
        Pruning::None => format!("tune: no scheduler, every trial trains its {max} epochs"),
    }
}

fn closing(c: &Closing, table: &CostTable) -> String {
    let mut closing = format!(
        "estimate: {} CPU-hours pending (≈ {} h on {} {})",
        hours_text(table.cpu_hours),
        hours_text(table.wall / 3600.0),
        c.workers,
        if c.slurm.is_some() { "Slurm jobs at once" } else { "workers here" }
    );
    if let Some((jobs, cpus_per_task)) = c.slurm {
        let _ = write!(closing, "; slurm: ≈ {jobs} sbatch jobs of --cpus-per-task {cpus_per_task}");
    }
    closing
}

/// Hours for the table: three significant digits, whole numbers from 100 up.
fn hours_text(h: f64) -> String {
    // An empty sum of floats is -0.
    if h <= 0.0 {
        return "0".into();
    }
    if h >= 100.0 {
        format!("{h:.0}")
    } else {
        significant(h, 3)
    }
}

/// Seconds in scientific notation, three digits.
fn sci(s: f64) -> String {
    format!("{s:.2e}")
}

/// `text` broken at spaces into lines of at most `width` characters, later lines indented as the first is plus
/// four spaces (a word longer than a line stays whole).
pub(super) fn wrap(text: &str, width: usize) -> Vec<String> {
    let indent = text.len() - text.trim_start().len();
    let next_indent = " ".repeat(indent + 4);
    let mut lines = Vec::new();
    let mut current = " ".repeat(indent);
    let mut empty = true;
    for word in text.split_whitespace() {
        let len = current.chars().count() + usize::from(!empty) + word.chars().count();
        if !empty && len > width {
            lines.push(std::mem::replace(&mut current, next_indent.clone()));
            empty = true;
        }
        if !empty {
            current.push(' ');
        }
        current.push_str(word);
        empty = false;
    }
    lines.push(current);
    lines
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::estimate::table::Row;
    use crate::pipeline::plan::StageKind;

    fn row(stage: &'static str, jobs: usize, done: usize, cpu_hours: Option<f64>, work: PendingWork) -> Row {
        Row { stage, jobs, done, work, seconds: None, coordinator: 0.0, wall: 0.0, cpu_hours }
    }

    fn shape(hidden: usize, extra: usize) -> Shape {
        Shape { hidden, extra, batch: 256 }
    }

    /// The quickstart's dry run on an empty results directory, as `moldy run --dry-run` printed it on a 2-core
    /// machine, with its numbers typed in.
    fn quickstart() -> DryRun {
        let measured = Cost { seconds: 0.0, origin: CostOrigin::Measured };
        let rows = vec![
            row("dataset", 1, 0, Some(2.82e-7), PendingWork::DatasetBuilt { samples: 4000 }),
            row(
                "tune",
                2,
                0,
                Some(8.52e-6),
                PendingWork::Tune { levels: 2, trials: 5, epochs: 3.31, rows: 3200, units: 1.06e5 },
            ),
            row(
                "train",
                4,
                0,
                Some(3.78e-5),
                PendingWork::Train { configs: 4, each: Some((4, 10)), rows: 3200, units: 5.12e5 },
            ),
            row("validate", 4, 0, Some(3.25e-6), PendingWork::Validate { models: 16, steps: 100, units: 1600.0 }),
            row(
                "control",
                6,
                0,
                Some(0.000505),
                PendingWork::Control { configs: 4, trials: 16, steps: 400, baselines: vec!["pid", "analytical"] },
            ),
            row("figures", 1, 0, None, PendingWork::Figures { count: 3 }),
        ];
        DryRun {
            experiment: "quickstart".into(),
            executor: ExecutorLine::Local { workers: 2, threads: 1, device: "cpu".into() },
            cpu: ("AMD EPYC (avx2 fma)".into(), 2),
            database: Database::Missing("results/moldy.sqlite".into()),
            dataset: DatasetLine {
                train_rows: 3200,
                validation_rows: 800,
                key: "3965163635a83ea6".into(),
                cached_at: None,
                seconds: 0.001,
            },
            measured: Measured { seconds: 0.08, threads: 1, debug_build: false },
            table: CostTable { rows, cpu_hours: 0.000555, wall: 0.000346 * 3600.0 },
            dims: Dims { inputs: 3, outputs: 2 },
            notes: vec![
                Note::Tune {
                    here: TuneMeasure::AtMean {
                        seconds: 2.89e-7,
                        mean_macs: 187.0,
                        small: (shape(16, 0), 2.60e-7),
                        large: (shape(64, 0), 3.26e-7),
                    },
                    recorded: None,
                },
                Note::Train {
                    shape: shape(32, 0),
                    used: Cost { seconds: 2.42e-7, ..measured },
                    here: 2.42e-7,
                    members: 4,
                },
                Note::TrainAsTuning(Cost { seconds: 2.89e-7, ..measured }),
                Note::Validate { seconds: 7.32e-6, shape: shape(32, 0) },
                Note::Nempc {
                    used: Cost { seconds: 1.91e-4, ..measured },
                    here: 1.91e-4,
                    trials: 4,
                    recorded_trials: None,
                    shape: shape(32, 0),
                    planners: vec![(ControllerChoice::Nempc, 200, 25)],
                },
                Note::Pid { seconds: 0.168, tuned: true, cut: 50 },
                Note::Analytical {
                    planner: ControllerChoice::Nempc,
                    used: Cost { seconds: 8.09e-4, ..measured },
                    here: 8.09e-4,
                },
            ],
            assumptions: vec![
                Assumption::DoneByKey,
                Assumption::TuneEpochs(TuneEpochs {
                    used: 3.31,
                    max_epochs: 6,
                    pruning: Pruning::Asha { grace: 1, eta: 3.0, rungs: vec![1, 3], halving: 2.0, trials: 5 },
                }),
                Assumption::TuneUnpruned { max_epochs: 6, cpu_hours: 1.54e-5 },
                Assumption::TuneUniformDraws,
                Assumption::TrainAtSpaceMean,
                Assumption::ControlLockstep { trials: 4 },
                Assumption::FiguresNotEstimated,
                Assumption::WallClock { workers: 2 },
            ],
            closing: Closing { workers: 2, slurm: None },
        }
    }

    /// What the dry run printed before its costs were typed, word for word.
    const QUICKSTART: &str = "\
dry run of experiment `quickstart`: nothing is run or written
executor: local, 2 workers × 1 thread(s) on cpu
cpu: AMD EPYC (avx2 fma) (2 cores)
database: results/moldy.sqlite does not exist: no job is done
dataset: 3200 train / 800 validation samples, key 3965163635a83ea6, built in
    memory in 0.00 s (not saved)
numbers: per-unit costs measured here just now (0.08 s, 1 thread(s), this
    release build), or recorded by earlier runs in the database where marked

stage      jobs  done  pend      CPU-h  pending work
dataset       1     0     1    2.82e-7  4000 samples, built as measured here
tune          2     0     2    8.52e-6  2 lv × 5 trials × 3.31 ep × 3200 smp =
                                        1.06e5
train         4     0     4    3.78e-5  4 cfg × 4 seeds × 10 ep × 3200 smp =
                                        5.12e5
validate      4     0     4    3.25e-6  16 models × 100 steps = 1.60e3
control       6     0     6   0.000505  4 cfg, 16 trials × 400 steps + pid,
                                        analytical
figures       1     0     1          -  3 figures, redrawn on every run
total        18     0    18   0.000555

per-unit costs (worker-seconds on 1 thread(s)):
  tune: per trial-sample-epoch: 2.89e-7 s at the space's mean of 187 MACs per
      sample, linear between 3→16→2 batch 256 (2.60e-7 s) and 3→64→2 batch 256
      (3.26e-7 s), both measured with 1 trial
  train: 2.42e-7 s per member-sample-epoch, 3→32→2 batch 256 (measured, 4
      members)
  train: 2.89e-7 s per member-sample-epoch where tuning has not chosen the shape
      yet: tuning's (measured)
  validate: 7.32e-6 s per model-step, 3→32→2 batch 256 (measured)
  nempc: 1.91e-4 s per step per trial: 4 trials in lock-step, P 200 H 25, 3→32→2
      batch 256 (measured)
  pid: 0.168 s for the whole baseline: gains tuned and run on a 50-step cut of
      the task, scaled by its steps (measured)
  analytical: 8.09e-4 s per step: NEMPC on the true plant (measured)
assumptions:
  - done: a job whose own key the database records done, as the run decides; the
      keys of a configuration's training, validation and control hold its
      tuning's and training's results, so they count as pending until those are
      done
  - tune: ASHA grace 1, η 3, max 6 epochs, rungs at 1, 3: successive halving (a
      fraction η^-k of trials reaching rung k) gives 2.00 epochs per trial; the
      real scheduler over 5 trials of i.i.d. quality (curves that never cross;
      the first trials at a rung always go on) gives 3.31 (used); TPE's later,
      better trials go on more often than i.i.d. ones
  - tune: without pruning every trial trains 6 epochs: 1.54e-5 CPU-h (upper
      bound)
  - tune: each parameter drawn uniformly over its values (TPE draws so for its
      startup trials, then concentrates on good ones); one trial per ensemble
  - train: shapes that tuning has not chosen yet are costed at the space's mean,
      as tuning
  - control: a configuration's models run in lock-step, one solve per step for
      all of them, costed as 4 trials' time scaled linearly to its model count
      (conservative: lock-step shares fixed costs), and by multiply-adds for
      other shapes; no model diverges
  - figures: drawn from the database on every run, in seconds: not estimated
  - wall-clock: a stage's jobs share the 2 workers perfectly, never faster than
      its longest job; stages run one after another, the baselines before the
      configurations' control jobs

estimate: 0.000555 CPU-hours pending (≈ 0.000346 h on 2 workers here)
";

    #[test]
    fn the_quickstart_report_reads_as_it_did() {
        let text = render(&quickstart());
        for (k, (got, want)) in text.lines().zip(QUICKSTART.lines()).enumerate() {
            assert_eq!(got, want, "line {}", k + 1);
        }
        assert_eq!(text, QUICKSTART);
        assert!(text.lines().all(|l| l.chars().count() <= WIDTH), "{text}");
    }

    #[test]
    fn recorded_costs_say_so_and_name_what_was_measured_here() {
        let mut r = quickstart();
        r.executor =
            ExecutorLine::Slurm { partition: String::new(), cpus_per_task: 4, max_jobs: 32, device: "cpu".into() };
        r.database = Database::TooOld { file: "r/moldy.sqlite".into(), found: 3, supported: 4 };
        r.dataset.cached_at = Some("r/datasets/3965163635a83ea6".into());
        r.measured.debug_build = true;
        let recorded = |seconds| Cost { seconds, origin: CostOrigin::Recorded };
        r.notes = vec![
            Note::Tune { here: TuneMeasure::One { shape: shape(32, 1), seconds: 3e-7 }, recorded: Some((2.5e-7, 12)) },
            Note::Train { shape: shape(32, 0), used: recorded(2e-7), here: 2.42e-7, members: 4 },
            Note::Nempc {
                used: recorded(1.5e-4),
                here: 1.91e-4,
                trials: 4,
                recorded_trials: Some(16),
                shape: shape(32, 0),
                planners: vec![(ControllerChoice::Nempc, 200, 25)],
            },
            Note::Pid { seconds: 12.345, tuned: false, cut: 50 },
            Note::Analytical { planner: ControllerChoice::Nempc, used: recorded(7e-4), here: 8.09e-4 },
        ];
        r.assumptions = vec![
            Assumption::OtherSpec,
            Assumption::Forced(StageKind::Train),
            Assumption::TuneEpochs(TuneEpochs { used: 6.0, max_epochs: 6, pruning: Pruning::None }),
            Assumption::SlurmThreads { job: 4, here: 2 },
        ];
        r.closing = Closing { workers: 32, slurm: Some((18, 4)) };
        // The report's words, whatever the wrapping.
        let words = |s: &str| s.split_whitespace().collect::<Vec<_>>().join(" ");
        let text = words(&render(&r));
        let expected = [
            "executor: slurm, partition (the cluster's default), --cpus-per-task 4, at most 32 jobs at once, device cpu",
            "database: r/moldy.sqlite has schema version 3 (this build: 4; a run migrates it first): not read, so no \
             job counts as done",
            "key 3965163635a83ea6, cached at r/datasets/3965163635a83ea6",
            "(0.08 s, 1 thread(s), a debug build: slower than release)",
            "  tune: 2.50e-7 s per trial-sample-epoch, the mean of 12 recorded trials (used); here: 3.00e-7 s, \
             3→32×2→2 batch 256 (measured, 1 trial)",
            "  train: 2.00e-7 s per member-sample-epoch, 3→32→2 batch 256 (recorded; here 2.42e-7 s with 4 members)",
            "  nempc: 1.50e-4 s per step per lock-step trial, the median of 16 recorded trials with these settings \
             (used); here 1.91e-4 s, P 200 H 25, 3→32→2 batch 256",
            "  pid: 12.3 s for the whole baseline: run on a 50-step cut",
            "  analytical: 7.00e-4 s per step: NEMPC on the true plant (recorded; here 8.09e-4 s)",
            "  - the database's latest run of this experiment had another spec: only the jobs this spec shares with \
             it count as done",
            "  - --force train: the done jobs of train and of every later stage count as pending (they are redone)",
            "  - tune: no scheduler, every trial trains its 6 epochs",
            "  - a Slurm job computes on 4 threads; here 2 were used (this machine's cores): nodes differ",
            "estimate: 0.000555 CPU-hours pending (≈ 0.000346 h on 32 Slurm jobs at once); slurm: ≈ 18 sbatch jobs \
             of --cpus-per-task 4",
        ];
        for e in expected {
            assert!(text.contains(&words(e)), "no `{e}` in\n{text}");
        }
    }

    #[test]
    fn work_the_stages_do_not_have_reads_as_such() {
        let none = PendingWork::Control { configs: 0, trials: 0, steps: 400, baselines: vec![] };
        assert_eq!(work(&none), "");
        let baselines = PendingWork::Control { configs: 0, trials: 0, steps: 400, baselines: vec!["pid"] };
        assert_eq!(work(&baselines), "pid");
        assert_eq!(
            work(&PendingWork::Train { configs: 3, each: None, rows: 10, units: 12345.0 }),
            "3 cfg: 1.23e4 member-sample-epochs"
        );
        assert_eq!(
            work(&PendingWork::NoOpenLoopTruth { source: "file" }),
            "none: no open-loop truth for `data.source: file`"
        );
        assert_eq!(
            work(&PendingWork::NoOpenLoopTruth { source: "recordings" }),
            "none: no open-loop truth for `data.source: recordings`"
        );
        assert_eq!(work(&PendingWork::NoSimulator), "skipped: the plant has no simulator");
        assert_eq!(work(&PendingWork::NoFigures), "none listed under `figures:`");
        assert_eq!(work(&PendingWork::DatasetCached), "found in the results directory: recorded only");
        // CPU-hours: three significant digits below 100, whole from 100 up, and an empty sum (-0) as 0.
        assert_eq!(
            (hours_text(-0.0), hours_text(0.0123456), hours_text(239.4)),
            ("0".into(), "0.0123".into(), "239".into())
        );
    }

    #[test]
    fn lines_wrap_at_spaces_under_their_own_indent() {
        let lines = wrap(&format!("  - {}", "word ".repeat(60)), 40);
        assert!(lines.iter().all(|l| l.chars().count() <= 40), "{lines:?}");
        assert_eq!(lines[0], format!("  - {}", ["word"; 7].join(" ")));
        assert!(lines[1].starts_with("      word"));
        // A word longer than the width stays whole on a line of its own.
        let long = "x".repeat(50);
        assert_eq!(wrap(&format!("a {long} b"), 40), ["a".to_string(), format!("    {long}"), "    b".to_string()]);
    }
}
