//! What the results database knows of the experiment: which jobs are done, by the stages' own keys, and the timings
//! earlier runs recorded with the same settings. The database is opened read-only, and only when it exists.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

use crate::data::Dataset;
use crate::pipeline::jobs::{configurations, level_train, source_name, Params};
use crate::pipeline::keys;
use crate::pipeline::plan::Plan;
use crate::pipeline::work::{objective::TrialObjective, training};
use crate::spec::TrainSpec;
use crate::store::{JobState, Store, StoreError};

use super::shape::Shape;

/// A configuration as the database names it: (level, hyperparameter source).
pub(super) type ConfigName = (String, String);

/// What the database is, for the header.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Database {
    /// No file: nothing is done.
    Missing(PathBuf),
    /// A schema older than this build's: a run migrates it, the dry run does not read it.
    TooOld { file: PathBuf, found: i64, supported: i64 },
    /// A file without results yet.
    Empty(PathBuf),
    /// A database without this experiment.
    NoExperiment { file: PathBuf, experiment: String },
    /// Read.
    Read(PathBuf),
}

impl Default for Database {
    fn default() -> Self {
        Database::Missing(PathBuf::new())
    }
}

/// What the results database says about this experiment: which jobs are done, and the timings it recorded.
#[derive(Default)]
pub(super) struct Recorded {
    pub(super) database: Database,
    pub(super) dataset_done: bool,
    /// Keys of the baseline jobs done.
    pub(super) baselines_done: BTreeSet<String>,
    /// Levels whose tuning job is done.
    pub(super) tuned_levels: BTreeSet<String>,
    /// Configurations of this dataset with a done train job, validation at this spec's steps, and NEMPC trials with
    /// this spec's control settings.
    pub(super) trained: BTreeSet<ConfigName>,
    pub(super) validated: BTreeSet<ConfigName>,
    pub(super) controlled: BTreeSet<ConfigName>,
    /// Each tuned level's chosen hyperparameters.
    pub(super) chosen: BTreeMap<String, Params>,
    /// The latest recorded run of this experiment had another spec.
    pub(super) other_spec: bool,
    /// Seconds per member-sample-epoch of recorded trainings, by network shape.
    pub(super) train_costs: Vec<(Shape, f64)>,
    /// Mean seconds per trial-epoch of recorded tuning trials, and how many trials.
    pub(super) tune_cost: Option<(f64, usize)>,
    /// Median solve seconds per control step per lock-step trial of recorded NEMPC trials with these settings, and
    /// how many trials.
    pub(super) nempc_cost: Option<(f64, usize)>,
    /// Median solve seconds per step of the recorded analytical baseline with these settings.
    pub(super) analytical_cost: Option<f64>,
}

impl Recorded {
    fn nothing(database: Database) -> Self {
        Recorded { database, ..Recorded::default() }
    }
}

/// Reads what the database holds of this experiment; a missing database means nothing is done.
pub(super) fn read(plan: &Plan, dataset: &Dataset, start: &[String]) -> Result<Recorded, crate::Error> {
    let file = &plan.database;
    if !file.is_file() {
        return Ok(Recorded::nothing(Database::Missing(file.clone())));
    }
    let store = match Store::open_read_only(file) {
        Ok(store) => store,
        Err(StoreError::TooOld { found, supported, .. }) => {
            return Ok(Recorded::nothing(Database::TooOld { file: file.clone(), found, supported }));
        }
        Err(StoreError::Empty { .. }) => return Ok(Recorded::nothing(Database::Empty(file.clone()))),
        Err(e) => return Err(e.into()),
    };
    let spec = &plan.spec;
    let Some(id) = store.find_experiment(&spec.name)? else {
        let experiment = spec.name.clone();
        return Ok(Recorded::nothing(Database::NoExperiment { file: file.clone(), experiment }));
    };
    let mut r = Recorded {
        database: Database::Read(file.clone()),
        dataset_done: done(&store, &keys::dataset_job(&dataset.meta.key))?,
        ..Recorded::default()
    };
    for job in keys::baselines(spec) {
        let key = keys::baseline_key(spec, job);
        if done(&store, &key)? {
            r.baselines_done.insert(key);
        }
    }
    read_done_jobs(plan, dataset, start, &store, &mut r)?;
    r.other_spec = store.latest_spec_hash(id)?.is_some_and(|h| h != crate::util::hash::content_key(&spec.computed()));
    read_timings(plan, &store, id, &mut r)?;
    Ok(r)
}

fn done(store: &Store, key: &str) -> Result<bool, crate::Error> {
    Ok(store.job_state(key)? == Some(JobState::Done))
}

/// Done is what the stages' own keys say: a tuning level by its key, a configuration's jobs by the keys its tuned
/// hyperparameters (from the recorded study, as the tune stage rebuilds it) and its models give.
fn read_done_jobs(
    plan: &Plan,
    dataset: &Dataset,
    start: &[String],
    store: &Store,
    r: &mut Recorded,
) -> Result<(), crate::Error> {
    let (spec, file) = (&plan.spec, &plan.database);
    let configs = configurations(spec);
    let from_reports = !TrialObjective::new(spec, &plan.spec_dir)?.is_validation_loss();
    for (level, value) in keys::tune_levels(spec, &configs) {
        let Some(tune) = spec.tune.as_ref() else { continue };
        let base = level_train(spec, value.as_ref())?;
        if !done(store, &keys::tune_key(spec, tune, &dataset.meta.key, &level, &base))? {
            continue;
        }
        let trials = store.tuning_trials(&spec.name, &level)?;
        let study = keys::recorded_study(spec, tune, &level, &trials, from_reports, file)?;
        if let Ok(params) = keys::best_params(&study, &level) {
            r.chosen.insert(level.clone(), params);
        }
        r.tuned_levels.insert(level);
    }
    let steps = training::open_loop_steps(spec, dataset);
    for c in &configs {
        let name: ConfigName = (c.level.clone(), source_name(c.source).to_string());
        // A configuration whose tuning is not done has no key yet.
        let Ok((key, train)) = keys::train_key(spec, &dataset.meta.key, c, &r.chosen, start) else { continue };
        if !done(store, &key)? {
            continue;
        }
        r.trained.insert(name.clone());
        if done(store, &keys::validate_key(spec, &key))? {
            r.validated.insert(name.clone());
        }
        let model_jobs = keys::model_jobs(&key, train.seeds);
        let models: Vec<String> =
            keys::chosen_models(spec, store, &model_jobs, steps)?.into_iter().map(|m| m.0).collect();
        // Controlled when every controller of the run has controlled its models.
        let mut controlled = true;
        for controller in spec.controllers() {
            controlled &= done(store, &keys::control_key(spec, &models, controller))?;
        }
        if controlled {
            r.controlled.insert(name);
        }
    }
    Ok(())
}

/// The timings of this experiment's earlier runs: trainings by shape, tuning trials, and the solves of NEMPC and
/// the analytical baseline with this spec's settings.
fn read_timings(plan: &Plan, store: &Store, id: i64, r: &mut Recorded) -> Result<(), crate::Error> {
    let spec = &plan.spec;
    let nempc = serde_json::to_value(&spec.control.nempc).unwrap_or_default();
    // A trial's settings are the NEMPC settings plus how many trials shared its solves.
    let same_settings = |settings: &str| crate::pipeline::trial_record::lockstep_of(settings, &nempc);
    // A train job's `seconds` (on each of its models) is the whole ensemble's training.
    for t in store.train_timings(id)? {
        let Ok(train) = serde_json::from_str::<TrainSpec>(&t.hparams) else { continue };
        if t.epochs > 0 && t.train_rows > 0 {
            r.train_costs.push((Shape::of(&train), t.seconds / (t.epochs * t.train_rows) as f64));
        }
    }
    let per_epoch: Vec<f64> = store
        .tuning_trial_timings(id)?
        .iter()
        .filter_map(|t| Some(t.seconds? / t.epochs as f64))
        .filter(|s| s.is_finite() && *s > 0.0)
        .collect();
    if !per_epoch.is_empty() {
        r.tune_cost = Some((crate::stats::mean(&per_epoch), per_epoch.len()));
    }
    let solves = |controller: &str| -> Result<Vec<f64>, crate::Error> {
        Ok(store
            .solve_timings(id, controller)?
            .iter()
            .filter_map(|t| Some(t.solve_p50 / same_settings(&t.settings)? as f64))
            .collect())
    };
    let nempc_solves = solves("nempc")?;
    r.nempc_cost = median(&nempc_solves).map(|m| (m, nempc_solves.len()));
    r.analytical_cost = median(&solves("analytical")?);
    Ok(())
}

/// The median of the finite values; `None` without any.
pub(super) fn median(values: &[f64]) -> Option<f64> {
    let finite: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    (!finite.is_empty()).then(|| crate::stats::median(&finite))
}
