//! Optimizers over stacked ensemble parameters, each member with its own learning rate and its own state, with
//! PyTorch's update rules (Adam, SGD, Adagrad, RMSprop; `weight_decay` as an L2 term added to the gradient).

use rayon::prelude::*;
use tch::Tensor;

use crate::spec::OptimizerKind;

/// Per-parameter state: first and second moment (or accumulator) tensors shaped like the parameter.
pub struct Optimizer {
    kind: OptimizerKind,
    weight_decay: f64,
    step: i32,
    first: Vec<Tensor>,
    second: Vec<Tensor>,
}

const ADAM_BETAS: (f64, f64) = (0.9, 0.999);
const ADAM_EPS: f64 = 1e-8;
const ADAGRAD_EPS: f64 = 1e-10;
const RMSPROP_ALPHA: f64 = 0.99;
const RMSPROP_EPS: f64 = 1e-8;

impl Optimizer {
    pub fn new(kind: OptimizerKind, weight_decay: f64, params: &[&Tensor]) -> Self {
        let zeros = || params.iter().map(|p| p.zeros_like()).collect();
        Self { kind, weight_decay, step: 0, first: zeros(), second: zeros() }
    }

    /// One update of every parameter from its gradient in `grads`; `lr` is `[E]`, one rate per member (0 freezes a
    /// member).
    pub fn step(&mut self, params: &[&Tensor], grads: &[Tensor], lr: &Tensor) {
        self.step += 1;
        let t = self.step;
        tch::no_grad(|| {
            for (i, p) in params.iter().enumerate() {
                let lr = lr.view([-1, 1, 1]);
                // Not in place: the caller's gradient stays as it was.
                let g = if self.weight_decay != 0.0 {
                    &grads[i] + *p * self.weight_decay
                } else {
                    grads[i].shallow_clone()
                };
                let update = match self.kind {
                    OptimizerKind::Sgd => g * &lr,
                    OptimizerKind::Adam => {
                        let (b1, b2) = ADAM_BETAS;
                        self.first[i] = &self.first[i] * b1 + &g * (1.0 - b1);
                        self.second[i] = &self.second[i] * b2 + g.square() * (1.0 - b2);
                        let bc1 = 1.0 - b1.powi(t);
                        let bc2 = 1.0 - b2.powi(t);
                        let denom = self.second[i].sqrt() / bc2.sqrt() + ADAM_EPS;
                        &self.first[i] / denom * (lr / bc1)
                    }
                    OptimizerKind::Adagrad => {
                        self.second[i] = &self.second[i] + g.square();
                        g / (self.second[i].sqrt() + ADAGRAD_EPS) * lr
                    }
                    OptimizerKind::Rmsprop => {
                        self.second[i] = &self.second[i] * RMSPROP_ALPHA + g.square() * (1.0 - RMSPROP_ALPHA);
                        g / (self.second[i].sqrt() + RMSPROP_EPS) * lr
                    }
                };
                // In place, through a second handle on the same tensor: the network and its caller hold this
                // parameter, and libtorch's in-place op keeps them all seeing the update (no Rust view of its memory
                // exists).
                let mut p = p.shallow_clone();
                let _ = p.f_sub_(&update).expect("a parameter update keeps its shape");
            }
        });
    }
}

/// The kernel path's optimizer: `Optimizer`'s rules and state on host vectors, updated in one pass per parameter
/// (for the shallow kernel's training, where a dozen small libtorch ops per parameter would cost more than the
/// arithmetic). Each vector holds one parameter of every member, member after member, as `HostParams` lays them out.
pub struct HostOptimizer {
    kind: OptimizerKind,
    weight_decay: f64,
    step: i32,
    first: Vec<Vec<f32>>,
    second: Vec<Vec<f32>>,
}

impl HostOptimizer {
    pub fn new(kind: OptimizerKind, weight_decay: f64, params: &[Vec<f32>]) -> Self {
        let zeros = || params.iter().map(|p| vec![0.0; p.len()]).collect();
        Self { kind, weight_decay, step: 0, first: zeros(), second: zeros() }
    }

    /// One update of every parameter from its gradient in `grads`, the same as `Optimizer::step`'s; `lr` holds one
    /// rate per member (0 freezes a member).
    pub fn step(&mut self, params: &mut [Vec<f32>], grads: &[Vec<f32>], lr: &[f32]) {
        self.step += 1;
        let rule = HostRule::new(self.kind, self.step, self.weight_decay);
        for (i, p) in params.iter_mut().enumerate() {
            let (g, m1, m2) = (&grads[i], &mut self.first[i], &mut self.second[i]);
            let per = p.len() / lr.len();
            // Each member's share in pieces of at most `PIECE`: an ensemble's members, and a lone member's large
            // weights, go apart on threads; the rule is element-wise, so the pieces change nothing but speed.
            let mut pieces: Vec<MemberSlices> = p
                .chunks_mut(per)
                .zip(g.chunks(per))
                .zip(m1.chunks_mut(per).zip(m2.chunks_mut(per)))
                .zip(lr)
                .flat_map(|(((p, g), (m1, m2)), &lr)| {
                    p.chunks_mut(PIECE)
                        .zip(g.chunks(PIECE))
                        .zip(m1.chunks_mut(PIECE).zip(m2.chunks_mut(PIECE)))
                        .map(move |((p, g), (m1, m2))| MemberSlices { p, g, m1, m2, lr })
                })
                .collect();
            // Each piece's loop has no branch left, so it vectorizes.
            if pieces.len() == 1 {
                pieces.iter_mut().for_each(|m| rule.apply(m));
            } else {
                pieces.par_iter_mut().for_each(|m| rule.apply(m));
            }
        }
    }
}

/// Elements of a parameter one thread updates at a time (a few pages of each of its four arrays).
const PIECE: usize = 1 << 14;

/// A piece of one member's share of a parameter, its gradient and its optimizer state.
struct MemberSlices<'a> {
    p: &'a mut [f32],
    g: &'a [f32],
    m1: &'a mut [f32],
    m2: &'a mut [f32],
    lr: f32,
}

/// The host update rule of one step: the constants `Optimizer::step` computes in f64, as f32.
#[derive(Clone, Copy)]
struct HostRule {
    kind: OptimizerKind,
    weight_decay: f32,
    /// Adam's bias corrections: `1 − β₁ᵗ` and `√(1 − β₂ᵗ)`.
    bc1: f32,
    bc2_sqrt: f32,
}

impl HostRule {
    fn new(kind: OptimizerKind, t: i32, weight_decay: f64) -> Self {
        let bc1 = (1.0 - ADAM_BETAS.0.powi(t)) as f32;
        let bc2_sqrt = ((1.0 - ADAM_BETAS.1.powi(t)) as f32).sqrt();
        Self { kind, weight_decay: weight_decay as f32, bc1, bc2_sqrt }
    }

    /// Updates one member's slice of a parameter in place.
    fn apply(&self, m: &mut MemberSlices) {
        let (wd, lr) = (self.weight_decay, m.lr);
        let grad = |g: f32, p: f32| if wd != 0.0 { g + p * wd } else { g };
        let (p, g, m1, m2) = (m.p.iter_mut(), m.g.iter(), m.m1.iter_mut(), m.m2.iter_mut());
        match self.kind {
            OptimizerKind::Sgd => p.zip(g).for_each(|(p, &g)| *p -= grad(g, *p) * lr),
            OptimizerKind::Adam => {
                let (b1, b2) = (ADAM_BETAS.0 as f32, ADAM_BETAS.1 as f32);
                let (eps, step) = (ADAM_EPS as f32, lr / self.bc1);
                for ((p, &g), (m1, m2)) in p.zip(g).zip(m1.zip(m2)) {
                    let g = grad(g, *p);
                    *m1 = *m1 * b1 + g * (1.0 - b1);
                    *m2 = *m2 * b2 + g * g * (1.0 - b2);
                    *p -= *m1 / (m2.sqrt() / self.bc2_sqrt + eps) * step;
                }
            }
            OptimizerKind::Adagrad => {
                for ((p, &g), m2) in p.zip(g).zip(m2) {
                    let g = grad(g, *p);
                    *m2 += g * g;
                    *p -= g / (m2.sqrt() + ADAGRAD_EPS as f32) * lr;
                }
            }
            OptimizerKind::Rmsprop => {
                let a = RMSPROP_ALPHA as f32;
                for ((p, &g), m2) in p.zip(g).zip(m2) {
                    let g = grad(g, *p);
                    *m2 = *m2 * a + g * g * (1.0 - a);
                    *p -= g / (m2.sqrt() + RMSPROP_EPS as f32) * lr;
                }
            }
        }
    }
}

/// Clears accumulated gradients.
pub fn zero_grads(params: &[&Tensor]) {
    for p in params {
        let mut g = p.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// Minimizes ½‖p‖² (gradient p) from p = 1 for members with different learning rates.
    fn run(kind: OptimizerKind, steps: usize) -> Vec<f32> {
        let p = Tensor::ones([2, 1, 1], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let lr = Tensor::from_slice(&[0.1f32, 0.0]);
        let mut opt = Optimizer::new(kind, 0.0, &[&p]);
        for _ in 0..steps {
            zero_grads(&[&p]);
            (p.square().sum(Kind::Float) * 0.5).backward();
            opt.step(&[&p], &[p.grad()], &lr);
        }
        Vec::try_from(&p.detach().flatten(0, -1)).unwrap()
    }

    #[test]
    fn the_host_update_matches_the_libtorch_one() {
        // The second shape's members (19,500 elements each) update in two pieces, the second a partial one.
        for shape in [[2i64, 3, 5], [2, 130, 150]] {
            for kind in [OptimizerKind::Sgd, OptimizerKind::Adam, OptimizerKind::Adagrad, OptimizerKind::Rmsprop] {
                let p0 = crate::model::network::normal_tensor(&shape, 1);
                let lr = [0.01f32, 0.003];
                let lr_t = Tensor::from_slice(&lr);
                let on_torch = p0.copy();
                let mut on_host = vec![Vec::<f32>::try_from(&p0.flatten(0, -1)).unwrap()];
                let mut a = Optimizer::new(kind, 0.01, &[&on_torch]);
                let mut b = HostOptimizer::new(kind, 0.01, &on_host);
                for step in 0..5 {
                    let g = crate::model::network::normal_tensor(&shape, 2 + step) * (step + 1) as f64;
                    a.step(&[&on_torch], std::slice::from_ref(&g), &lr_t);
                    b.step(&mut on_host, &[Vec::<f32>::try_from(&g.flatten(0, -1)).unwrap()], &lr);
                }
                let on_host = Tensor::from_slice(&on_host[0]).view(shape);
                let d = (&on_torch - &on_host).abs().max().double_value(&[]);
                let moved = (&on_torch - &p0).abs().max().double_value(&[]);
                assert!(d < 1e-6 * moved.max(1.0) && moved > 1e-4, "{shape:?} {kind:?}: differ by {d}, moved {moved}");
            }
        }
    }

    #[test]
    fn updates_follow_the_pytorch_rules_per_member() {
        // SGD: p ← p (1 − lr) each step.
        let sgd = run(OptimizerKind::Sgd, 3);
        assert!((sgd[0] - 0.9f32.powi(3)).abs() < 1e-6);
        assert_eq!(sgd[1], 1.0, "a zero learning rate freezes its member");
        // Adam's first step moves by lr regardless of the gradient's scale.
        let adam = run(OptimizerKind::Adam, 1);
        assert!((adam[0] - 0.9).abs() < 1e-5, "{adam:?}");
        // Adagrad's first step: lr · g / |g| = lr.
        assert!((run(OptimizerKind::Adagrad, 1)[0] - 0.9).abs() < 1e-5);
        // RMSprop's first step: lr · g / √(0.01 g²) = 10 lr.
        assert!((run(OptimizerKind::Rmsprop, 1)[0] - 0.0).abs() < 1e-4);
    }
}
