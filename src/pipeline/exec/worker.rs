//! `moldy worker`: one Slurm job's side of the executor. It reads the job file the coordinator wrote, computes the
//! work with the same functions a local run calls, writes the result atomically beside it, and writes nothing to
//! the database, which is the coordinator's alone.

use std::path::Path;
use std::time::Instant;

use crate::pipeline::error::PipelineError;
use crate::pipeline::exec::executor::ask_coordinator;
use crate::pipeline::work::job::{
    read_cbor, write_cbor, write_file, Done, JobFile, ResultFile, Work, FILE_FORMAT, JOB_FILE, PROBE_ANSWER,
    PROBE_TOKEN, RESULT_FILE,
};

/// Runs the job in `dir`. The work's own failure is written into the result (the coordinator records it as a
/// local run would); only a job that cannot even be read, or a result that cannot be written, is an error here.
pub fn work(dir: &Path) -> Result<(), crate::Error> {
    let file: JobFile = read_cbor(&dir.join(JOB_FILE))?
        .ok_or_else(|| PipelineError::NotAJobDir { dir: dir.to_path_buf(), file: JOB_FILE })?;
    if file.format != FILE_FORMAT {
        let file = PipelineError::JobFormat { file: dir.join(JOB_FILE), found: file.format, supported: FILE_FORMAT };
        return Err(file.into());
    }
    let started = Instant::now();
    let outcome = compute(&file, dir);
    if matches!(outcome, Err(crate::Error::Interrupted)) {
        // Cancelled (scancel's SIGTERM): no result, so the coordinator records Slurm's ending and retries.
        return Err(crate::Error::Interrupted);
    }
    let result = ResultFile::new(outcome, started.elapsed().as_secs_f64())?;
    write_cbor(&dir.join(RESULT_FILE), &result)
}

fn compute(file: &JobFile, dir: &Path) -> Result<Done, crate::Error> {
    let spec = file.spec()?;
    let device = crate::pipeline::device::resolve(file.device)?;
    tch::set_num_threads(file.threads.max(1) as i32);
    let (spec_dir, results) = (&file.spec_dir, &file.results_dir);
    Ok(match &file.work {
        Work::Train { train, start } => {
            let prepared = crate::data::prepare(&spec, spec_dir, results)?;
            let mut observer =
                |r: &crate::model::EpochReport| vec![crate::pipeline::console::interrupt::requested(); r.records.len()];
            Done::Train(crate::pipeline::work::training::train_configuration(
                &spec,
                &prepared,
                train,
                results,
                start,
                device,
                &mut observer,
            )?)
        }
        Work::Trials(work) => {
            let objective = crate::pipeline::work::objective::TrialObjective::new(&spec, spec_dir)?;
            let mut judge = ask_coordinator(dir);
            Done::Trials(crate::pipeline::work::trials::compute_trials(
                &spec, spec_dir, results, &objective, device, work, &mut judge,
            )?)
        }
        Work::Validate { checkpoints } => {
            let prepared = crate::data::prepare(&spec, spec_dir, results)?;
            Done::Validate(crate::pipeline::work::training::validate_checkpoints(
                &spec,
                &prepared.dataset,
                checkpoints,
                device,
            )?)
        }
        Work::Control { checkpoints, seeds, controller } => {
            let task = crate::pipeline::work::control_task::Task::new(&spec, spec_dir)?;
            let model = crate::model::LearnedModel::load(checkpoints, device, &(&task.robot).into())
                .map_err(PipelineError::Checkpoints)?;
            let model = Box::new(crate::control::LearnedRollout::for_spec(model, spec.control.precision(*controller)));
            Done::Control(crate::pipeline::work::control_task::planner_trials(
                &spec,
                &task,
                *controller,
                model,
                seeds,
                &mut |_, _| crate::pipeline::console::interrupt::stop_if_interrupted(),
            )?)
        }
    })
}

/// Answers the coordinator's probe in `dir`: the sha256 of the token it wrote there, written beside it.
pub fn probe(dir: &Path) -> Result<(), crate::Error> {
    let token = std::fs::read(dir.join(PROBE_TOKEN)).map_err(|source| crate::Error::Io {
        action: "read the probe's token",
        path: dir.join(PROBE_TOKEN),
        source,
    })?;
    write_file(&dir.join(PROBE_ANSWER), crate::util::hash::sha256_hex(&token).as_bytes())
}
