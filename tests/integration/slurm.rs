//! The Slurm executor on a one-node cluster of the test's own: the local run's results bit for bit, a killed
//! coordinator re-attaching to its workers, and what cannot work refused before anything is written.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::*;

/// A one-node Slurm cluster of a test (`scripts/slurm-cluster.sh`: slurmctld and slurmd on localhost, on ports of
/// its own), stopped when dropped. `None`, said loudly (a failure under CI), where none can start.
struct Cluster {
    dir: Scratch,
}

impl Cluster {
    fn start(test: &str) -> Option<Self> {
        let uid = Command::new("id").arg("-u").output().map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
        if uid.ok().as_deref() != Some("0") {
            skipped(test, "a one-node Slurm cluster runs its daemons as root, and this is not root");
            return None;
        }
        if !Path::new("/usr/sbin/slurmctld").exists() || !Path::new("/usr/bin/sbatch").exists() {
            skipped(test, "Slurm is missing (Debian: apt-get install slurm-wlm munge; .ci/run installs it)");
            return None;
        }
        let dir = Scratch::new();
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/slurm-cluster.sh");
        let out = Command::new("bash").arg(script).arg("start").arg(&dir.0).output().expect("bash runs");
        assert!(
            out.status.success(),
            "the test cluster did not start:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        Some(Cluster { dir })
    }

    /// The environment that points Slurm's commands (moldy's included) at this cluster.
    fn env(&self) -> Vec<(&'static str, String)> {
        vec![("SLURM_CONF", self.dir.0.join("slurm.conf").display().to_string())]
    }

    fn command(&self, program: &str, args: &[&str]) -> String {
        let out = Command::new(program).args(args).envs(self.env()).output().expect("a Slurm command runs");
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr)
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/slurm-cluster.sh");
        let _ = Command::new("bash").arg(script).arg("stop").arg(&self.dir.0).output();
    }
}

/// Everything a study computed, to full precision: the fingerprint of a resumed run, the training and tuning curves,
/// the per-state IAEs and the stored open-loop rollouts. What a Slurm run and a local run must share.
fn computed_rows(dir: &Path) -> Vec<String> {
    let queries = [
        "SELECT level, hparam_source, seed, state, epochs, best_epoch, best_validation_loss, checkpoint_sha256, hparams FROM models ORDER BY level, hparam_source, seed",
        "SELECT m.level, m.hparam_source, m.seed, e.epoch, e.train_loss, e.validation_loss, e.lr FROM training_epochs e JOIN models m ON m.id = e.model_id ORDER BY 1, 2, 3, 4",
        "SELECT level, number, params, state, epochs, pruned_at, objective FROM tuning_trials ORDER BY level, number",
        "SELECT t.level, t.number, e.epoch, e.train_loss, e.validation_loss FROM tuning_epochs e JOIN tuning_trials t ON t.id = e.trial_id ORDER BY 1, 2, 3",
        "SELECT c.level, c.source, t.number FROM tuning_choices c JOIN tuning_trials t ON t.id = c.trial_id ORDER BY 1, 2",
        "SELECT m.level, m.hparam_source, m.seed, o.horizon_steps, o.iae_per_state, o.total_iae FROM open_loop o JOIN models m ON m.id = o.model_id ORDER BY 1, 2, 3",
        "SELECT c.controller, m.level, m.hparam_source, m.seed, c.steps, c.state, c.iae_per_state, c.total_iae FROM control_trials c LEFT JOIN models m ON m.id = c.model_id ORDER BY 1, 2, 3, 4",
        "SELECT key, kind, state FROM jobs ORDER BY key",
        "SELECT job_key, name, row_count, column_names, hex(data) FROM trajectories WHERE name LIKE 'open_loop%' ORDER BY 1, 2",
    ];
    queries.iter().flat_map(|q| db(dir, q).into_iter().map(move |row| format!("{q}: {row}"))).collect()
}

fn assert_same_rows(expected: &[String], got: &[String], what: &str) {
    for (a, b) in expected.iter().zip(got) {
        assert_eq!(a, b, "{what}: the results differ");
    }
    assert_eq!(expected.len(), got.len(), "{what}: the row counts differ");
}

/// The tuning jobs of a Slurm run whose worker waits on the coordinator: a report written, its decision not.
fn waiting_tune_jobs(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir.join("out/slurm")) else { return Vec::new() };
    let mut waiting: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("tune-")))
        .filter(|p| !p.join("result.cbor").exists())
        .filter(|p| {
            let reports = std::fs::read_dir(p.join("reports")).map_or(0, |r| r.count());
            let decisions = std::fs::read_dir(p.join("decisions")).map_or(0, |r| r.count());
            reports > 0 && reports > decisions
        })
        .collect();
    waiting.sort();
    waiting
}

/// The quickstart on a one-node cluster gives the local run's rows, bit for bit. Then a longer-tuned quickstart's
/// coordinator is killed while two tuning workers wait on it; one of them is cancelled in Slurm. The restarted
/// coordinator re-attaches to the other by its recorded job id, records the cancelled one with Slurm's state and
/// submits it again, and ends with the local run's rows; `moldy status` shows the queue on the way.
#[test]
fn the_quickstart_on_slurm_gives_the_local_results_and_a_killed_coordinator_reattaches() {
    let test = "the_quickstart_on_slurm_gives_the_local_results_and_a_killed_coordinator_reattaches";
    let Some(cluster) = Cluster::start(test) else { return };
    let env = cluster.env();
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let minutes = seconds(240.0);

    let quick = ["run", spec, "--device", "cpu", "--results", "out"];
    let local = Scratch::new();
    let run = moldy_within(&local.0, &quick, &[], minutes);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let on_slurm = Scratch::new();
    let args: Vec<&str> = quick.iter().copied().chain(["--executor", "slurm"]).collect();
    let run = moldy_within(&on_slurm.0, &args, &env, minutes);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stderr.contains("slurm: probe job"), "{}", run.stderr);
    let kinds = db(
        &on_slurm.0,
        "SELECT kind, count(*), min(ingested), max(attempt) FROM slurm_jobs GROUP BY kind ORDER BY kind",
    );
    assert_eq!(kinds, ["control,4,1,1", "train,4,1,1", "tune,10,1,1", "validate,4,1,1"], "{}", run.stderr);
    let expected = computed_rows(&local.0);
    assert!(expected.len() > 200, "the quickstart records too little to compare: {}", expected.len());
    assert_same_rows(&expected, &computed_rows(&on_slurm.0), "the quickstart on Slurm");

    // Twenty epochs a trial: each tuning worker asks the coordinator twenty times, long enough to be caught waiting.
    let longer: Vec<&str> = quick.iter().copied().chain(["--set", "tune.max_epochs=20"]).collect();
    let local = Scratch::new();
    let run = moldy_within(&local.0, &longer, &[], minutes);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let dir = Scratch::new();
    let args: Vec<&str> = longer.iter().copied().chain(["--executor", "slurm"]).collect();
    let mut first = spawn_moldy(&dir.0, "first.log", &args, &env);
    let deadline = std::time::Instant::now() + seconds(180.0);
    while waiting_tune_jobs(&dir.0).len() < 2 {
        let log = std::fs::read_to_string(dir.0.join("first.log")).unwrap_or_default();
        assert!(first.wait_for(seconds(0.0)).is_none(), "the run ended before two tuning jobs were in flight:\n{log}");
        assert!(std::time::Instant::now() < deadline, "no two tuning jobs in flight within 180 s:\n{log}");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    first.0.kill().expect("SIGKILL");
    let _ = first.0.wait();
    // Killed in the middle: its workers go on waiting for decisions no one gives.
    std::thread::sleep(seconds(1.0));
    let waiting = waiting_tune_jobs(&dir.0);
    assert!(waiting.len() >= 2, "{waiting:?}");
    let job_of = |path: &Path| {
        let rows = db(&dir.0, &format!("SELECT slurm_id FROM slurm_jobs WHERE dir = '{}'", path.display()));
        assert_eq!(rows.len(), 1, "{path:?}: {rows:?}");
        rows[0].clone()
    };
    let (cancelled, kept) = (job_of(&waiting[0]), job_of(&waiting[1]));
    let out = cluster.command("scancel", &[&cancelled]);
    assert!(out.trim().is_empty(), "scancel: {out}");
    let mut status = String::new();
    for _ in 0..100 {
        let run = moldy_within(&dir.0, &["status", "--results", "out"], &env, seconds(60.0));
        assert_eq!(run.code, 0, "{}", run.stderr);
        status = run.stdout;
        let row = |id: &str| status.lines().find(|l| l.split_whitespace().nth(1) == Some(id)).map(str::to_string);
        if row(&cancelled).is_some_and(|l| l.contains("CANCELLED")) && row(&kept).is_some_and(|l| l.contains("RUNNING"))
        {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    assert!(status.contains(" CANCELLED") && status.contains(" RUNNING"), "moldy status:\n{status}");

    let run = moldy_within(&dir.0, &args, &env, minutes);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stderr.contains(&format!("re-attached to job {kept}")), "{}", run.stderr);
    let rows = |id: &str| {
        db(
            &dir.0,
            &format!(
                "SELECT attempt, state, ingested, run_id FROM slurm_jobs WHERE work_key = \
             (SELECT work_key FROM slurm_jobs WHERE slurm_id = '{id}') ORDER BY attempt"
            ),
        )
    };
    // Submitted by the first run, taken in by the second: one submission.
    assert_eq!(rows(&kept), ["1,COMPLETED,1,1"], "{}", run.stderr);
    let again = rows(&cancelled);
    assert_eq!(again.len(), 2, "{again:?}");
    assert_eq!(again[0], "1,CANCELLED,0,1");
    assert_eq!(again[1], "2,COMPLETED,1,2");
    assert!(run.stderr.contains(&format!("Slurm job {cancelled} ended CANCELLED")), "{}", run.stderr);
    // Every other piece of work ran once, and all of it was taken in.
    let pieces = db(&dir.0, "SELECT count(DISTINCT work_key), count(*), sum(ingested) FROM slurm_jobs");
    let n: Vec<i64> = pieces[0].split(',').map(|x| x.parse().unwrap()).collect();
    assert_eq!((n[1], n[2]), (n[0] + 1, n[0]), "{pieces:?}");
    assert_same_rows(&computed_rows(&local.0), &computed_rows(&dir.0), "the killed and resumed run on Slurm");
    let status = moldy_within(&dir.0, &["status", "--results", "out"], &env, seconds(60.0)).stdout;
    assert!(status.contains(&format!("earlier attempts that left no result: {cancelled} CANCELLED")), "{status}");
}

/// What the slurm executor cannot work with is refused before any job is submitted, with exit code 2 and nothing
/// written: Slurm's commands missing, no controller answering, a partition Slurm does not know (its own message),
/// and a results directory the workers cannot see (a probe job finds it out).
#[test]
fn the_slurm_executor_refuses_what_cannot_work_before_anything_is_written() {
    let test = "the_slurm_executor_refuses_what_cannot_work_before_anything_is_written";
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let args = ["run", spec, "--device", "cpu", "--results", "out", "--executor", "slurm"];
    let refused = |envs: &[(&str, String)], extra: &[&str], message: &str| {
        let dir = Scratch::new();
        let all: Vec<&str> = args.iter().chain(extra).copied().collect();
        let run = moldy_within(&dir.0, &all, envs, seconds(120.0));
        assert_eq!(run.code, 2, "{extra:?}: {}", run.stderr);
        assert!(run.stderr.contains(message), "{extra:?}: expected `{message}` in:\n{}", run.stderr);
        assert!(dir.files().is_empty(), "{extra:?} wrote {:?}", dir.files());
    };
    refused(&[("PATH", "/nonexistent".into())], &[], "`sbatch` is not on PATH");
    // A worker started on something that is no job directory says so, and writes nothing there.
    let stray = Scratch::new();
    let run = moldy_in(&stray.0, &["worker", "."]);
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(run.stderr.contains("no job.cbor (not a moldy job directory)"), "{}", run.stderr);
    assert!(stray.files().is_empty(), "{:?}", stray.files());

    let Some(cluster) = Cluster::start(test) else { return };
    // The cluster's own configuration, with the controller's port one that nobody listens on.
    let free = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let conf = std::fs::read_to_string(cluster.dir.0.join("slurm.conf")).unwrap();
    let dead: String = conf
        .lines()
        .map(|l| if l.starts_with("SlurmctldPort=") { format!("SlurmctldPort={free}") } else { l.to_string() })
        .collect::<Vec<_>>()
        .join("\n");
    let down = Scratch::new();
    let dead_conf = down.write("slurm.conf", &dead);
    refused(&[("SLURM_CONF", dead_conf.display().to_string())], &[], "no Slurm controller answers");
    let env = cluster.env();
    refused(&env, &["--set", "resources.executor.partition=nosuch"], "invalid partition specified: nosuch");

    // A results directory on a filesystem only the coordinator has: a tmpfs in a mount namespace of its own.
    let probe = Command::new("unshare").args(["--mount", "--propagation", "private", "true"]).output();
    if !probe.is_ok_and(|o| o.status.success()) {
        // Not a CI failure: a container may deny mount namespaces, and nothing else makes a directory invisible
        // to a job on a one-node cluster.
        moldy::kernels::isa::testing::skipped(
            test,
            "unshare --mount is not permitted here: the probe job went untested",
        );
        return;
    }
    let dir = Scratch::new();
    let private = dir.0.join("private");
    std::fs::create_dir_all(&private).unwrap();
    let script = format!(
        "mount -t tmpfs none {p} && cd {p} && {moldy} {args}; echo \"rc=$?\"; find {p} -mindepth 1",
        p = private.display(),
        moldy = env!("CARGO_BIN_EXE_moldy"),
        args = args.iter().map(|a| format!("'{a}'")).collect::<Vec<_>>().join(" ")
    );
    let out = Command::new("unshare")
        .args(["--mount", "--propagation", "private", "sh", "-c", &script])
        .envs(env)
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    let rc = text.lines().find(|l| l.starts_with("rc=")).unwrap_or_default();
    assert_eq!(rc, "rc=2", "{text}");
    assert!(text.contains("the workers cannot see the results directory"), "{text}");
    // `find` printed nothing: the probe's directory and the results directory it needed are gone.
    let stdout = String::from_utf8_lossy(&out.stdout);
    let after_rc: Vec<&str> = stdout.lines().skip_while(|l| !l.starts_with("rc=")).skip(1).collect();
    assert!(after_rc.is_empty(), "left behind: {after_rc:?}\n{text}");
}
