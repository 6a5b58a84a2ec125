//! `Network`: a feed-forward network of E independent members stacked along a leading ensemble dimension and applied
//! with batched matrix products, so 20 seeds (or 20 tuning trials, or 20 control trials' models) run as one.

use tch::{Device, Kind, Tensor};

use crate::spec::{Activation, Init};
use crate::util::rng::{streams, Rng};

/// libtorch's random generator is one for the process: a mask's seeding and its draw must not be split by another
/// thread's.
static GENERATOR: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The dropout masks of one training batch: member m's come from its own seed and the batch's `step`, so they are
/// those of a lone run with that seed, whichever members train beside it and whatever runs on other threads.
#[derive(Debug, Clone, Copy)]
pub struct DropoutDraw<'a> {
    /// One per member.
    pub seeds: &'a [u64],
    /// Training batches before this one.
    pub step: u64,
}

impl DropoutDraw<'_> {
    /// Each member's keep mask (true: kept) of `rows` × `width` units of hidden layer `layer` with drop
    /// probability `p`.
    fn keep(&self, rows: i64, width: i64, p: f64, layer: usize, device: Device) -> Vec<Tensor> {
        let _alone = GENERATOR.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        self.seeds
            .iter()
            .map(|&seed| {
                let mut stream = Rng::new(seed).fork(streams::DROPOUT).fork(self.step).fork(layer as u64);
                tch::manual_seed((stream.next_u64() >> 1) as i64);
                Tensor::rand([rows, width], (Kind::Float, device)).ge(p)
            })
            .collect()
    }

    /// `h` (`[E, B, width]`, hidden layer `layer`) with each unit zeroed with probability `p` and the rest scaled by
    /// 1 / (1 − p), as `torch.nn.Dropout` in training mode.
    fn apply(&self, h: &Tensor, p: f64, layer: usize) -> Tensor {
        let size = h.size();
        assert_eq!(size[0] as usize, self.seeds.len(), "a dropout seed per member");
        let keep = self.keep(size[1], size[2], p, layer, h.device());
        h * Tensor::stack(&keep, 0).to_kind(h.kind()) / (1.0 - p)
    }

    /// The same masks as `apply` draws for a batch of `rows` rows through hidden layers of `widths`, as host
    /// multipliers (0 or 1 / (1 − p)), `[member][layer][rows · width]`: what the CPU kernels apply.
    pub fn host_masks(&self, rows: usize, widths: &[usize], p: f64) -> Vec<Vec<Vec<f32>>> {
        let mut masks: Vec<Vec<Vec<f32>>> = vec![Vec::with_capacity(widths.len()); self.seeds.len()];
        let scale = (1.0 / (1.0 - p)) as f32;
        for (layer, &width) in widths.iter().enumerate() {
            for (member, keep) in self.keep(rows as i64, width as i64, p, layer, Device::Cpu).iter().enumerate() {
                let keep = Vec::<f32>::try_from(&keep.to_kind(Kind::Float).flatten(0, -1)).expect("a float tensor");
                masks[member].push(keep.into_iter().map(|k| k * scale).collect());
            }
        }
        masks
    }
}

/// Weights `[E, in, out]` and biases `[E, 1, out]` per layer; layer widths `sizes = [in, hidden…, out]`.
#[derive(Debug)]
pub struct Network {
    pub sizes: Vec<usize>,
    pub activation: Activation,
    pub dropout: f64,
    pub weights: Vec<Tensor>,
    pub biases: Vec<Tensor>,
}

/// Layer widths for MoLDy's parameterization: one hidden layer plus `extra_hidden_layers`.
pub fn layer_sizes(inputs: usize, hidden_nodes: usize, extra_hidden_layers: usize, outputs: usize) -> Vec<usize> {
    let mut sizes = vec![inputs];
    sizes.extend(std::iter::repeat_n(hidden_nodes, extra_hidden_layers + 1));
    sizes.push(outputs);
    sizes
}

impl Network {
    /// One member per seed, each initialized from its own RNG stream (so member k equals a lone network of seed k).
    pub fn new(
        sizes: &[usize],
        activation: Activation,
        dropout: f64,
        init: Init,
        seeds: &[u64],
        device: Device,
    ) -> Self {
        let members = seeds.len() as i64;
        let mut rngs: Vec<Rng> = seeds.iter().map(|&s| Rng::new(s).fork(streams::INIT)).collect();
        let mut weights = Vec::new();
        let mut biases = Vec::new();
        for w in sizes.windows(2) {
            let (fan_in, fan_out) = (w[0], w[1]);
            let mut values = Vec::with_capacity(seeds.len() * fan_in * fan_out);
            for rng in rngs.iter_mut() {
                for _ in 0..fan_in * fan_out {
                    values.push(init_value(init, fan_in, fan_out, rng) as f32);
                }
            }
            let weight = Tensor::from_slice(&values).view([members, fan_in as i64, fan_out as i64]).to_device(device);
            weights.push(weight.set_requires_grad(true));
            biases.push(Tensor::zeros([members, 1, fan_out as i64], (Kind::Float, device)).set_requires_grad(true));
        }
        Self { sizes: sizes.to_vec(), activation, dropout, weights, biases }
    }

    /// Builds a network from existing tensors (a checkpoint, a selection of members).
    pub fn from_tensors(
        sizes: Vec<usize>,
        activation: Activation,
        dropout: f64,
        weights: Vec<Tensor>,
        biases: Vec<Tensor>,
    ) -> Self {
        Self { sizes, activation, dropout, weights, biases }
    }

    pub fn members(&self) -> usize {
        self.weights[0].size()[0] as usize
    }

    pub fn device(&self) -> Device {
        self.weights[0].device()
    }

    /// `x: [E, B, in] → [E, B, out]`; dropout only in training, with the masks `dropout` draws.
    pub fn forward(&self, x: &Tensor, dropout: Option<DropoutDraw>) -> Tensor {
        let last = self.weights.len() - 1;
        let mut h = x.shallow_clone();
        for (i, (w, b)) in self.weights.iter().zip(&self.biases).enumerate() {
            // bmm then a broadcast add: faster on the CPU than baddbmm with a [E, 1, out] bias (`moldy bench train`).
            h = h.bmm(w) + b;
            if i < last {
                h = activate(self.activation, &h);
                if let Some(draw) = dropout.filter(|_| self.dropout > 0.0) {
                    h = draw.apply(&h, self.dropout, i);
                }
            }
        }
        h
    }

    pub fn parameters(&self) -> Vec<&Tensor> {
        self.weights.iter().chain(&self.biases).collect()
    }

    /// Detached copies of all parameters (for best-epoch checkpoints).
    pub fn snapshot(&self) -> (Vec<Tensor>, Vec<Tensor>) {
        let copy = |ts: &[Tensor]| ts.iter().map(|t| t.detach().copy()).collect();
        (copy(&self.weights), copy(&self.biases))
    }

    /// A network of the members at `indices` (detached, no gradients).
    pub fn select(&self, indices: &[usize]) -> Network {
        let ix = Tensor::from_slice(&indices.iter().map(|&i| i as i64).collect::<Vec<_>>()).to_device(self.device());
        self.map_tensors(|t| t.detach().index_select(0, &ix))
    }

    /// Members `start..start + len`, as views of this network's tensors (no copy).
    pub fn narrow(&self, start: usize, len: usize) -> Network {
        self.map_tensors(|t| t.narrow(0, start as i64, len as i64))
    }

    /// Moves every tensor to `device`.
    pub fn to_device(&self, device: Device) -> Network {
        self.map_tensors(|t| t.detach().to_device(device))
    }

    /// The same architecture with `f` applied to every weight and bias.
    fn map_tensors(&self, f: impl Fn(&Tensor) -> Tensor) -> Network {
        let map = |ts: &[Tensor]| ts.iter().map(&f).collect();
        Network::from_tensors(self.sizes.clone(), self.activation, self.dropout, map(&self.weights), map(&self.biases))
    }

    /// Multiply-adds of one forward pass of one member for one sample (for GFLOP/s reports).
    pub fn macs_per_sample(&self) -> usize {
        self.sizes.windows(2).map(|w| w[0] * w[1]).sum()
    }
}

// Leaky ReLU's negative slope is libtorch's `leaky_relu` default, which `activate` uses; the kernels must use the
// same.
const _: () = assert!(moldy_kernels::LEAKY_RELU_SLOPE == 0.01);

pub fn activate(activation: Activation, h: &Tensor) -> Tensor {
    match activation {
        Activation::Relu => h.relu(),
        Activation::Tanh => h.tanh(),
        Activation::Sigmoid => h.sigmoid(),
        Activation::LeakyRelu => h.leaky_relu(),
    }
}

fn init_value(init: Init, fan_in: usize, fan_out: usize, rng: &mut Rng) -> f64 {
    let fans = (fan_in + fan_out) as f64;
    match init {
        Init::XavierUniform => {
            let a = (6.0 / fans).sqrt();
            rng.range(-a, a)
        }
        Init::XavierNormal => (2.0 / fans).sqrt() * rng.normal(),
        Init::Uniform => rng.uniform(),
        Init::Normal => rng.normal(),
    }
}

/// A tensor of `shape` drawn from N(0, 1) by moldy's own seeded generator, for tests. libtorch's one generator is
/// the process's: a test drawing from it (`Tensor::randn`) on another thread would shift the dropout masks that
/// `DropoutDraw` seeds and draws under its lock.
#[cfg(test)]
pub(crate) fn normal_tensor(shape: &[i64], seed: u64) -> Tensor {
    let mut rng = Rng::new(seed);
    let len: i64 = shape.iter().product();
    Tensor::from_slice(&(0..len).map(|_| rng.normal() as f32).collect::<Vec<f32>>()).view(shape)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moldy_hidden_layer_count_maps_to_widths() {
        // MoLDy's "0 hidden layers" is one hidden layer; Table II's "1, 1024" is two.
        assert_eq!(layer_sizes(12, 1024, 0, 8), vec![12, 1024, 8]);
        assert_eq!(layer_sizes(12, 1024, 1, 8), vec![12, 1024, 1024, 8]);
    }

    #[test]
    fn xavier_uniform_respects_its_bound_and_biases_start_at_zero() {
        let net = Network::new(&[12, 64, 8], Activation::Relu, 0.0, Init::XavierUniform, &[1, 2], Device::Cpu);
        let w: Vec<f32> = Vec::try_from(&net.weights[0].flatten(0, -1)).unwrap();
        let a = (6.0f32 / 76.0).sqrt();
        assert!(w.iter().all(|v| v.abs() <= a));
        // A uniform on (−a, a) has variance a²/3.
        let var = w.iter().map(|v| v * v).sum::<f32>() / w.len() as f32;
        assert!((var - a * a / 3.0).abs() < 0.1 * a * a / 3.0, "{var}");
        assert_eq!(net.biases[1].abs().sum(Kind::Float).double_value(&[]), 0.0);
    }

    #[test]
    fn members_are_independent_and_match_lone_networks() {
        let seeds = [5u64, 9, 13];
        let net = Network::new(&[3, 16, 16, 2], Activation::Tanh, 0.0, Init::XavierNormal, &seeds, Device::Cpu);
        let x = normal_tensor(&[3, 7, 3], 1);
        let y = net.forward(&x, None);
        for (k, &s) in seeds.iter().enumerate() {
            let lone = Network::new(&[3, 16, 16, 2], Activation::Tanh, 0.0, Init::XavierNormal, &[s], Device::Cpu);
            let yk = lone.forward(&x.narrow(0, k as i64, 1), None);
            let diff = (yk - y.narrow(0, k as i64, 1)).abs().max().double_value(&[]);
            assert!(diff < 1e-6, "member {k} differs by {diff}");
        }
        // Distinct seeds give distinct members.
        let d = (y.narrow(0, 0, 1) - y.narrow(0, 1, 1)).abs().max().double_value(&[]);
        assert!(d > 1e-3);
    }

    #[test]
    fn forward_matches_a_hand_computed_two_layer_net() {
        let w1 = Tensor::from_slice(&[1.0f32, -1.0, 0.5, 2.0]).view([1, 2, 2]);
        let b1 = Tensor::from_slice(&[0.0f32, -3.0]).view([1, 1, 2]);
        let w2 = Tensor::from_slice(&[1.0f32, 1.0]).view([1, 2, 1]);
        let b2 = Tensor::from_slice(&[0.5f32]).view([1, 1, 1]);
        let net = Network::from_tensors(vec![2, 2, 1], Activation::Relu, 0.0, vec![w1, w2], vec![b1, b2]);
        let x = Tensor::from_slice(&[2.0f32, 1.0]).view([1, 1, 2]);
        // h = relu([2·1 + 1·0.5, 2·(−1) + 1·2 − 3]) = [2.5, 0]; y = 2.5 + 0 + 0.5.
        assert!((net.forward(&x, None).double_value(&[0, 0, 0]) - 3.0).abs() < 1e-6);
    }
}
