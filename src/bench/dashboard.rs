//! The `serve` rows: `moldy serve` answering its pages over a results database of the paper's size (10
//! configurations × 20 models, 3000 tuning trials with their epochs, every model's curves, open-loop rollouts and
//! tracking), written synthetically through the store's own API. The server is this executable, started as a user
//! starts it, asked over loopback; its peak memory is read from the system after the last answer.

use std::io::{BufRead, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::figures::trajectory;
use crate::store::{
    ControlTrialRecord, ControllerKind, EpochRow, HparamSource, JobKind, ModelRecord, ModelState, NewRun,
    OpenLoopRecord, OutcomeState, RunId, SolveTimes, Store, StoreError, TrajectoryTable, TrialState, TuningTrialRecord,
};

use super::table::Measurement;
use super::timing::time_runs;

/// The paper's study: five loss metrics, each tuned and uniform (ten configurations), twenty seeds each.
const LOSSES: [&str; 5] = ["mse", "rmse", "mae", "smooth_l1", "cosine"];
const SEEDS: usize = 20;
/// Tuning trials per loss metric: 3000 in all.
const TRIALS: usize = 600;
/// ASHA's rungs (epochs), as the paper's spec prunes: a trial that goes on past the last runs all 500 epochs.
const RUNGS: [i64; 5] = [5, 15, 45, 135, 405];
const MAX_EPOCHS: i64 = 500;
/// Epochs each model trained, the steps of a tracking trial (12 s at 100 Hz), and of an open-loop rollout.
const TRAIN_EPOCHS: usize = 300;
const STEPS: usize = 1200;
const ROLLOUT: usize = 100;
const DT: f64 = 0.01;
/// The experiment's name in the database.
pub(super) const EXPERIMENT: &str = "paper_size";
/// What the issue asks of every page, and of the server's memory.
const TARGET_S: f64 = 0.2;
const TARGET_MB: f64 = 200.0;

/// What the synthetic database holds, counted back from it.
#[derive(Debug, PartialEq, Eq)]
pub(super) struct Size {
    pub configurations: usize,
    pub models: usize,
    pub tuning_trials: usize,
    pub tuning_epochs: usize,
}

/// The rows: each page's time (the figures page cold, as first drawn, and warm), then the server's peak memory.
pub(super) fn dashboard(quick: bool) -> Result<Vec<Measurement>, crate::Error> {
    let dir = Scratch::new()?;
    let db = dir.0.join(Store::FILE_NAME);
    let built = Instant::now();
    let run = write_paper_size(&db)?;
    let size = size_of(&db)?;
    let build_s = built.elapsed().as_secs_f64();
    let bytes = std::fs::metadata(&db).map(|m| m.len()).unwrap_or(0);
    let mut server = Server::start(&db)?;
    // Before any request: what the serving process holds at start (moldy-dashboard, which `moldy serve` becomes,
    // loads no libtorch; a `moldy` serving alone holds libtorch and its CUDA libraries too).
    let idle = server.rss_mb("VmRSS");
    let serving = server.binary();
    let what = format!(
        "{} configurations, {} models, {} tuning trials with {} epochs; {:.0} MB database, written in {build_s:.1} s",
        size.configurations,
        size.models,
        size.tuning_trials,
        size.tuning_epochs,
        bytes as f64 / 1e6
    );
    let runs = if quick { 3 } else { 7 };
    let mut rows = Vec::new();
    // First, the figures page as a user's first visit draws it: every figure from the database.
    let figures = format!("/experiment/{EXPERIMENT}/figures");
    let t = Instant::now();
    let body = server.get(&figures)?;
    let cold = t.elapsed().as_secs_f64();
    rows.push(row(&format!("serve: {figures} (first load)"), (cold, cold), 1, body.len(), None, &what));
    // Then each page twice over: just after the database changed (a run wrote: the answer is worked out anew, as
    // every load is while a run writes), and again with the data as it was (the answer kept from the last load).
    let pages = [
        "/".to_string(),
        format!("/experiment/{EXPERIMENT}"),
        figures.clone(),
        format!("/figure/{EXPERIMENT}/tracking.svg"),
        format!("/api/trials?experiment={EXPERIMENT}"),
        format!("/api/iae?experiment={EXPERIMENT}"),
        format!("/api/compare?experiment={EXPERIMENT}"),
        format!("/api/models?experiment={EXPERIMENT}"),
        "/api/version".to_string(),
    ];
    let mut writer = Store::open(&db)?;
    let mut touches = 0;
    for page in &pages {
        let (mut length, mut failure) = (0, None);
        let mut get = || match server.get(page) {
            Ok(body) => length = body.len(),
            Err(e) => failure = Some(e),
        };
        let mut changed = Vec::with_capacity(runs);
        for _ in 0..runs {
            touches += 1;
            touch(&mut writer, run, touches)?;
            let t = Instant::now();
            get();
            changed.push(t.elapsed().as_secs_f64());
        }
        changed.sort_by(f64::total_cmp);
        let unchanged = time_runs(runs, &mut get);
        if let Some(e) = failure {
            return Err(e);
        }
        let times = (changed[changed.len() / 2], changed[0]);
        rows.push(row(&format!("serve: {page}"), times, runs, length, Some(unchanged.0), "the same database"));
    }
    let peak = server.rss_mb("VmHWM");
    rows.push(Measurement {
        name: "serve: peak memory".into(),
        median_s: 0.0,
        min_s: 0.0,
        runs: 1,
        note: match (peak, idle) {
            (Some(mb), Some(idle)) => format!(
                "{mb:.0} MB peak RSS of `moldy serve` ({serving}) after every row above ({}; target ≤ \
                 {TARGET_MB:.0} MB), {idle:.0} MB of it held before the first request, {:.0} MB taken by the requests",
                if mb <= TARGET_MB { "within" } else { "OVER" },
                mb - idle
            ),
            _ => "not measured: this system has no /proc/PID/status".into(),
        },
    });
    server.stop();
    Ok(rows)
}

/// A page's row: its times just after the data changed, and (in the note) with the data as it was.
fn row(
    name: &str,
    (median, min): (f64, f64),
    runs: usize,
    length: usize,
    unchanged: Option<f64>,
    what: &str,
) -> Measurement {
    let verdict = if median <= TARGET_S { "within" } else { "OVER" };
    let unchanged = unchanged.map_or(String::new(), |u| format!("{:.1} ms with the data unchanged; ", u * 1e3));
    Measurement {
        name: name.to_string(),
        median_s: median,
        min_s: min,
        runs,
        note: format!(
            "{:.0} kB; {verdict} the {:.0} ms target after a change; {unchanged}{what}",
            length as f64 / 1e3,
            TARGET_S * 1e3
        ),
    }
}

/// Changes the database as a run's job does (job `n`, begun and done), so that the next answer is worked out anew.
fn touch(writer: &mut Store, run: RunId, n: usize) -> Result<(), StoreError> {
    let key = format!("bench/touch/{n}");
    writer.begin_job(&key, JobKind::Figures, run)?;
    writer.transaction(|tx| tx.finish_job(&key, 0.0))
}

/// `moldy serve` over one database, asked over loopback; killed when dropped.
struct Server {
    child: Child,
    addr: SocketAddr,
}

/// A failure of the bench itself (the server did not start or answer), as an error of the run.
fn failed(reason: impl std::fmt::Display) -> crate::Error {
    crate::Error::System { action: "bench moldy serve", reason: reason.to_string() }
}

impl Server {
    fn start(db: &Path) -> Result<Server, crate::Error> {
        let exe = std::env::current_exe().map_err(|e| failed(format!("no path to this executable: {e}")))?;
        let mut child = Command::new(&exe)
            .arg("serve")
            .arg("--db")
            .arg(db)
            .args(["--bind", "127.0.0.1:0"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|e| failed(format!("{} serve does not start: {e}", exe.display())))?;
        let stdout = std::io::BufReader::new(child.stdout.take().expect("piped"));
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let (mut stdout, mut line) = (stdout, String::new());
            let _ = stdout.read_line(&mut line);
            let _ = tx.send(line);
        });
        let mut server = Server { child, addr: SocketAddr::from(([127, 0, 0, 1], 0)) };
        let line = rx.recv_timeout(Duration::from_secs(60)).unwrap_or_default();
        server.addr = line
            .split("at http://")
            .nth(1)
            .and_then(|rest| rest.trim().trim_end_matches('/').parse().ok())
            .ok_or_else(|| failed(format!("moldy serve printed no address: {line:?}")))?;
        Ok(server)
    }

    /// `GET target`: the body of a 200 answer, read to its end.
    fn get(&self, target: &str) -> Result<Vec<u8>, crate::Error> {
        let limit = Duration::from_secs(120);
        let io = |e: std::io::Error| failed(format!("GET {target}: {e}"));
        let mut stream = TcpStream::connect_timeout(&self.addr, limit).map_err(io)?;
        stream.set_read_timeout(Some(limit)).map_err(io)?;
        write!(stream, "GET {target} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n", self.addr).map_err(io)?;
        let mut reader = std::io::BufReader::new(stream);
        let mut status = String::new();
        reader.read_line(&mut status).map_err(io)?;
        let mut bytes = Vec::new();
        reader.read_to_end(&mut bytes).map_err(io)?;
        if status.split(' ').nth(1) != Some("200") {
            return Err(failed(format!("GET {target}: {}", status.trim())));
        }
        Ok(bytes)
    }

    /// The server's resident memory in MB, now (`VmRSS`) or at its peak so far (`VmHWM`), where the system tells it.
    fn rss_mb(&self, field: &str) -> Option<f64> {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).ok()?;
        let line = status.lines().find(|l| l.strip_prefix(field).is_some_and(|rest| rest.starts_with(':')))?;
        let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
        Some(kb * 1024.0 / 1e6)
    }

    /// The file name of the program serving: `moldy-dashboard` when `moldy serve` became it.
    fn binary(&self) -> String {
        std::fs::read_link(format!("/proc/{}/exe", self.child.id()))
            .ok()
            .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
            .unwrap_or_else(|| "its program unknown".into())
    }

    fn stop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A directory of this process's own under the system's temporary directory, removed when dropped.
struct Scratch(PathBuf);

impl Scratch {
    fn new() -> Result<Scratch, crate::Error> {
        let dir = std::env::temp_dir().join(format!("moldy-bench-serve-{}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|source| crate::Error::Io {
            action: "create the bench's scratch directory",
            path: dir.clone(),
            source,
        })?;
        Ok(Scratch(dir))
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        // The directory is under the temporary directory, the system's to clean if this fails.
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A deterministic value in [0, 1) from `i` (no random stream: the database is the same on every machine).
fn noise(i: usize) -> f64 {
    let x = (i as f64 * 12.9898).sin() * 43_758.545;
    x - x.floor()
}

/// A falling loss curve of `count` epochs from `scale`.
fn curve(count: usize, scale: f64, wobble: usize) -> Vec<EpochRow> {
    (0..count)
        .map(|e| {
            let v = scale * (0.2 + (-(e as f64) / 40.0).exp()) * (1.0 + 0.05 * noise(e + wobble));
            EpochRow { epoch: e as i64, train_loss: v * 0.9, validation_loss: Some(v), lr: 1e-3, seconds: 0.4 }
        })
        .collect()
}

/// The epochs trial `n` ran: ASHA promotes a third of the trials at each rung, and the last third of the last
/// rung runs every epoch.
fn trial_epochs(n: usize) -> i64 {
    let draw = noise(n * 7 + 1) * 243.0;
    let promoted = (1..=RUNGS.len()).take_while(|&k| draw < 243.0 / 3f64.powi(k as i32)).count();
    RUNGS.get(promoted).copied().unwrap_or(MAX_EPOCHS)
}

/// Writes the paper-size database at `db` through the store's API, one transaction per job, as a run does; returns
/// its run.
pub(super) fn write_paper_size(db: &Path) -> Result<RunId, StoreError> {
    let mut store = Store::open(db)?;
    let run = store.begin_run(&NewRun {
        experiment: EXPERIMENT.into(),
        description: Some("moldy bench serve: a synthetic database of the paper's size".into()),
        spec: format!("name: {EXPERIMENT}\n"),
        spec_hash: "bench".into(),
        git_revision: None,
        moldy_version: env!("CARGO_PKG_VERSION").into(),
        libtorch_version: None,
        device: "cpu".into(),
        host: "bench".into(),
        cpu: None,
        kernels: None,
    })?;
    for (l, loss) in LOSSES.iter().enumerate() {
        write_tuning(&mut store, run, l, loss)?;
        for source in [HparamSource::Tuned, HparamSource::Uniform] {
            for seed in 0..SEEDS {
                write_model(&mut store, run, l, loss, source, seed)?;
            }
        }
    }
    for (controller, iae) in [(ControllerKind::Pid, 90.0), (ControllerKind::Analytical, 8.0)] {
        for seed in 0..SEEDS {
            let key = format!("baseline/{controller}/{seed}");
            store.begin_job(&key, JobKind::Baseline, run)?;
            store.transaction(|tx| {
                tx.put_control_trial(&key, &trial(controller, None, iae * (1.0 + 0.05 * noise(seed))))?;
                tx.put_trajectory(&key, &tracking(iae, seed))?;
                tx.finish_job(&key, 12.0)
            })?;
        }
    }
    store.finish_run(run, crate::store::RunState::Finished, None)?;
    Ok(run)
}

fn level(loss: &str) -> String {
    format!("loss={loss}")
}

fn write_tuning(store: &mut Store, run: RunId, l: usize, loss: &str) -> Result<(), StoreError> {
    let key = format!("tune/{}", level(loss));
    store.begin_job(&key, JobKind::Tune, run)?;
    store.transaction(|tx| {
        tx.resume_study(&key, &level(loss))?;
        let mut best: Option<(f64, crate::store::TrialId)> = None;
        for n in 0..TRIALS {
            let (nodes, activation) = ([64, 128, 256, 512][n % 4], ["tanh", "relu"][n % 2]);
            let epochs = trial_epochs(n + l * TRIALS);
            let pruned = epochs < MAX_EPOCHS;
            let losses = curve(epochs as usize, 0.02 * (1.0 + noise(n + 31 * l)), n);
            let objective = losses.last().and_then(|e| e.validation_loss);
            let record = TuningTrialRecord {
                level: level(loss),
                number: n as i64,
                params: serde_json::json!({
                    "hidden_nodes": nodes,
                    "extra_hidden_layers": n % 3,
                    "activation": activation,
                    "learning_rate": 1e-4 * (1.0 + 30.0 * noise(n + 5)),
                }),
                state: if pruned { TrialState::Pruned } else { TrialState::Complete },
                epochs,
                pruned_at: pruned.then_some(epochs),
                objective,
                error: None,
                seconds: Some(0.4 * epochs as f64),
                training_path: None,
            };
            let id = tx.put_tuning_trial(&key, &record)?;
            tx.put_tuning_epochs(id, &losses)?;
            if let (false, Some(o)) = (pruned, objective) {
                if best.is_none_or(|(b, _)| o < b) {
                    best = Some((o, id));
                }
            }
        }
        if let Some((_, id)) = best {
            tx.choose_trial(&key, &level(loss), HparamSource::Tuned, id)?;
        }
        tx.finish_job(&key, 3600.0)
    })
}

fn write_model(
    store: &mut Store,
    run: RunId,
    l: usize,
    loss: &str,
    source: HparamSource,
    seed: usize,
) -> Result<(), StoreError> {
    let train = format!("train/{}/{source}/{seed}", level(loss));
    let control = format!("control/{}/{source}/{seed}", level(loss));
    let factor = if source == HparamSource::Uniform { 1.3 } else { 1.0 };
    let iae = (15.0 + 10.0 * l as f64) * factor * (1.0 + 0.2 * noise(seed + 11 * l));
    let losses = curve(TRAIN_EPOCHS, 0.01 * factor, seed + l);
    let (truth, prediction) = open_loop(iae / 20.0, seed);
    let per_state: Vec<f64> = (0..8).map(|i| iae * (1.0 + i as f64) / 10.0).collect();
    store.begin_job(&train, JobKind::Train, run)?;
    store.transaction(|tx| {
        tx.put_model(
            &train,
            &ModelRecord {
                level: level(loss),
                hparam_source: source,
                hparams: serde_json::json!({ "hidden_nodes": 256, "extra_hidden_layers": 1, "activation": "tanh" }),
                seed: seed as i64,
                dataset_key: None,
                epochs: TRAIN_EPOCHS as i64,
                best_validation_loss: losses.last().and_then(|e| e.validation_loss),
                best_epoch: Some(TRAIN_EPOCHS as i64 - 1),
                checkpoint_path: None,
                checkpoint_sha256: None,
                state: ModelState::Ok,
                error: None,
                seconds: Some(120.0),
                training_path: None,
            },
        )?;
        tx.put_training_epochs(&train, &losses)?;
        tx.put_open_loop(
            &train,
            &OpenLoopRecord {
                model_job: train.clone(),
                horizon_steps: ROLLOUT as i64,
                total_iae: per_state.iter().sum(),
                iae_per_state: per_state.clone(),
            },
        )?;
        tx.put_trajectory(&train, &truth)?;
        tx.put_trajectory(&train, &prediction)?;
        tx.finish_job(&train, 120.0)
    })?;
    store.begin_job(&control, JobKind::Control, run)?;
    store.transaction(|tx| {
        tx.put_control_trial(&control, &trial(ControllerKind::Nempc, Some(train.clone()), iae))?;
        tx.put_trajectory(&control, &tracking(iae, seed))?;
        tx.finish_job(&control, 12.0)
    })
}

fn trial(controller: ControllerKind, model_job: Option<String>, total: f64) -> ControlTrialRecord {
    ControlTrialRecord {
        controller,
        model_job,
        steps: STEPS as i64,
        dt: DT,
        states: vec!["u".into(), "v".into()],
        iae_per_state: Some(vec![total * 0.6, total * 0.4]),
        total_iae: Some(total),
        iae_time_normalized: Some(total * DT),
        solve: Some(SolveTimes { mean: 0.005, p50: 0.005, p99: 0.009, max: 0.012 }),
        on_time_fraction: Some(0.98),
        state: OutcomeState::Ok,
        error: None,
        settings: serde_json::json!({ "lockstep_trials": if controller.on_learned_model() { 20 } else { 1 } }),
        seconds: Some(12.0),
    }
}

fn table(name: &str, columns: &[&str], rows: impl Iterator<Item = Vec<f64>>) -> TrajectoryTable {
    let data = rows.flat_map(|row| row.into_iter().map(|v| v as f32)).collect();
    TrajectoryTable { name: name.to_string(), columns: columns.iter().map(|c| c.to_string()).collect(), data }
}

/// A tracking trial's trajectory as the pipeline lays it out: time, the two angles and their references, the four
/// commands and each step's solve time; the response lags more the larger `iae`.
fn tracking(iae: f64, seed: usize) -> TrajectoryTable {
    let rate = 0.5 / (1.0 + iae / 10.0);
    let mut x = [0.0f64; 2];
    let rows = (0..=STEPS).map(move |i| {
        let t = i as f64 * DT;
        let r = [if ((t / 3.0) as usize).is_multiple_of(2) { 0.3 } else { -0.2 }, 0.15 * (t * 3.0).sin()];
        for k in 0..2 {
            x[k] += (r[k] - x[k]) * rate;
        }
        let mut row = vec![t, x[0], x[1], r[0], r[1]];
        row.extend((0..4).map(|k| 150.0 + 60.0 * x[k % 2] * if k < 2 { 1.0 } else { -1.0 }));
        row.push(if i < STEPS { 0.004 + 0.003 * noise(i + seed) } else { 0.0 });
        row
    });
    let columns = [
        trajectory::TIME,
        "u",
        "v",
        "u_ref",
        "v_ref",
        "p0_cmd",
        "p1_cmd",
        "p2_cmd",
        "p3_cmd",
        trajectory::SOLVE_SECONDS,
    ];
    table(trajectory::TRACKING, &columns, rows)
}

/// An open-loop rollout's truth and a prediction that drifts from it by `error`.
fn open_loop(error: f64, seed: usize) -> (TrajectoryTable, TrajectoryTable) {
    let columns = [trajectory::TIME, "p0", "p1", "p2", "p3", "u_dot", "v_dot", "u", "v"];
    let row = move |i: usize, drift: f64| {
        let t = i as f64 * DT * 5.0;
        let phase = seed as f64 * 0.1;
        let mut row = vec![t];
        row.extend((0..4).map(|k| 150.0 + 40.0 * (t + k as f64 + phase).sin() + drift * 30.0 * t));
        row.extend([0.4 * (t * 2.0).cos(), -0.3 * (t * 1.5).sin(), 0.2 * (t * 2.0).sin() + drift * t, 0.2 * t.cos()]);
        row
    };
    let truth = table(trajectory::OPEN_LOOP_TRUTH, &columns, (0..=ROLLOUT).map(|i| row(i, 0.0)));
    let prediction = table(trajectory::OPEN_LOOP_PREDICTION, &columns, (0..=ROLLOUT).map(|i| row(i, 0.05 * error)));
    (truth, prediction)
}

/// Counts what the database at `db` holds.
pub(super) fn size_of(db: &Path) -> Result<Size, StoreError> {
    let store = Store::open_read_only(db)?;
    let count = |sql: &str| -> Result<usize, StoreError> {
        let table = store.sql(sql)?;
        Ok(match table.rows.first().and_then(|r| r.first()) {
            Some(crate::store::Cell::Int(n)) => *n as usize,
            _ => 0,
        })
    };
    Ok(Size {
        configurations: count("SELECT count(DISTINCT level || '/' || hparam_source) FROM models")?,
        models: count("SELECT count(*) FROM models")?,
        tuning_trials: count("SELECT count(*) FROM tuning_trials")?,
        tuning_epochs: count("SELECT count(*) FROM tuning_epochs")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_synthetic_database_is_the_papers_size_and_asha_shaped() {
        let dir = crate::test_dir::TempDir::new("bench-serve");
        let db = dir.0.join(Store::FILE_NAME);
        write_paper_size(&db).unwrap();
        let size = size_of(&db).unwrap();
        assert_eq!((size.configurations, size.models, size.tuning_trials), (10, 200, 3000));
        // ASHA with a third kept at each rung: about 2/3 of the trials stop at the first rung, 1/243 run all
        // epochs; the epochs add up to what each trial says it ran.
        let store = Store::open_read_only(&db).unwrap();
        let at = |sql: &str| match store.sql(sql).unwrap().rows[0][0] {
            crate::store::Cell::Int(n) => n,
            ref other => panic!("{sql}: {other:?}"),
        };
        let first = at(&format!("SELECT count(*) FROM tuning_trials WHERE epochs = {}", RUNGS[0]));
        assert!((1700..2300).contains(&first), "{first} of 3000 at the first rung");
        let whole = at(&format!("SELECT count(*) FROM tuning_trials WHERE epochs = {MAX_EPOCHS}"));
        assert!((1..60).contains(&whole), "{whole} of 3000 ran every epoch");
        assert_eq!(at("SELECT sum(epochs) FROM tuning_trials"), size.tuning_epochs as i64);
        assert_eq!(at("SELECT count(*) FROM jobs WHERE state != 'done'"), 0);
        assert_eq!(at("SELECT count(*) FROM control_trials"), 200 + 2 * SEEDS as i64);
    }
}
