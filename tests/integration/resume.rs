//! `kill -9` at any point of a run: the resumed runs end with an uninterrupted run's results, row for row, with
//! no job left running and no orphan file; a tuning study resumes on the rungs it reported.

use std::path::Path;

use crate::common::*;

/// What an experiment's results are, without ids, timings or run bookkeeping: the rows that must come out the same
/// however often a run was killed.
fn results_fingerprint(dir: &Path) -> Vec<String> {
    let queries = [
        "SELECT level, hparam_source, seed, state, epochs, best_epoch, printf('%.9g', best_validation_loss), checkpoint_sha256 FROM models ORDER BY level, hparam_source, seed",
        "SELECT level, number, params, state, epochs, pruned_at, printf('%.9g', objective) FROM tuning_trials ORDER BY level, number",
        "SELECT m.level, m.hparam_source, m.seed, o.horizon_steps, printf('%.9g', o.total_iae) FROM open_loop o JOIN models m ON m.id = o.model_id ORDER BY 1, 2, 3",
        "SELECT controller, state, printf('%.9g', total_iae) FROM control_trials ORDER BY controller, total_iae",
        "SELECT kind, state, count(*) FROM jobs GROUP BY kind, state ORDER BY kind, state",
        "SELECT count(*) FROM training_epochs",
        "SELECT count(*) FROM tuning_epochs",
    ];
    queries.iter().flat_map(|q| sql(dir, q).into_iter().map(move |row| format!("{q}: {row}"))).collect()
}

/// `kill -9` at N random points (N = 10; MOLDY_KILL_POINTS for a long mode): each point in a fresh results
/// directory, killed once early and once more while resuming, then run to the end. Every final database equals an
/// uninterrupted run's, row for row, with no job left running and no orphan or half-written file.
#[test]
fn killed_runs_resume_to_the_same_results() {
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let args = [
        "run",
        spec,
        "--device",
        "cpu",
        "--results",
        "out",
        "--set",
        "tune.trials=4",
        "--set",
        "train.seeds=2",
        "--set",
        "control.duration=3",
    ];
    let reference = Scratch::new();
    let run = moldy_in(&reference.0, &args);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let starts = run.stderr.lines().filter(|l| is_job_start(l)).count();
    let expected = results_fingerprint(&reference.0);
    let expected_files = results_files(&reference.0);
    assert!(expected.len() > 20, "the fixture study records too little to compare: {expected:?}");

    // Each point kills a run as it starts its n-th job (one of the first two thirds, so that jobs are left), then
    // the resumed run as it starts its first or second (it may have finished them all), and a third run finishes.
    assert!(starts > 12, "the study starts too few jobs to kill it at:\n{}", run.stderr);
    let points: usize = std::env::var("MOLDY_KILL_POINTS").ok().and_then(|v| v.parse().ok()).unwrap_or(10);
    let mut rng = moldy::util::rng::Rng::new(99);
    for point in 0..points {
        let dir = Scratch::new();
        let first = 1 + rng.below(2 * starts as u64 / 3) as usize;
        assert_eq!(kill_at(&dir.0, &args, first), Some(true), "kill point {point}: job start {first}");
        let second = 1 + rng.below(2) as usize;
        let resumed = kill_at(&dir.0, &args, second);
        assert!(resumed.is_some(), "kill point {point}: the resumed run failed");
        let last = moldy_in(&dir.0, &args);
        assert_eq!(last.code, 0, "kill point {point}: the final run failed:\n{}", last.stderr);
        assert_eq!(sql(&dir.0, "SELECT count(*) FROM jobs WHERE state <> 'done'"), ["0"], "kill point {point}");
        let got = results_fingerprint(&dir.0);
        for (a, b) in expected.iter().zip(&got) {
            assert_eq!(a, b, "kill point {point} (job starts {first}, {second}): the results differ");
        }
        assert_eq!(expected.len(), got.len(), "kill point {point}: the row counts differ");
        assert_eq!(expected_files, results_files(&dir.0), "kill point {point}: orphan or half-written files");
    }
}

/// Whether a log line announces a job starting (`Progress::job`'s first line): after it, that job and every later
/// one are still to come, so a kill there lands on a running process.
fn is_job_start(line: &str) -> bool {
    let starts = [" trials of up to ", " seeds × ", " models over ", ": tuning the gains", ": NEMPC on the true plant"];
    starts.iter().any(|s| line.contains(s)) || (line.contains("] control ") && line.contains(": NEMPC with "))
}

/// Runs moldy in `dir` and SIGKILLs it as it logs its `nth` job start (from 1): `Some(true)` when the kill landed
/// (it died of SIGKILL); `Some(false)` when it ended first, having logged fewer starts, with exit code 0; `None`
/// when it ended any other way.
fn kill_at(dir: &Path, args: &[&str], nth: usize) -> Option<bool> {
    use std::io::BufRead;
    use std::os::unix::process::ExitStatusExt;
    let (mut child, stderr) = spawn_logging(dir, args, std::process::Stdio::null());
    let mut starts = 0;
    for line in stderr.lines() {
        let Ok(line) = line else { break };
        starts += usize::from(is_job_start(&line));
        if starts == nth {
            send_signal(child.id(), "KILL");
            break;
        }
    }
    let status = child.wait().unwrap();
    match (status.signal(), status.code()) {
        (Some(SIGKILL), _) => Some(true),
        (None, Some(0)) if starts < nth => Some(false),
        _ => None,
    }
}

/// An IAE objective's reports to ASHA, and what a killed study resumes from.
fn tuning_fingerprint(dir: &Path) -> Vec<String> {
    let mut rows = sql(dir, "SELECT level, number, params, state, epochs, pruned_at, printf('%.9g', objective) FROM tuning_trials ORDER BY level, number");
    rows.extend(sql(dir, "SELECT t.level, t.number, r.step, printf('%.9g', r.value) FROM tuning_reports r JOIN tuning_trials t ON t.id = r.trial_id ORDER BY 1, 2, 3"));
    rows
}

#[test]
fn iae_objectives_are_evaluated_at_the_rungs_and_a_killed_study_resumes_on_them() {
    let dir = Scratch::new();
    let objective = ["--set", "tune.objective=control_iae", "--set", "tune.trials=4", "--set", "tune.max_epochs=4"];
    let mut args = tiny_study(&objective);
    args.extend_from_slice(&["--set", "study.sources=[tuned]"]);
    let run = moldy_in(&dir.0, &args);
    assert_eq!(run.code, 0, "{}", run.stderr);
    // The tuning studies' starts, the first job starts of the run.
    let studies = run.stderr.lines().filter(|l| l.contains("] tune ") && is_job_start(l)).count();
    assert_eq!(studies, 2, "{}", run.stderr);
    // quickstart's ASHA (grace 1, factor 3) below 4 epochs has rungs at epochs 1 and 3: reports only there.
    let steps = db(&dir.0, "SELECT DISTINCT step FROM tuning_reports ORDER BY step");
    assert_eq!(steps, ["1", "3"]);
    // A pruned trial's objective is its last report; a complete one's is its best model's control IAE, a positive
    // number of the same kind (no validation loss sneaks in: those are below 1 here).
    let pruned = db(
        &dir.0,
        "SELECT count(*) FROM tuning_trials t WHERE state = 'pruned' AND objective IS NOT (SELECT value FROM \
         tuning_reports r WHERE r.trial_id = t.id ORDER BY step DESC LIMIT 1)",
    );
    assert_eq!(pruned, ["0"]);
    let complete = db(&dir.0, "SELECT min(objective) FROM tuning_trials WHERE state = 'complete'");
    let best: f64 = complete[0].parse().unwrap();
    assert!(best > 1.0, "control IAE over 2 s at 50 Hz: {best}");
    let trials = db(&dir.0, "SELECT count(*) FROM tuning_trials WHERE state IN ('complete', 'pruned')");
    assert_eq!(trials, ["8"], "4 trials for each of 2 levels");

    // Killed while tuning, twice, then resumed: the same trials, reports and choices as the uninterrupted study
    // (ASHA's rungs are rebuilt from the recorded reports, not from validation losses).
    let expected = tuning_fingerprint(&dir.0);
    let mut rng = moldy::util::rng::Rng::new(5);
    for point in 0..3 {
        let again = Scratch::new();
        // Killed as one of the studies starts, then as the resumed run starts its first job (a study to resume).
        let study = 1 + rng.below(studies as u64) as usize;
        assert_eq!(kill_at(&again.0, &args, study), Some(true), "kill point {point}: study {study}");
        assert_eq!(kill_at(&again.0, &args, 1), Some(true), "kill point {point}: the resumed run");
        let last = moldy_in(&again.0, &args);
        assert_eq!(last.code, 0, "kill point {point}:\n{}", last.stderr);
        assert_eq!(tuning_fingerprint(&again.0), expected, "kill point {point}");
    }
}
