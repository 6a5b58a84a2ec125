//! The control stage: the closed-loop trials of each configuration's models with each controller of the run (the
//! spec's, or a controller study's levels: NEMPC, MPPI, CEM), and the baselines (differential PID with tuned gains,
//! each controller on the true plant), each recorded with its IAE, solve times and trajectory.

use std::time::Instant;

use crate::control::{ClosedLoopResult, TrialStatus};
use crate::pipeline::console::interrupt::stop_if_interrupted;
use crate::pipeline::console::progress::Progress;
use crate::pipeline::exec::executor::SlurmExecutor;
use crate::pipeline::jobs::{
    or_fail, reusable, source_name, unless_interrupted, Configuration, Context, Outputs, TrainOutcome, Trouble,
};
use crate::pipeline::keys::{baseline_key, baselines, chosen_models, control_key, trial_jobs, BaselineJob};
use crate::pipeline::plan::StageKind;
use crate::pipeline::runner::StageOutcome;
use crate::pipeline::trial_record::{learned_kind, planner_settings, record_trial, FinishedTrial};
use crate::pipeline::work::baselines::{analytical_model, pid_trial};
use crate::pipeline::work::control_task::{analytical_seed, control_seed, planner_seeds, planner_trials, Task};
use crate::pipeline::work::job::{no_reports, Done, Work};
use crate::spec::{ControllerChoice, ExperimentSpec};
use crate::store::{ControllerKind, JobKind, JobState, RunId, Store};

/// What every control job of a run shares.
struct ControlEnv<'a> {
    spec: &'a ExperimentSpec,
    task: &'a Task,
    run: RunId,
    progress: &'a Progress,
    /// Redo jobs recorded done (`--force control`, or an earlier stage).
    redo: bool,
    /// The steps of this spec's open-loop validation, which `top_k` ranks on (an earlier spec's may be recorded too).
    open_loop_steps: usize,
    /// The Slurm executor, when the planners' trials of configurations go to Slurm (the baselines run here).
    remote: Option<&'a SlurmExecutor>,
}

/// Tunes the differential PID's gains on the task (when `control.pid.tune`), runs it and records it.
fn pid_baseline(env: &ControlEnv, store: &mut Store) -> Result<(String, bool), crate::Error> {
    let (spec, task) = (env.spec, env.task);
    let key = baseline_key(spec, BaselineJob::Pid);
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
        let trial =
            FinishedTrial { controller: ControllerKind::Pid, model_job: None, result: &result[0], settings, seconds };
        record_trial(tx, &key, trial, &env.task.robot, c)?;
        tx.finish_job(&key, seconds)
    })?;
    bar.finish(format!("kp {:.4}, ki {:.4}, kd {:.4}, IAE {:.3}", gains.kp, gains.ki, gains.kd, result[0].iae.total));
    Ok((key, false))
}

/// What a control job left: how many trials ran, how many failed, and whether it was already done.
struct ControlOutcome {
    trials: usize,
    failed: usize,
    reused: bool,
}

/// Runs `controller` with the models of configuration `name` (the ok ones, all or the top k by open-loop IAE), all
/// trials in lock-step, and records each trial under `<job>/model-NN`.
fn planner_job(
    env: &ControlEnv,
    store: &mut Store,
    name: &str,
    model_jobs: &[String],
    controller: ControllerChoice,
    device: tch::Device,
) -> Result<ControlOutcome, crate::Error> {
    let (spec, task, run) = (env.spec, env.task, env.run);
    let chosen = chosen_models(spec, store, model_jobs, env.open_loop_steps)?;
    let jobs: Vec<String> = chosen.iter().map(|c| c.0.clone()).collect();
    let key = control_key(spec, &jobs, controller);
    if reusable(store, &key, env.redo)? {
        env.progress.reused(1);
        return Ok(ControlOutcome { trials: jobs.len(), failed: 0, reused: true });
    }
    if jobs.is_empty() {
        return Err(crate::pipeline::PipelineError::NoTrainedModel.into());
    }
    store.begin_job(&key, JobKind::Control, run)?;
    let start = format!("{} with {} models", controller.label(), jobs.len());
    let bar = env.progress.job(format!("control {name}"), spec.control.steps() as u64, &start);
    let started = Instant::now();
    let paths: Vec<std::path::PathBuf> = chosen.iter().map(|c| c.1.clone()).collect();
    let c = &spec.control;
    let seeds = planner_seeds(spec, controller, jobs.len());
    let outcome = match env.remote {
        None => crate::model::LearnedModel::load(&paths, device, &(&task.robot).into())
            .map_err(|e| crate::pipeline::PipelineError::Checkpoints(e).into())
            .and_then(|model| {
                let model = Box::new(crate::control::LearnedRollout::for_spec(model, c.precision(controller)));
                planner_trials(spec, task, controller, model, &seeds, &mut |done, steps| {
                    bar.set(done as u64, format!("step {done}/{steps}, {} models", jobs.len()));
                    stop_if_interrupted()
                })
            }),
        Some(remote) => {
            let checkpoints = paths.iter().map(|p| remote.worker_path(p)).collect();
            let work = Work::Control { checkpoints, seeds: seeds.clone(), controller };
            remote.run(run, &key, work, &mut no_reports, &bar).and_then(Done::control)
        }
    };
    let results = or_fail(store, &key, outcome)?;
    let seconds = started.elapsed().as_secs_f64();
    let trial_jobs = trial_jobs(&key, results.len());
    for j in &trial_jobs {
        if store.job_state(j)? != Some(JobState::Done) {
            store.begin_job(j, JobKind::Control, run)?;
        }
    }
    let settings = planner_settings(&spec.control, controller);
    let failed = results.iter().filter(|r| !matches!(r.status, TrialStatus::Ok)).count();
    store.transaction(|tx| {
        for ((r, j), model_job) in results.iter().zip(&trial_jobs).zip(&jobs) {
            let trial = FinishedTrial {
                controller: learned_kind(controller),
                model_job: Some(model_job.clone()),
                result: r,
                settings: settings.clone(),
                seconds,
            };
            record_trial(tx, j, trial, &task.robot, c)?;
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

/// Runs `controller` with the ground-truth plant as its model and records it.
fn analytical_baseline(
    env: &ControlEnv,
    store: &mut Store,
    controller: ControllerChoice,
) -> Result<bool, crate::Error> {
    let (spec, task) = (env.spec, env.task);
    let job = BaselineJob::Analytical(controller);
    let key = baseline_key(spec, job);
    if reusable(store, &key, env.redo)? {
        env.progress.reused(1);
        return Ok(true);
    }
    store.begin_job(&key, JobKind::Baseline, env.run)?;
    let what = format!("{} on the true plant", controller.label());
    let bar = env.progress.job(format!("baseline {}", job.name()), spec.control.steps() as u64, &what);
    let started = Instant::now();
    let c = &spec.control;
    let model = analytical_model(spec)?;
    let seeds = [analytical_seed(spec, controller)];
    let outcome = planner_trials(spec, task, controller, Box::new(model), &seeds, &mut |done, steps| {
        bar.set(done as u64, format!("step {done}/{steps}"));
        stop_if_interrupted()
    });
    let results = or_fail(store, &key, outcome)?;
    let seconds = started.elapsed().as_secs_f64();
    let settings = planner_settings(&spec.control, controller);
    let kind = ControllerKind::analytical_of(learned_kind(controller)).expect("every planner has a baseline");
    store.transaction(|tx| {
        let trial = FinishedTrial { controller: kind, model_job: None, result: &results[0], settings, seconds };
        record_trial(tx, &key, trial, &task.robot, c)?;
        tx.finish_job(&key, seconds)
    })?;
    bar.finish(format!("{} IAE {:.3} in {seconds:.1} s", controller.label(), results[0].iae.total));
    Ok(false)
}

/// Runs the baselines, then every trained configuration's trials with each controller in parallel, the costliest
/// first.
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
    for job in baselines(&plan.spec) {
        let ran = match job {
            BaselineJob::Pid => unless_interrupted(|| pid_baseline(&env, store)).map(|(_, reused)| reused),
            BaselineJob::Analytical(c) => unless_interrupted(|| analytical_baseline(&env, store, c)),
        };
        let what = match job {
            BaselineJob::Pid => "pid baseline".to_string(),
            BaselineJob::Analytical(c) => format!("analytical {} baseline", c.label()),
        };
        match ran {
            Ok(reused) => control_summary.push(format!("{what}{}", if reused { " (reused)" } else { "" })),
            Err(stop) => {
                control_summary.push(format!("{what}: {}", stop.word()));
                trouble.file(format!("baseline {}", job.name()), stop);
            }
        }
    }
    // Configurations whose training gave no models have nothing to control.
    cx.progress.reused(out.trained.iter().filter(|(_, r)| r.is_err()).count() as u64);
    let trained: Vec<(&Configuration, &TrainOutcome)> =
        out.trained.iter().filter_map(|(c, r)| r.as_ref().ok().map(|o| (c, o))).collect();
    // Every configuration with every controller of the run: a controller study controls the same models once
    // per level. A job's cost is its network's times its controller's rollouts per step.
    let controllers = plan.spec.controllers();
    let several = controllers.len() > 1;
    let jobs: Vec<(&Configuration, &TrainOutcome, ControllerChoice)> =
        trained.iter().flat_map(|&(c, o)| controllers.iter().map(move |&k| (c, o, k))).collect();
    let name_of = |c: &Configuration, k: ControllerChoice| {
        let config = format!("{}/{}", c.level, source_name(c.source));
        if several {
            format!("{k} {config}")
        } else {
            config
        }
    };
    let controlled = super::in_parallel_by_cost(
        cx,
        &jobs,
        |&(_, o, k)| {
            let (candidates, horizon) = plan.spec.control.rollout_shape(k);
            o.macs * (candidates * horizon * plan.spec.control.rollouts_per_step(k)) as f64
        },
        |&(c, o, k)| {
            let mut store = cx.store()?;
            planner_job(&env, &mut store, &name_of(c, k), &o.model_jobs, k, plan.device)
        },
    );
    for ((c, _, k), r) in jobs.iter().zip(controlled) {
        let name = name_of(c, *k);
        match r {
            Ok(o) => control_summary.push(format!(
                "{name}: {} trials{}{}",
                o.trials,
                if o.failed > 0 { format!(" ({} failed)", o.failed) } else { String::new() },
                if o.reused { " (reused)" } else { "" }
            )),
            Err(stop) => {
                control_summary.push(format!("{name}: {}", stop.word()));
                trouble.file(format!("control {name}"), stop);
            }
        }
    }
    Ok(StageOutcome::Done(control_summary.join("; ")))
}
