//! `Planner`: a controller that plans on a `RolloutModel` (NEMPC, MPPI, CEM), built by the one function that maps
//! the spec's choice to it, for the control stage, the baselines, `moldy control`, `moldy live` and the bench alike.

use crate::control::cem::Cem;
use crate::control::controller::Controller;
use crate::control::error::ControlError;
use crate::control::mppi::Mppi;
use crate::control::nempc::Nempc;
use crate::control::rollout::RolloutModel;
use crate::plant::Bounds;
use crate::spec::{ControlSpec, ControllerChoice};

/// A planning controller, with the model's one-step prediction that live control's delay compensation plans from.
pub trait Planner: Controller {
    /// The model's state one control period after `measured` (trials × nx) under `u` (trials × nu).
    fn predict(&self, measured: &[f64], u: &[f64]) -> Result<Vec<f64>, ControlError>;
}

impl Planner for Nempc {
    fn predict(&self, measured: &[f64], u: &[f64]) -> Result<Vec<f64>, ControlError> {
        Nempc::predict(self, measured, u)
    }
}

impl Planner for Mppi {
    fn predict(&self, measured: &[f64], u: &[f64]) -> Result<Vec<f64>, ControlError> {
        Mppi::predict(self, measured, u)
    }
}

impl Planner for Cem {
    fn predict(&self, measured: &[f64], u: &[f64]) -> Result<Vec<f64>, ControlError> {
        Cem::predict(self, measured, u)
    }
}

/// The `controller` of `control`'s sections on `model`, one trial per member, trial k seeded by `seeds[k]`;
/// `bounds` are the plant's and `states` the indices of the states of interest.
pub fn planner(
    controller: ControllerChoice,
    model: Box<dyn RolloutModel>,
    control: &ControlSpec,
    bounds: &Bounds,
    states: &[usize],
    seeds: &[u64],
) -> Result<Box<dyn Planner>, ControlError> {
    Ok(match controller {
        ControllerChoice::Nempc => Box::new(Nempc::new(model, control, bounds, states, seeds)?),
        ControllerChoice::Mppi => Box::new(Mppi::new(model, control, bounds, states, seeds)?),
        ControllerChoice::Cem => Box::new(Cem::new(model, control, bounds, states, seeds)?),
    })
}
