//! `LearnedRollout`: a trained `LearnedModel` as NEMPC's model, one member per trial, on the model's device —
//! libtorch for every architecture and device, and the fused CPU kernel where the network has its shape.

use tch::{Device, Kind, Tensor};

use moldy_kernels::isa::Avx512Fp16;
use moldy_kernels::rollout::{FusedMlp, FusedParts, Precision};
use moldy_kernels::SimdPath;

use crate::control::rollout::{stepwise_rollout, RolloutModel};
use crate::model::LearnedModel;
use crate::spec::{Activation, RolloutPrecision, Target};

/// How the rollout is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RolloutKernel {
    /// The fused CPU kernel when it applies (CPU device, on the widest SIMD path — AVX-512, AVX2 + FMA, NEON or
    /// portable — or AVX512-FP16 for `RolloutPrecision::F16`; at most 8 states and 8 commands; one hidden layer or,
    /// in fp32, any number of at most `moldy_kernels::rollout::MAX_WIDTH` units each), libtorch otherwise.
    Auto,
    /// Always libtorch, one batched forward pass per horizon step.
    Libtorch,
}

/// The learned model with the rollout path chosen once at construction.
pub struct LearnedRollout {
    model: LearnedModel,
    precision: RolloutPrecision,
    fused: Option<FusedMlp>,
    half: Option<HalfNet>,
    /// On the CPU's libtorch path: the members in groups of the size the cache takes at the last population seen,
    /// each group rolled out on its own (see `CPU_ACTIVATION_BUDGET`).
    groups: std::sync::Mutex<Option<(usize, Vec<LearnedRollout>)>>,
}

thread_local! {
    /// The threads this thread's fused rollouts may use while libtorch's ops are held to one thread.
    static ROLLOUT_THREADS: std::cell::Cell<Option<usize>> = const { std::cell::Cell::new(None) };
}

/// Runs `f` with this thread's libtorch ops on one thread, while fused rollouts inside it keep the threads
/// libtorch had. After a parallel op, OpenMP's workers spin for a while before they sleep; a fused rollout right
/// after small ops would share its cores with them and run at a fraction of its speed (`moldy bench nempc`
/// measures the step).
pub(crate) fn with_libtorch_on_one_thread<R>(f: impl FnOnce() -> R) -> R {
    let threads = tch::get_num_threads().max(1);
    // Nested, the outer call's budget holds.
    let budget = ROLLOUT_THREADS.get().unwrap_or(threads as usize);
    let outer = ROLLOUT_THREADS.replace(Some(budget));
    tch::set_num_threads(1);
    let result = f();
    tch::set_num_threads(threads);
    ROLLOUT_THREADS.set(outer);
    result
}

/// Bytes of one layer's activations the CPU's libtorch path should keep per forward pass: an ensemble's `[E, P,
/// hidden]` activations beyond this spill out of the caches, and twenty trials in one batched pass then cost more
/// than twenty lone ones.
const CPU_ACTIVATION_BUDGET: usize = 4 << 20;

/// The network's parameters in bf16 or fp16 and the normalization as f32 device tensors, for the libtorch path in
/// reduced precision.
struct HalfNet {
    kind: Kind,
    weights: Vec<Tensor>,
    biases: Vec<Tensor>,
    in_offset: Tensor,
    in_scale: Tensor,
    out_offset: Tensor,
    out_scale: Tensor,
    u_min: Tensor,
    u_max: Tensor,
}

impl LearnedRollout {
    /// The fastest path for `model` at the precision a spec asks for.
    pub fn for_spec(model: LearnedModel, precision: RolloutPrecision) -> Self {
        Self::with(model, RolloutKernel::Auto, precision)
    }

    /// The fastest exact-precision path for `model`.
    pub fn new(model: LearnedModel) -> Self {
        Self::with(model, RolloutKernel::Auto, RolloutPrecision::F32)
    }

    pub fn with(model: LearnedModel, kernel: RolloutKernel, precision: RolloutPrecision) -> Self {
        let fused = match (kernel, precision) {
            (RolloutKernel::Auto, RolloutPrecision::F32) => fused_for(&model, Precision::F32(SimdPath::best())),
            (RolloutKernel::Auto, RolloutPrecision::F16) => {
                Avx512Fp16::detect().and_then(|t| fused_for(&model, Precision::Half(t)))
            }
            _ => None,
        };
        let half = match precision {
            RolloutPrecision::F32 => None,
            _ if fused.is_some() => None,
            RolloutPrecision::Bf16 => Some(HalfNet::new(&model, Kind::BFloat16)),
            RolloutPrecision::F16 => Some(HalfNet::new(&model, Kind::Half)),
        };
        Self { model, precision, fused, half, groups: std::sync::Mutex::new(None) }
    }

    /// Members per libtorch pass on the CPU for `population` candidates each: as many as keep one layer's
    /// activations within the budget (at least one).
    fn group_size(&self, population: usize) -> usize {
        let widest = self.model.network.sizes.iter().copied().max().unwrap_or(1);
        (CPU_ACTIVATION_BUDGET / (population * widest * std::mem::size_of::<f32>()).max(1)).max(1)
    }

    /// The rollout of `rollout`'s libtorch path, by member groups where the whole ensemble's activations would not
    /// stay in cache; `None` when one pass takes every member.
    fn rollout_in_groups(&self, x0: &Tensor, u: &Tensor) -> Option<Tensor> {
        let (e, p) = (self.model.members(), u.size()[1] as usize);
        let g = self.group_size(p);
        if self.model.device() != Device::Cpu || g >= e {
            return None;
        }
        let mut groups = self.groups.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if groups.as_ref().is_none_or(|(size, _)| *size != g) {
            let parts = (0..e)
                .step_by(g)
                .map(|start| {
                    let len = g.min(e - start);
                    let cards = self.model.cards[start..start + len].to_vec();
                    let model = LearnedModel::new(self.model.network.narrow(start, len), cards)
                        .expect("a share of a valid model's members is valid");
                    LearnedRollout::with(model, RolloutKernel::Libtorch, self.precision)
                })
                .collect();
            *groups = Some((g, parts));
        }
        let parts = &groups.as_ref().expect("built above").1;
        let outs: Vec<Tensor> = parts
            .iter()
            .enumerate()
            .map(|(k, part)| {
                let (start, len) = ((k * g) as i64, part.members() as i64);
                part.rollout(&x0.narrow(0, start, len), &u.narrow(0, start, len))
            })
            .collect();
        Some(Tensor::cat(&outs, 0))
    }

    /// The fused kernel in f32 on `path` (any this CPU has, the portable one included), where the model's shape
    /// allows it; libtorch otherwise.
    pub fn on_path(model: LearnedModel, path: SimdPath) -> Self {
        let fused = fused_for(&model, Precision::F32(path));
        Self { model, precision: RolloutPrecision::F32, fused, half: None, groups: std::sync::Mutex::new(None) }
    }

    /// Whether rollouts run in the fused CPU kernel.
    pub fn is_fused(&self) -> bool {
        self.fused.is_some()
    }

    /// The fused kernel's path (`avx512`, `avx2`, `neon`, `portable`, `avx512fp16`), or `libtorch`.
    pub fn path_name(&self) -> &'static str {
        self.fused.as_ref().map_or("libtorch", |f| f.path_name())
    }

    pub fn model(&self) -> &LearnedModel {
        &self.model
    }
}

impl HalfNet {
    fn new(model: &LearnedModel, kind: Kind) -> Self {
        let device = model.device();
        let cast = |ts: &[Tensor]| ts.iter().map(|t| t.detach().to_kind(kind)).collect();
        let cards = &model.cards;
        let stat = |pick: &dyn Fn(&crate::model::ModelCard) -> &Vec<f64>| {
            let v: Vec<f32> = cards.iter().flat_map(|c| pick(c).iter().map(|&x| x as f32)).collect();
            Tensor::from_slice(&v).view([cards.len() as i64, 1, -1]).to_device(device)
        };
        let bound = |v: &[f64]| Tensor::from_slice(&v.iter().map(|&x| x as f32).collect::<Vec<_>>()).to_device(device);
        Self {
            kind,
            weights: cast(&model.network.weights),
            biases: cast(&model.network.biases),
            in_offset: stat(&|c| &c.normalizers.inputs.offset),
            in_scale: stat(&|c| &c.normalizers.inputs.scale),
            out_offset: stat(&|c| &c.normalizers.targets.offset),
            out_scale: stat(&|c| &c.normalizers.targets.scale),
            u_min: bound(&cards[0].u_min),
            u_max: bound(&cards[0].u_max),
        }
    }

    /// `LearnedModel::step` with the network in reduced precision (inputs, states and outputs stay f32).
    fn step(&self, model: &LearnedModel, x: &Tensor, u: &Tensor) -> Tensor {
        let u = u.clamp_tensor(Some(&self.u_min), Some(&self.u_max));
        let input = (Tensor::cat(&[x, &u], 2) - &self.in_offset) / &self.in_scale;
        let mut h = input.to_kind(self.kind);
        let last = self.weights.len() - 1;
        for (i, (w, b)) in self.weights.iter().zip(&self.biases).enumerate() {
            h = b.baddbmm(&h, w, 1.0, 1.0);
            if i < last {
                h = match model.network.activation {
                    Activation::Relu => h.relu(),
                    Activation::Tanh => h.tanh(),
                    Activation::Sigmoid => h.sigmoid(),
                    Activation::LeakyRelu => h.leaky_relu(),
                };
            }
        }
        let y = h.to_kind(Kind::Float) * &self.out_scale + &self.out_offset;
        let next = match model.target {
            Target::DeltaX => x + y,
            Target::NextX => y,
        };
        model.clamp_state(&next)
    }
}

/// Member k's share of parameters stacked along the leading ensemble dimension.
fn member(v: &[f32], k: usize, len: usize) -> &[f32] {
    &v[k * len..(k + 1) * len]
}

/// The fused kernel for `model` in `precision`, if its device and shape allow one.
fn fused_for(model: &LearnedModel, precision: Precision) -> Option<FusedMlp> {
    let net = &model.network;
    let (nx, nu) = (model.state_dim, model.input_dim);
    let sizes = &net.sizes;
    if model.device() != Device::Cpu
        || sizes.len() < 3
        || sizes[0] != nx + nu
        || sizes[sizes.len() - 1] != nx
        || !FusedMlp::fits(nx, nu)
    {
        return None;
    }
    let host = |t: &Tensor| Vec::<f32>::try_from(&t.detach().to_kind(Kind::Float).contiguous().view([-1]));
    let mut flat = Vec::new();
    for layer in net.weights.iter().chain(&net.biases) {
        flat.push(host(layer).ok()?);
    }
    let e = model.members();
    let n = sizes.len() - 1;
    let (weights, biases) = flat.split_at(n);
    let widths = sizes[1..n].to_vec();
    let layers = (0..e)
        .map(|k| {
            (
                member(&weights[0], k, sizes[0] * sizes[1]),
                member(&biases[0], k, sizes[1]),
                member(&weights[n - 1], k, sizes[n - 1] * nx),
                member(&biases[n - 1], k, nx),
            )
        })
        .collect();
    let middle = (0..e)
        .map(|k| {
            (1..n - 1)
                .map(|l| (member(&weights[l], k, sizes[l] * sizes[l + 1]), member(&biases[l], k, sizes[l + 1])))
                .collect()
        })
        .collect();
    let normalization = model
        .cards
        .iter()
        .map(|c| {
            let n = &c.normalizers;
            [&n.inputs.offset[..], &n.inputs.scale[..], &n.targets.offset[..], &n.targets.scale[..]]
        })
        .collect();
    let card = &model.cards[0];
    // `LearnedModel::new` checked the cards against the network, so the parts agree with their shapes; whatever
    // the kernel does not take runs on libtorch.
    FusedMlp::new(FusedParts {
        nx,
        nu,
        widths,
        activation: crate::model::kernel_activation(net.activation),
        delta: model.target == Target::DeltaX,
        precision,
        layers,
        middle,
        normalization,
        x_bounds: (&card.x_min, &card.x_max),
        u_bounds: (&card.u_min, &card.u_max),
    })
    .ok()
}

impl RolloutModel for LearnedRollout {
    fn name(&self) -> String {
        "learned".into()
    }
    fn members(&self) -> usize {
        self.model.members()
    }
    fn state_dim(&self) -> usize {
        self.model.state_dim
    }
    fn input_dim(&self) -> usize {
        self.model.input_dim
    }
    fn device(&self) -> Device {
        self.model.device()
    }
    fn kind(&self) -> Kind {
        Kind::Float
    }

    /// The plant stops at its joint limits; so does the prediction (as in open-loop validation).
    fn step(&self, x: &Tensor, u: &Tensor) -> Tensor {
        tch::no_grad(|| match &self.half {
            Some(half) => half.step(&self.model, x, u),
            None => self.model.clamp_state(&self.model.step(x, u)),
        })
    }

    fn runs_own_threads(&self) -> bool {
        self.fused.is_some()
    }

    fn rollout(&self, x0: &Tensor, u: &Tensor) -> Tensor {
        let Some(fused) = &self.fused else {
            if let Some(states) = self.rollout_in_groups(x0, u) {
                return states;
            }
            return tch::no_grad(|| stepwise_rollout(self, x0, u));
        };
        let [e, p, h, _] = u.size()[..] else { panic!("learned rollout: u must be [E, P, H, nu]") };
        let nx = self.model.state_dim as i64;
        let host = |t: &Tensor| {
            Vec::<f32>::try_from(&t.to_kind(Kind::Float).contiguous().view([-1])).expect("rollout inputs are f32")
        };
        // A command held over the horizon (an expanded one-knot population) goes over once, not H times.
        let held = h > 1 && u.stride()[2] == 0;
        let (us, u_steps) = if held { (host(&u.narrow(2, 0, 1)), 1) } else { (host(u), h as usize) };
        let mut out = vec![0.0f32; (e * p * h * nx) as usize];
        let threads = ROLLOUT_THREADS.get().unwrap_or_else(|| tch::get_num_threads().max(1) as usize);
        fused.rollout(&host(x0), &us, p as usize, h as usize, u_steps, &mut out, threads);
        Tensor::from_slice(&out).view([e, p, h, nx])
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::data::{Normalizer, Normalizers};
    use crate::model::{ModelCard, Network};
    use crate::spec::{Init, Normalization};
    use moldy_kernels::isa::testing::avx512_fp16_or_skip;

    /// A random `nx + nu → hidden → nx` model of `seeds.len()` members with non-trivial normalization.
    pub(crate) fn random_model(
        nx: usize,
        nu: usize,
        hidden: usize,
        activation: Activation,
        target: Target,
        seeds: &[u64],
    ) -> LearnedModel {
        random_deep_model(nx, nu, &[hidden], activation, target, seeds)
    }

    /// `random_model` with hidden layers of `widths`.
    pub(crate) fn random_deep_model(
        nx: usize,
        nu: usize,
        widths: &[usize],
        activation: Activation,
        target: Target,
        seeds: &[u64],
    ) -> LearnedModel {
        let sizes: Vec<usize> = std::iter::once(nx + nu).chain(widths.iter().copied()).chain([nx]).collect();
        let net = Network::new(&sizes, activation, 0.0, Init::XavierUniform, seeds, Device::Cpu);
        // Non-zero biases, so that a kernel dropping them would show; seeded per member, so that member k equals
        // a lone model of seed k.
        let mut rngs: Vec<crate::util::rng::Rng> =
            seeds.iter().map(|&s| crate::util::rng::Rng::new(s).fork(77)).collect();
        for b in &net.biases {
            let width = b.size()[2] as usize;
            let v: Vec<f32> = rngs
                .iter_mut()
                .flat_map(|r| (0..width).map(|_| r.range(-0.1, 0.1) as f32).collect::<Vec<_>>())
                .collect();
            tch::no_grad(|| {
                b.shallow_clone().copy_(&Tensor::from_slice(&v).view(b.size().as_slice()));
            });
        }
        let norm = |n: usize, k: u64, off: f64, sc: f64| Normalizer {
            method: Normalization::Standard,
            offset: (0..n).map(|i| off * ((i as f64 + k as f64) * 0.7).sin()).collect(),
            scale: (0..n).map(|i| sc * (1.0 + 0.3 * ((i + k as usize) as f64).cos().abs())).collect(),
        };
        let cards = seeds
            .iter()
            .map(|&k| ModelCard {
                sizes: sizes.clone(),
                activation,
                target,
                normalizers: Normalizers { inputs: norm(nx + nu, k, 0.3, 1.5), targets: norm(nx, k, 0.01, 0.05) },
                x_min: vec![-2.0; nx],
                x_max: vec![2.0; nx],
                seed: k,
                ..ModelCard::for_test(&sizes)
            })
            .collect();
        LearnedModel::new(net, cards).unwrap()
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    #[test]
    fn libtorch_goes_on_one_thread_while_fused_rollouts_keep_the_threads_it_had() {
        tch::set_num_threads(2);
        let inside = with_libtorch_on_one_thread(|| {
            let nested = with_libtorch_on_one_thread(|| ROLLOUT_THREADS.get());
            (tch::get_num_threads(), ROLLOUT_THREADS.get(), nested)
        });
        // A nested call sees one libtorch thread, but its rollouts keep the outer budget.
        assert_eq!(inside, (1, Some(2), Some(2)));
        assert_eq!((tch::get_num_threads(), ROLLOUT_THREADS.get()), (2, None));
    }

    /// A population large enough that the CPU's libtorch path rolls three members in groups of two: each member
    /// then equals its lone rollout, as in one batched pass.
    #[test]
    fn members_rolled_in_cache_sized_groups_equal_lone_rollouts() {
        let (nx, nu, hidden) = (3usize, 2usize, 64usize);
        let (e, h) = (3i64, 3i64);
        let p = CPU_ACTIVATION_BUDGET / (2 * hidden * 4);
        let seeds = [4, 9, 13];
        let libtorch = |seeds: &[u64]| {
            let model = random_model(nx, nu, hidden, Activation::Tanh, Target::DeltaX, seeds);
            LearnedRollout::with(model, RolloutKernel::Libtorch, RolloutPrecision::F32)
        };
        let grouped = libtorch(&seeds);
        assert!(!grouped.is_fused());
        assert_eq!(grouped.group_size(p), 2);
        let x0 = Tensor::rand([e, p as i64, nx as i64], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let u = Tensor::rand([e, p as i64, h, nu as i64], (Kind::Float, Device::Cpu)) * 2.4 - 1.2;
        let all = grouped.rollout(&x0, &u);
        assert_eq!(all.size(), [e, p as i64, h, nx as i64]);
        for (k, &seed) in seeds.iter().enumerate() {
            let lone = libtorch(&[seed]);
            let k = k as i64;
            let alone = lone.rollout(&x0.narrow(0, k, 1), &u.narrow(0, k, 1));
            let d = max_diff(&all.narrow(0, k, 1), &alone);
            assert!(d < 1e-5, "member {k} differs from its lone rollout by {d}");
            assert!(max_diff(&alone.select(2, h - 1), &x0.narrow(0, k, 1)) > 0.05, "the states move");
        }
    }

    #[test]
    fn the_fused_kernel_matches_libtorch_steps_on_every_path() {
        for path in moldy_kernels::testing::paths("learned_rollout::the_fused_kernel_matches_libtorch_steps") {
            the_fused_kernel_matches_libtorch_steps(path);
        }
    }

    fn the_fused_kernel_matches_libtorch_steps(path: SimdPath) {
        // Grub-shaped (12 → 8, padded 12/8) and pendulum-shaped (3 → 2, padded 4/2); 37 candidates leave a short
        // last block; both targets and every activation.
        // Deeper networks: widths that are not whole numbers of lanes or register tiles, two to four hidden layers,
        // and a 1024 × 1024 middle matrix (the widest of MoLDy's search spaces).
        for (nx, nu, act, target, widths) in [
            (8, 4, Activation::Relu, Target::DeltaX, &[48][..]),
            (2, 1, Activation::LeakyRelu, Target::NextX, &[48]),
            (5, 2, Activation::Relu, Target::NextX, &[48]),
            (8, 4, Activation::Tanh, Target::DeltaX, &[48]),
            (3, 2, Activation::Sigmoid, Target::NextX, &[48]),
            (8, 4, Activation::Tanh, Target::DeltaX, &[40, 37]),
            (2, 1, Activation::Sigmoid, Target::DeltaX, &[24, 16, 32]),
            (5, 2, Activation::LeakyRelu, Target::NextX, &[32, 20]),
            (8, 4, Activation::Tanh, Target::DeltaX, &[129, 37]),
            (3, 2, Activation::Relu, Target::NextX, &[37, 129, 21, 33]),
            (8, 4, Activation::Sigmoid, Target::DeltaX, &[61, 61, 61]),
            (8, 4, Activation::Tanh, Target::DeltaX, &[1024, 1024]),
        ] {
            let model = random_deep_model(nx, nu, widths, act, target, &[3, 8]);
            let (e, p, h) = (2, 37, 6);
            let x0 = Tensor::rand([e, p, nx as i64], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
            let u = Tensor::rand([e, p, h, nu as i64], (Kind::Float, Device::Cpu)) * 2.4 - 1.2;
            let slow = LearnedRollout::with(
                random_deep_model(nx, nu, widths, act, target, &[3, 8]),
                RolloutKernel::Libtorch,
                RolloutPrecision::F32,
            );
            let fast = LearnedRollout::on_path(model, path);
            assert!(fast.is_fused() && !slow.is_fused());
            assert_eq!(fast.path_name(), path.name());
            let (a, b) = (fast.rollout(&x0, &u), slow.rollout(&x0, &u));
            assert_eq!(a.size(), [e, p, h, nx as i64]);
            let d = max_diff(&a, &b);
            assert!(d < 1e-5, "{path} {nx}+{nu} {widths:?} {act:?} {target:?}: fused and libtorch differ by {d}");
            // A command held over the horizon (stride 0 along it) takes the kernel's once-per-block path.
            let held = u.narrow(2, 0, 1).expand([e, p, h, nu as i64], false);
            let d = max_diff(&fast.rollout(&x0, &held), &slow.rollout(&x0, &held));
            assert!(d < 1e-5, "{nx}+{nu} {widths:?} {act:?} {target:?}: held commands differ by {d}");
            // The states move (the comparison is not between two copies of x0).
            assert!(max_diff(&a.select(2, h - 1), &x0) > 0.05);
        }
    }

    #[test]
    fn the_fp16_kernel_stays_close_to_f32() {
        if avx512_fp16_or_skip("learned_rollout::the_fp16_kernel_stays_close_to_f32").is_none() {
            return;
        }
        let (nx, nu, h) = (8, 4, 5);
        for act in [Activation::Relu, Activation::Tanh, Activation::Sigmoid] {
            let model = || random_model(nx, nu, 256, act, Target::DeltaX, &[2, 9]);
            let exact = LearnedRollout::with(model(), RolloutKernel::Libtorch, RolloutPrecision::F32);
            let half = LearnedRollout::with(model(), RolloutKernel::Auto, RolloutPrecision::F16);
            assert!(half.is_fused());
            // 70 candidates: two full blocks of 32 and a short one.
            let x0 = Tensor::rand([2, 70, nx as i64], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
            let u = Tensor::rand([2, 70, h, nu as i64], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
            let held = u.narrow(2, 0, 1).expand([2, 70, h, nu as i64], false);
            for u in [u, held] {
                let (a, b) = (exact.rollout(&x0, &u), half.rollout(&x0, &u));
                let (d, moved) = (max_diff(&a, &b), max_diff(&a.select(2, 0), &x0));
                assert!(d > 0.0 && d < 0.01 * moved, "{act:?}: fp16 error {d} for a first step of {moved}");
            }
        }
    }

    #[test]
    fn shapes_the_kernel_does_not_take_fall_back_to_libtorch() {
        // Nine states: wider than the kernel's registers.
        let wide = random_model(9, 1, 8, Activation::Tanh, Target::DeltaX, &[1]);
        assert!(!LearnedRollout::new(wide).is_fused());
        // A second hidden layer wider than the kernel takes, and two layers in fp16.
        let wide = moldy_kernels::rollout::MAX_WIDTH + 1;
        let big = random_deep_model(2, 1, &[256, wide], Activation::Relu, Target::DeltaX, &[1]);
        assert!(!LearnedRollout::new(big).is_fused());
        let deep = random_deep_model(2, 1, &[16, 16], Activation::Relu, Target::DeltaX, &[1]);
        assert!(!LearnedRollout::with(deep, RolloutKernel::Auto, RolloutPrecision::F16).is_fused());
        let deep = random_deep_model(2, 1, &[16, 16], Activation::Relu, Target::DeltaX, &[1]);
        assert!(LearnedRollout::new(deep).is_fused());
        let forced = random_model(2, 1, 8, Activation::Relu, Target::DeltaX, &[1]);
        assert!(!LearnedRollout::with(forced, RolloutKernel::Libtorch, RolloutPrecision::F32).is_fused());
    }

    #[test]
    fn reduced_precision_libtorch_steps_stay_close_to_f32() {
        let (nx, nu) = (8, 4);
        let f32m = LearnedRollout::with(
            random_model(nx, nu, 64, Activation::Relu, Target::DeltaX, &[5]),
            RolloutKernel::Libtorch,
            RolloutPrecision::F32,
        );
        let bf = LearnedRollout::with(
            random_model(nx, nu, 64, Activation::Relu, Target::DeltaX, &[5]),
            RolloutKernel::Libtorch,
            RolloutPrecision::Bf16,
        );
        let x = Tensor::rand([1, 20, nx as i64], (Kind::Float, Device::Cpu)) - 0.5;
        let u = Tensor::rand([1, 20, nu as i64], (Kind::Float, Device::Cpu)) - 0.5;
        let (a, b) = (f32m.step(&x, &u), bf.step(&x, &u));
        // bf16 keeps about 3 significant digits of each product.
        let (d, moved) = (max_diff(&a, &b), max_diff(&a, &x));
        assert!(d < 0.02 * moved && d > 0.0, "bf16 error {d} for a step of {moved}");
        assert_eq!(b.kind(), Kind::Float);
        // libtorch's fp16 path (what RolloutPrecision::F16 falls back to without AVX512-FP16, e.g. on a GPU).
        let f16m = LearnedRollout::with(
            random_model(nx, nu, 64, Activation::Relu, Target::DeltaX, &[5]),
            RolloutKernel::Libtorch,
            RolloutPrecision::F16,
        );
        let d = max_diff(&a, &f16m.step(&x, &u));
        assert!(d < 0.01 * moved && d > 0.0, "fp16 error {d} for a step of {moved}");
    }

    /// A model trained on moldy's training kernel (two hidden layers, dropout), saved as a checkpoint with its card
    /// and loaded again, rolls out alike on every SIMD path's fused kernel and on libtorch.
    #[test]
    fn a_model_trained_on_the_kernel_rolls_out_alike_after_a_checkpoint_on_every_path() {
        use crate::model::save_checkpoint as save;
        use crate::spec::{ExperimentSpec, SpecSource, TrainSpec};
        let text = "name: t\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 300, dt: 0.02}\n";
        let experiment: ExperimentSpec =
            SpecSource::from_text(std::path::Path::new("t.yaml"), text.to_string()).load().unwrap();
        let dir = crate::test_dir::TempDir::new("trained-rollout");
        let dataset = crate::data::prepare(&experiment, std::path::Path::new("."), &dir.0).unwrap().dataset;
        let (activation, dropout) = (Activation::Tanh, 0.1);
        let spec = TrainSpec {
            hidden_nodes: 21,
            extra_hidden_layers: 1,
            dropout,
            activation,
            epochs: 2,
            batch_size: 64,
            ..Default::default()
        };
        let trained = crate::model::train(&dataset, &spec, &[4], Device::Cpu, &mut |_| vec![false]).unwrap();
        if std::env::var("MOLDY_TRAIN_KERNEL").as_deref() == Ok("libtorch") {
            moldy_kernels::isa::testing::skipped(
                "learned_rollout::a_model_trained_on_the_kernel_rolls_out_alike",
                "MOLDY_TRAIN_KERNEL=libtorch trains on libtorch",
            );
        } else {
            assert_eq!(trained.path.to_string(), format!("{} kernel", SimdPath::best().name()));
        }
        let sizes = trained.network.sizes.clone();
        assert_eq!(sizes, [3, 21, 21, 2]);
        let card = ModelCard {
            sizes: sizes.clone(),
            activation,
            dropout,
            target: Target::DeltaX,
            normalizers: dataset.normalizers.clone(),
            x_min: vec![-10.0; 2],
            x_max: vec![10.0; 2],
            seed: 4,
            ..ModelCard::for_test(&sizes)
        };
        let path = dir.0.join("trained.safetensors");
        save(&path, &trained.network, 0, &card).unwrap();
        let plant = crate::model::PlantSignals {
            plant: card.plant.clone(),
            states: card.state_names.clone(),
            inputs: card.input_names.clone(),
        };
        let load = || LearnedModel::load(std::slice::from_ref(&path), Device::Cpu, &plant).unwrap();
        let libtorch = LearnedRollout::with(load(), RolloutKernel::Libtorch, RolloutPrecision::F32);
        let (p, h) = (29, 7);
        let x0 = Tensor::rand([1, p, 2], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let u = Tensor::rand([1, p, h, 1], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let want = libtorch.rollout(&x0, &u);
        assert!(max_diff(&want.select(2, h - 1), &x0) > 1e-3, "the states move");
        for path in moldy_kernels::testing::paths("learned_rollout::a_model_trained_on_the_kernel_rolls_out_alike") {
            let fused = LearnedRollout::on_path(load(), path);
            assert!(fused.is_fused(), "{path}");
            let d = max_diff(&fused.rollout(&x0, &u), &want);
            assert!(d < 1e-5, "{path}: the fused rollout of the trained model differs from libtorch's by {d}");
        }
    }
}
