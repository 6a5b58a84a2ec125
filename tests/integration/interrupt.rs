//! Ctrl-C (SIGINT): a run stops cleanly, keeps what it finished, and the next run resumes from there, even from
//! inside the first ensemble of a tuning batch.

use std::path::Path;

use crate::common::*;

/// Runs `moldy args` in `dir` and sends it Ctrl-C (SIGINT) at the first line of its log that `when` accepts: its
/// output, its log lines, and whether the signal was sent. Without `LD_LIBRARY_PATH`, as a user's shell runs it.
fn interrupt_at(dir: &Path, args: &[&str], when: impl Fn(&str) -> bool) -> (std::process::Output, Vec<String>, bool) {
    use std::io::BufRead;
    let (child, stderr) = spawn_logging(dir, args, std::process::Stdio::piped());
    let mut lines = Vec::new();
    let mut sent = false;
    for line in stderr.lines() {
        let line = line.unwrap();
        if !sent && when(&line) {
            send_signal(child.id(), "INT");
            sent = true;
        }
        lines.push(line);
    }
    (child.wait_with_output().unwrap(), lines, sent)
}

#[test]
fn ctrl_c_stops_cleanly_and_the_next_run_resumes() {
    let dir = Scratch::new();
    // Trainings long enough to be caught running.
    let args = tiny_study(&["--set", "train.epochs=100"]);
    // The dataset and the studies are done; a training has begun.
    let (out, lines, sent) =
        interrupt_at(&dir.0, &args, |line| line.contains("train loss=") && line.contains("× 100 epochs"));
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), lines.join("\n"));
    assert!(sent, "no training started:\n{stderr}");
    assert_eq!(out.status.code(), Some(130), "{stdout}\n{stderr}");
    assert!(stderr.contains("interrupted: finishing running jobs, starting no new ones"), "{stderr}");
    assert!(stdout.contains("interrupted: stopped train loss="), "{stdout}");
    assert!(stdout.contains("run `moldy run` again to resume"), "{stdout}");
    assert_eq!(db(&dir.0, "SELECT state FROM runs"), ["interrupted"]);
    assert_eq!(db(&dir.0, "SELECT count(*) FROM jobs WHERE state = 'running'"), ["0"]);
    let stopped = db(&dir.0, "SELECT count(*) FROM jobs WHERE kind = 'train' AND state = 'interrupted'");
    assert_ne!(stopped, ["0"], "{stdout}\n{stderr}");
    // A stopped training leaves no model, done or not, and no file.
    assert_eq!(
        db(&dir.0, "SELECT count(*) FROM models m JOIN jobs j ON j.key = m.job_key WHERE j.state <> 'done'"),
        ["0"]
    );
    assert_eq!(db(&dir.0, "SELECT count(*) FROM jobs WHERE state = 'done' AND kind = 'control'"), ["0"]);
    let files = results_files(&dir.0);
    assert!(!files.iter().any(|f| f.contains("tmp")), "half-written files: {files:?}");
    let models: Vec<&String> = files.iter().filter(|f| f.contains("/models/")).collect();
    assert_eq!(
        models.len(),
        2 * db(&dir.0, "SELECT count(*) FROM jobs WHERE kind = 'train' AND state = 'done' AND key NOT LIKE '%/seed-%'")
            [0]
        .parse::<usize>()
        .unwrap(),
        "{models:?}"
    );

    let again = moldy_in(&dir.0, &args);
    assert_eq!(again.code, 0, "{}", again.stderr);
    assert_eq!(db(&dir.0, "SELECT count(*) FROM jobs WHERE state <> 'done'"), ["0"]);
    assert_eq!(db(&dir.0, "SELECT count(*) FROM models WHERE state = 'ok'"), ["8"], "as an uninterrupted run");
    assert_eq!(
        db(&dir.0, "SELECT controller, count(*) FROM control_trials GROUP BY 1 ORDER BY 1"),
        ["analytical,1", "nempc,8", "pid,1"]
    );
}

/// A tuning batch trains in groups of shared architecture, and a group can hold trials 0 and 5 while the next holds
/// 1 and 2: a stop during the first group must leave all six on record, or the resumed study has a gap in its
/// trial numbers and cannot be rebuilt.
#[test]
fn a_study_stopped_in_its_first_ensemble_of_a_batch_resumes() {
    let dir = Scratch::new();
    let args = tiny_study(&[
        "--set",
        "tune.sampler={kind: grid, points: 2}",
        "--set",
        "tune.trials=6",
        "--set",
        "tune.batch=6",
        "--set",
        "tune.max_epochs=400",
        "--set",
        "study.levels=[mse]",
        "--set",
        "train.epochs=2",
        "--set",
        "control.duration=1",
    ]);
    // This seed's grid order puts trial 5 beside trial 0.
    let (out, lines, sent) =
        interrupt_at(&dir.0, &args, |line| line.contains("tune loss=mse: trials 0, 5 train as one ensemble"));
    assert!(sent, "the batch did not start with trials 0 and 5:\n{}", lines.join("\n"));
    assert_eq!(out.status.code(), Some(130), "{}", lines.join("\n"));
    assert_eq!(
        db(&dir.0, "SELECT group_concat(number) FROM (SELECT number FROM tuning_trials ORDER BY number)"),
        ["0,1,2,3,4,5"]
    );
    let again = moldy_in(&dir.0, &args);
    assert_eq!(again.code, 0, "{}", again.stderr);
    assert_eq!(db(&dir.0, "SELECT count(*) FROM tuning_trials WHERE state IN ('complete', 'pruned')"), ["6"]);
    assert_eq!(db(&dir.0, "SELECT count(*) FROM jobs WHERE state <> 'done'"), ["0"]);
}
