//! Simulated data: the paper's i.i.d. random samples, and step / sine command trajectories (the hardware protocol).

use super::transitions::Transitions;
use crate::plant::Plant;
use crate::spec::{GeneratorSpec, SimulateSpec};
use crate::util::rng::Rng;

/// Generates `spec.samples` transitions from `plant`, every draw from `rng`.
pub fn simulate(plant: &dyn Plant, spec: &SimulateSpec, rng: &mut Rng) -> Transitions {
    match &spec.generator {
        GeneratorSpec::Random(_) => random(plant, spec.samples, spec.dt, spec.substeps, rng),
        GeneratorSpec::Step(g) => {
            let mut hold = Hold { left: 0, u: Vec::new() };
            trajectory(plant, spec, rng, |rng, u| {
                if hold.left == 0 {
                    hold.u = plant.sample_inputs(rng, 1);
                    hold.left = ((rng.range(g.hold_min, g.hold_max) / spec.dt).round() as usize).max(1);
                }
                hold.left -= 1;
                u.copy_from_slice(&hold.u);
            })
        }
        GeneratorSpec::Sine(g) => {
            let b = plant.bounds();
            let nu = plant.input_dim();
            let mut freq: Vec<f64> = (0..nu).map(|_| rng.range(g.frequency_min, g.frequency_max)).collect();
            let mut phase: Vec<f64> = (0..nu).map(|_| rng.range(0.0, std::f64::consts::TAU)).collect();
            trajectory(plant, spec, rng, |rng, u| {
                for j in 0..nu {
                    let (mid, amp) = ((b.u_max[j] + b.u_min[j]) / 2.0, (b.u_max[j] - b.u_min[j]) / 2.0);
                    u[j] = mid + amp * phase[j].sin();
                    let before = (phase[j] / std::f64::consts::TAU).floor();
                    phase[j] += std::f64::consts::TAU * freq[j] * spec.dt;
                    // A new frequency after each full period keeps the command continuous yet varied.
                    if (phase[j] / std::f64::consts::TAU).floor() > before {
                        freq[j] = rng.range(g.frequency_min, g.frequency_max);
                    }
                }
            })
        }
    }
}

/// A trajectory of `steps` model steps from the plant's default state under random commands held between
/// `hold_min` and `hold_max` seconds (open-loop validation's ground truth).
pub fn held_commands(
    plant: &dyn Plant,
    steps: usize,
    dt: f64,
    substeps: usize,
    hold: (f64, f64),
    rng: &mut Rng,
) -> Transitions {
    let spec = SimulateSpec {
        generator: GeneratorSpec::Step(crate::spec::StepGenerator { hold_min: hold.0, hold_max: hold.1 }),
        samples: steps,
        dt,
        substeps,
        target: Default::default(),
        normalization: Default::default(),
        validation_fraction: 0.2,
    };
    simulate(plant, &spec, rng)
}

struct Hold {
    left: usize,
    u: Vec<f64>,
}

/// Copies of the plant stepped at once by the random generator: a simulator's copy can be large (MuJoCo's `mjData`
/// reserves its solver's arena), so the samples go through a bounded set of copies, block by block.
const RANDOM_BLOCK: usize = 256;

/// Independent states and commands uniform in the bounds, each propagated one step. A state is what the plant
/// holds once put there (a simulator's sensors are its own reading of it, not the draw).
fn random(plant: &dyn Plant, rows: usize, dt: f64, substeps: usize, rng: &mut Rng) -> Transitions {
    let (nx, nu) = (plant.state_dim(), plant.input_dim());
    let drawn = plant.sample_states(rng, rows);
    let u = plant.sample_inputs(rng, rows);
    let mut copies = plant.instances(&[]);
    let (mut x, mut x_next) = (Vec::with_capacity(rows * nx), Vec::with_capacity(rows * nx));
    for (states, commands) in drawn.chunks(RANDOM_BLOCK * nx).zip(u.chunks(RANDOM_BLOCK * nu)) {
        copies.reset(states);
        x.extend_from_slice(copies.states());
        copies.step(None, commands, dt, substeps);
        x_next.extend_from_slice(copies.states());
    }
    Transitions { nx, nu, x, u, x_next, sequential: false }
}

/// One trajectory from the default state under commands from `command`; states are clipped to the bounds, as a
/// real robot stops at its joint limits.
fn trajectory(
    plant: &dyn Plant,
    spec: &SimulateSpec,
    rng: &mut Rng,
    mut command: impl FnMut(&mut Rng, &mut [f64]),
) -> Transitions {
    let (nx, nu, rows) = (plant.state_dim(), plant.input_dim(), spec.samples);
    let b = plant.bounds().clone();
    let mut copy = plant.instances(&plant.default_state());
    let mut x = copy.states().to_vec();
    let mut u = vec![0.0; nu];
    let mut xs = Vec::with_capacity(rows * nx);
    let mut us = Vec::with_capacity(rows * nu);
    let mut next = Vec::with_capacity(rows * nx);
    for _ in 0..rows {
        command(rng, &mut u);
        xs.extend_from_slice(&x);
        us.extend_from_slice(&u);
        copy.step(None, &u, spec.dt, spec.substeps);
        let clipped = x.iter_mut().zip(copy.states()).zip(b.x_min.iter().zip(&b.x_max));
        let mut outside = false;
        for ((v, &reached), (lo, hi)) in clipped {
            *v = reached.clamp(*lo, *hi);
            outside |= *v != reached;
        }
        if outside {
            copy.reset(&x);
            x.copy_from_slice(copy.states());
        }
        next.extend_from_slice(&x);
    }
    Transitions { nx, nu, x: xs, u: us, x_next: next, sequential: true }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Grub, Pendulum, Rk4};
    use crate::spec::{RandomGenerator, SineGenerator, StepGenerator};

    fn spec(generator: GeneratorSpec, samples: usize) -> SimulateSpec {
        SimulateSpec {
            generator,
            samples,
            dt: 0.01,
            substeps: 1,
            target: Default::default(),
            normalization: Default::default(),
            validation_fraction: 0.2,
        }
    }

    #[test]
    fn random_samples_lie_in_bounds_and_are_one_rk4_step() {
        let plant = Grub::default();
        let t = simulate(&plant, &spec(GeneratorSpec::Random(RandomGenerator {}), 500), &mut Rng::new(3));
        assert_eq!(t.rows(), 500);
        let b = plant.bounds();
        for r in 0..500 {
            for j in 0..8 {
                let v = t.x[r * 8 + j];
                assert!(v >= b.x_min[j] && v <= b.x_max[j]);
            }
        }
        // Row 7 re-propagated alone gives the same next state.
        let mut x = t.x[7 * 8..8 * 8].to_vec();
        Rk4::new().step(&plant, &mut x, &t.u[7 * 4..8 * 4], 0.01, 1);
        assert_eq!(x, t.x_next[7 * 8..8 * 8]);
        // Pressures move toward their commands: ṗ = α (p_cmd − p).
        let (p, cmd, pn) = (t.x[0], t.u[0], t.x_next[0]);
        assert!((pn - p) * (cmd - p) >= 0.0);
    }

    #[test]
    fn step_commands_are_held_between_one_and_five_seconds() {
        let plant = Pendulum::default();
        let t = simulate(&plant, &spec(GeneratorSpec::Step(StepGenerator::default()), 3000), &mut Rng::new(4));
        assert!(t.sequential);
        // Rows chain: the next state of row r is the state of row r + 1.
        for r in 0..2999 {
            assert_eq!(t.x_next[r * 2..r * 2 + 2], t.x[(r + 1) * 2..(r + 2) * 2]);
        }
        let mut runs = vec![1usize];
        for r in 1..3000 {
            if t.u[r] == t.u[r - 1] {
                *runs.last_mut().unwrap() += 1;
            } else {
                runs.push(1);
            }
        }
        // Every complete hold (not the last, cut by the sample count) lasts 1–5 s = 100–500 steps.
        for &len in &runs[..runs.len() - 1] {
            assert!((100..=500).contains(&len), "hold of {len} steps");
        }
    }

    #[test]
    fn sine_commands_stay_in_bounds_and_same_seed_is_bit_identical() {
        let plant = Grub::default();
        let s = spec(GeneratorSpec::Sine(SineGenerator::default()), 2000);
        let a = simulate(&plant, &s, &mut Rng::new(5));
        let b = simulate(&plant, &s, &mut Rng::new(5));
        assert_eq!(a, b);
        assert!(a.u.iter().all(|&v| (0.0..=275.0).contains(&v)));
        // Continuous: consecutive commands differ by at most 2π f_max dt of the amplitude.
        let max_jump =
            a.u.chunks(4)
                .zip(a.u.chunks(4).skip(1))
                .flat_map(|(p, q)| p.iter().zip(q).map(|(x, y)| (x - y).abs()))
                .fold(0.0, f64::max);
        assert!(max_jump <= 137.5 * std::f64::consts::TAU * 1.0 * 0.01 + 1e-9, "{max_jump}");
        let c = simulate(&plant, &s, &mut Rng::new(6));
        assert_ne!(a.u, c.u);
    }
}
