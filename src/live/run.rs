//! `moldy live` and `moldy emulate` as library calls: what to drive (a configuration's best model under NEMPC, a
//! checkpoint of one, the PID, or a data-collection schedule), everything checked before the robot moves, the
//! session run, and its records written (the results database and an MCAP file; a schedule's run only the MCAP).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::controllers;
use super::emulator::{run_emulator, EmulatorReport};
use super::error::{LiveError, Refusal};
use super::link::{controller_link, robot_link};
use super::record::{closed_loop_result, timing_table, write_mcap};
use super::session::{run_session, LiveSession, LiveTask};
use super::worker::ControllerFactory;
use crate::control::{states_of_interest, ClosedLoopResult, Gains, Reference, TrialStatus};
use crate::data::Recording;
use crate::model::LearnedModel;
use crate::plant::Robot;
use crate::spec::{ControllerChoice, ExperimentSpec};
use crate::stats::Spread;
use crate::store::{ControllerKind, HparamSource, JobKind, RunState, Store};
use crate::util::rng::{streams, Rng};

/// What `moldy live` drives.
#[derive(Debug, Clone, PartialEq)]
pub enum Drive {
    /// The spec's planner (`control.controller`: NEMPC, MPPI or CEM) on the best model of a configuration
    /// (`mse/tuned`, `loss=mse/tuned`), or on a checkpoint the results database knows.
    Planner { configuration: Option<String>, checkpoint: Option<PathBuf> },
    /// The differential PID, with the gains the study tuned (else the spec's).
    Pid,
    /// A command schedule (`moldy schedule`'s CSV) replayed open-loop, recorded to `out` (MCAP): data collection.
    Schedule { file: PathBuf, out: PathBuf },
}

/// One `moldy live` call.
pub struct LiveRequest<'a> {
    pub spec: &'a ExperimentSpec,
    pub spec_dir: &'a Path,
    pub results: &'a Path,
    pub database: PathBuf,
    pub drive: Drive,
    pub device: tch::Device,
}

/// What a live trial did, for the terminal; `failed` when the watchdog or a failure stopped it.
pub struct LiveReport {
    pub text: String,
    pub failed: bool,
}

fn bad(refusal: Refusal) -> crate::Error {
    crate::Error::Refused(crate::error::Boxed::new(2, refusal))
}

/// `level/source` → (level, source).
fn configuration(name: &str) -> Result<(String, HparamSource), crate::Error> {
    let (level, source) =
        name.rsplit_once('/').ok_or_else(|| bad(Refusal::ConfigurationForm { name: name.to_string() }))?;
    let source = source
        .parse::<HparamSource>()
        .map_err(|reason| bad(Refusal::ConfigurationSource { name: name.to_string(), reason }))?;
    Ok((level.to_string(), source))
}

/// The planner's model (job, path) from the database.
fn planner_model(
    req: &LiveRequest,
    configuration_name: &Option<String>,
    checkpoint: &Option<PathBuf>,
) -> Result<(String, PathBuf), crate::Error> {
    let experiment = &req.spec.name;
    let store = || Store::open_read_only(&req.database);
    match (configuration_name, checkpoint) {
        (Some(name), None) => {
            let (level, source) = configuration(name)?;
            let (job, path) = store()?.best_model_of(experiment, &level, source)?.ok_or_else(|| {
                bad(Refusal::NoModel { experiment: experiment.clone(), name: name.clone(), db: req.database.clone() })
            })?;
            Ok((job, PathBuf::from(path)))
        }
        (None, Some(path)) => {
            // The user's file, read before anything else: a missing or unreadable one is bad input naming it.
            let sha = match std::fs::metadata(path) {
                Ok(m) if !m.is_file() => Err(std::io::Error::other("it is not a regular file")),
                _ => crate::util::hash::sha256_file(path),
            }
            .map_err(|source| bad(Refusal::ModelFile { path: path.clone(), source }))?;
            let job = store()?.model_with_checkpoint(experiment, &sha)?.ok_or_else(|| {
                let (experiment, db) = (experiment.clone(), req.database.clone());
                bad(Refusal::NotAModelOf { path: path.clone(), experiment, db })
            })?;
            Ok((job, path.clone()))
        }
        _ => Err(bad(Refusal::PlannerModel)),
    }
}

/// The PID's gains: the study's tuned ones, else the spec's.
fn pid_gains(req: &LiveRequest) -> Result<(Gains, &'static str), crate::Error> {
    let spec_gains = Gains::from_spec(&req.spec.control.pid);
    if !req.database.is_file() {
        return Ok((spec_gains, "the spec's"));
    }
    let store = Store::open_read_only(&req.database)?;
    let Some(settings) = store.pid_settings(&req.spec.name)? else { return Ok((spec_gains, "the spec's")) };
    let get = |k: &str| settings.get(k).and_then(serde_json::Value::as_f64);
    match (get("kp"), get("ki"), get("kd")) {
        (Some(kp), Some(ki), Some(kd)) => Ok((Gains { kp, ki, kd }, "the study's tuned")),
        _ => Ok((spec_gains, "the spec's")),
    }
}

/// A schedule CSV's command rows, one per control period.
fn schedule_rows(
    file: &Path,
    spec: &ExperimentSpec,
    robot: &crate::plant::Robot,
) -> Result<Vec<Vec<f64>>, crate::Error> {
    let rec = Recording::read(file, None)?;
    let w = rec.columns.len();
    let index: Vec<usize> = robot
        .input_names()
        .iter()
        .map(|name| {
            rec.columns.iter().position(|c| c == name).ok_or_else(|| {
                let inputs = robot.input_names().join(", ");
                bad(Refusal::ScheduleColumn { file: file.to_path_buf(), name: name.to_string(), inputs })
            })
        })
        .collect::<Result<_, _>>()?;
    if let Some(tc) = rec.columns.iter().position(|c| c == "time").filter(|_| rec.rows() > 1) {
        let step = rec.data[w + tc] - rec.data[tc];
        let period = spec.control.period();
        if (step - period).abs() > 1e-6 * period {
            let rate = spec.control.rate;
            return Err(bad(Refusal::SchedulePeriod { file: file.to_path_buf(), step, rate, period }));
        }
    }
    Ok((0..rec.rows()).map(|r| index.iter().map(|&c| rec.data[r * w + c]).collect()).collect())
}

/// Checks that `dir`, where a session's `records` go, is a directory or can be made one (after the session) under
/// a directory this process can write: the nearest part of it that exists must be a directory that takes a file.
fn writable_dir(dir: &Path, records: &'static str) -> Result<(), crate::Error> {
    let refused = |path: &Path, why: String| bad(Refusal::Records { path: shown(path).to_string(), why, records });
    // Up the path, one component at a time, to the part that exists.
    let mut existing = dir;
    let base = loop {
        match std::fs::metadata(if existing.as_os_str().is_empty() { Path::new(".") } else { existing }) {
            Ok(m) if m.is_dir() => break existing,
            Ok(_) => return Err(refused(existing, "it is not a directory".into())),
            Err(e) if matches!(e.kind(), std::io::ErrorKind::NotFound | std::io::ErrorKind::NotADirectory) => {
                match existing.parent() {
                    Some(parent) => existing = parent,
                    None => return Err(refused(dir, e.to_string())),
                }
            }
            Err(e) => return Err(refused(existing, e.to_string())),
        }
    };
    // Permission bits do not tell (root, read-only mounts, /proc): a file made and removed at once does.
    let probe = base.join(format!(".moldy-live-probe-{}", std::process::id()));
    match std::fs::OpenOptions::new().write(true).create_new(true).open(&probe) {
        Ok(_) => {
            let _ = std::fs::remove_file(&probe);
            Ok(())
        }
        Err(e) => Err(refused(base, format!("cannot write there ({e})"))),
    }
}

/// A path for messages: `.` for the empty one (a bare relative file's parent).
fn shown(path: &Path) -> std::path::Display<'_> {
    if path.as_os_str().is_empty() { Path::new(".") } else { path }.display()
}

/// A unique job key for a live trial of `controller`: its name and the start time, ms.
fn live_key(controller: &str) -> String {
    let ms = (moldy_links::unix_now() * 1e3) as u64;
    format!("live/{controller}/{ms}")
}

/// What a live trial drives, built and checked before the link opens.
struct Driven {
    factory: ControllerFactory,
    /// The controller's kind in the results database; none for a schedule, whose record is its MCAP file alone.
    kind: Option<ControllerKind>,
    /// The model's job, for NEMPC.
    model_job: Option<String>,
    settings: serde_json::Value,
    /// Periods of control.
    steps: usize,
}

/// The controller `req.drive` names, on `robot` with the states of interest `states`: its model, gains or
/// schedule read and checked, so that everything that can be refused is, before the link opens.
fn driven(req: &LiveRequest, robot: &Robot, states: &[usize]) -> Result<Driven, crate::Error> {
    let spec = req.spec;
    Ok(match &req.drive {
        Drive::Planner { configuration, checkpoint } => {
            let (job, path) = planner_model(req, configuration, checkpoint)?;
            // The checkpoint is checked against the robot's signals (names, count) before it is used.
            let model = LearnedModel::load(std::slice::from_ref(&path), req.device, &robot.into())
                .map_err(|e| bad(Refusal::Model(e)))?;
            let controller = spec.control.controller;
            let mut settings = crate::pipeline::planner_settings(&spec.control, controller);
            if let Some(map) = settings.as_object_mut() {
                map.insert("checkpoint".into(), serde_json::json!(path));
            }
            let seed = crate::pipeline::planner_seeds(spec, controller, 1)[0];
            let factory = controllers::planner(
                model,
                spec.control.clone(),
                robot.bounds.clone(),
                states.to_vec(),
                seed,
                spec.live.delay_compensation,
            );
            let kind = crate::pipeline::learned_kind(controller);
            let (kind, model_job, steps) = (Some(kind), Some(job), spec.control.steps());
            Driven { factory, kind, model_job, settings, steps }
        }
        Drive::Pid => {
            let plant = spec.plant.simulator().ok_or_else(|| bad(Refusal::PidRobot { robot: robot.name.clone() }))?;
            let (gains, whose) = pid_gains(req)?;
            let settings = serde_json::json!({
                "kp": gains.kp, "ki": gains.ki, "kd": gains.kd, "gains": whose,
                "derivative_filter": spec.control.pid.derivative_filter,
            });
            let factory =
                controllers::pid(plant, gains, &spec.control, states.to_vec()).map_err(|e| bad(Refusal::Control(e)))?;
            Driven { factory, kind: Some(ControllerKind::Pid), model_job: None, settings, steps: spec.control.steps() }
        }
        Drive::Schedule { file, .. } => {
            let rows = schedule_rows(file, spec, robot)?;
            let steps = rows.len();
            let factory = controllers::schedule(rows).map_err(|e| bad(Refusal::Control(e)))?;
            Driven { factory, kind: None, model_job: None, settings: serde_json::Value::Null, steps }
        }
    })
}

/// Checks that the session's records can go where they go (the MCAP file, and the results database when
/// `in_database`), before the robot moves; nothing is created until the session is over.
fn check_records(req: &LiveRequest, in_database: bool) -> Result<(), crate::Error> {
    match &req.drive {
        Drive::Schedule { out, .. } => {
            if out.is_dir() {
                return Err(bad(Refusal::OutIsDirectory { out: out.clone() }));
            }
            writable_dir(out.parent().unwrap_or(Path::new("")), "the session's MCAP file (--out)")?;
        }
        _ => writable_dir(&req.results.join("live"), "the session's MCAP file")?,
    }
    if in_database {
        writable_dir(req.database.parent().unwrap_or(Path::new("")), "the results database")?;
    }
    if in_database && req.database.exists() {
        Store::open_read_only(&req.database)?;
    }
    Ok(())
}

/// Makes the directory `path` goes in, unless it is the working directory.
fn create_parent(path: &Path) -> Result<(), crate::Error> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| crate::Error::Io {
            action: "create",
            path: dir.to_path_buf(),
            source,
        })?;
    }
    Ok(())
}

/// Writes `session` to its MCAP file, named by the trial's `key` unless `--out` names it; the file and its
/// message count.
fn write_session(req: &LiveRequest, session: &LiveSession, key: &str) -> Result<(PathBuf, u64), crate::Error> {
    let mcap = match &req.drive {
        Drive::Schedule { out, .. } => out.clone(),
        _ => req.results.join("live").join(format!("{}.mcap", key.replace('/', "-"))),
    };
    create_parent(&mcap)?;
    let messages = write_mcap(session, &mcap)
        .map_err(|e| crate::Error::System { action: "write the session's MCAP file", reason: e.to_string() })?;
    Ok((mcap, messages))
}

/// A live trial's job as the results database records it.
struct LiveJob<'a> {
    key: &'a str,
    kind: ControllerKind,
    model_job: Option<String>,
    /// The controller's settings, and the session's: link, misses, delay compensation, MCAP file.
    settings: serde_json::Value,
}

/// Records the session in the results database, in a run of its own: the trial (`result`) and its timing table.
fn record_in_database(
    req: &LiveRequest,
    robot: &Robot,
    session: &LiveSession,
    result: &ClosedLoopResult,
    job: LiveJob,
) -> Result<(), crate::Error> {
    let spec = req.spec;
    create_parent(&req.database)?;
    let mut store = Store::open(&req.database)?;
    let run = store.begin_run(&crate::pipeline::new_run(spec, req.device))?;
    store.begin_job(job.key, JobKind::Live, run)?;
    let seconds = session.periods.last().map_or(0.0, |p| p.t);
    store.transaction(|tx| {
        let trial = crate::pipeline::FinishedTrial {
            controller: job.kind,
            model_job: job.model_job.clone(),
            result,
            settings: job.settings,
            seconds,
        };
        crate::pipeline::record_trial(tx, job.key, trial, robot, &spec.control)?;
        tx.put_trajectory(job.key, &timing_table(session, robot))?;
        tx.finish_job(job.key, seconds)
    })?;
    store.finish_run(run, RunState::Finished, None)?;
    Ok(())
}

/// Runs one live trial and records it.
pub fn live(req: &LiveRequest) -> Result<LiveReport, crate::Error> {
    let spec = req.spec;
    let robot = spec.plant.robot();
    let states = states_of_interest(&spec.control, &robot).map_err(|e| bad(Refusal::Control(e)))?;
    let reference =
        Reference::new(&spec.control.reference, &robot, &states, req.spec_dir).map_err(|e| bad(Refusal::Control(e)))?;
    let Driven { factory, kind, model_job, settings, steps } = driven(req, &robot, &states)?;
    check_records(req, kind.is_some())?;
    let mut link = controller_link(&spec.live, &robot).map_err(crate::Error::from)?;
    crate::pipeline::log(format!(
        "live: {} on {} over {}",
        describe(&req.drive, req.spec.control.controller),
        robot.name,
        link.describe()
    ));
    let task = LiveTask { robot: &robot, control: &spec.control, live: &spec.live, reference: &reference, steps };
    let warn = |m: &str| crate::pipeline::log(format!("warning: {m}"));
    let session = run_session(&task, link.as_mut(), factory, &crate::pipeline::interrupt_requested, &warn)?;

    // One key names the trial's job and its MCAP file.
    let key = live_key(&session.controller);
    let (mcap, messages) = write_session(req, &session, &key)?;
    let result = closed_loop_result(&session, &robot, &states, 1);
    let mut text = summary(&session, &result);
    let _ = writeln!(text, "recorded: {} ({messages} messages)", mcap.display());
    if let Some(kind) = kind {
        let mut settings = settings;
        if let Some(map) = settings.as_object_mut() {
            map.insert("link".into(), session.link.clone().into());
            map.insert("misses".into(), session.misses.into());
            map.insert("delay_compensation".into(), spec.live.delay_compensation.into());
            map.insert("mcap".into(), mcap.display().to_string().into());
        }
        record_in_database(req, &robot, &session, &result, LiveJob { key: &key, kind, model_job, settings })?;
        let _ = writeln!(text, "recorded: job `{key}` in {}", req.database.display());
    }
    Ok(LiveReport { text, failed: session.stopped.is_some() })
}

fn describe(drive: &Drive, controller: ControllerChoice) -> String {
    let planner = controller.label();
    match drive {
        Drive::Planner { configuration: Some(c), .. } => format!("{planner} with the best model of `{c}`"),
        Drive::Planner { checkpoint: Some(p), .. } => format!("{planner} with {}", p.display()),
        Drive::Planner { .. } => planner.into(),
        Drive::Pid => "the PID".into(),
        Drive::Schedule { file, .. } => format!("the schedule {}", file.display()),
    }
}

/// The terminal's account of a session.
pub fn summary(session: &LiveSession, result: &crate::control::ClosedLoopResult) -> String {
    let mut s = String::new();
    let periods = session.periods.len().saturating_sub(1);
    let _ = writeln!(
        s,
        "{} over {}: {periods} periods at {:.0} Hz, {} deadline misses",
        session.controller,
        session.link,
        1.0 / session.period,
        session.misses
    );
    match &result.status {
        TrialStatus::Ok => {
            let _ =
                writeln!(s, "IAE {:.3} (Σ|x − x_desired| over the states of interest and periods)", result.iae.total);
        }
        TrialStatus::Failed { step, reason } => {
            let _ = writeln!(s, "STOPPED at period {step}: {reason}; the safe command was sent");
        }
    }
    for (what, spread) in [
        ("latency state → command", Spread::of(session.periods.iter().map(|p| p.latency))),
        ("solve", Spread::of(session.periods.iter().map(|p| p.solve))),
    ] {
        let _ = writeln!(
            s,
            "{what}: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
            spread.p50 * 1e3,
            spread.p99 * 1e3,
            spread.max * 1e3
        );
    }
    let _ =
        writeln!(s, "publish jitter: {:.3} ms (std of the publication's offset from its tick)", jitter(session) * 1e3);
    s
}

/// The standard deviation of the publications' offsets from their ticks, s.
pub fn jitter(session: &LiveSession) -> f64 {
    let v: Vec<f64> = session.periods.iter().map(|p| p.published_after).filter(|v| v.is_finite()).collect();
    if v.len() < 2 {
        return 0.0;
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

/// Runs `moldy emulate`: the spec's simulator, its parameters varied as the emulator section says, behind the
/// robot's side of the link, until the duration passes or a signal stops it.
pub fn emulate(spec: &ExperimentSpec, duration: Option<f64>) -> Result<EmulatorReport, crate::Error> {
    let nominal = spec
        .plant
        .simulator()
        .ok_or_else(|| bad(Refusal::NoSimulator { reason: spec.plant.no_simulator().unwrap_or_default() }))?;
    let mut rng = Rng::new(spec.seed).fork(streams::EMULATOR);
    let (plant, factors) = spec.plant.varied(spec.emulator.vary_params_percent, &mut rng).expect("a simulator");
    if !factors.is_empty() {
        let list: Vec<String> = factors.iter().map(|(name, f)| format!("{name} ×{f:.3}")).collect();
        crate::pipeline::log(format!("emulate: parameters off the nominal ones: {}", list.join(", ")));
    }
    let robot = crate::plant::Robot::of(nominal.as_ref());
    let mut link = robot_link(&spec.live, &robot).map_err(crate::Error::from)?;
    let mut emulator = spec.emulator.clone();
    if let Some(d) = duration {
        emulator.duration = d;
    }
    crate::pipeline::log(format!("emulate: {} in real time over {}", robot.name, link.describe()));
    let x0 = plant.default_state();
    let u0 = spec.live.safe_command(&robot);
    let seed = rng.fork(1).next_u64();
    run_emulator(plant.as_ref(), &emulator, link.as_mut(), &x0, &u0, seed, &crate::pipeline::interrupt_requested)
        .map_err(crate::Error::from)
}

impl From<LiveError> for crate::Error {
    fn from(e: LiveError) -> Self {
        crate::Error::Live { bad_input: e.is_bad_input(), source: Box::new(e) }
    }
}
