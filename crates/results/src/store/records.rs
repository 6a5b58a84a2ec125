//! The rows the pipeline writes to and reads back from the results database, and the closed vocabularies (states,
//! kinds, sources) stored as text in their columns.

use std::fmt;
use std::str::FromStr;

use rusqlite::types::{FromSql, FromSqlError, FromSqlResult, ToSql, ToSqlOutput, ValueRef};

/// An enum stored as one lowercase word: `as_str`, `Display`, `FromStr` and the SQLite conversions, so that the
/// words in the schema's CHECK constraints and in Rust can only drift apart loudly (a failed read, not a silent one).
macro_rules! text_enum {
    ($(#[$meta:meta])* $name:ident { $($(#[$vmeta:meta])* $variant:ident => $text:literal),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
        pub enum $name {
            $($(#[$vmeta])* $variant),+
        }

        text_enum!(@words $name { $($variant => $text),+ });
    };
    // The words of an enum defined elsewhere in the crate (one concept, one type).
    (@words $name:ident { $($variant:ident => $text:literal),+ $(,)? }) => {
        impl $name {
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The word stored in the database (and printed by the reports).
            pub fn as_str(self) -> &'static str {
                match self {
                    $($name::$variant => $text),+
                }
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.pad(self.as_str())
            }
        }

        impl FromStr for $name {
            type Err = String;

            fn from_str(s: &str) -> Result<Self, String> {
                match s {
                    $($text => Ok($name::$variant),)+
                    _ => Err(format!(
                        "`{s}` is not a {} (expected one of: {})",
                        stringify!($name),
                        [$($text),+].join(", ")
                    )),
                }
            }
        }

        impl ToSql for $name {
            fn to_sql(&self) -> rusqlite::Result<ToSqlOutput<'_>> {
                Ok(ToSqlOutput::from(self.as_str()))
            }
        }

        impl FromSql for $name {
            fn column_result(value: ValueRef<'_>) -> FromSqlResult<Self> {
                value.as_str()?.parse().map_err(|e: String| FromSqlError::Other(e.into()))
            }
        }
    };
}

text_enum! {
    /// What a job does; the first six are the pipeline's stages, `baseline` a PID or analytical control trial.
    JobKind {
        Dataset => "dataset",
        Tune => "tune",
        Train => "train",
        Validate => "validate",
        Control => "control",
        Baseline => "baseline",
        Figures => "figures",
        /// A trial of `moldy live` on the robot itself.
        Live => "live",
    }
}

text_enum! {
    /// Where a job stands. Only `done` is final: every other state is redone by the next `moldy run`.
    JobState {
        /// Planned by a run, not started yet.
        Pending => "pending",
        /// Started and not finished; after the process is gone the startup sweep turns it into `interrupted`.
        Running => "running",
        Done => "done",
        Failed => "failed",
        /// Stopped by Ctrl-C, or left running by a process that died.
        Interrupted => "interrupted",
    }
}

text_enum! {
    /// Where a `moldy run` stands.
    RunState {
        Running => "running",
        Finished => "finished",
        Failed => "failed",
        Interrupted => "interrupted",
    }
}

// Where a tuning trial stands: the tuning API's own state, stored as these words.
/// A tuning trial's state, derived from its record (`moldy::tune::TrialRecord::state`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrialState {
    /// Asked and not yet told.
    Running,
    Complete,
    Pruned,
    Failed,
}

text_enum!(@words TrialState { Running => "running", Complete => "complete", Pruned => "pruned", Failed => "failed" });

text_enum! {
    /// Where a model's hyperparameters came from: its own level's tuning study, or one set shared by all levels.
    HparamSource {
        Tuned => "tuned",
        Uniform => "uniform",
    }
}

text_enum! {
    /// How training ended: with a usable checkpoint, or with losses that blew up.
    ModelState {
        Ok => "ok",
        Diverged => "diverged",
    }
}

text_enum! {
    /// Which kind of closed-loop controller ran a control trial: a sampling planner (NEMPC, MPPI, CEM) on a learned
    /// model, or a baseline without one (PID, or a planner on the plant's own equations).
    ControllerKind {
        Nempc => "nempc",
        /// Model-predictive path integral control on a learned model.
        Mppi => "mppi",
        /// The cross-entropy method on a learned model.
        Cem => "cem",
        Pid => "pid",
        /// NEMPC on the plant's own (analytical) equations: the best a learned model could do. Its word predates
        /// the other planners, and scripts read it, so it names no planner.
        Analytical => "analytical",
        /// MPPI on the plant's own equations.
        AnalyticalMppi => "analytical_mppi",
        /// CEM on the plant's own equations.
        AnalyticalCem => "analytical_cem",
    }
}

impl ControllerKind {
    /// Whether its trials plan on a learned model (and so name one: `control_trials.model_id`).
    pub fn on_learned_model(self) -> bool {
        matches!(self, ControllerKind::Nempc | ControllerKind::Mppi | ControllerKind::Cem)
    }

    /// Whether it is a planner on the plant's own equations.
    pub fn is_analytical(self) -> bool {
        matches!(self, ControllerKind::Analytical | ControllerKind::AnalyticalMppi | ControllerKind::AnalyticalCem)
    }

    /// The planner it runs, on a learned model or on the plant's equations; `None` for PID, which plans nothing.
    pub fn planner(self) -> Option<ControllerKind> {
        match self {
            ControllerKind::Nempc | ControllerKind::Analytical => Some(ControllerKind::Nempc),
            ControllerKind::Mppi | ControllerKind::AnalyticalMppi => Some(ControllerKind::Mppi),
            ControllerKind::Cem | ControllerKind::AnalyticalCem => Some(ControllerKind::Cem),
            ControllerKind::Pid => None,
        }
    }

    /// The analytical baseline of `planner` (of the planner it runs, for an analytical kind); `None` for PID.
    pub fn analytical_of(planner: ControllerKind) -> Option<ControllerKind> {
        match planner.planner()? {
            ControllerKind::Mppi => Some(ControllerKind::AnalyticalMppi),
            ControllerKind::Cem => Some(ControllerKind::AnalyticalCem),
            _ => Some(ControllerKind::Analytical),
        }
    }
}

text_enum! {
    /// Whether a control trial ran to the end.
    OutcomeState {
        Ok => "ok",
        Failed => "failed",
    }
}

/// A row of `runs`, by its id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct RunId(pub i64);

/// A row of `tuning_trials`, by its id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TrialId(pub i64);

macro_rules! id_sql {
    ($($name:ident),+) => {$(
        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                self.0.fmt(f)
            }
        }

        impl ToSql for $name {
            fn to_sql(&self) -> rusqlite::Result<ToSqlOutput<'_>> {
                Ok(ToSqlOutput::from(self.0))
            }
        }

        impl FromSql for $name {
            fn column_result(value: ValueRef<'_>) -> FromSqlResult<Self> {
                value.as_i64().map($name)
            }
        }
    )+};
}

id_sql!(RunId, TrialId);

/// What `Store::begin_run` records about a `moldy run` (the state, start time and process id are filled in).
#[derive(Debug, Clone, PartialEq)]
pub struct NewRun {
    pub experiment: String,
    /// The experiment's description; `None` keeps the one already recorded.
    pub description: Option<String>,
    /// The resolved spec, as text (YAML).
    pub spec: String,
    pub spec_hash: String,
    pub git_revision: Option<String>,
    pub moldy_version: String,
    pub libtorch_version: Option<String>,
    /// E.g. `cuda:0` or `cpu`.
    pub device: String,
    pub host: String,
    /// The CPU's model and SIMD features, e.g. `Intel(R) Xeon(R) Processor (avx2 fma avx512f)`.
    pub cpu: Option<String>,
    /// The instruction sets the hand-written kernels used (`MOLDY_ISA` applied).
    pub kernels: Option<String>,
}

/// A row of `datasets`: a generated or imported dataset, by content key.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetRecord {
    pub key: String,
    /// The dataset's directory (as the pipeline wrote it, usually relative to the results directory).
    pub path: String,
    pub manifest_sha256: String,
    pub train_rows: i64,
    pub validation_rows: i64,
    /// How it was made, e.g. `generate:random` or `import:runs/grub.csv`.
    pub source: String,
}

/// One epoch of a training or tuning history. Losses that are not numbers are stored as NULL and read back as NaN.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochRow {
    pub epoch: i64,
    pub train_loss: f64,
    /// `None` when the epoch was not validated.
    pub validation_loss: Option<f64>,
    pub lr: f64,
    pub seconds: f64,
}

/// A row of `tuning_trials`; written again each time the trial's state changes (keyed by level and number).
#[derive(Debug, Clone, PartialEq)]
pub struct TuningTrialRecord {
    /// The study's factor level, as text, e.g. `loss=mse`.
    pub level: String,
    /// The trial's number within its study, from 0.
    pub number: i64,
    /// The sampled hyperparameters.
    pub params: serde_json::Value,
    pub state: TrialState,
    pub epochs: i64,
    /// The epoch after which the pruner stopped it.
    pub pruned_at: Option<i64>,
    /// The value the study minimizes (validation loss); `None` until known.
    pub objective: Option<f64>,
    pub error: Option<String>,
    /// Wall-clock time spent on the trial so far.
    pub seconds: Option<f64>,
    /// What trained it (`model::TrainingPath`'s words, e.g. `avx2 kernel`, `libtorch`); `None` until it has
    /// trained, and for trials an older moldy recorded.
    pub training_path: Option<String>,
}

/// A tuning trial as its history is drawn (`Store::tuning_curves`): its state, length, pruning and objective, and its
/// validation loss per epoch, without the parameters and reports a study resumes from.
#[derive(Debug, Clone, PartialEq)]
pub struct TuningCurve {
    pub number: i64,
    pub state: TrialState,
    pub epochs: i64,
    pub pruned_at: Option<i64>,
    pub objective: Option<f64>,
    /// (epoch, validation loss) of each epoch that has one, in epoch order.
    pub validation: Vec<(i64, f64)>,
}

/// A tuning trial as recorded, with its learning curve: what a study resumes from.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedTrial {
    pub id: TrialId,
    pub record: TuningTrialRecord,
    pub epochs: Vec<EpochRow>,
    /// What the trial reported to its scheduler, when that was not its validation loss (`tuning_reports`).
    pub reports: Vec<TuningReport>,
}

/// A row of `tuning_reports`: the objective a trial reported after `step` epochs (None: NaN).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TuningReport {
    pub step: i64,
    pub value: Option<f64>,
}

/// A row of `models`: one trained network (one train job).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelRecord {
    /// The factor level, as text, e.g. `loss=mse` (the same text as the tuning study's).
    pub level: String,
    pub hparam_source: HparamSource,
    pub hparams: serde_json::Value,
    pub seed: i64,
    pub dataset_key: Option<String>,
    pub epochs: i64,
    pub best_validation_loss: Option<f64>,
    pub best_epoch: Option<i64>,
    pub checkpoint_path: Option<String>,
    pub checkpoint_sha256: Option<String>,
    pub state: ModelState,
    pub error: Option<String>,
    pub seconds: Option<f64>,
    /// What trained it (`model::TrainingPath`'s words, e.g. `avx2 kernel`, `libtorch`); `None` for a model an
    /// older moldy recorded.
    pub training_path: Option<String>,
}

/// A row of `open_loop`: a model's multi-step prediction error on the validation set at one horizon.
#[derive(Debug, Clone, PartialEq)]
pub struct OpenLoopRecord {
    /// The key of the train job whose model this is.
    pub model_job: String,
    pub horizon_steps: i64,
    /// Integrated absolute error of each state over the horizon, in the state's unit.
    pub iae_per_state: Vec<f64>,
    pub total_iae: f64,
}

/// A row of `control_trials`: one closed-loop run (one control or baseline job).
#[derive(Debug, Clone, PartialEq)]
pub struct ControlTrialRecord {
    pub controller: ControllerKind,
    /// The key of the train job whose model the planner used (NEMPC, MPPI, CEM); `None` for the baselines.
    pub model_job: Option<String>,
    pub steps: i64,
    /// Control period (s).
    pub dt: f64,
    /// Names of the states of interest, in the order of `iae_per_state`.
    pub states: Vec<String>,
    /// Σ over steps of |error| for each state of interest (no dt), in the state's unit.
    pub iae_per_state: Option<Vec<f64>>,
    /// The paper's total: Σ over states and steps of |error|, no dt. Required when the trial is `ok`.
    pub total_iae: Option<f64>,
    /// Σ over angle states of ∫|error| dt (rad·s).
    pub iae_time_normalized: Option<f64>,
    pub solve: Option<SolveTimes>,
    /// Fraction of steps whose solve finished within the control period.
    pub on_time_fraction: Option<f64>,
    pub state: OutcomeState,
    pub error: Option<String>,
    /// The controller's gains or settings.
    pub settings: serde_json::Value,
    pub seconds: Option<f64>,
}

/// Controller solve-time statistics of a trial (s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveTimes {
    pub mean: f64,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// A named row-major matrix of f32 (e.g. time, states, inputs of a trial), stored for the figures.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrajectoryTable {
    pub name: String,
    pub columns: Vec<String>,
    /// `rows × columns.len()` values, row after row.
    pub data: Vec<f32>,
}

impl TrajectoryTable {
    pub fn rows(&self) -> usize {
        self.data.len().checked_div(self.columns.len()).unwrap_or(0)
    }
}

/// Encodes floats as a JSON array; values that are not finite become `null` (JSON has no NaN).
pub(super) fn floats_to_json(values: &[f64]) -> String {
    let values: Vec<Option<f64>> = values.iter().map(|&v| v.is_finite().then_some(v)).collect();
    serde_json::Value::from(values).to_string()
}

/// Decodes `floats_to_json`'s arrays; `null` reads back as NaN.
pub(super) fn floats_from_json(text: &str) -> Result<Vec<f64>, String> {
    let values: Vec<Option<f64>> =
        serde_json::from_str(text).map_err(|e| format!("`{text}` is not a JSON array of numbers: {e}"))?;
    Ok(values.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_word_parses_back_to_its_variant() {
        for &kind in JobKind::ALL {
            assert_eq!(kind.as_str().parse::<JobKind>().unwrap(), kind);
        }
        for &state in JobState::ALL {
            assert_eq!(state.to_string().parse::<JobState>().unwrap(), state);
        }
        let err = "finished".parse::<JobState>().unwrap_err();
        assert!(err.contains("pending, running, done, failed, interrupted"), "{err}");
    }

    #[test]
    fn each_planner_pairs_with_its_analytical_baseline_and_only_planners_name_a_model() {
        use ControllerKind::*;
        let words: Vec<&str> = ControllerKind::ALL.iter().map(|k| k.as_str()).collect();
        assert_eq!(words, ["nempc", "mppi", "cem", "pid", "analytical", "analytical_mppi", "analytical_cem"]);
        for &kind in ControllerKind::ALL {
            assert_eq!(kind.to_string().parse::<ControllerKind>().unwrap(), kind);
            // A kind is exactly one of: a planner on a learned model, an analytical planner, PID.
            let roles = [kind.on_learned_model(), kind.is_analytical(), kind == Pid];
            assert_eq!(roles.iter().filter(|&&r| r).count(), 1, "{kind}");
        }
        let pairs: Vec<(ControllerKind, Option<ControllerKind>, Option<ControllerKind>)> =
            ControllerKind::ALL.iter().map(|&k| (k, k.planner(), ControllerKind::analytical_of(k))).collect();
        assert_eq!(
            pairs,
            [
                (Nempc, Some(Nempc), Some(Analytical)),
                (Mppi, Some(Mppi), Some(AnalyticalMppi)),
                (Cem, Some(Cem), Some(AnalyticalCem)),
                (Pid, None, None),
                (Analytical, Some(Nempc), Some(Analytical)),
                (AnalyticalMppi, Some(Mppi), Some(AnalyticalMppi)),
                (AnalyticalCem, Some(Cem), Some(AnalyticalCem)),
            ]
        );
        assert!("analytical-mppi".parse::<ControllerKind>().is_err());
    }

    #[test]
    fn trajectory_rows_follow_the_data() {
        let t = TrajectoryTable { name: "x".into(), columns: vec!["a".into(), "b".into()], data: vec![0.0; 6] };
        assert_eq!(t.rows(), 3);
        assert_eq!(TrajectoryTable { columns: vec![], ..t }.rows(), 0);
    }

    #[test]
    fn float_lists_round_trip_exactly_and_keep_nan_as_null() {
        let values = [0.1, -3.25e-7, 1e300, f64::NAN, 2.0 / 3.0];
        let text = floats_to_json(&values);
        assert!(text.contains("null"), "{text}");
        let back = floats_from_json(&text).unwrap();
        assert_eq!(back.len(), values.len());
        for (a, b) in values.iter().zip(&back) {
            assert!(a == b || (a.is_nan() && b.is_nan()), "{a} became {b}");
        }
        assert!(floats_from_json("{\"a\": 1}").is_err());
    }
}
