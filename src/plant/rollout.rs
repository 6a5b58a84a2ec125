//! A plant's response to a command sequence (zero-order hold per period): what `moldy simulate` writes and what
//! users compare with their hardware logs.

use super::dynamics::Plant;

/// States x₀ … xₙ (row-major, (n + 1) × nx) under `commands` (n × nu), each held for `dt` (in `substeps` RK4 steps
/// for an ODE plant).
pub fn rollout(plant: &dyn Plant, x0: &[f64], commands: &[f64], dt: f64, substeps: usize) -> Vec<f64> {
    let (nx, nu) = (plant.state_dim(), plant.input_dim());
    assert_eq!(x0.len(), nx, "x0 has the wrong length");
    let steps = commands.len() / nu;
    let mut out = Vec::with_capacity((steps + 1) * nx);
    let mut copy = plant.instances(x0);
    out.extend_from_slice(copy.states());
    for u in commands.chunks_exact(nu) {
        copy.step(None, u, dt, substeps);
        out.extend_from_slice(copy.states());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::Grub;

    #[test]
    fn pressures_approach_a_held_command_exponentially() {
        let plant = Grub::default();
        let x0 = plant.default_state();
        let commands: Vec<f64> = (0..100).flat_map(|_| [250.0, 250.0, 100.0, 100.0]).collect();
        let xs = rollout(&plant, &x0, &commands, 0.01, 2);
        assert_eq!(xs.len(), 101 * 8);
        // ṗ = α (p_cmd − p) decouples from the mechanics: p(t) = p_cmd + (p0 − p_cmd) e^{−αt}.
        let expected = 250.0 + (200.0 - 250.0) * (-2.856f64 * 1.0).exp();
        assert!((xs[100 * 8] - expected).abs() < 1e-6, "{} vs {expected}", xs[100 * 8]);
        // p2 = p3 and p0 = p1 give no torque: the joint stays straight.
        assert!(xs[100 * 8 + 6].abs() < 1e-12 && xs[100 * 8 + 7].abs() < 1e-12);
    }
}
