//! `LearnedModel`: trained networks with their normalization, target mode, dt and input bounds, stepping states in
//! physical units on the model's device — what NEMPC and open-loop validation use. Members may have different
//! normalization statistics (different datasets or seeds) as long as they share an architecture.

use std::path::PathBuf;

use tch::{Device, Kind, Tensor};

use super::card::ModelCard;
use super::card::PlantSignals;
use super::checkpoint;
use super::error::ModelError;
use super::network::Network;
use crate::spec::Target;

pub struct LearnedModel {
    pub network: Network,
    pub cards: Vec<ModelCard>,
    in_offset: Tensor,
    in_scale: Tensor,
    out_offset: Tensor,
    out_scale: Tensor,
    x_min: Tensor,
    x_max: Tensor,
    u_min: Tensor,
    u_max: Tensor,
    pub target: Target,
    pub dt: f64,
    pub state_dim: usize,
    pub input_dim: usize,
}

fn stat_tensor(cards: &[ModelCard], pick: impl Fn(&ModelCard) -> &Vec<f64>, device: Device) -> Tensor {
    let cols = pick(&cards[0]).len() as i64;
    let v: Vec<f32> = cards.iter().flat_map(|c| pick(c).iter().map(|&x| x as f32)).collect();
    Tensor::from_slice(&v).view([cards.len() as i64, 1, cols]).to_device(device)
}

/// Every card consistent in itself and with `network`: one per member, of the network's layer widths, its tensors
/// `[E, in, out]` and `[E, 1, out]`. The libtorch step and the fused kernel index by these shapes.
fn check_architecture(network: &Network, cards: &[ModelCard]) -> Result<(), ModelError> {
    let refuse = |reason: String| Err(ModelError::Config { field: "models", reason });
    let layers = network.sizes.len().saturating_sub(1);
    if network.weights.len() != layers || network.biases.len() != layers || layers == 0 {
        return refuse(format!(
            "a network of widths {:?} holds {} weight tensors",
            network.sizes,
            network.weights.len()
        ));
    }
    for (i, (w, b)) in network.weights.iter().zip(&network.biases).enumerate() {
        let (fi, fo) = (network.sizes[i] as i64, network.sizes[i + 1] as i64);
        let e = cards.len() as i64;
        if w.size() != [e, fi, fo] || b.size() != [e, 1, fo] {
            return refuse(format!(
                "layer {i} holds tensors {:?} and {:?}, {} members of widths {:?} need [{e}, {fi}, {fo}] and [{e}, 1, {fo}]",
                w.size(),
                b.size(),
                cards.len(),
                network.sizes
            ));
        }
    }
    for c in cards {
        c.check().map_err(|e| ModelError::Config { field: "models", reason: format!("seed {}: {e}", c.seed) })?;
        if c.sizes != network.sizes {
            return refuse(format!(
                "seed {}: a card of widths {:?} for a network of {:?}",
                c.seed, c.sizes, network.sizes
            ));
        }
    }
    Ok(())
}

impl LearnedModel {
    /// Wraps `network` (member k described by `cards[k]`).
    pub fn new(network: Network, cards: Vec<ModelCard>) -> Result<Self, ModelError> {
        let first =
            cards.first().ok_or_else(|| ModelError::Config { field: "models", reason: "no model given".into() })?;
        check_architecture(&network, &cards)?;
        for c in &cards {
            if c.target != first.target
                || c.dt != first.dt
                || c.state_names != first.state_names
                || c.input_names != first.input_names
            {
                return Err(ModelError::Config {
                    field: "models",
                    reason: format!(
                        "models disagree on target, dt or signals (seed {} vs seed {}); run them separately",
                        c.seed, first.seed
                    ),
                });
            }
        }
        let device = network.device();
        let f32v = |v: &[f64]| Tensor::from_slice(&v.iter().map(|&x| x as f32).collect::<Vec<_>>()).to_device(device);
        // An angle that wraps has no limit to stop at: its rollouts turn freely (errors are taken on the circle).
        let free = |bounds: &[f64], unbounded: f64| -> Vec<f64> {
            let wraps = |i: usize| first.wraps.get(i).copied().unwrap_or(false);
            bounds.iter().enumerate().map(|(i, &b)| if wraps(i) { unbounded } else { b }).collect()
        };
        Ok(Self {
            in_offset: stat_tensor(&cards, |c| &c.normalizers.inputs.offset, device),
            in_scale: stat_tensor(&cards, |c| &c.normalizers.inputs.scale, device),
            out_offset: stat_tensor(&cards, |c| &c.normalizers.targets.offset, device),
            out_scale: stat_tensor(&cards, |c| &c.normalizers.targets.scale, device),
            x_min: f32v(&free(&first.x_min, f64::NEG_INFINITY)),
            x_max: f32v(&free(&first.x_max, f64::INFINITY)),
            u_min: f32v(&first.u_min),
            u_max: f32v(&first.u_max),
            target: first.target,
            dt: first.dt,
            state_dim: first.state_names.len(),
            input_dim: first.input_names.len(),
            network,
            cards,
        })
    }

    /// Loads checkpoints of one architecture as the members of one model of `plant`, each checked by
    /// `checkpoint::open` before any use.
    pub fn load(paths: &[PathBuf], device: Device, plant: &PlantSignals) -> Result<Self, ModelError> {
        let loaded = paths.iter().map(|p| checkpoint::open(p, plant)).collect::<Result<Vec<_>, _>>()?;
        let network = checkpoint::stack(&|k| paths[k].display().to_string(), &loaded, device)?;
        Self::new(network, loaded.into_iter().map(|(c, _)| c).collect())
    }

    pub fn members(&self) -> usize {
        self.network.members()
    }

    pub fn device(&self) -> Device {
        self.network.device()
    }

    /// Clamps states to the plant's bounds (where a rollout stops, as the plant does at its joint limits).
    pub fn clamp_state(&self, x: &Tensor) -> Tensor {
        x.clamp_tensor(Some(&self.x_min), Some(&self.x_max))
    }

    /// One step for every member and row: `x [E, P, nx]`, `u [E, P, nu]` in physical units → `x⁺ [E, P, nx]`.
    /// Inputs are clamped to the training bounds first, as the plant's actuators would.
    pub fn step(&self, x: &Tensor, u: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let u = u.clamp_tensor(Some(&self.u_min), Some(&self.u_max));
            let input = (Tensor::cat(&[x, &u], 2) - &self.in_offset) / &self.in_scale;
            let y = self.network.forward(&input.to_kind(Kind::Float), None) * &self.out_scale + &self.out_offset;
            match self.target {
                Target::DeltaX => x + y,
                Target::NextX => y,
            }
        })
    }
}
