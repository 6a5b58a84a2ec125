//! The control stage: the closed-loop trials of each configuration's models (NEMPC), and the baselines
//! (differential PID with tuned gains, analytical NEMPC), each recorded with its IAE, solve times and trajectory.

use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use crate::control::{run_trials, tune_pid, ClosedLoopResult, Gains, Pid, PidTuning, TrialStatus};
use crate::pipeline::console::interrupt::stop_if_interrupted;
use crate::pipeline::console::progress::Progress;
use crate::pipeline::exec::executor::SlurmExecutor;
use crate::pipeline::jobs::{
    job_key, or_fail, reusable, source_name, unless_interrupted, Configuration, Context, Outputs, Stop, Trouble,
};
use crate::pipeline::plan::StageKind;
use crate::pipeline::runner::StageOutcome;
use crate::pipeline::work::control_task::{control_seed, nempc_seeds, nempc_trials, Task};
use crate::pipeline::work::job::{no_reports, Done, Work};
use crate::plant::{Plant, Robot};
use crate::spec::{ControlSpec, ExperimentSpec, PlantSpec};
use crate::store::{
    ControlTrialRecord, ControllerKind, JobKind, JobState, OutcomeState, RunId, SolveTimes, Store, TrajectoryTable, Tx,
};
use crate::util::rng::streams;

/// Part of every control job key; results recorded under another are redone, and the newer trials replace them in
/// the comparisons. 2: solve times are the solve's own, no longer divided among a lock-step's trials. 3: NEMPC seeds
/// come from a stream of their own (model k's had been the first draw of trial k's noise stream).
const CONTROL_FORMAT: u32 = 3;

/// What every control job of a run shares.
pub struct ControlEnv<'a> {
    pub spec: &'a ExperimentSpec,
    pub task: &'a Task,
    pub run: RunId,
    pub progress: &'a Progress,
    /// Redo jobs recorded done (`--force control`, or an earlier stage).
    pub redo: bool,
    /// The steps of this spec's open-loop validation, which `top_k` ranks on (an earlier spec's may be recorded too).
    pub open_loop_steps: usize,
    /// The Slurm executor, when the NEMPC trials of configurations go to Slurm (the baselines run here).
    pub remote: Option<&'a SlurmExecutor>,
}

#[derive(Serialize)]
struct BaselineKey<'a> {
    format: u32,
    experiment: &'a str,
    controller: &'a str,
    plant: &'a PlantSpec,
    control: &'a ControlSpec,
    seed: u64,
}

/// The baselines the spec asks for, by the names of their jobs, in the order they run.
pub(in crate::pipeline) fn baselines(spec: &ExperimentSpec) -> Vec<&'static str> {
    [(crate::spec::Baseline::Pid, "pid"), (crate::spec::Baseline::Analytical, "analytical")]
        .into_iter()
        .filter(|(b, _)| spec.control.baselines.contains(b))
        .map(|(_, name)| name)
        .collect()
}

/// The key of a baseline job.
pub fn baseline_key(spec: &ExperimentSpec, controller: &str) -> String {
    let k = BaselineKey {
        format: CONTROL_FORMAT,
        experiment: &spec.name,
        controller,
        plant: &spec.plant,
        control: &spec.control,
        seed: spec.seed,
    };
    job_key(&format!("baseline/{controller}"), &k)
}

/// Tunes the differential PID's gains on the task (when `control.pid.tune`), runs it and records it.
pub fn pid_baseline(env: &ControlEnv, store: &mut Store) -> Result<(String, bool), crate::Error> {
    let (spec, task) = (env.spec, env.task);
    let key = baseline_key(spec, "pid");
    if reusable(store, &key, env.redo)? {
        env.progress.reused(1);
        return Ok((key, true));
    }
    store.begin_job(&key, JobKind::Baseline, env.run)?;
    let bar = env.progress.job("baseline pid", 1, if spec.control.pid.tune { "tuning the gains" } else { "running" });
    let started = Instant::now();
    let c = &spec.control;
    let outcome = pid_trial(task, c, control_seed(spec));
    let (gains, tuning, result) = or_fail(store, &key, outcome.map_err(crate::Error::from))?;
    let settings = serde_json::json!({
        "kp": gains.kp, "ki": gains.ki, "kd": gains.kd,
        "derivative_filter": c.pid.derivative_filter,
        "tuned": tuning.as_ref().map(|t| serde_json::json!({
            "evaluations": t.evaluations, "initial_iae": t.initial_iae, "tuned_iae": t.iae,
        })),
    });
    let seconds = started.elapsed().as_secs_f64();
    store.transaction(|tx| {
        record_trial(tx, &key, ControllerKind::Pid, None, &result[0], &env.task.robot, c, settings, seconds)?;
        tx.finish_job(&key, seconds)
    })?;
    bar.finish(format!("kp {:.4}, ki {:.4}, kd {:.4}, IAE {:.3}", gains.kp, gains.ki, gains.kd, result[0].iae.total));
    Ok((key, false))
}

/// Writes one trial's row and its trajectory (`tracking`: time, the states of interest and their references, the
/// commands) under job `key`.
#[allow(clippy::too_many_arguments)]
pub fn record_trial(
    tx: &Tx,
    key: &str,
    controller: ControllerKind,
    model_job: Option<String>,
    r: &ClosedLoopResult,
    robot: &Robot,
    c: &ControlSpec,
    settings: serde_json::Value,
    seconds: f64,
) -> Result<(), crate::store::StoreError> {
    let (state, error) = match &r.status {
        TrialStatus::Ok => (OutcomeState::Ok, None),
        TrialStatus::Failed { step, reason } => (OutcomeState::Failed, Some(format!("step {step}: {reason}"))),
    };
    let ok = state == OutcomeState::Ok;
    tx.put_control_trial(
        key,
        &ControlTrialRecord {
            controller,
            model_job,
            steps: r.iae.steps as i64,
            dt: c.period(),
            states: r.states.clone(),
            iae_per_state: ok.then(|| r.iae.per_state.clone()),
            total_iae: ok.then_some(r.iae.total),
            iae_time_normalized: ok.then_some(r.iae.total_seconds),
            solve: Some(SolveTimes { mean: r.solve.mean, p50: r.solve.p50, p99: r.solve.p99, max: r.solve.max }),
            on_time_fraction: Some(r.solve.within_period),
            state,
            error,
            settings: with_lockstep(settings, r.lockstep),
            seconds: Some(seconds),
        },
    )?;
    tx.put_trajectory(key, &tracking(r, robot))?;
    Ok(())
}

/// `settings` with `lockstep_trials`: how many trials each recorded solve served (its time is theirs together).
fn with_lockstep(mut settings: serde_json::Value, lockstep: usize) -> serde_json::Value {
    if let Some(map) = settings.as_object_mut() {
        map.insert("lockstep_trials".into(), lockstep.into());
    }
    settings
}

/// `with_lockstep` undone: how many trials shared the solves of a trial recorded with `settings`, when its other
/// settings are `expected`; None when they are not.
pub(in crate::pipeline) fn lockstep_of(settings: &str, expected: &serde_json::Value) -> Option<usize> {
    let mut v: serde_json::Value = serde_json::from_str(settings).ok()?;
    let lockstep = v.as_object_mut()?.remove("lockstep_trials").and_then(|l| l.as_u64()).unwrap_or(1);
    (v == *expected).then_some(lockstep.max(1) as usize)
}

/// The trajectory the tracking figure draws: one row per control step.
fn tracking(r: &ClosedLoopResult, robot: &Robot) -> TrajectoryTable {
    let t = &r.trajectory;
    let (nx, nu, n) = (robot.state_dim(), robot.input_dim(), r.states.len());
    let rows = t.time.len();
    let state_ix: Vec<usize> =
        r.states.iter().map(|name| robot.states.iter().position(|s| &s.name == name).unwrap_or(0)).collect();
    let mut columns = vec!["time".to_string()];
    columns.extend(r.states.iter().cloned());
    columns.extend(r.states.iter().map(|s| format!("{s}_ref")));
    columns.extend(robot.input_names());
    columns.push("solve_seconds".into());
    let mut data = Vec::with_capacity(rows * columns.len());
    for i in 0..rows {
        data.push(t.time[i] as f32);
        data.extend(state_ix.iter().map(|&s| t.state[i * nx + s] as f32));
        data.extend((0..n).map(|j| t.reference[i * n + j] as f32));
        // The last row has no command after it: repeat the previous one (zero-order hold).
        let ci = i.min(rows.saturating_sub(2));
        data.extend((0..nu).map(|j| t.command.get(ci * nu + j).copied().unwrap_or(f64::NAN) as f32));
        data.push(t.solve_seconds.get(i).copied().unwrap_or(0.0) as f32);
    }
    TrajectoryTable { name: "tracking".into(), columns, data }
}

#[derive(Serialize)]
struct ControlKey<'a> {
    format: u32,
    experiment: &'a str,
    models: &'a [String],
    plant: &'a PlantSpec,
    control: &'a ControlSpec,
    seed: u64,
}

/// What a control job left: how many trials ran, how many failed, and whether it was already done.
pub struct ControlOutcome {
    pub trials: usize,
    pub failed: usize,
    pub reused: bool,
}

/// The models of `model_jobs` NEMPC runs with: the ok ones with a checkpoint, all or the `top_k` by their open-loop
/// IAE over `open_loop_steps`; each job, checkpoint and IAE.
pub(in crate::pipeline) fn chosen_models(
    spec: &ExperimentSpec,
    store: &Store,
    model_jobs: &[String],
    open_loop_steps: usize,
) -> Result<Vec<(String, std::path::PathBuf, f64)>, crate::Error> {
    let mut chosen: Vec<(String, std::path::PathBuf, f64)> = Vec::new();
    for job in model_jobs {
        let Some(m) = store.model(job)? else { continue };
        if m.state != crate::store::ModelState::Ok {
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

/// The key of the control job that runs NEMPC with the models of `jobs`.
pub(in crate::pipeline) fn control_key(spec: &ExperimentSpec, jobs: &[String]) -> String {
    job_key(
        "control",
        &ControlKey {
            format: CONTROL_FORMAT,
            experiment: &spec.name,
            models: jobs,
            plant: &spec.plant,
            control: &spec.control,
            seed: spec.seed,
        },
    )
}

/// Runs NEMPC with the models of configuration `name` (the ok ones, all or the top k by open-loop IAE), all trials
/// in lock-step, and records each trial under `<job>/model-NN`.
pub fn nempc_job(
    env: &ControlEnv,
    store: &mut Store,
    name: &str,
    model_jobs: &[String],
    device: tch::Device,
) -> Result<ControlOutcome, crate::Error> {
    let (spec, task, run) = (env.spec, env.task, env.run);
    let chosen = chosen_models(spec, store, model_jobs, env.open_loop_steps)?;
    let jobs: Vec<String> = chosen.iter().map(|c| c.0.clone()).collect();
    let key = control_key(spec, &jobs);
    if reusable(store, &key, env.redo)? {
        env.progress.reused(1);
        return Ok(ControlOutcome { trials: jobs.len(), failed: 0, reused: true });
    }
    if jobs.is_empty() {
        return Err(crate::Error::Missing("no trained model to control (all diverged?)".into()));
    }
    store.begin_job(&key, JobKind::Control, run)?;
    let start = format!("NEMPC with {} models", jobs.len());
    let bar = env.progress.job(format!("control {name}"), spec.control.steps() as u64, &start);
    let started = Instant::now();
    let paths: Vec<std::path::PathBuf> = chosen.iter().map(|c| c.1.clone()).collect();
    let c = &spec.control;
    let seeds = nempc_seeds(spec, jobs.len());
    let outcome = match env.remote {
        None => crate::model::LearnedModel::load(&paths, device, &(&task.robot).into())
            .map_err(|e| crate::Error::BadInput(e.to_string()))
            .and_then(|model| {
                let model = Box::new(crate::control::LearnedRollout::for_spec(model, c.nempc.precision));
                nempc_trials(spec, task, model, &seeds, &mut |done, steps| {
                    bar.set(done as u64, format!("step {done}/{steps}, {} models", jobs.len()));
                    stop_if_interrupted()
                })
            }),
        Some(remote) => {
            let checkpoints = paths.iter().map(|p| remote.worker_path(p)).collect();
            let work = Work::Control { checkpoints, seeds: seeds.clone() };
            remote.run(run, &key, work, &mut no_reports, &bar).and_then(Done::control)
        }
    };
    let results = or_fail(store, &key, outcome)?;
    let seconds = started.elapsed().as_secs_f64();
    let trial_jobs: Vec<String> = (0..results.len()).map(|k| format!("{key}/model-{k:02}")).collect();
    for j in &trial_jobs {
        if store.job_state(j)? != Some(JobState::Done) {
            store.begin_job(j, JobKind::Control, run)?;
        }
    }
    let settings = serde_json::to_value(&c.nempc).unwrap_or_default();
    let failed = results.iter().filter(|r| !matches!(r.status, TrialStatus::Ok)).count();
    store.transaction(|tx| {
        for ((r, j), model_job) in results.iter().zip(&trial_jobs).zip(&jobs) {
            record_trial(
                tx,
                j,
                ControllerKind::Nempc,
                Some(model_job.clone()),
                r,
                &task.robot,
                c,
                settings.clone(),
                seconds,
            )?;
            tx.finish_job(j, seconds)?;
        }
        tx.finish_job(&key, seconds)
    })?;
    let best = results.iter().map(ClosedLoopResult::objective).fold(f64::INFINITY, f64::min);
    bar.finish(format!(
        "{} trials{}{}, in {seconds:.1} s",
        results.len(),
        if failed > 0 { format!(" ({failed} failed)") } else { String::new() },
        if best.is_finite() { format!(", best IAE {best:.3}") } else { String::new() }
    ));
    Ok(ControlOutcome { trials: results.len(), failed, reused: false })
}

/// NEMPC with the ground-truth plant as its model: the best a learned model can hope for.
/// What the PID baseline computes on `task` under control settings `c`: its gains (tuned when `c.pid.tune`), the
/// tuning, and its trials.
pub(in crate::pipeline) fn pid_trial(
    task: &Task,
    c: &crate::spec::ControlSpec,
    seed: u64,
) -> Result<(Gains, Option<PidTuning>, Vec<ClosedLoopResult>), crate::control::ControlError> {
    let plant = task.plant.as_ref();
    let (gains, tuning) = if c.pid.tune {
        let t = tune_pid(plant, c, &task.reference, &task.states, &task.x0, seed)?;
        (t.gains, Some(t))
    } else {
        (Gains::from_spec(&c.pid), None)
    };
    let mut pid = Pid::new(plant, &task.states, vec![gains], c.pid.derivative_filter, c.period())?;
    let result = run_trials(plant, &mut pid, c, &task.reference, &task.states, &task.x0, seed)?;
    Ok((gains, tuning, result))
}

/// The analytical baseline's model: the spec's own simulator, stepped at the control period.
pub(in crate::pipeline) fn analytical_model(
    spec: &ExperimentSpec,
) -> Result<crate::control::AnalyticalModel, crate::Error> {
    let c = &spec.control;
    let plant: std::sync::Arc<dyn Plant> = std::sync::Arc::from(
        spec.plant.simulator().ok_or_else(|| crate::Error::BadInput(spec.plant.no_simulator().unwrap_or_default()))?,
    );
    Ok(crate::control::AnalyticalModel::new(plant, c.period(), c.substeps, 1))
}

pub fn analytical_baseline(env: &ControlEnv, store: &mut Store) -> Result<bool, crate::Error> {
    let (spec, task) = (env.spec, env.task);
    let key = baseline_key(spec, "analytical");
    if reusable(store, &key, env.redo)? {
        env.progress.reused(1);
        return Ok(true);
    }
    store.begin_job(&key, JobKind::Baseline, env.run)?;
    let bar = env.progress.job("baseline analytical", spec.control.steps() as u64, "NEMPC on the true plant");
    let started = Instant::now();
    let c = &spec.control;
    let model = analytical_model(spec)?;
    let seeds = [crate::util::rng::Rng::new(spec.seed).fork(streams::NEMPC).fork(streams::ANALYTICAL).next_u64()];
    let outcome = nempc_trials(spec, task, Box::new(model), &seeds, &mut |done, steps| {
        bar.set(done as u64, format!("step {done}/{steps}"));
        stop_if_interrupted()
    });
    let results = or_fail(store, &key, outcome)?;
    let seconds = started.elapsed().as_secs_f64();
    let settings = serde_json::to_value(&c.nempc).unwrap_or_default();
    store.transaction(|tx| {
        record_trial(tx, &key, ControllerKind::Analytical, None, &results[0], &task.robot, c, settings, seconds)?;
        tx.finish_job(&key, seconds)
    })?;
    bar.finish(format!("NEMPC IAE {:.3} in {seconds:.1} s", results[0].iae.total));
    Ok(false)
}

/// Runs the baselines, then every trained configuration's NEMPC trials in parallel.
pub(in crate::pipeline) fn run(
    cx: &Context,
    store: &mut Store,
    out: &mut Outputs,
    trouble: &mut Trouble,
) -> Result<StageOutcome, crate::Error> {
    let plan = cx.plan;
    if let Some(why) = plan.spec.plant.no_simulator() {
        return Ok(StageOutcome::Skipped(why));
    }
    let task = Task::new(&plan.spec, &plan.spec_dir)?;
    let env = ControlEnv {
        spec: &plan.spec,
        task: &task,
        run: cx.run,
        progress: &cx.progress,
        redo: plan.redoes(StageKind::Control),
        open_loop_steps: out.prepared.as_ref().map_or(plan.spec.validate.steps, |p| {
            crate::pipeline::work::training::open_loop_steps(&plan.spec, &p.dataset)
        }),
        remote: cx.executor.remote(),
    };
    let mut control_summary = Vec::new();
    if plan.spec.control.baselines.contains(&crate::spec::Baseline::Pid) {
        match unless_interrupted(|| pid_baseline(&env, store)) {
            Ok((_, reused)) => control_summary.push(format!("pid baseline{}", if reused { " (reused)" } else { "" })),
            Err(stop) => {
                control_summary.push(format!("pid baseline: {}", stop.word()));
                trouble.file("baseline pid".into(), stop);
            }
        }
    }
    if plan.spec.control.baselines.contains(&crate::spec::Baseline::Analytical) {
        match unless_interrupted(|| analytical_baseline(&env, store)) {
            Ok(reused) => {
                control_summary.push(format!("analytical NEMPC baseline{}", if reused { " (reused)" } else { "" }))
            }
            Err(stop) => {
                control_summary.push(format!("analytical NEMPC baseline: {}", stop.word()));
                trouble.file("baseline analytical".into(), stop);
            }
        }
    }
    // Configurations whose training gave no models have nothing to control.
    cx.progress.reused(out.trained.iter().filter(|(_, r)| r.is_err()).count() as u64);
    let controlled: Vec<(Configuration, Result<ControlOutcome, Stop>)> = cx.pool.install(|| {
        out.trained
            .par_iter()
            .filter_map(|(c, r)| r.as_ref().ok().map(|o| (c, o)))
            .map(|(c, o)| {
                let result = unless_interrupted(|| {
                    let mut store = cx.store()?;
                    let name = format!("{}/{}", c.level, source_name(c.source));
                    nempc_job(&env, &mut store, &name, &o.model_jobs, plan.device)
                });
                (c.clone(), result)
            })
            .collect()
    });
    for (c, r) in controlled {
        match r {
            Ok(o) => control_summary.push(format!(
                "{}/{}: {} trials{}{}",
                c.level,
                source_name(c.source),
                o.trials,
                if o.failed > 0 { format!(" ({} failed)", o.failed) } else { String::new() },
                if o.reused { " (reused)" } else { "" }
            )),
            Err(stop) => {
                control_summary.push(format!("{}/{}: {}", c.level, source_name(c.source), stop.word()));
                trouble.file(format!("control {}/{}", c.level, source_name(c.source)), stop);
            }
        }
    }
    Ok(StageOutcome::Done(control_summary.join("; ")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lockstep_count_written_with_the_settings_is_read_back_for_the_same_settings_only() {
        let nempc = serde_json::json!({"population": 50, "horizon": 10});
        let recorded = with_lockstep(nempc.clone(), 4).to_string();
        assert_eq!(lockstep_of(&recorded, &nempc), Some(4));
        // Settings recorded before the count existed served one trial each.
        assert_eq!(lockstep_of(&nempc.to_string(), &nempc), Some(1));
        let other = serde_json::json!({"population": 60, "horizon": 10});
        assert_eq!(lockstep_of(&recorded, &other), None);
        assert_eq!(lockstep_of("not json", &nempc), None);
    }
}
