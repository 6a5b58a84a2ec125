//! The `Plant` trait: what every simulated robot offers to data generation and to closed-loop control, and
//! `Instances`, copies of a plant stepped together. A plant given as ẋ = f(x, u) (`Ode`) is integrated by RK4; a
//! simulator that keeps more state than moldy observes (MuJoCo's) steps its own copies.

use std::collections::HashSet;
use std::sync::Mutex;

use crate::util::rng::Rng;

/// A named signal with its unit, for CSV headers, figures and messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Signal {
    pub name: &'static str,
    pub unit: &'static str,
}

/// Box bounds on states and inputs, in physical units.
#[derive(Clone, Debug, PartialEq)]
pub struct Bounds {
    pub x_min: Vec<f64>,
    pub x_max: Vec<f64>,
    pub u_min: Vec<f64>,
    pub u_max: Vec<f64>,
}

impl Bounds {
    /// The middle of each input's range: where trials start, and the PID's operating point.
    pub fn u_mid(&self) -> Vec<f64> {
        self.u_min.iter().zip(&self.u_max).map(|(lo, hi)| 0.5 * (lo + hi)).collect()
    }
}

/// A simulated robot: its signals, bounds and starting state, and copies of it to step. Batches are row-major:
/// `rows × n` values in one slice.
pub trait Plant: Send + Sync {
    fn name(&self) -> &'static str;
    fn states(&self) -> &'static [Signal];
    fn inputs(&self) -> &'static [Signal];
    fn bounds(&self) -> &Bounds;
    fn default_state(&self) -> Vec<f64>;
    /// Copies of the plant at the states `x0` (rows × nx).
    fn instances(&self, x0: &[f64]) -> Box<dyn Instances>;
    /// The simulator's own step, s, that every step a copy takes is a whole number of (MuJoCo's timestep); None
    /// for an integrator, which takes any step.
    fn timestep(&self) -> Option<f64> {
        None
    }

    fn state_dim(&self) -> usize {
        self.states().len()
    }
    fn input_dim(&self) -> usize {
        self.inputs().len()
    }

    /// `rows` states drawn uniformly inside the state bounds.
    fn sample_states(&self, rng: &mut Rng, rows: usize) -> Vec<f64> {
        let b = self.bounds();
        sample_box(rng, rows, &b.x_min, &b.x_max)
    }

    /// `rows` commands drawn uniformly inside the input bounds.
    fn sample_inputs(&self, rng: &mut Rng, rows: usize) -> Vec<f64> {
        let b = self.bounds();
        sample_box(rng, rows, &b.u_min, &b.u_max)
    }
}

/// A plant given by its continuous-time dynamics ẋ = f(x, u), whose state is all there is to it.
pub trait Ode: Plant {
    /// Writes ẋ for every row of `x` (rows × nx) under `u` (rows × nu) into `dx` (rows × nx).
    fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]);
}

/// Copies of a plant advancing together, each under its own held command. The states are what moldy observes of
/// each copy; a simulator may keep more (MuJoCo's full physics state) and carries it from step to step.
pub trait Instances: Send {
    /// The copies' observed states, rows × nx.
    fn states(&self) -> &[f64];
    /// Puts the copies at the states `x` (rows × nx); their number becomes `rows`. What a state leaves open (a
    /// simulator's unobserved parts) starts as the plant's own initial state has it.
    fn reset(&mut self, x: &[f64]);
    /// Advances the copies `rows` (every copy when None) by `dt`, in `substeps` steps for an integrator, each
    /// under its row of `u` (one per copy advanced) held constant.
    fn step(&mut self, rows: Option<&[usize]>, u: &[f64], dt: f64, substeps: usize);
}

/// `name` as a `&'static str`, stored once per distinct name: the signals of a plant built at run time (a MuJoCo
/// model's) take the same form as a built-in plant's, and building the plant again adds nothing.
pub fn intern(name: &str) -> &'static str {
    static NAMES: Mutex<Option<HashSet<&'static str>>> = Mutex::new(None);
    let mut names = NAMES.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let names = names.get_or_insert_with(HashSet::new);
    if let Some(&known) = names.get(name) {
        return known;
    }
    let leaked: &'static str = Box::leak(name.to_string().into_boxed_str());
    names.insert(leaked);
    leaked
}

fn sample_box(rng: &mut Rng, rows: usize, lo: &[f64], hi: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(rows * lo.len());
    for _ in 0..rows {
        for (l, h) in lo.iter().zip(hi) {
            out.push(rng.range(*l, *h));
        }
    }
    out
}
