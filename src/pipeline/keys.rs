//! Every job's content key, and what the keys are derived from: the stages, the Slurm executor and the dry run
//! compute them here, so that all three agree on which job is which.
//!
//! A job's key is its kind and the content key (`util::hash::content_key`) of a struct of everything it depends
//! on. Those structs are serialized as they are: a field renamed, reordered or added changes every key, and a run
//! would redo every job a database records done. The formats below are what is bumped on purpose when a job
//! computes something else.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::spec::{
    with_params, ControlSpec, ControllerChoice, DataSpec, ExperimentSpec, PlantSpec, Source, TrainSpec, TuneSpec,
    ValidateSpec,
};
use crate::store::{ModelState, RecordedTrial, Store, TrialState};
use crate::tune::{Intermediate, ParamValue, Study, TrialRecord, TrialResult};

use crate::pipeline::jobs::{level_train, source_name, Configuration, Params};

/// Part of every tune, train and validate key: bumped when what a job computes changes meaning.
pub(super) const JOB_FORMAT: u32 = 1;

/// Part of every control job key; results recorded under another are redone, and the newer trials replace them in
/// the comparisons. 2: solve times are the solve's own, no longer divided among a lock-step's trials. 3: NEMPC seeds
/// come from a stream of their own (model k's had been the first draw of trial k's noise stream).
const CONTROL_FORMAT: u32 = 3;

/// The key of a job: its kind (`tune`, `train/…`) and the content key of everything it depends on, so that a
/// job whose inputs did not change is found done and reused.
fn job_key(kind: &str, depends_on: &impl Serialize) -> String {
    format!("{kind}/{}", crate::util::hash::content_key(depends_on))
}

/// The job that records the dataset of content key `dataset`.
pub(super) fn dataset_job(dataset: &str) -> String {
    format!("dataset/{dataset}")
}

#[derive(Serialize)]
struct TuneKey<'a> {
    format: u32,
    experiment: &'a str,
    dataset: &'a str,
    level: &'a str,
    base: &'a TrainSpec,
    tune: &'a TuneSpec,
    seed: u64,
}

/// Levels that need a tuning study: every level with a `tuned` source, and the level the uniform set comes from.
pub(super) fn tune_levels(spec: &ExperimentSpec, configs: &[Configuration]) -> Vec<(String, Option<ParamValue>)> {
    let mut levels: Vec<(String, Option<ParamValue>)> = Vec::new();
    let mut add = |level: &str, value: &Option<ParamValue>| {
        if !levels.iter().any(|(l, _)| l == level) {
            levels.push((level.to_string(), value.clone()));
        }
    };
    for c in configs.iter().filter(|c| c.source == Source::Tuned) {
        add(&c.level, &c.value);
    }
    if let Some(study) = &spec.study {
        if let Some(from) = &study.uniform_from {
            add(&format!("{}={from}", study.factor), &Some(from.clone()));
        }
    }
    levels
}

/// The key of level `level`'s tuning job on dataset `dataset`, whose trials start from the level's `base` train
/// options (`level_train`).
pub(super) fn tune_key(spec: &ExperimentSpec, tune: &TuneSpec, dataset: &str, level: &str, base: &TrainSpec) -> String {
    job_key(
        "tune",
        &TuneKey { format: JOB_FORMAT, experiment: &spec.name, dataset, level, base, tune, seed: spec.seed },
    )
}

/// Level `level`'s study rebuilt from its recorded trials (`from_reports`: its scheduler heard the IAE reports,
/// not the validation losses): what the tune stage resumes, and what the train keys take the chosen
/// hyperparameters from.
pub(super) fn recorded_study(
    spec: &ExperimentSpec,
    tune: &TuneSpec,
    level: &str,
    recorded: &[RecordedTrial],
    from_reports: bool,
    db: &Path,
) -> Result<Study, crate::Error> {
    let records: Vec<TrialRecord> =
        recorded.iter().map(|t| to_trial_record(t, from_reports, db)).collect::<Result<_, _>>()?;
    let study_seed = spec.seed
        ^ crate::util::hash::content_key(&level).bytes().fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64));
    tune.study(study_seed, records).map_err(|e| crate::pipeline::PipelineError::Study(e).into())
}

/// The hyperparameters a finished study chose: its best complete trial's.
pub(super) fn best_params(study: &Study, level: &str) -> Result<Params, crate::Error> {
    let best = study
        .best_trial()
        .ok_or_else(|| crate::pipeline::PipelineError::NoCompleteTrial { level: level.to_string() })?;
    Ok(best.params.clone())
}

/// Rebuilds a study's trial from its database rows; its reports to the scheduler are its validation losses, or
/// (`from_reports`, for the IAE objectives) the values recorded in `tuning_reports`.
fn to_trial_record(t: &RecordedTrial, from_reports: bool, db: &Path) -> Result<TrialRecord, crate::Error> {
    let r = &t.record;
    let params: BTreeMap<String, ParamValue> =
        serde_json::from_value(r.params.clone()).map_err(|e| crate::store::StoreError::Decode {
            file: db.to_path_buf(),
            table: "tuning_trials",
            reason: format!("the parameters of trial {} of `{}`: {e}", r.number, r.level),
        })?;
    let intermediate = if from_reports {
        t.reports.iter().map(|p| Intermediate { step: p.step as usize, value: p.value.unwrap_or(f64::NAN) }).collect()
    } else {
        // Only the epochs the scheduler heard of: the one where a member's loss stopped being finite is kept in
        // its curve but was never reported, and replaying it would change the rungs the resumed study decides on.
        t.epochs
            .iter()
            .filter_map(|e| {
                let value = e.validation_loss.filter(|v| v.is_finite() && e.train_loss.is_finite())?;
                Some(Intermediate { step: e.epoch as usize + 1, value })
            })
            .collect()
    };
    let result = match r.state {
        TrialState::Running => None,
        TrialState::Complete => Some(TrialResult::Complete(r.objective.unwrap_or(f64::NAN))),
        TrialState::Pruned => Some(TrialResult::Pruned(r.objective.unwrap_or(f64::NAN))),
        TrialState::Failed => Some(TrialResult::Failed(r.error.clone().unwrap_or_default())),
    };
    Ok(TrialRecord { number: r.number as usize, params, intermediate, result })
}

#[derive(Serialize)]
struct TrainKey<'a> {
    format: u32,
    experiment: &'a str,
    dataset: &'a str,
    level: &'a str,
    source: &'a str,
    train: &'a TrainSpec,
    seed: u64,
    /// The sha256 of each checkpoint fine-tuning starts from.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    start: Vec<String>,
}

/// The key of configuration `c`'s train job on dataset `dataset` and the training spec it runs, given the levels'
/// tuned hyperparameters (`Missing` when the ones it needs are not there: their tuning failed or has not run) and
/// the sha256 of the models it starts from.
pub(super) fn train_key(
    spec: &ExperimentSpec,
    dataset: &str,
    c: &Configuration,
    tuned: &BTreeMap<String, Params>,
    start: &[String],
) -> Result<(String, TrainSpec), crate::Error> {
    let base = level_train(spec, c.value.as_ref())?;
    let params = match c.source {
        Source::Tuned => tuned.get(&c.level).cloned().ok_or(crate::pipeline::PipelineError::NotTuned)?,
        Source::Uniform => match spec.study.as_ref().and_then(|s| s.uniform_from.as_ref().map(|f| (s, f))) {
            Some((study, from)) => {
                let from_level = format!("{}={from}", study.factor);
                let mut p = tuned
                    .get(&from_level)
                    .cloned()
                    .ok_or_else(|| crate::pipeline::PipelineError::SourceNotTuned { level: from_level.to_string() })?;
                // The uniform set never overrides the factor itself.
                p.remove(&study.factor);
                p
            }
            None => BTreeMap::new(),
        },
    };
    let train_spec = with_params(&base, &params).map_err(|reason| crate::pipeline::PipelineError::Params { reason })?;
    let key = job_key(
        "train",
        &TrainKey {
            format: JOB_FORMAT,
            experiment: &spec.name,
            dataset,
            level: &c.level,
            source: source_name(c.source),
            train: &train_spec,
            seed: spec.seed,
            start: start.to_vec(),
        },
    );
    Ok((key, train_spec))
}

/// The job keys of the models of train job `key`, one per seed.
pub(super) fn model_jobs(key: &str, seeds: usize) -> Vec<String> {
    (0..seeds).map(|k| format!("{key}/seed-{k:02}")).collect()
}

#[derive(Serialize)]
struct ValidateKey<'a> {
    format: u32,
    train_job: &'a str,
    plant: &'a PlantSpec,
    data: &'a DataSpec,
    validate: &'a ValidateSpec,
    seed: u64,
}

/// The key of the validation of train job `train_job`'s models.
pub(super) fn validate_key(spec: &ExperimentSpec, train_job: &str) -> String {
    job_key(
        "validate",
        &ValidateKey {
            format: JOB_FORMAT,
            train_job,
            plant: &spec.plant,
            data: &spec.data,
            validate: &spec.validate,
            seed: spec.seed,
        },
    )
}

/// The control section as a job depends on it, in the shape it had before MPPI and CEM came: the task, NEMPC's
/// section (whose cost every planner plans on), the PID, the baselines and the models. NEMPC's and the PID's jobs
/// keep the keys they had; another planner's key adds its own section (`PlannerKey`).
#[derive(Serialize)]
struct ControlSection<'a> {
    rate: f64,
    duration: f64,
    substeps: usize,
    states: &'a [String],
    reference: &'a crate::spec::ReferenceSpec,
    measurement_noise: f64,
    command_filter: f64,
    nempc: &'a crate::spec::NempcSpec,
    pid: &'a crate::spec::PidSpec,
    baselines: &'a [crate::spec::Baseline],
    models: &'a crate::spec::ModelSelection,
}

impl<'a> ControlSection<'a> {
    fn of(c: &'a ControlSpec) -> Self {
        Self {
            rate: c.rate,
            duration: c.duration,
            substeps: c.substeps,
            states: &c.states,
            reference: &c.reference,
            measurement_noise: c.measurement_noise,
            command_filter: c.command_filter,
            nempc: &c.nempc,
            pid: &c.pid,
            baselines: &c.baselines,
            models: &c.models,
        }
    }
}

/// A sampling planner's own section, in the key of every job it plans in.
#[derive(Serialize)]
#[serde(tag = "controller", content = "settings", rename_all = "snake_case")]
enum PlannerKey<'a> {
    Mppi(&'a crate::spec::MppiSpec),
    Cem(&'a crate::spec::CemSpec),
}

impl<'a> PlannerKey<'a> {
    /// `None` for NEMPC, whose settings the control section holds.
    fn of(c: &'a ControlSpec, controller: ControllerChoice) -> Option<Self> {
        match controller {
            ControllerChoice::Nempc => None,
            ControllerChoice::Mppi => Some(Self::Mppi(&c.mppi)),
            ControllerChoice::Cem => Some(Self::Cem(&c.cem)),
        }
    }
}

#[derive(Serialize)]
struct BaselineKey<'a> {
    format: u32,
    experiment: &'a str,
    controller: &'a str,
    plant: &'a PlantSpec,
    control: ControlSection<'a>,
    seed: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    planner: Option<PlannerKey<'a>>,
}

/// A baseline of the control stage: the PID, or a planner on the true plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum BaselineJob {
    Pid,
    Analytical(ControllerChoice),
}

impl BaselineJob {
    /// The name of its jobs and of its controller in the results (`analytical` is NEMPC's, as it always was).
    pub(super) fn name(self) -> &'static str {
        match self {
            Self::Pid => "pid",
            Self::Analytical(ControllerChoice::Nempc) => "analytical",
            Self::Analytical(ControllerChoice::Mppi) => "analytical_mppi",
            Self::Analytical(ControllerChoice::Cem) => "analytical_cem",
        }
    }
}

/// The baselines the spec asks for, in the order they run: the PID, then each controller of the run on the true
/// plant.
pub(super) fn baselines(spec: &ExperimentSpec) -> Vec<BaselineJob> {
    let wants = |b| spec.control.baselines.contains(&b);
    let mut jobs = Vec::new();
    if wants(crate::spec::Baseline::Pid) {
        jobs.push(BaselineJob::Pid);
    }
    if wants(crate::spec::Baseline::Analytical) {
        jobs.extend(spec.controllers().into_iter().map(BaselineJob::Analytical));
    }
    jobs
}

/// The key of a baseline job.
pub(super) fn baseline_key(spec: &ExperimentSpec, baseline: BaselineJob) -> String {
    let name = baseline.name();
    let planner = match baseline {
        BaselineJob::Pid => None,
        BaselineJob::Analytical(c) => PlannerKey::of(&spec.control, c),
    };
    let k = BaselineKey {
        format: CONTROL_FORMAT,
        experiment: &spec.name,
        controller: name,
        plant: &spec.plant,
        control: ControlSection::of(&spec.control),
        seed: spec.seed,
        planner,
    };
    job_key(&format!("baseline/{name}"), &k)
}

#[derive(Serialize)]
struct ControlKey<'a> {
    format: u32,
    experiment: &'a str,
    models: &'a [String],
    plant: &'a PlantSpec,
    control: ControlSection<'a>,
    seed: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    planner: Option<PlannerKey<'a>>,
}

/// The models of `model_jobs` NEMPC runs with, whose jobs its key holds: the ok ones with a checkpoint, all or the
/// `top_k` by their open-loop IAE over `open_loop_steps`; each job, checkpoint and IAE.
pub(super) fn chosen_models(
    spec: &ExperimentSpec,
    store: &Store,
    model_jobs: &[String],
    open_loop_steps: usize,
) -> Result<Vec<(String, PathBuf, f64)>, crate::Error> {
    let mut chosen: Vec<(String, PathBuf, f64)> = Vec::new();
    for job in model_jobs {
        let Some(m) = store.model(job)? else { continue };
        if m.state != ModelState::Ok {
            continue;
        }
        let Some(path) = m.checkpoint_path else { continue };
        let horizon = open_loop_steps as i64;
        let iae =
            store.open_loop(job)?.iter().find(|o| o.horizon_steps == horizon).map_or(f64::INFINITY, |o| o.total_iae);
        chosen.push((job.clone(), path.into(), iae));
    }
    if let crate::spec::ModelSelection::TopK(t) = &spec.control.models {
        chosen.sort_by(|a, b| a.2.total_cmp(&b.2));
        chosen.truncate(t.k);
    }
    Ok(chosen)
}

/// The key of the control job that runs `controller` with the models of `jobs`. It holds no training setting: a
/// controller study's planners share the train jobs, and a changed planner redoes only its own control jobs.
pub(super) fn control_key(spec: &ExperimentSpec, jobs: &[String], controller: ControllerChoice) -> String {
    job_key(
        "control",
        &ControlKey {
            format: CONTROL_FORMAT,
            experiment: &spec.name,
            models: jobs,
            plant: &spec.plant,
            control: ControlSection::of(&spec.control),
            seed: spec.seed,
            planner: PlannerKey::of(&spec.control, controller),
        },
    )
}

/// The job keys of the trials of control job `key`, one per model.
pub(super) fn trial_jobs(key: &str, models: usize) -> Vec<String> {
    (0..models).map(|k| format!("{key}/model-{k:02}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::{EpochRow, TrialId, TuningTrialRecord};

    #[test]
    fn a_resumed_trial_replays_only_the_epochs_it_reported() {
        let epoch = |epoch, train_loss, validation_loss| EpochRow {
            epoch,
            train_loss,
            validation_loss,
            lr: 1e-3,
            seconds: 0.1,
        };
        let trial = RecordedTrial {
            id: TrialId(1),
            record: TuningTrialRecord {
                level: "loss=mse".into(),
                number: 0,
                params: serde_json::json!({}),
                state: TrialState::Failed,
                epochs: 4,
                pruned_at: None,
                objective: None,
                error: Some("diverged".into()),
                seconds: None,
                training_path: None,
            },
            // Epoch 2's validation loss and epoch 3's training loss diverged: the trainer reported neither.
            epochs: vec![
                epoch(0, 0.5, Some(0.4)),
                epoch(1, 0.3, Some(0.2)),
                epoch(2, 0.3, Some(f64::INFINITY)),
                epoch(3, f64::NAN, Some(0.2)),
            ],
            reports: vec![],
        };
        let record = to_trial_record(&trial, false, std::path::Path::new("t.sqlite")).unwrap();
        let steps: Vec<(usize, f64)> = record.intermediate.iter().map(|i| (i.step, i.value)).collect();
        assert_eq!(steps, [(1, 0.4), (2, 0.2)]);
        assert!(matches!(record.result, Some(TrialResult::Failed(_))));
    }

    /// The keys of the default study's jobs as a run of `experiments/loss_study.yaml` recorded them (dataset
    /// `f3e105e05a9e101e`), before the stages' keys moved here: a key that changes redoes a finished study.
    #[test]
    fn the_default_study_keys_its_jobs_as_its_database_recorded_them() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments/loss_study.yaml");
        let source = crate::spec::SpecSource::from_text(&path, std::fs::read_to_string(&path).unwrap());
        let tmp = crate::test_dir::TempDir::new("keys");
        let plan = crate::pipeline::Plan::new(
            source.load().unwrap(),
            &source,
            Some(crate::spec::DeviceChoice::Cpu),
            tmp.0.join("results"),
        )
        .unwrap();
        let spec = &plan.spec;
        let dataset = "f3e105e05a9e101e";
        assert_eq!(dataset_job(dataset), "dataset/f3e105e05a9e101e");
        assert_eq!(baselines(spec), [BaselineJob::Pid, BaselineJob::Analytical(ControllerChoice::Nempc)]);
        assert_eq!(baseline_key(spec, BaselineJob::Pid), "baseline/pid/863503feec295a9d");
        assert_eq!(
            baseline_key(spec, BaselineJob::Analytical(ControllerChoice::Nempc)),
            "baseline/analytical/c62ac9c74cf20288"
        );

        let tune = spec.tune.as_ref().unwrap();
        let configs = crate::pipeline::configurations(spec);
        let levels = tune_levels(spec, &configs);
        let tune_keys: Vec<(&str, String)> = levels
            .iter()
            .map(|(level, value)| {
                let base = level_train(spec, value.as_ref()).unwrap();
                (level.as_str(), tune_key(spec, tune, dataset, level, &base))
            })
            .collect();
        let expected = [
            ("loss=cosine", "tune/94a370620c84306b"),
            ("loss=mae", "tune/34cf73d656def3dc"),
            ("loss=mse", "tune/9e627b492cf4efe3"),
            ("loss=rmse", "tune/8ddcb7f250481044"),
            ("loss=smooth_l1", "tune/1e3d3ee7ccabfaa4"),
        ];
        assert_eq!(tune_keys, expected.map(|(l, k)| (l, k.to_string())));

        // Each level's chosen trial, as recorded; the uniform configurations take smooth_l1's but its loss.
        let chosen = [
            (
                "loss=mse",
                r#"{"activation":"relu","extra_hidden_layers":1,"hidden_nodes":128,"learning_rate":0.0026987361785671305}"#,
            ),
            (
                "loss=rmse",
                r#"{"activation":"tanh","extra_hidden_layers":1,"hidden_nodes":128,"learning_rate":0.0005068474189219334}"#,
            ),
            (
                "loss=cosine",
                r#"{"activation":"tanh","extra_hidden_layers":0,"hidden_nodes":128,"learning_rate":0.0009632594834978058}"#,
            ),
            (
                "loss=smooth_l1",
                r#"{"activation":"tanh","extra_hidden_layers":0,"hidden_nodes":64,"learning_rate":0.002598078672339599}"#,
            ),
            (
                "loss=mae",
                r#"{"activation":"tanh","extra_hidden_layers":1,"hidden_nodes":128,"learning_rate":0.0027497162850117305}"#,
            ),
        ];
        let tuned: BTreeMap<String, Params> =
            chosen.iter().map(|(l, p)| (l.to_string(), serde_json::from_str(p).unwrap())).collect();
        // (level, source): its train, validate and control jobs.
        let expected = [
            ("loss=cosine", "tuned", "train/400fede990f4d5e6", "validate/d88dab8b6ad1af63", "control/334525a5f945fe5d"),
            (
                "loss=cosine",
                "uniform",
                "train/49f58aa1bdb31341",
                "validate/a6820d5f990ca1b9",
                "control/d0da17cb0d148827",
            ),
            ("loss=mae", "tuned", "train/64a264d36df67a1c", "validate/1d5d34f54c0f51cf", "control/31762981b0752843"),
            ("loss=mae", "uniform", "train/b576d94a272ba714", "validate/77fb03594709009c", "control/a083762fef446eb8"),
            ("loss=mse", "tuned", "train/bdc8142037aac6dc", "validate/9bc5afa95b01b279", "control/a91f19647221ef0c"),
            ("loss=mse", "uniform", "train/3f6115b15817eb26", "validate/5177e6f44dc60208", "control/7db4dfa7fcc96029"),
            ("loss=rmse", "tuned", "train/b1a9e88f0c8d6a65", "validate/8ab8e2431d0c94ee", "control/5783a0944b36755e"),
            ("loss=rmse", "uniform", "train/0d6ccb911163d117", "validate/424ed7be08d44d31", "control/689e60cf298b2772"),
            (
                "loss=smooth_l1",
                "tuned",
                "train/b13a54f60c391f7c",
                "validate/8f760a33eda1ee0c",
                "control/90dc1861c0f89d7f",
            ),
            (
                "loss=smooth_l1",
                "uniform",
                "train/7b05d1d817b8d8d4",
                "validate/a32aa2907a5bd68a",
                "control/73f2b9bd56a4b408",
            ),
        ];
        assert_eq!(configs.len(), expected.len());
        for (level, source, train, validate, control) in expected {
            let c = configs.iter().find(|c| c.level == level && source_name(c.source) == source).unwrap();
            let (key, train_spec) = train_key(spec, dataset, c, &tuned, &[]).unwrap();
            assert_eq!(key, train, "{level}/{source}");
            assert_eq!(validate_key(spec, &key), validate, "{level}/{source}");
            // `models: all`, and no model diverged: the control job runs every seed's.
            let models = model_jobs(&key, train_spec.seeds);
            assert_eq!(models.len(), 20);
            assert_eq!(models[3], format!("{train}/seed-03"));
            assert_eq!(control_key(spec, &models, ControllerChoice::Nempc), control, "{level}/{source}");
        }
        // A tuned configuration has no key until its level's tuning chose.
        let mse = configs.iter().find(|c| c.level == "loss=mse" && c.source == Source::Tuned).unwrap();
        let waits = |e: &crate::Error| crate::pipeline::PipelineError::of(e).is_some_and(|e| e.is_missing());
        assert!(matches!(train_key(spec, dataset, mse, &BTreeMap::new(), &[]), Err(e) if waits(&e)));
        assert_eq!(trial_jobs("control/x", 2), ["control/x/model-00", "control/x/model-01"]);
    }

    /// A controller study trains once: its configurations' train keys hold no control setting, each planner's
    /// control and baseline keys differ, and a planner's own section changes only its own keys.
    #[test]
    fn a_controller_study_shares_its_train_jobs_and_keys_each_planner_apart() {
        let yaml = "name: t\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100}\n\
                    study: {factor: controller, levels: [nempc, mppi, cem], sources: [uniform]}\n";
        let source = crate::spec::SpecSource::from_text(Path::new("t.yaml"), yaml.into());
        let spec = source.load().unwrap();
        let configs = crate::pipeline::configurations(&spec);
        assert_eq!(configs.len(), 1, "one training for the three controllers");
        let (train, _) = train_key(&spec, "d", &configs[0], &BTreeMap::new(), &[]).unwrap();
        let mut other = spec.clone();
        other.control.mppi.temperature *= 2.0;
        other.control.cem.elites += 1;
        other.control.nempc.population += 1;
        assert_eq!(train_key(&other, "d", &configs[0], &BTreeMap::new(), &[]).unwrap().0, train);

        let models = model_jobs(&train, 2);
        let key = |s: &ExperimentSpec, c| control_key(s, &models, c);
        let [n, m, c] = ControllerChoice::ALL.map(|c| key(&spec, c));
        assert!(n != m && m != c && n != c);
        let mut mppi_only = spec.clone();
        mppi_only.control.mppi.temperature *= 2.0;
        assert_eq!(key(&mppi_only, ControllerChoice::Nempc), n);
        assert_eq!(key(&mppi_only, ControllerChoice::Cem), c);
        assert_ne!(key(&mppi_only, ControllerChoice::Mppi), m);

        let jobs = baselines(&spec);
        let names: Vec<&str> = jobs.iter().map(|b| b.name()).collect();
        assert_eq!(names, ["pid", "analytical", "analytical_mppi", "analytical_cem"]);
        let keys: std::collections::HashSet<String> = jobs.iter().map(|&b| baseline_key(&spec, b)).collect();
        assert_eq!(keys.len(), 4);
        let nempc_baseline = baseline_key(&spec, BaselineJob::Analytical(ControllerChoice::Nempc));
        assert_eq!(baseline_key(&mppi_only, BaselineJob::Analytical(ControllerChoice::Nempc)), nempc_baseline);
    }
}
