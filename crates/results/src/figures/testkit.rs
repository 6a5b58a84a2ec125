//! Test support: a small results database written through the store's public API (a tuned study of three loss
//! metrics with models, open-loop validation, control trials with their trajectories and both baselines; as a
//! controller study, MPPI and CEM trials on the same models and their analytical baselines), and
//! checks on what the figures wrote (PNG structure, pixels of a colour inside a plot).

use std::path::{Path, PathBuf};

use plotters::style::RGBColor;

use super::canvas::PixelRect;
use super::error::FigureError;
use super::results::{trajectory, Results};
use crate::store::{
    ControlTrialRecord, ControllerKind, EpochRow, HparamSource, JobKind, ModelRecord, ModelState, NewRun,
    OpenLoopRecord, OutcomeState, RunId, SolveTimes, Store, TrajectoryTable, TrialState, TuningTrialRecord,
};

pub(crate) use crate::test_dir::TempDir;

/// What the fixture database holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Fixture {
    pub models: bool,
    pub tuning: bool,
    pub trajectories: bool,
    pub pid: bool,
    pub analytical: bool,
    /// A live PID trial (`moldy live`) beside the simulated ones.
    pub live: bool,
    /// A controller study: MPPI and CEM trials on every model beside NEMPC's (`PLANNER_FACTORS`), and, with
    /// `analytical`, their analytical baselines.
    pub planners: bool,
}

/// A written fixture database in its own directory.
pub(crate) struct FixtureDb {
    /// Holds the directory (removed when the fixture is dropped).
    pub _dir: TempDir,
    pub db: PathBuf,
}

impl FixtureDb {
    pub(crate) fn reader(&self) -> Store {
        Store::open_read_only(&self.db).unwrap()
    }
}

impl Fixture {
    pub const EXPERIMENT: &'static str = "study";
    pub const LEVELS: [&'static str; 3] = ["loss=mse", "loss=cosine", "loss=smooth_l1"];
    pub const SEEDS: usize = 3;
    pub const DT: f64 = 0.01;
    pub const STEPS: usize = 200;
    pub const STATES: [&'static str; 8] = ["p0", "p1", "p2", "p3", "u_dot", "v_dot", "u", "v"];
    pub const INPUTS: [&'static str; 4] = ["p0_cmd", "p1_cmd", "p2_cmd", "p3_cmd"];
    pub const FULL: Fixture = Fixture {
        models: true,
        tuning: true,
        trajectories: true,
        pid: true,
        analytical: true,
        live: false,
        planners: false,
    };
    pub const EMPTY: Fixture = Fixture {
        models: false,
        tuning: false,
        trajectories: false,
        pid: false,
        analytical: false,
        live: false,
        planners: false,
    };
    /// FULL as a controller study.
    pub const PLANNERS: Fixture = Fixture { planners: true, ..Fixture::FULL };
    /// Each planner's trial IAE as a multiple of the model's NEMPC trial's.
    pub const PLANNER_FACTORS: [(ControllerKind, f64); 2] = [(ControllerKind::Mppi, 1.2), (ControllerKind::Cem, 1.5)];
    /// The analytical baselines' IAE: NEMPC's, MPPI's, CEM's.
    pub const ANALYTICAL_IAE: [(ControllerKind, f64); 3] = [
        (ControllerKind::Analytical, 8.0),
        (ControllerKind::AnalyticalMppi, 10.0),
        (ControllerKind::AnalyticalCem, 12.0),
    ];

    /// Writes the database into a new temp dir named after `tag`.
    pub(crate) fn build(tag: &str, options: Fixture) -> FixtureDb {
        let dir = TempDir::new(tag);
        let db = dir.0.join(Store::FILE_NAME);
        let mut store = Store::open(&db).unwrap();
        let run = new_run(&mut store, Self::EXPERIMENT);
        if options.tuning {
            write_tuning(&mut store, run);
        }
        if options.models {
            for (l, level) in Self::LEVELS.iter().enumerate() {
                for source in [HparamSource::Tuned, HparamSource::Uniform] {
                    for seed in 0..Self::SEEDS {
                        write_model(&mut store, run, options, level, l, source, seed);
                    }
                }
            }
        }
        if options.pid {
            write_baseline(&mut store, run, options, ControllerKind::Pid, 90.0);
        }
        if options.analytical {
            for (controller, iae) in Self::ANALYTICAL_IAE {
                if controller == ControllerKind::Analytical || options.planners {
                    write_baseline(&mut store, run, options, controller, iae);
                }
            }
        }
        if options.live {
            let key = "live/pid/1";
            begin(&mut store, key, JobKind::Live, run);
            store
                .transaction(|tx| {
                    tx.put_control_trial(key, &trial(ControllerKind::Pid, None, 120.0))?;
                    tx.put_trajectory(key, &tracking(120.0))?;
                    tx.finish_job(key, 1.0)
                })
                .unwrap();
        }
        // Another experiment, whose trials must never show up in the figures of this one.
        let other = new_run(&mut store, "other");
        begin(&mut store, "other-pid", JobKind::Baseline, other);
        store
            .transaction(|tx| {
                tx.put_control_trial("other-pid", &trial(ControllerKind::Pid, None, 5000.0))?;
                tx.finish_job("other-pid", 1.0)
            })
            .unwrap();
        FixtureDb { _dir: dir, db }
    }

    /// What a figure's `load` makes of this fixture's database (written in a temp dir named after `tag`): the
    /// figure, where it has data to draw, and the notes it left on what it lacked.
    pub(crate) fn load<T>(
        self,
        tag: &str,
        load: impl FnOnce(&Results<'_>, &mut Vec<String>) -> Result<Option<T>, FigureError>,
    ) -> (Option<T>, Vec<String>) {
        let fixture = Self::build(tag, self);
        let store = fixture.reader();
        let results = Results::new(&store, Self::EXPERIMENT).unwrap();
        let mut notes = vec![];
        let figure = load(&results, &mut notes).unwrap();
        (figure, notes)
    }
}

fn new_run(store: &mut Store, experiment: &str) -> RunId {
    store
        .begin_run(&NewRun {
            experiment: experiment.into(),
            description: None,
            spec: "name: study".into(),
            spec_hash: "h".into(),
            git_revision: None,
            moldy_version: "0.1.0".into(),
            libtorch_version: None,
            device: "cpu".into(),
            host: "test".into(),
            cpu: None,
            kernels: None,
        })
        .unwrap()
}

fn begin(store: &mut Store, key: &str, kind: JobKind, run: RunId) {
    store.begin_job(key, kind, run).unwrap();
}

/// A deterministic value in [0, 1) from `i`.
fn noise(i: usize) -> f64 {
    let x = (i as f64 * 12.9898).sin() * 43_758.545;
    x - x.floor()
}

fn base_iae(level_index: usize) -> f64 {
    [20.0, 60.0, 15.0][level_index]
}

fn epochs(count: usize, scale: f64, wobble: usize) -> Vec<EpochRow> {
    (0..count)
        .map(|e| {
            let v = scale * (0.2 + (-(e as f64) / 4.0).exp()) * (1.0 + 0.05 * noise(e + wobble));
            EpochRow { epoch: e as i64, train_loss: v * 0.9, validation_loss: Some(v), lr: 1e-3, seconds: 0.1 }
        })
        .collect()
}

fn write_tuning(store: &mut Store, run: RunId) {
    begin(store, "tune", JobKind::Tune, run);
    store
        .transaction(|tx| {
            for (l, level) in Fixture::LEVELS.iter().enumerate() {
                tx.resume_study("tune", level)?;
                let mut best = None;
                for n in 0..8usize {
                    let pruned = n % 3 == 2;
                    let curve = epochs(if pruned { 4 } else { 10 }, base_iae(l) / 100.0 * (1.0 + noise(n + l)), n);
                    let objective = curve.last().and_then(|e| e.validation_loss);
                    let record = TuningTrialRecord {
                        level: level.to_string(),
                        number: n as i64,
                        params: serde_json::json!({ "hidden": 32 + n }),
                        state: if pruned { TrialState::Pruned } else { TrialState::Complete },
                        epochs: curve.len() as i64,
                        pruned_at: pruned.then_some(3),
                        objective,
                        error: None,
                        seconds: Some(1.0),
                        training_path: None,
                    };
                    let id = tx.put_tuning_trial("tune", &record)?;
                    tx.put_tuning_epochs(id, &curve)?;
                    if !pruned && best.is_none_or(|(o, _)| objective.unwrap() < o) {
                        best = Some((objective.unwrap(), id));
                    }
                }
                tx.choose_trial("tune", level, HparamSource::Tuned, best.unwrap().1)?;
            }
            tx.finish_job("tune", 1.0)
        })
        .unwrap();
}

/// The IAE of a model's trial: by metric, uniform 30 % worse, seeds apart.
fn model_iae(level_index: usize, source: HparamSource, seed: usize) -> f64 {
    let source_factor = if source == HparamSource::Uniform { 1.3 } else { 1.0 };
    base_iae(level_index) * source_factor * (1.0 + 0.1 * seed as f64)
}

fn job(kind: &str, level: &str, source: HparamSource, seed: usize) -> String {
    format!("{kind}-{level}-{source}-{seed}")
}

fn write_model(
    store: &mut Store,
    run: RunId,
    options: Fixture,
    level: &str,
    level_index: usize,
    source: HparamSource,
    seed: usize,
) {
    let train = job("train", level, source, seed);
    let validate = job("validate", level, source, seed);
    let control = job("control", level, source, seed);
    let iae = model_iae(level_index, source, seed);
    begin(store, &train, JobKind::Train, run);
    let scale = base_iae(level_index) / 100.0
        * (1.0 + 0.2 * seed as f64)
        * if source == HparamSource::Uniform { 1.5 } else { 1.0 };
    let curve = epochs(12 + seed, scale, seed + level_index);
    let (truth, mut prediction) = open_loop_pair(iae / 20.0);
    let per_state: Vec<f64> = (0..8).map(|i| iae * (1.0 + i as f64) / 10.0).collect();
    let open_loop = OpenLoopRecord {
        model_job: train.clone(),
        horizon_steps: 100,
        total_iae: per_state.iter().sum(),
        iae_per_state: per_state,
    };
    // The pipeline validates in the train job; the last level goes through a validate job of its own, which
    // names the rollout after the model.
    let separate = level_index == Fixture::LEVELS.len() - 1;
    store
        .transaction(|tx| {
            tx.put_model(
                &train,
                &ModelRecord {
                    level: level.to_string(),
                    hparam_source: source,
                    hparams: serde_json::json!({ "hidden": 64 }),
                    seed: seed as i64,
                    dataset_key: None,
                    epochs: curve.len() as i64,
                    best_validation_loss: curve.last().and_then(|e| e.validation_loss),
                    best_epoch: Some(curve.len() as i64 - 1),
                    checkpoint_path: None,
                    checkpoint_sha256: None,
                    state: ModelState::Ok,
                    error: None,
                    seconds: Some(3.0),
                    training_path: None,
                },
            )?;
            tx.put_training_epochs(&train, &curve)?;
            if !separate {
                tx.put_open_loop(&train, &open_loop)?;
                if options.trajectories {
                    tx.put_trajectory(&train, &truth)?;
                    tx.put_trajectory(&train, &prediction)?;
                }
            }
            tx.finish_job(&train, 3.0)
        })
        .unwrap();
    if separate {
        begin(store, &validate, JobKind::Validate, run);
        prediction.name = trajectory::open_loop_prediction_of(&train);
        store
            .transaction(|tx| {
                tx.put_open_loop(&validate, &open_loop)?;
                if options.trajectories {
                    tx.put_trajectory(&validate, &truth)?;
                    tx.put_trajectory(&validate, &prediction)?;
                }
                tx.finish_job(&validate, 1.0)
            })
            .unwrap();
    }

    let mut planners = vec![(ControllerKind::Nempc, control, iae)];
    if options.planners {
        for (planner, factor) in Fixture::PLANNER_FACTORS {
            planners.push((planner, job(planner.as_str(), level, source, seed), iae * factor));
        }
    }
    for (planner, control, iae) in planners {
        begin(store, &control, JobKind::Control, run);
        store
            .transaction(|tx| {
                tx.put_control_trial(&control, &trial(planner, Some(train.clone()), iae))?;
                if options.trajectories {
                    tx.put_trajectory(&control, &tracking(iae))?;
                }
                tx.finish_job(&control, 1.0)
            })
            .unwrap();
    }
}

fn write_baseline(store: &mut Store, run: RunId, options: Fixture, controller: ControllerKind, iae: f64) {
    let key = format!("baseline-{controller}");
    begin(store, &key, JobKind::Baseline, run);
    store
        .transaction(|tx| {
            tx.put_control_trial(&key, &trial(controller, None, iae))?;
            if options.trajectories {
                tx.put_trajectory(&key, &tracking(iae))?;
            }
            tx.finish_job(&key, 1.0)
        })
        .unwrap();
}

fn trial(controller: ControllerKind, model_job: Option<String>, total: f64) -> ControlTrialRecord {
    ControlTrialRecord {
        controller,
        model_job,
        steps: Fixture::STEPS as i64,
        dt: Fixture::DT,
        states: vec!["u".into(), "v".into()],
        iae_per_state: Some(vec![total * 0.6, total * 0.4]),
        total_iae: Some(total),
        iae_time_normalized: Some(total * Fixture::DT),
        solve: Some(SolveTimes { mean: 0.005, p50: 0.005, p99: 0.009, max: 0.012 }),
        on_time_fraction: Some(0.98),
        state: OutcomeState::Ok,
        error: None,
        // As the study records them: the planners' trials of a configuration shared each solve.
        settings: serde_json::json!({ "lockstep_trials": if controller.on_learned_model() { 3 } else { 1 } }),
        seconds: Some(2.0),
    }
}

fn reference_at(t: f64) -> [f64; 2] {
    [if t < 1.0 { 0.3 } else { -0.2 }, 0.15 * (t * 3.0).sin()]
}

fn matrix(name: &str, columns: &[&str], rows: impl Iterator<Item = Vec<f64>>) -> TrajectoryTable {
    let data = rows.flat_map(|row| row.into_iter().map(|v| v as f32)).collect();
    TrajectoryTable { name: name.to_string(), columns: columns.iter().map(|c| c.to_string()).collect(), data }
}

/// The `tracking` trajectory of a trial whose response lags more the larger its `iae`, laid out as the pipeline
/// writes it: one row per step, the last row repeating the command and recording no solve time.
fn tracking(iae: f64) -> TrajectoryTable {
    let steps = Fixture::STEPS;
    let rate = 0.5 / (1.0 + iae / 10.0);
    let mut x = [0.0f64; 2];
    let mut rows = vec![];
    let mut command = vec![];
    for i in 0..=steps {
        let t = i as f64 * Fixture::DT;
        let r = reference_at(t);
        for k in 0..2 {
            x[k] += (r[k] - x[k]) * rate;
        }
        if i < steps {
            command = (0..4).map(|k| 150.0 + 60.0 * x[k % 2] * if k < 2 { 1.0 } else { -1.0 }).collect();
        }
        // Slower with a worse model, and every 50th step (from the 7th) over the 10 ms period.
        let late = if i % 50 == 7 { 0.008 } else { 0.0 };
        let solve = if i < steps { 0.002 + 0.0005 * iae / 10.0 + 0.003 * noise(i) + late } else { 0.0 };
        let mut row = vec![t, x[0], x[1], r[0], r[1]];
        row.extend(&command);
        row.push(solve);
        rows.push(row);
    }
    let mut columns = vec!["time", "u", "v", "u_ref", "v_ref"];
    columns.extend(Fixture::INPUTS);
    columns.push("solve_seconds");
    matrix(trajectory::TRACKING, &columns, rows.into_iter())
}

/// Open-loop truth and a prediction that drifts from it by `error`.
fn open_loop_pair(error: f64) -> (TrajectoryTable, TrajectoryTable) {
    let mut columns = vec!["time"];
    columns.extend(Fixture::STATES);
    let row = |i: usize, drift: f64| {
        let t = i as f64 * Fixture::DT * 5.0;
        let mut row = vec![t];
        row.extend((0..4).map(|k| 150.0 + 40.0 * (t + k as f64).sin() + drift * 30.0 * t));
        row.extend([
            0.4 * (t * 2.0).cos(),
            -0.3 * (t * 1.5).sin(),
            0.2 * (t * 2.0).sin() + drift * t,
            0.2 * (t * 1.5).cos(),
        ]);
        row
    };
    let truth = matrix(trajectory::OPEN_LOOP_TRUTH, &columns, (0..=100).map(|i| row(i, 0.0)));
    let prediction = matrix(trajectory::OPEN_LOOP_PREDICTION, &columns, (0..=100).map(|i| row(i, 0.05 * error)));
    (truth, prediction)
}

/// Pixels of exactly `colour` inside `rect` of an RGB buffer of `size`.
pub(crate) fn count_colour(pixels: &[u8], size: (u32, u32), rect: PixelRect, colour: RGBColor) -> usize {
    let (w, h) = (size.0 as i32, size.1 as i32);
    let mut n = 0;
    for y in rect.y0.max(0)..rect.y1.min(h) {
        for x in rect.x0.max(0)..rect.x1.min(w) {
            let i = ((y * w + x) * 3) as usize;
            if pixels[i..i + 3] == [colour.0, colour.1, colour.2] {
                n += 1;
            }
        }
    }
    n
}

/// Pixels inside `rect` that are not the white background.
pub(crate) fn count_ink(pixels: &[u8], size: (u32, u32), rect: PixelRect) -> usize {
    let (w, h) = (size.0 as i32, size.1 as i32);
    let mut n = 0;
    for y in rect.y0.max(0)..rect.y1.min(h) {
        for x in rect.x0.max(0)..rect.x1.min(w) {
            let i = ((y * w + x) * 3) as usize;
            if pixels[i..i + 3] != [255, 255, 255] {
                n += 1;
            }
        }
    }
    n
}

/// Checks that `file` is a well-formed PNG (signature, every chunk's CRC, IHDR first with 8-bit RGB, image data,
/// IEND last) and returns its width and height.
pub(crate) fn png_size(file: &Path) -> (u32, u32) {
    let bytes = std::fs::read(file).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{} is not a PNG", file.display());
    let mut at = 8;
    let mut chunks = vec![];
    let mut size = None;
    while at < bytes.len() {
        let length = u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
        let kind = &bytes[at + 4..at + 8];
        let body = &bytes[at + 8..at + 8 + length];
        let crc = u32::from_be_bytes(bytes[at + 8 + length..at + 12 + length].try_into().unwrap());
        assert_eq!(crc32(&bytes[at + 4..at + 8 + length]), crc, "bad CRC in chunk {}", String::from_utf8_lossy(kind));
        if kind == b"IHDR" {
            let width = u32::from_be_bytes(body[0..4].try_into().unwrap());
            let height = u32::from_be_bytes(body[4..8].try_into().unwrap());
            assert_eq!((body[8], body[9]), (8, 2), "expected 8-bit RGB");
            size = Some((width, height));
        }
        chunks.push(String::from_utf8_lossy(kind).into_owned());
        at += 12 + length;
    }
    assert_eq!(chunks.first().map(String::as_str), Some("IHDR"));
    assert_eq!(chunks.last().map(String::as_str), Some("IEND"));
    assert!(chunks.iter().any(|c| c == "IDAT"), "no image data in {chunks:?}");
    size.unwrap()
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 { (crc >> 1) ^ 0xedb8_8320 } else { crc >> 1 };
        }
    }
    !crc
}

/// The texts of an SVG document's `<text>` elements, trimmed and unescaped.
pub(crate) fn svg_texts(svg: &str) -> Vec<String> {
    let mut texts = vec![];
    let mut rest = svg;
    while let Some(start) = rest.find("<text") {
        let after = &rest[start..];
        let (Some(open), Some(close)) = (after.find('>'), after.find("</text>")) else { break };
        let text = after[open + 1..close].trim();
        let text = text.replace("&lt;", "<").replace("&gt;", ">").replace("&quot;", "\"").replace("&apos;", "'");
        texts.push(text.replace("&amp;", "&"));
        rest = &after[close + 7..];
    }
    texts
}

/// Panics unless some text of `svg` contains each of `wanted`.
pub(crate) fn assert_svg_has(svg: &str, wanted: &[&str]) {
    let texts = svg_texts(svg);
    for w in wanted {
        assert!(texts.iter().any(|t| t.contains(w)), "the SVG has no text with `{w}`; it has {texts:?}");
    }
}
