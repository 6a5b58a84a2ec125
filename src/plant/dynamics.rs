//! The `Plant` trait: what every simulated robot offers to data generation and to closed-loop control.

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

/// A continuous-time plant ẋ = f(x, u). Batches are row-major: `rows × n` values in one slice.
pub trait Plant: Send + Sync {
    fn name(&self) -> &'static str;
    fn states(&self) -> &'static [Signal];
    fn inputs(&self) -> &'static [Signal];
    fn bounds(&self) -> &Bounds;
    /// Writes ẋ for every row of `x` (rows × nx) under `u` (rows × nu) into `dx` (rows × nx).
    fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]);
    fn default_state(&self) -> Vec<f64>;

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

fn sample_box(rng: &mut Rng, rows: usize, lo: &[f64], hi: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(rows * lo.len());
    for _ in 0..rows {
        for (l, h) in lo.iter().zip(hi) {
            out.push(rng.range(*l, *h));
        }
    }
    out
}
