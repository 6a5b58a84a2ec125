//! The controller: what closed-loop control asks of NEMPC, the PID or a replayed schedule, whether the loop steps
//! a simulated plant (`trial`) or reads and commands a robot (`live`). It sees measured states and a reference,
//! never the plant.

use crate::control::error::ControlError;
use crate::control::reference::Reference;

/// A controller of `trials()` independent trials at once (one per model, or per gain set).
pub trait Controller {
    /// Names the controller in results and messages.
    fn name(&self) -> String;

    /// Trials served by one call of `act`.
    fn trials(&self) -> usize;

    /// The commands (trials × nu, row-major) for control step `step` at time `t`, s, from the measured states
    /// (trials × nx) and the commands applied during the previous step (trials × nu; before the first step, the
    /// middle of the input bounds in a simulated trial, the safe command live). Step 0 starts a new run: a
    /// controller resets whatever it carries over. Rows of trials that have failed are still passed (frozen at
    /// their last good state); their commands are ignored.
    fn act(
        &mut self,
        step: usize,
        t: f64,
        measured: &[f64],
        last_u: &[f64],
        reference: &Reference,
    ) -> Result<Vec<f64>, ControlError>;

    /// The commands the last `act` planned for trial 0 at the steps after its own (entry 0 is the next step's):
    /// what live control publishes when a later solve misses its deadline. Empty for a controller that plans one
    /// step at a time.
    fn plan_ahead(&self) -> Vec<Vec<f64>> {
        Vec::new()
    }
}

/// A boxed controller is one: a caller may hold planners of different kinds side by side.
impl<C: Controller + ?Sized> Controller for Box<C> {
    fn name(&self) -> String {
        (**self).name()
    }
    fn trials(&self) -> usize {
        (**self).trials()
    }
    fn act(
        &mut self,
        step: usize,
        t: f64,
        measured: &[f64],
        last_u: &[f64],
        reference: &Reference,
    ) -> Result<Vec<f64>, ControlError> {
        (**self).act(step, t, measured, last_u, reference)
    }
    fn plan_ahead(&self) -> Vec<Vec<f64>> {
        (**self).plan_ahead()
    }
}
