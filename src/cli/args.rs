//! The command line, as clap types. Values stay close to what the user typed; the library checks them.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

use crate::pipeline::StageKind;
use crate::spec::DeviceChoice;
/// Where results live, and `moldy serve`'s arguments: the dashboard's binary parses them too.
pub use moldy_results::cli::{ResultsArgs, ServeArgs};

/// Learn robot dynamics with neural networks and prove the models in closed-loop control.
#[derive(Debug, Parser)]
#[command(name = "moldy", version, about, propagate_version = true)]
#[command(
    after_help = "Examples:\n  moldy run experiments/loss_study.yaml\n  moldy validate experiments/quickstart.yaml --set data.samples=500\n  moldy doctor"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Write a new experiment file from the commented template: every key, with its default.
    #[command(after_help = "Examples:\n  moldy init my_study\n  moldy init my_study --out experiments/my_study.yaml")]
    Init(InitArgs),
    /// Run an experiment: data → tuning → training → validation → control → figures.
    #[command(
        after_help = "Examples:\n  moldy run experiments/loss_study.yaml\n  moldy run experiments/quickstart.yaml --set data.samples=2000 --device cpu\n  moldy run experiments/loss_study.yaml --force control\n  moldy run experiments/loss_study_paper.yaml --dry-run\n  moldy run experiments/quickstart.yaml --executor slurm --set resources.executor.partition=debug\n\nCtrl-C stops cleanly: running jobs stop at their next epoch or control step and are recorded\n`interrupted`, no new job starts, and the run exits 130; `moldy run` again resumes. A second Ctrl-C\nstops at once."
    )]
    Run(StudyArgs),
    /// Check an experiment file (and overrides) without running anything.
    #[command(
        after_help = "Examples:\n  moldy validate experiments/loss_study.yaml\n  moldy validate my.yaml --set data.dt=0.02"
    )]
    Validate(SpecArgs),
    /// Build (or reuse) an experiment's dataset and print its sizes, ranges and coverage of the bounds.
    #[command(
        after_help = "Examples:\n  moldy data experiments/loss_study.yaml\n  moldy data experiments/quickstart.yaml --set data.generator.kind=step"
    )]
    Data(DataArgs),
    /// Train the spec's fixed `train:` configuration for all its seeds (no tuning), save and validate the models.
    #[command(
        after_help = "Examples:\n  moldy train experiments/quickstart.yaml\n  moldy train experiments/loss_study.yaml --set train.seeds=5 --set train.epochs=20"
    )]
    Train(RunArgs),
    /// Run closed-loop NEMPC trials with trained models (checkpoints) on the spec's control task; print IAE and timing.
    #[command(
        after_help = "Examples:\n  moldy control experiments/loss_study.yaml --model results/models/KEY/seed-00.safetensors\n  moldy control spec.yaml --model a.safetensors --model b.safetensors --set control.duration=5"
    )]
    Control(ControlArgs),
    /// Simulate the spec's plant under a command sequence (CSV, one row per period) and write the trajectory.
    #[command(
        after_help = "Examples:\n  moldy simulate experiments/loss_study.yaml --commands cmds.csv --out traj.csv\n  moldy simulate spec.yaml --commands cmds.csv --out traj.csv --x0 200,200,200,200,0,0,0.1,0 --dt 0.02\n\nThe commands CSV has a header naming the plant's inputs (grub: p0_cmd,p1_cmd,p2_cmd,p3_cmd;\npendulum: torque). An evenly spaced `time` column (as `moldy schedule` writes) sets the period\nunless --dt is given; other columns are ignored."
    )]
    Simulate(SimulateArgs),
    /// Write the spec's data-collection schedule (random held steps of every input, `schedule:`) as a commands CSV.
    #[command(
        after_help = "Examples:\n  moldy schedule experiments/grub_from_bags.yaml --out commands.csv\n  moldy schedule spec.yaml --out cmds.csv --set schedule.duration=300 --set schedule.hold_max=3\n\nThe CSV has a `time` column and one column per input; a robot's own node replays it, and\n`moldy simulate --commands` takes it too."
    )]
    Schedule(ScheduleArgs),
    /// Control the robot live over its link: NEMPC with a trained model, the PID, or a data-collection schedule.
    #[command(
        after_help = "Examples:\n  moldy live experiments/hil_grub.yaml --configuration mse/uniform\n  moldy live experiments/hil_grub.yaml --pid\n  moldy live experiments/hil_grub.yaml --schedule commands.csv --out bags/session-1.mcap\n\nThe link, the watchdog and the safe command are the spec's `live:` section; rate, horizon,\nfilter and reference its `control:` section. Ctrl-C or SIGTERM sends the safe command and stops.\nThe trial goes into the results database as a control trial (`moldy query iae`) and, whole,\ninto results/live/*.mcap."
    )]
    Live(LiveArgs),
    /// Run the spec's simulator in real time behind the robot's side of the link, with the `emulator:` effects.
    #[command(
        after_help = "Examples:\n  moldy emulate experiments/hil_grub.yaml\n  moldy emulate experiments/hil_grub.yaml --duration 60\n\nIt stands in for the robot: `moldy live` on the same spec controls it."
    )]
    Emulate(EmulateArgs),
    /// Measure the speed of moldy's hot paths and print a table.
    #[command(after_help = "Examples:\n  moldy bench\n  moldy bench data nempc\n  moldy bench live --seconds 300")]
    Bench(BenchArgs),
    /// Answer questions from the results database.
    #[command(
        after_help = "Examples:\n  moldy query iae\n  moldy query iae --experiment loss_study --format csv\n  moldy query sql \"SELECT level, count(*) FROM models GROUP BY level\""
    )]
    Query(QueryArgs),
    /// Jobs done / pending / failed for an experiment (the spec's, or the most recent).
    #[command(after_help = "Examples:\n  moldy status experiments/loss_study.yaml\n  moldy status")]
    Status(StatusArgs),
    /// Render the comparison figures from the results database.
    #[command(
        after_help = "Examples:\n  moldy figures\n  moldy figures iae_by_metric tracking --experiment loss_study --out paper/figs"
    )]
    Figures(FiguresArgs),
    /// Serve a read-only web dashboard of the results database (it reads while a run writes).
    #[command(after_help = moldy_results::cli::SERVE_HELP)]
    Serve(ServeArgs),
    /// Print versions and capabilities (libtorch, CUDA, threads, SQLite) for bug reports.
    #[command(after_help = "Examples:\n  moldy doctor")]
    Doctor,
    /// One Slurm job of a `moldy run` with the slurm executor (the coordinator submits these).
    #[command(hide = true)]
    Worker(WorkerArgs),
    /// Print the JSON Schema of experiment files (also in schemas/experiment.schema.json).
    #[command(after_help = "Examples:\n  moldy schema > experiment.schema.json")]
    Schema,
}

/// An experiment file and overrides on top of it.
#[derive(Debug, Args)]
pub struct SpecArgs {
    /// The experiment YAML file.
    pub spec: PathBuf,
    /// Override a spec value, parsed and checked like the file: `--set train.epochs=5` (repeatable).
    #[arg(long = "set", value_name = "PATH=VALUE")]
    pub set: Vec<String>,
}

#[derive(Debug, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub spec: SpecArgs,
    #[command(flatten)]
    pub results: ResultsArgs,
    /// Device for learned models, overriding `resources.device`: auto, cpu, cuda, cuda:N.
    #[arg(long, value_parser = parse_device)]
    pub device: Option<DeviceChoice>,
}

/// `moldy run`'s arguments.
#[derive(Debug, Args)]
pub struct StudyArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Redo STAGE's jobs even when they are done (repeatable): dataset, tune, train, validate, control, figures.
    /// Every later stage is redone too, since its jobs depend on what STAGE produces; figures are redrawn on every
    /// run anyway.
    #[arg(long, value_name = "STAGE", value_parser = parse_stage)]
    pub force: Vec<StageKind>,
    /// Where the jobs run, overriding `resources.executor.kind`: local, or slurm (sbatch jobs; the other options
    /// are the spec's `resources.executor`, or `--set resources.executor.partition=…`).
    #[arg(long, value_name = "KIND", value_parser = ["local", "slurm"])]
    pub executor: Option<String>,
    /// List the jobs, done and pending, with an estimate of the CPU-hours the pending ones take; run nothing.
    #[arg(long)]
    pub dry_run: bool,
}

/// `moldy worker`'s arguments.
#[derive(Debug, Args)]
pub struct WorkerArgs {
    /// The job's directory, as the coordinator wrote it (`results/slurm/KIND-HASH-N`).
    pub dir: PathBuf,
    /// Answer the coordinator's probe in DIR instead of computing a job.
    #[arg(long)]
    pub probe: bool,
}

/// `moldy init`'s arguments.
#[derive(Debug, Args)]
pub struct InitArgs {
    /// The experiment's name (letters, digits, `-` and `_`); the file is NAME.yaml unless --out says otherwise.
    pub name: String,
    /// Where to write the file (never over an existing one).
    #[arg(long, value_name = "PATH")]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct DataArgs {
    #[command(flatten)]
    pub spec: SpecArgs,
    #[command(flatten)]
    pub results: ResultsArgs,
}

#[derive(Debug, Args)]
pub struct ScheduleArgs {
    #[command(flatten)]
    pub spec: SpecArgs,
    /// Where to write the commands CSV.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct SimulateArgs {
    #[command(flatten)]
    pub spec: SpecArgs,
    /// CSV of commands, one row per period, columns named after the plant's inputs.
    #[arg(long, value_name = "FILE")]
    pub commands: PathBuf,
    /// Where to write the trajectory CSV (time, states, commands).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Initial state, comma-separated in the plant's state order (default: the plant's default state).
    #[arg(long, value_name = "V,V,…", value_delimiter = ',', allow_hyphen_values = true)]
    pub x0: Option<Vec<f64>>,
    /// Period each command is held, s (default: the spec's data period).
    #[arg(long)]
    pub dt: Option<f64>,
    /// RK4 sub-steps per period (default: the spec's, else 1).
    #[arg(long)]
    pub substeps: Option<usize>,
}

#[derive(Debug, Args)]
pub struct ControlArgs {
    #[command(flatten)]
    pub spec: SpecArgs,
    /// A checkpoint (.safetensors) to control with; repeat to run several models in lock-step.
    #[arg(long = "model", value_name = "PATH", required = true)]
    pub models: Vec<PathBuf>,
    /// Device for the models: auto, cpu, cuda, cuda:N.
    #[arg(long, value_parser = parse_device)]
    pub device: Option<DeviceChoice>,
    /// The planner, overriding `control.controller`: nempc, mppi or cem (each set in its `control` section).
    #[arg(long, value_name = "NAME")]
    pub controller: Option<String>,
}

#[derive(Debug, Args)]
pub struct LiveArgs {
    #[command(flatten)]
    pub spec: SpecArgs,
    #[command(flatten)]
    pub results: ResultsArgs,
    /// The planner with the best model (lowest open-loop IAE) of this configuration, as `moldy query iae` names it
    /// (`mse/tuned`).
    #[arg(long, value_name = "LEVEL/SOURCE", conflicts_with_all = ["model", "pid", "schedule"])]
    pub configuration: Option<String>,
    /// The planner with this checkpoint (a model of the experiment's results database).
    #[arg(long, value_name = "PATH", conflicts_with_all = ["pid", "schedule"])]
    pub model: Option<PathBuf>,
    /// The differential PID, with the gains the study tuned (else the spec's).
    #[arg(long, conflicts_with = "schedule")]
    pub pid: bool,
    /// Replay this commands CSV (`moldy schedule`'s) open-loop and record the session to --out: data collection.
    #[arg(long, value_name = "FILE", requires = "out")]
    pub schedule: Option<PathBuf>,
    /// Where a schedule's session is recorded (MCAP).
    #[arg(long, value_name = "FILE.mcap", requires = "schedule")]
    pub out: Option<PathBuf>,
    /// Device for the model: auto, cpu, cuda, cuda:N.
    #[arg(long, value_parser = parse_device)]
    pub device: Option<DeviceChoice>,
    /// The planner on the model, overriding `control.controller`: nempc, mppi or cem.
    #[arg(long, value_name = "NAME", conflicts_with_all = ["pid", "schedule"])]
    pub controller: Option<String>,
}

#[derive(Debug, Args)]
pub struct EmulateArgs {
    #[command(flatten)]
    pub spec: SpecArgs,
    /// Seconds to run (default: the spec's `emulator.duration`; 0 runs until Ctrl-C).
    #[arg(long)]
    pub duration: Option<f64>,
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Which benchmarks: data, train, nempc, deep (the rows of two hidden layers alone, also part of train and
    /// nempc), study (the default study's own small models), serve (`moldy serve`'s pages over a database of the
    /// paper's size), live (NEMPC against the emulated grub over UDP, in real time); all but live when none is named.
    pub which: Vec<String>,
    /// Fewer repetitions, for a quick look.
    #[arg(long)]
    pub quick: bool,
    /// Seconds of real-time control per `live` row (default 60; 10 with --quick).
    #[arg(long)]
    pub seconds: Option<f64>,
}

#[derive(Debug, Args)]
pub struct QueryArgs {
    #[command(subcommand)]
    pub what: Query,
    /// Experiment name (default: the most recently run one).
    #[arg(long, global = true)]
    pub experiment: Option<String>,
    /// Output format: table (aligned; fits a terminal, every cell whole when piped), csv or json.
    #[arg(long, global = true, default_value = "table", value_parser = parse_format)]
    pub format: crate::store::Format,
    #[command(flatten)]
    pub results: ResultsArgs,
}

#[derive(Debug, Subcommand)]
pub enum Query {
    /// The paper's comparison: IAE per factor level and hyperparameter source, with PID and analytical baselines.
    Iae,
    /// Which configurations differ: rank tests (Mann–Whitney U, or Wilcoxon on shared seeds) with Holm's
    /// correction, Cliff's delta, bootstrap intervals and the groups the tests cannot tell apart.
    Compare {
        /// Compare each configuration against this one (`loss=mse/tuned`, `mse/tuned`, `pid`); default: the best.
        #[arg(long)]
        reference: Option<String>,
        /// Test every pair instead.
        #[arg(long)]
        all_pairs: bool,
        /// Pair models by seed (Wilcoxon signed-rank) where both configurations have the same seeds.
        #[arg(long)]
        paired: bool,
        /// Significance level after Holm's correction.
        #[arg(long, default_value_t = 0.05)]
        alpha: f64,
    },
    /// Every recorded `moldy run`.
    Runs,
    /// Trained models with their best validation loss and checkpoint.
    Models,
    /// The best tuning trials per level and the chosen ones.
    Tuning,
    /// Jobs done / pending / failed / interrupted per kind.
    Status,
    /// Any read-only SELECT on the results database.
    Sql {
        /// The query, e.g. "SELECT level, count(*) FROM models GROUP BY level".
        query: String,
    },
}

fn parse_format(s: &str) -> Result<crate::store::Format, String> {
    s.parse()
}

#[derive(Debug, Args)]
pub struct StatusArgs {
    /// The experiment file (default: the most recently run experiment).
    pub spec: Option<PathBuf>,
    #[command(flatten)]
    pub results: ResultsArgs,
}

#[derive(Debug, Args)]
pub struct FiguresArgs {
    /// Which figures (default: all): iae_by_metric, tracking, open_loop, tuning_history, training_curves,
    /// solve_time.
    pub which: Vec<String>,
    /// Experiment name (default: the most recently run one).
    #[arg(long)]
    pub experiment: Option<String>,
    /// Output directory (default: RESULTS/figures/EXPERIMENT).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub results: ResultsArgs,
}

fn parse_device(s: &str) -> Result<DeviceChoice, String> {
    s.parse()
}

fn parse_stage(s: &str) -> Result<StageKind, String> {
    s.parse()
}
