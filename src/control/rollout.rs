//! `RolloutModel`: what NEMPC needs of a dynamics model — a batched step of E members × P candidates on one
//! device, and the whole-horizon rollout built from it (which a back end may fuse).

use tch::{Device, Kind, Tensor};

/// A discrete-time model x⁺ = f(x, u) at the control period, for E members (one per trial) at once.
pub trait RolloutModel {
    /// Names the model in the controller's name ("analytical", "learned").
    fn name(&self) -> String;
    /// Members, one per trial served.
    fn members(&self) -> usize;
    fn state_dim(&self) -> usize;
    fn input_dim(&self) -> usize;
    /// Where the tensors passed to and returned by `step` and `rollout` live.
    fn device(&self) -> Device;
    /// Element type of states and commands (`Float` for networks, `Double` for the analytical plant).
    fn kind(&self) -> Kind;
    /// One control period for every member and candidate: `x [E, P, nx]`, `u [E, P, nu]` → `x⁺ [E, P, nx]`.
    fn step(&self, x: &Tensor, u: &Tensor) -> Tensor;
    /// Whether `rollout` runs threads of its own rather than libtorch's (the fused CPU kernel): the caller's small
    /// libtorch ops then go on one thread, so that OpenMP workers spinning after them do not take the cores the
    /// rollout needs (see `control::learned_rollout::with_libtorch_on_one_thread`).
    fn runs_own_threads(&self) -> bool {
        false
    }
    /// The states after each command of a horizon: `x0 [E, P, nx]`, `u [E, P, H, nu]` → `[E, P, H, nx]`. One
    /// `step` per horizon step unless a back end overrides it.
    fn rollout(&self, x0: &Tensor, u: &Tensor) -> Tensor {
        stepwise_rollout(self, x0, u)
    }
}

/// The rollout as one `model.step` per horizon step: `x0 [E, P, nx]`, `u [E, P, H, nu]` → `[E, P, H, nx]`. The
/// default `RolloutModel::rollout`, and the libtorch path of a back end whose fused kernel does not apply.
pub(crate) fn stepwise_rollout<M: RolloutModel + ?Sized>(model: &M, x0: &Tensor, u: &Tensor) -> Tensor {
    let horizon = u.size()[2];
    let mut x = x0.shallow_clone();
    let mut states = Vec::with_capacity(horizon as usize);
    for i in 0..horizon {
        x = model.step(&x, &u.select(2, i));
        states.push(x.shallow_clone());
    }
    Tensor::stack(&states, 2)
}
