//! The rows of networks with two hidden layers, each on the path moldy takes for it and on libtorch in the same
//! run: an epoch of training at 12 → 256 → 256 → 8, NEMPC over 20 study models of 12 → 128 → 128 → 8 in lock-step,
//! and NEMPC's paper step over 12 → 512 → 512 → 8. Scripts read these rows by name, whatever the path is.

use crate::control::{with_libtorch_on_one_thread, LearnedRollout, Nempc, Reference, RolloutKernel, RolloutModel};
use crate::model::{Engine, LearnedModel};
use crate::plant::{Grub, Plant};
use crate::spec::{Activation, ControlSpec, LossMetric, RolloutPrecision, TrainSpec};
use crate::util::rng::Rng;
use tch::Tensor;

use super::fixtures::{grub_model, random_grub_dataset};
use super::table::Measurement;
use super::timing::{of_peak, time_groups, time_runs};
use super::train::{epoch_seconds, train_engine};

/// How large the rows are: the sizes, or fewer samples, candidates and steps for `--quick` (the names stay,
/// so a quick table reads as a full one does).
struct Scale {
    samples: usize,
    epochs: usize,
    /// Turns the two training engines take, each of `epochs` epochs.
    rounds: usize,
    lock_step: Settings,
    paper: Settings,
}

/// One NEMPC row's settings.
#[derive(Clone, Copy)]
struct Settings {
    population: usize,
    parents: usize,
    strangers: usize,
    horizon: usize,
    /// Timed control steps, after an untimed first one.
    steps: usize,
    /// Epochs the controlled model is trained for (its weights need only be realistic, not good).
    model_epochs: usize,
}

/// The trials of the lock-step row: a configuration's 20 seeds, in quick runs too (the row's name says 20).
const LOCK_STEP_MEMBERS: usize = 20;

impl Scale {
    fn of(quick: bool) -> Self {
        // The study's NEMPC (P = 200, 100 parents, 40 strangers, H = 20) and the paper's (P = 1000, 500, 200, H = 50).
        let study = Settings { population: 200, parents: 100, strangers: 40, horizon: 20, steps: 15, model_epochs: 1 };
        let paper = Settings { population: 1000, parents: 500, strangers: 200, horizon: 50, steps: 7, ..study };
        if quick {
            Self {
                samples: 20_000,
                epochs: 1,
                rounds: 1,
                lock_step: Settings { steps: 3, model_epochs: 0, ..study },
                paper: Settings { steps: 2, model_epochs: 0, ..study },
            }
        } else {
            Self { samples: 150_000, epochs: 3, rounds: 3, lock_step: study, paper }
        }
    }
}

/// The two training rows, after the shallow ones.
pub(super) fn train(quick: bool, peak: Option<f64>) -> Vec<Measurement> {
    train_rows(&Scale::of(quick), peak)
}

/// The four NEMPC rows, after the shallow ones.
pub(super) fn nempc(quick: bool, peak: Option<f64>) -> Vec<Measurement> {
    nempc_rows(&Scale::of(quick), peak)
}

/// The training row's model and options, for `epochs`.
fn training(epochs: usize) -> TrainSpec {
    TrainSpec {
        hidden_nodes: 256,
        extra_hidden_layers: 1,
        loss: LossMetric::SmoothL1,
        batch_size: 512,
        epochs,
        ..Default::default()
    }
}

/// An epoch of one 12 → 256 → 256 → 8 ReLU model (Smooth L1, Adam, batch 512, 80/20 split) on the path training
/// takes, and on libtorch's autograd.
fn train_rows(scale: &Scale, peak: Option<f64>) -> Vec<Measurement> {
    let dataset = random_grub_dataset(scale.samples, "bench-deep", 0);
    let spec = training(scale.epochs);
    let [libtorch, path] = epoch_seconds(&dataset, &spec, &[1], [Engine::Libtorch, Engine::Auto], scale.rounds);
    // A training step is a forward pass, the gradient of the activations and that of the weights: about 3× a
    // forward pass's 2 FLOP per multiply-add. Per epoch: 2 · MACs · (3 · training rows + validation rows).
    let macs = (12 * 256 + 256 * 256 + 256 * 8) as f64;
    let (train, validation) = (dataset.meta.train_rows as f64, dataset.meta.validation_rows as f64);
    let gflops = |secs: f64| 2.0 * macs * (3.0 * train + validation) / secs / 1e9;
    let (lib, own) = (libtorch.least, path.least);
    let engine = train_engine(&spec);
    let name = if engine == "libtorch" { "(libtorch)".into() } else { format!("({engine})") };
    vec![
        path.row(
            format!("train: 2 hidden layers, one epoch {name}"),
            format!(
                "12 → 256 → 256 → 8, {}k rows, batch 512; {:.2}× libtorch's speed (best epochs; {:.2}× by medians); \
                 {:.1} GFLOP/s{}",
                scale.samples / 1000,
                lib / own,
                libtorch.median / path.median,
                gflops(own),
                of_peak(gflops(own), peak)
            ),
        ),
        libtorch.row(
            "train: 2 hidden layers, one epoch, libtorch".into(),
            format!("autograd baseline; {:.1} GFLOP/s{}", gflops(lib), of_peak(gflops(lib), peak)),
        ),
    ]
}

/// NEMPC over two hidden layers: 20 tanh study models of 128 in lock-step at the study's settings, and one ReLU
/// model of 512 at the paper's; each on the path its rollout takes and on libtorch.
fn nempc_rows(scale: &Scale, peak: Option<f64>) -> Vec<Measurement> {
    let study = Case {
        label: "20 in lock-step",
        hidden: 128,
        activation: Activation::Tanh,
        members: LOCK_STEP_MEMBERS,
        settings: scale.lock_step,
    };
    let paper =
        Case { label: "paper step", hidden: 512, activation: Activation::Relu, members: 1, settings: scale.paper };
    [study, paper].iter().flat_map(|case| case.rows(peak)).collect()
}

/// One NEMPC comparison: `members` copies of a grub model with two hidden layers of `hidden`, controlled together.
struct Case {
    label: &'static str,
    hidden: usize,
    activation: Activation,
    members: usize,
    settings: Settings,
}

impl Case {
    /// The row on the rollout's own path and the libtorch row, each path timed in a turn of its own (OpenMP's
    /// workers spin for a while after libtorch's ops, on the cores a fused step right after them would need).
    fn rows(&self, peak: Option<f64>) -> [Measurement; 2] {
        let spec = TrainSpec {
            hidden_nodes: self.hidden,
            extra_hidden_layers: 1,
            activation: self.activation,
            loss: LossMetric::SmoothL1,
            epochs: self.settings.model_epochs,
            ..Default::default()
        };
        let model = grub_model(&spec);
        let plant = Grub::default();
        let mut control = ControlSpec::default();
        let s = self.settings;
        (control.nempc.population, control.nempc.parents, control.nempc.strangers, control.nempc.horizon) =
            (s.population, s.parents, s.strangers, s.horizon);
        let layout = crate::plant::Robot::of(&plant);
        let states = control.state_indices(&layout).expect("grub angles");
        let reference =
            Reference::new(&control.reference, &layout, &states, std::path::Path::new(".")).expect("default reference");
        let seeds: Vec<u64> = (0..self.members as u64).collect();
        let rollout = |kernel| {
            let copies = LearnedModel::new(
                model.network.select(&vec![0; self.members]),
                vec![model.cards[0].clone(); self.members],
            )
            .expect("copies build");
            LearnedRollout::with(copies, kernel, RolloutPrecision::F32)
        };
        let controller = |rollout: LearnedRollout| {
            Nempc::new(Box::new(rollout), &control, plant.bounds(), &states, &seeds).expect("valid NEMPC settings")
        };
        let fused = rollout(RolloutKernel::Auto);
        let path = fused.path_name();
        let (x, mid) = (plant.default_state(), plant.bounds().u_mid());
        let time =
            |rollout: LearnedRollout| time_groups(&mut [vec![controller(rollout)]], s.steps, &x, &mid, &reference)[0];
        let lib = time(rollout(RolloutKernel::Libtorch));
        let own = time(fused);
        let alone = self.rollouts_alone(&rollout, &plant);
        // 2 FLOP per multiply-add of every layer, for each candidate, horizon step and generation of every trial.
        let macs = model.network.macs_per_sample() as f64;
        let flop = 2.0 * macs * (s.population * s.horizon * control.nempc.generations * self.members) as f64;
        let gflops = |secs: f64| flop / secs / 1e9;
        let shape = format!("12 → {h} → {h} → 8 {:?}", self.activation, h = self.hidden).to_lowercase();
        let row = |name: String, (median_s, min_s): (f64, f64), note: String| Measurement {
            name,
            median_s,
            min_s,
            runs: s.steps,
            note,
        };
        [
            row(
                format!("nempc: 2 hidden layers, {} ({path})", self.label),
                own,
                format!(
                    "{shape}, P = {}, H = {}; {:.2}× libtorch's speed; {:.1} GFLOP/s{}; the rollout alone {:.2}× \
                     libtorch's ({:.1} ms against {:.1} ms a call, the least)",
                    s.population,
                    s.horizon,
                    lib.0 / own.0,
                    gflops(own.0),
                    of_peak(gflops(own.0), peak),
                    alone[0] / alone[1],
                    alone[1] * 1e3,
                    alone[0] * 1e3,
                ),
            ),
            row(
                format!("nempc: 2 hidden layers, {}, libtorch", self.label),
                lib,
                format!(
                    "{:.1} GFLOP/s{} (of {:.2} GFLOP per step)",
                    gflops(lib.0),
                    of_peak(gflops(lib.0), peak),
                    flop / 1e9
                ),
            ),
        ]
    }

    /// The least seconds of one rollout call as NEMPC's cost evaluation makes it (one knot: a command held over the
    /// horizon, for every candidate of every member), libtorch's then the fused kernel's, each in a turn of its
    /// own: the rows' step times less the controller's own work (drawing, breeding and the costs, the same on both).
    fn rollouts_alone(&self, rollout: &dyn Fn(RolloutKernel) -> LearnedRollout, plant: &Grub) -> [f64; 2] {
        let s = self.settings;
        let (e, p, h) = (self.members as i64, s.population as i64, s.horizon as i64);
        let bounds = plant.bounds();
        let nu = bounds.u_min.len();
        let mut rng = Rng::new(7);
        let commands: Vec<f32> = (0..e * p)
            .flat_map(|_| (0..nu).map(|i| rng.range(bounds.u_min[i], bounds.u_max[i]) as f32).collect::<Vec<_>>())
            .collect();
        let u = Tensor::from_slice(&commands).view([e, p, 1, nu as i64]).expand([e, p, h, nu as i64], false);
        let x: Vec<f32> = plant.default_state().iter().map(|&v| v as f32).collect();
        let x0 = Tensor::from_slice(&x).view([1, 1, -1]).expand([e, p, x.len() as i64], false);
        [RolloutKernel::Libtorch, RolloutKernel::Auto].map(|kernel| {
            let model = rollout(kernel);
            let time = || time_runs(s.steps * 3, || drop(std::hint::black_box(model.rollout(&x0, &u)))).1;
            // As the controller calls it: a kernel with threads of its own runs with libtorch's small ops on one
            // thread, whose OpenMP workers would otherwise spin on the kernel's cores.
            if model.runs_own_threads() {
                with_libtorch_on_one_thread(time)
            } else {
                time()
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paths a row's name may give, the kernels' and libtorch.
    const PATHS: [&str; 5] = ["avx512", "avx2", "neon", "portable", "libtorch"];

    /// The path in `name` where it reads `prefix` PATH `suffix`, with PATH one of `PATHS`.
    fn path_in<'a>(name: &'a str, prefix: &str, suffix: &str) -> Option<&'a str> {
        let path = name.strip_prefix(prefix)?.strip_suffix(suffix)?;
        PATHS.contains(&path).then_some(path)
    }

    /// N of the note's `N× libtorch's speed`, where N has two decimals.
    fn speed(note: &str) -> Option<f64> {
        let n = note.split("× libtorch's speed").next()?.rsplit(' ').next()?;
        (n.split_once('.')?.1.len() == 2).then(|| n.parse().ok()).flatten()
    }

    /// Small sizes of every row, so that the test times what the bench times in a second or two.
    fn tiny() -> Scale {
        let settings = Settings { population: 20, parents: 8, strangers: 4, horizon: 3, steps: 1, model_epochs: 0 };
        Scale { samples: 2_000, epochs: 1, rounds: 1, lock_step: settings, paper: settings }
    }

    #[test]
    fn the_rows_carry_the_names_scripts_read_and_rate_against_libtorch() {
        let scale = tiny();
        let mut rows = train_rows(&scale, Some(1000.0));
        rows.extend(nempc_rows(&scale, Some(1000.0)));
        let names: Vec<&str> = rows.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names.len(), 6, "{names:?}");
        // The training row names the kernel's path as training_kernel_path reports it, or libtorch.
        let expected = crate::model::training_kernel_path(&training(scale.epochs), 12, 8)
            .map_or("libtorch".into(), |p| p.to_string());
        let trained = path_in(names[0], "train: 2 hidden layers, one epoch (", " kernel)")
            .or_else(|| path_in(names[0], "train: 2 hidden layers, one epoch (", ")").filter(|p| *p == "libtorch"));
        assert_eq!(trained, Some(expected.as_str()), "{names:?}");
        assert_eq!(names[1], "train: 2 hidden layers, one epoch, libtorch");
        for (row, label) in [(2, "20 in lock-step"), (4, "paper step")] {
            let prefix = format!("nempc: 2 hidden layers, {label} (");
            assert!(path_in(names[row], &prefix, ")").is_some(), "{}", names[row]);
            assert_eq!(names[row + 1], format!("nempc: 2 hidden layers, {label}, libtorch"));
        }
        for r in &rows {
            assert!(r.median_s.is_finite() && r.median_s > 0.0 && r.min_s <= r.median_s, "{r:?}");
            assert!(r.note.contains("% of the "), "no share of the peak: {r:?}");
        }
        for r in [&rows[0], &rows[2], &rows[4]] {
            let n = speed(&r.note).unwrap_or_else(|| panic!("no `N× libtorch's speed`: {}", r.note));
            assert!(n.is_finite() && n > 0.0, "{}", r.note);
        }
    }

    #[test]
    fn a_speed_needs_its_two_decimals() {
        assert_eq!(speed("12 → 8; 2.25× libtorch's speed; 3 GFLOP/s"), Some(2.25));
        assert_eq!(speed("2.5× libtorch's speed"), None);
        assert_eq!(speed("no ratio here"), None);
        assert_eq!(path_in("nempc: x (avx2)", "nempc: x (", ")"), Some("avx2"));
        assert_eq!(path_in("nempc: x (sse2)", "nempc: x (", ")"), None);
    }
}
