//! A training, as one request: the data, the options, one member per seed and the device, with what may vary
//! (each member's learning rate, the engine, the models fine-tuning starts from). It checks what it was given, picks
//! the engine, and trains the members in groups whose activations fit the CPU's caches.

use tch::{Device, Tensor};

use super::cpu_kernel;
use super::group::{train_group, Members};
use super::outcome::{EpochReport, Trained, TrainingPath};
use crate::data::Dataset;
use crate::model::error::ModelError;
use crate::model::network::{layer_sizes, Network};
use crate::spec::TrainSpec;

/// What computes a training step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engine {
    /// moldy's CPU kernel where `cpu_kernel::usable` takes the network (on the CPU, unless
    /// `MOLDY_TRAIN_KERNEL=libtorch`), else libtorch. `Trained::path` says which.
    Auto,
    /// libtorch with autograd, always (the baseline the benchmark compares with).
    Libtorch,
}

/// Activation memory one group of members may use per layer: beyond the CPU's caches, a wider batch turns compute
/// into memory traffic (and, past glibc's 32 MB mmap threshold, into page faults on every step).
const GROUP_BYTES: usize = 8 << 20;

/// One member per seed on `dataset` with the options of `spec`, on `device`: every member with its own
/// initialization, data order, optimizer state, learning-rate schedule, best-epoch weights and divergence handling,
/// all in one batched network. Built with `new`, varied with the other methods, run with `run`.
#[derive(Clone, Copy)]
pub struct Training<'a> {
    dataset: &'a Dataset,
    spec: &'a TrainSpec,
    seeds: &'a [u64],
    device: Device,
    learning_rates: Option<&'a [f64]>,
    engine: Engine,
    start: Option<&'a Network>,
}

impl<'a> Training<'a> {
    /// Every member at `spec.learning_rate`, from a random initialization, on the engine `Engine::Auto` picks.
    pub fn new(dataset: &'a Dataset, spec: &'a TrainSpec, seeds: &'a [u64], device: Device) -> Self {
        Self { dataset, spec, seeds, device, learning_rates: None, engine: Engine::Auto, start: None }
    }

    /// Member k starts from its own learning rate `rates[k]` (`spec.learning_rate` is not used): how tuning trials
    /// that share an architecture train as one ensemble. Member k equals a lone training with `learning_rate:
    /// rates[k]` and seed `seeds[k]`.
    pub fn learning_rates(self, rates: &'a [f64]) -> Self {
        Self { learning_rates: Some(rates), ..self }
    }

    /// The engine chosen by the caller.
    pub fn engine(self, engine: Engine) -> Self {
        Self { engine, ..self }
    }

    /// Member k starts from member k (cycling) of `start` instead of a random initialization: fine-tuning. `start`
    /// must have this spec's layer sizes and activation.
    pub fn start_from(self, start: &'a Network) -> Self {
        Self { start: Some(start), ..self }
    }

    /// Trains. After every epoch `observer` sees each active member's record and returns which members to stop
    /// (true = stop), which is how ASHA prunes trials. Members are trained in groups whose activations fit
    /// `GROUP_BYTES` on the CPU; members are independent, so the grouping changes nothing but speed.
    pub fn run(&self, observer: &mut dyn FnMut(&EpochReport) -> Vec<bool>) -> Result<Trained, ModelError> {
        let start = self.start.map(|s| self.members_of(s)).transpose()?;
        let uniform;
        let rates = match self.learning_rates {
            Some(rates) => rates,
            None => {
                uniform = vec![self.spec.learning_rate; self.seeds.len()];
                &uniform
            }
        };
        if rates.len() != self.seeds.len() {
            return Err(ModelError::Config {
                field: "train.learning_rate",
                reason: format!("{} learning rates for {} members", rates.len(), self.seeds.len()),
            });
        }
        let (inputs, outputs) = self.widths();
        let isa = match self.engine {
            Engine::Auto => cpu_kernel::usable(self.spec, self.device, inputs, outputs),
            Engine::Libtorch => None,
        };
        let members = Members {
            dataset: self.dataset,
            spec: self.spec,
            seeds: self.seeds,
            rates,
            device: self.device,
            isa,
            start: start.as_ref(),
        };
        in_groups(&members, self.group_size(), observer)
    }

    /// The network's input and output widths.
    fn widths(&self) -> (usize, usize) {
        (self.dataset.normalizers.inputs.scale.len(), self.dataset.normalizers.targets.scale.len())
    }

    /// Member k's start: member k (cycling) of `start`, on this training's device, once `start` is checked to fit.
    fn members_of(&self, start: &Network) -> Result<Network, ModelError> {
        let (inputs, outputs) = self.widths();
        let spec = self.spec;
        let sizes = layer_sizes(inputs, spec.hidden_nodes, spec.extra_hidden_layers, outputs);
        if start.sizes != sizes || start.activation != spec.activation || start.members() == 0 {
            return Err(ModelError::Config {
                field: "train.start_from",
                reason: format!(
                    "the models to start from are {:?} {:?}, this training is {sizes:?} {:?}",
                    start.sizes, start.activation, spec.activation
                ),
            });
        }
        let each: Vec<usize> = (0..self.seeds.len()).map(|k| k % start.members()).collect();
        Ok(start.select(&each).to_device(self.device))
    }

    /// How many members train together: on the CPU, as many as `GROUP_BYTES` of one layer's activations hold.
    fn group_size(&self) -> usize {
        let width = self.spec.hidden_nodes.max(1);
        let per_member = self.spec.batch_size.max(1) * width * 4;
        if self.device == Device::Cpu {
            (GROUP_BYTES / per_member).clamp(1, self.seeds.len().max(1))
        } else {
            self.seeds.len().max(1)
        }
    }
}

/// `Training::new(dataset, spec, seeds, device).run(observer)`: the common case.
pub fn train(
    dataset: &Dataset,
    spec: &TrainSpec,
    seeds: &[u64],
    device: Device,
    observer: &mut dyn FnMut(&EpochReport) -> Vec<bool>,
) -> Result<Trained, ModelError> {
    Training::new(dataset, spec, seeds, device).run(observer)
}

/// Trains `m` in groups of `group` members, one after another, and joins them into one ensemble, marked with the
/// path that trained it.
fn in_groups(
    m: &Members,
    group: usize,
    observer: &mut dyn FnMut(&EpochReport) -> Vec<bool>,
) -> Result<Trained, ModelError> {
    let path = TrainingPath::of(m.isa, m.device);
    if m.seeds.len() <= group {
        return train_group(m, observer).map(|t| Trained { path, ..t });
    }
    let mut parts = Vec::new();
    for (g, chunk) in m.seeds.chunks(group).enumerate() {
        let offset = g * group;
        let total = m.seeds.len();
        // The observer sees member indices of the whole run.
        let mut relay = |r: &EpochReport| {
            let mut records = vec![None; total];
            records[offset..offset + r.records.len()].clone_from_slice(r.records);
            let stop = observer(&EpochReport {
                epoch: r.epoch,
                records: &records,
                network: r.network,
                first: offset + r.first,
            });
            (0..r.records.len()).map(|k| stop.get(offset + k).copied().unwrap_or(false)).collect()
        };
        let chunk_start = m.start.map(|s| s.narrow(offset, chunk.len()));
        let part =
            Members { seeds: chunk, rates: &m.rates[offset..offset + chunk.len()], start: chunk_start.as_ref(), ..*m };
        parts.push(train_group(&part, &mut relay)?);
    }
    Ok(join(parts, path))
}

/// One ensemble of the groups' members, in order, trained on `path`.
fn join(parts: Vec<Trained>, path: TrainingPath) -> Trained {
    let first = &parts[0].network;
    let (sizes, activation, dropout) = (first.sizes.clone(), first.activation, first.dropout);
    let cat = |pick: &dyn Fn(&Network) -> &Vec<Tensor>, i: usize| {
        Tensor::cat(&parts.iter().map(|p| pick(&p.network)[i].shallow_clone()).collect::<Vec<_>>(), 0)
    };
    let layers = sizes.len() - 1;
    let weights = (0..layers).map(|i| cat(&|n: &Network| &n.weights, i)).collect();
    let biases = (0..layers).map(|i| cat(&|n: &Network| &n.biases, i)).collect();
    let members = parts.into_iter().flat_map(|p| p.members).collect();
    Trained { network: Network::from_tensors(sizes, activation, dropout, weights, biases), members, path }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::MemberEnd;
    use crate::spec::{Activation, ExperimentSpec, LossMetric, OptimizerKind, SpecSource};
    use moldy_kernels::isa::testing::skipped;
    use moldy_kernels::SimdPath;
    use std::path::Path;

    fn dataset(samples: usize) -> Dataset {
        let text =
            format!("name: t\nplant: {{kind: pendulum}}\ndata: {{source: simulate, samples: {samples}, dt: 0.02}}\n");
        let spec: ExperimentSpec = SpecSource::from_text(Path::new("t.yaml"), text).load().unwrap();
        let dir = crate::test_dir::TempDir::new("trainer");
        crate::data::prepare(&spec, Path::new("."), &dir.0).unwrap().dataset
    }

    fn spec(epochs: usize) -> TrainSpec {
        TrainSpec { hidden_nodes: 32, epochs, batch_size: 64, loss: LossMetric::SmoothL1, ..Default::default() }
    }

    fn flat(net: &Network, member: i64) -> Vec<f32> {
        net.weights
            .iter()
            .chain(&net.biases)
            .flat_map(|t| Vec::<f32>::try_from(&t.get(member).flatten(0, -1)).unwrap())
            .collect()
    }

    fn no_stop(_: &EpochReport) -> Vec<bool> {
        Vec::new()
    }

    /// The members of a CPU training of `seeds` at `rates` on `isa` (None: libtorch).
    fn members<'a>(
        d: &'a Dataset,
        s: &'a TrainSpec,
        seeds: &'a [u64],
        rates: &'a [f64],
        isa: Option<SimdPath>,
    ) -> Members<'a> {
        Members { dataset: d, spec: s, seeds, rates, device: Device::Cpu, isa, start: None }
    }

    #[test]
    fn fine_tuning_starts_every_member_from_the_given_models() {
        let d = dataset(400);
        let s = spec(1);
        let first = train(&d, &s, &[1, 2], Device::Cpu, &mut no_stop).unwrap();
        let weights = |n: &Network, k: usize| Vec::<f32>::try_from(&n.weights[0].get(k as i64).flatten(0, -1)).unwrap();
        // A learning rate too small to move anything: three members start (and stay) where the two models are,
        // member 2 cycling back to model 0.
        let still = TrainSpec { learning_rate: 1e-30, optimizer: OptimizerKind::Sgd, ..s.clone() };
        let tuned =
            Training::new(&d, &still, &[7, 8, 9], Device::Cpu).start_from(&first.network).run(&mut no_stop).unwrap();
        assert_eq!(weights(&tuned.network, 0), weights(&first.network, 0));
        assert_eq!(weights(&tuned.network, 1), weights(&first.network, 1));
        assert_eq!(weights(&tuned.network, 2), weights(&first.network, 0));
        // With a real rate it learns on from there, not from a fresh initialization.
        let moved = Training::new(&d, &s, &[7], Device::Cpu).start_from(&first.network).run(&mut no_stop).unwrap();
        let (w0, w1) = (weights(&first.network, 0), weights(&moved.network, 0));
        assert_ne!(w0, w1);
        let change: f32 = w0.iter().zip(&w1).map(|(a, b)| (a - b).abs()).sum::<f32>() / w0.len() as f32;
        let fresh = train(&d, &s, &[7], Device::Cpu, &mut no_stop).unwrap();
        let apart: f32 =
            w0.iter().zip(&weights(&fresh.network, 0)).map(|(a, b)| (a - b).abs()).sum::<f32>() / w0.len() as f32;
        assert!(change < apart / 5.0, "fine-tuning moved the weights {change}, a fresh model is {apart} away");
        // Other sizes are refused.
        let wide = TrainSpec { hidden_nodes: 64, ..s };
        let Err(err) = Training::new(&d, &wide, &[7], Device::Cpu).start_from(&first.network).run(&mut no_stop) else {
            panic!("other sizes must be refused")
        };
        let err = err.to_string();
        assert!(err.contains("train.start_from") && err.contains("[3, 64, 2]"), "{err}");
    }

    #[test]
    fn member_k_of_a_batched_run_matches_a_lone_run_with_seed_k() {
        let d = dataset(600);
        let s = spec(3);
        let batched = train(&d, &s, &[3, 4, 5], Device::Cpu, &mut no_stop).unwrap();
        let lone = train(&d, &s, &[4], Device::Cpu, &mut no_stop).unwrap();
        let (a, b) = (flat(&batched.network, 1), flat(&lone.network, 0));
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "member 1 differs from the lone seed-4 run by {worst}");
        for (r1, r2) in batched.members[1].curve.iter().zip(&lone.members[0].curve) {
            assert!((r1.val_loss - r2.val_loss).abs() < 1e-6 * r2.val_loss.abs().max(1.0));
        }
        assert_ne!(flat(&batched.network, 0), flat(&batched.network, 1), "different seeds, different members");
    }

    #[test]
    fn dropout_masks_are_each_members_own_and_other_threads_do_not_change_them() {
        let d = dataset(600);
        let s = TrainSpec { dropout: 0.3, extra_hidden_layers: 1, ..spec(3) };
        let run = |seeds: &[u64]| train(&d, &s, seeds, Device::Cpu, &mut no_stop).unwrap();
        let batched = run(&[3, 4, 5]);
        let lone = run(&[4]);
        let (a, b) = (flat(&batched.network, 1), flat(&lone.network, 0));
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "member 1 differs from the lone seed-4 run by {worst}");
        // Two trainings at once draw their masks from the one libtorch generator; each still gets its own numbers.
        let (x, y) = std::thread::scope(|scope| {
            let x = scope.spawn(|| run(&[4]));
            let y = scope.spawn(|| run(&[3, 4, 5]));
            (x.join().unwrap(), y.join().unwrap())
        });
        assert_eq!(flat(&x.network, 0), b);
        assert_eq!(flat(&y.network, 1), a);
        // Dropout is on: the same seed without it trains another model.
        let plain = train(&d, &TrainSpec { dropout: 0.0, ..s.clone() }, &[4], Device::Cpu, &mut no_stop).unwrap();
        assert_ne!(flat(&plain.network, 0), b);
    }

    #[test]
    fn members_with_their_own_learning_rates_match_lone_runs_with_those_rates() {
        let d = dataset(600);
        let s = spec(3);
        let rates = [3e-3, 1e-3, 3e-4];
        for engine in [Engine::Auto, Engine::Libtorch] {
            let shared = Training::new(&d, &s, &[7, 7, 8], Device::Cpu)
                .learning_rates(&rates)
                .engine(engine)
                .run(&mut no_stop)
                .unwrap();
            for (k, (&seed, &lr)) in [7u64, 7, 8].iter().zip(&rates).enumerate() {
                let alone = TrainSpec { learning_rate: lr, ..s.clone() };
                let lone = Training::new(&d, &alone, &[seed], Device::Cpu).engine(engine).run(&mut no_stop).unwrap();
                let (a, b) = (flat(&shared.network, k as i64), flat(&lone.network, 0));
                let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
                assert!(worst < 1e-5, "{engine:?} member {k} (lr {lr}) differs from its lone run by {worst}");
            }
            // The same seed with another rate is another model.
            assert_ne!(flat(&shared.network, 0), flat(&shared.network, 1));
        }
        let one_rate = Training::new(&d, &s, &[1, 2], Device::Cpu).learning_rates(&[1e-3]).run(&mut no_stop);
        let Err(err) = one_rate else { panic!("one rate for two members must be refused") };
        assert!(err.to_string().contains("1 learning rates for 2 members"), "{err}");
    }

    /// The engines this machine can train with: libtorch always, and the shallow kernel on every SIMD path this
    /// machine has (a loud skip of `test`'s kernel half where the switch is off).
    fn engines(test: &str) -> Vec<Option<SimdPath>> {
        if std::env::var("MOLDY_TRAIN_KERNEL").as_deref() == Ok("libtorch") {
            skipped(test, "MOLDY_TRAIN_KERNEL=libtorch turns the kernel off");
            return vec![None];
        }
        let kernel = cpu_kernel::usable(&spec(1), Device::Cpu, 3, 2);
        assert!(kernel.is_some(), "the kernel refused the shape");
        std::iter::once(None).chain(moldy_kernels::testing::paths(test).into_iter().map(Some)).collect()
    }

    #[test]
    fn training_in_groups_changes_nothing_but_speed() {
        let d = dataset(400);
        let s = spec(3);
        for isa in engines("train::request::training_in_groups_changes_nothing_but_speed (kernel half)") {
            let rates = [s.learning_rate; 3];
            let run = members(&d, &s, &[3, 4, 5], &rates, isa);
            let whole = in_groups(&run, 3, &mut no_stop).unwrap();
            let mut seen = Vec::new();
            let mut watch = |r: &EpochReport| {
                seen.push((r.epoch, r.records.iter().map(Option::is_some).collect::<Vec<_>>()));
                vec![false, false, r.epoch == 0]
            };
            let split = in_groups(&run, 2, &mut watch).unwrap();
            for k in 0..2 {
                assert_eq!(flat(&whole.network, k), flat(&split.network, k), "member {k}, kernel {}", isa.is_some());
            }
            // The observer saw whole-run indices: group 2 holds only member 2, which it stopped after epoch 0.
            assert_eq!(seen.last().unwrap(), &(0, vec![false, false, true]));
            assert_eq!(split.members[2].end, MemberEnd::Stopped { epoch: 0 });
            assert_eq!(split.members.len(), 3);
        }
    }

    #[test]
    fn the_cpu_kernels_train_like_the_libtorch_path() {
        let d = dataset(500);
        let engines = engines("train::request::the_cpu_kernels_train_like_the_libtorch_path");
        for isa in engines.into_iter().flatten() {
            the_kernel_trains_like_libtorch(&d, isa);
        }
    }

    /// One hidden layer (the shallow kernel), then two to three with and without dropout (the dense kernel), at
    /// widths that are no multiple of a lane count.
    fn the_kernel_trains_like_libtorch(d: &Dataset, isa: SimdPath) {
        let cases = [
            (LossMetric::SmoothL1, Activation::Relu, 40, 0, 0.0),
            (LossMetric::Cosine, Activation::Tanh, 40, 0, 0.0),
            (LossMetric::Mse, Activation::Sigmoid, 23, 1, 0.0),
            (LossMetric::Mae, Activation::LeakyRelu, 17, 2, 0.2),
        ];
        for (loss, activation, hidden_nodes, extra_hidden_layers, dropout) in cases {
            let s = TrainSpec { loss, activation, hidden_nodes, extra_hidden_layers, dropout, ..spec(3) };
            let rates = [s.learning_rate; 2];
            let a = in_groups(&members(d, &s, &[3, 4], &rates, Some(isa)), 2, &mut no_stop).unwrap();
            let b = in_groups(&members(d, &s, &[3, 4], &rates, None), 2, &mut no_stop).unwrap();
            // MAE's gradient is the residual's sign: a residual within rounding of zero can take either sign on
            // the two paths (libtorch's reductions follow its thread count, which other tests change), and each
            // such flip moves a weight by about a learning-rate step. The other losses are smooth.
            let (w_tol, c_tol) = if loss == LossMetric::Mae { (1e-2, 1e-3) } else { (1e-3, 1e-4) };
            for k in 0..2 {
                let (wa, wb) = (flat(&a.network, k), flat(&b.network, k));
                let worst = wa.iter().zip(&wb).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
                let what = format!("{isa} {loss:?}/{activation:?} {:?} dropout {dropout}", a.network.sizes);
                assert!(worst < w_tol, "{what} member {k}: weights differ by {worst}");
                for (ra, rb) in a.members[k as usize].curve.iter().zip(&b.members[k as usize].curve) {
                    let tol = c_tol * rb.val_loss.abs().max(1.0);
                    assert!((ra.val_loss - rb.val_loss).abs() < tol, "{ra:?} vs {rb:?}");
                    assert!((ra.train_loss - rb.train_loss).abs() < tol, "{ra:?} vs {rb:?}");
                }
            }
        }
    }

    #[test]
    fn twenty_seeds_of_two_hidden_layers_validate_alike_on_the_kernel_and_on_libtorch() {
        let d = dataset(400);
        let s = TrainSpec { hidden_nodes: 24, extra_hidden_layers: 1, ..spec(2) };
        let test = "train::request::twenty_seeds_of_two_hidden_layers_validate_alike";
        if engines(test).len() < 2 {
            return;
        }
        let seeds: Vec<u64> = (0..20).collect();
        let run = |engine| Training::new(&d, &s, &seeds, Device::Cpu).engine(engine).run(&mut no_stop).unwrap();
        let (kernel, libtorch) = (run(Engine::Auto), run(Engine::Libtorch));
        assert_eq!(kernel.path.to_string(), format!("{} kernel", SimdPath::best().name()));
        for (k, (a, b)) in kernel.members.iter().zip(&libtorch.members).enumerate() {
            assert_eq!(a.curve.len(), 2);
            for (ra, rb) in a.curve.iter().zip(&b.curve) {
                let tol = 1e-4 * rb.val_loss.abs().max(1e-2);
                assert!((ra.val_loss - rb.val_loss).abs() < tol, "seed {k}: {ra:?} vs {rb:?}");
            }
        }
    }

    #[test]
    fn a_training_says_which_path_trained_it_whole_or_in_groups() {
        let d = dataset(300);
        let s = spec(1);
        let forced = std::env::var("MOLDY_TRAIN_KERNEL").as_deref() == Ok("libtorch");
        // One hidden layer on the CPU is the shallow kernel's, on the widest path this process may use.
        let auto = train(&d, &s, &[1, 2], Device::Cpu, &mut no_stop).unwrap();
        let expected = if forced { "libtorch".to_string() } else { format!("{} kernel", SimdPath::best().name()) };
        assert_eq!(auto.path.to_string(), expected);
        assert_eq!(auto.path.libtorch_on_cpu(), forced);
        let baseline = Training::new(&d, &s, &[1], Device::Cpu).engine(Engine::Libtorch).run(&mut no_stop).unwrap();
        assert_eq!(baseline.path.to_string(), "libtorch");
        assert!(baseline.path.libtorch_on_cpu());
        // Members trained in groups (one each here) join into an ensemble that keeps the path.
        let rates = [s.learning_rate; 2];
        for isa in [None, Some(SimdPath::best())] {
            let joined = in_groups(&members(&d, &s, &[1, 2], &rates, isa), 1, &mut no_stop).unwrap();
            let name = isa.map_or("libtorch".to_string(), |p| format!("{} kernel", p.name()));
            assert_eq!((joined.members.len(), joined.path.to_string()), (2, name));
        }
    }

    #[test]
    fn same_seed_gives_identical_weights_and_training_learns() {
        let d = dataset(600);
        let s = spec(15);
        let a = train(&d, &s, &[7], Device::Cpu, &mut no_stop).unwrap();
        let b = train(&d, &s, &[7], Device::Cpu, &mut no_stop).unwrap();
        assert_eq!(flat(&a.network, 0), flat(&b.network, 0));
        let curve = &a.members[0].curve;
        assert_eq!(curve.len(), 15);
        let best = a.members[0].best_val_loss;
        assert!(best < 0.5 * curve[0].val_loss, "validation loss {} → {best}", curve[0].val_loss);
        // The kept weights are those of the best epoch.
        let e = a.members[0].best_epoch.unwrap();
        assert_eq!(curve[e].val_loss, best);
        assert!(curve.iter().all(|r| r.val_loss >= best));
    }

    #[test]
    fn divergence_is_recorded_and_the_observer_stops_members_one_by_one() {
        let d = dataset(300);
        let s = TrainSpec { optimizer: OptimizerKind::Sgd, learning_rate: 1e12, ..spec(5) };
        let t = train(&d, &s, &[1, 2], Device::Cpu, &mut no_stop).unwrap();
        for m in &t.members {
            assert!(matches!(m.end, MemberEnd::Diverged { .. }), "{:?}", m.end);
        }
        // The observer can stop one member; the other carries on to the end.
        let s = spec(4);
        let mut stop_first = |r: &EpochReport| vec![r.epoch == 1, false];
        let t = train(&d, &s, &[1, 2], Device::Cpu, &mut stop_first).unwrap();
        assert_eq!(t.members[0].end, MemberEnd::Stopped { epoch: 1 });
        assert_eq!(t.members[0].curve.len(), 2);
        assert_eq!(t.members[1].end, MemberEnd::Finished);
        assert_eq!(t.members[1].curve.len(), 4);
    }
}
