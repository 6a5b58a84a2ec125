//! The differential PID baseline of paper eq. 6, batched over trials with per-trial gains, and the tuner that picks
//! its gains by minimizing the IAE on the control trajectory itself.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use crate::control::controller::Controller;
use crate::control::error::ControlError;
use crate::control::reference::Reference;
use crate::control::trial::ClosedLoop;
use crate::plant::Plant;
use crate::spec::{ControlSpec, PidJoint, PidSpec};

/// PID gains, the same for every joint: input units per rad, per rad·s and per rad/s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gains {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
}

impl Gains {
    pub fn from_spec(spec: &PidSpec) -> Self {
        Self { kp: spec.kp, ki: spec.ki, kd: spec.kd }
    }
}

/// One joint: a state of interest and the inputs its differential command drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Channel {
    /// Index in the plant's state vector.
    state: usize,
    /// Receives mid + u_diff.
    plus: usize,
    /// Receives mid − u_diff (the antagonist chamber), if the joint has one.
    minus: Option<usize>,
}

/// The joints `joints` names or, when it names none, those of the plants we know: the grub's θ = u on chambers
/// p0/p1 and φ = v on p2/p3 (p0 > p1 bends positive), the pendulum's θ on its torque.
fn channels(plant: &dyn Plant, states: &[usize], joints: &[PidJoint]) -> Result<Vec<Channel>, ControlError> {
    let given: Vec<(&str, &str, Option<&str>)> =
        joints.iter().map(|j| (j.state.as_str(), j.plus.as_str(), j.minus.as_deref())).collect();
    let pairs: &[(&str, &str, Option<&str>)] = match plant.name() {
        _ if !given.is_empty() => &given,
        "grub" => &[("u", "p0_cmd", Some("p1_cmd")), ("v", "p2_cmd", Some("p3_cmd"))],
        "pendulum" => &[("theta", "torque", None)],
        other => {
            return Err(ControlError::Pid {
                reason: format!("the {other} plant has no built-in PID joints; name them in `control.pid.joints`"),
            })
        }
    };
    let input =
        |name: &str| {
            plant.inputs().iter().position(|s| s.name == name).ok_or_else(|| ControlError::Pid {
                reason: format!("the {} plant has no input `{name}`", plant.name()),
            })
        };
    states
        .iter()
        .map(|&state| {
            let name = plant.states()[state].name;
            let &(_, plus, minus) = pairs.iter().find(|p| p.0 == name).ok_or_else(|| ControlError::Pid {
                reason: format!(
                    "state `{name}` is not a joint the PID drives on the {} plant (joints: {})",
                    plant.name(),
                    pairs.iter().map(|p| p.0).collect::<Vec<_>>().join(", ")
                ),
            })?;
            Ok(Channel { state, plus: input(plus)?, minus: minus.map(input).transpose()? })
        })
        .collect()
}

/// Differential PID on each state of interest, one gain set per trial. The derivative acts on the filtered
/// measurement (not the error), so set-point steps cause no kick; integration stops while the output is saturated
/// in the direction the error pushes (conditional anti-windup).
pub struct Pid {
    gains: Vec<Gains>,
    channels: Vec<Channel>,
    /// Derivative filter time constant, s.
    tau: f64,
    period: f64,
    nx: usize,
    u_min: Vec<f64>,
    u_max: Vec<f64>,
    /// Middle of each input's range: paper eq. 6's (p_max − p_min)/2 when p_min = 0, as on the grub.
    mid: Vec<f64>,
    /// Per trial and channel: ∫e dt, last measurement, filtered derivative of the measurement.
    integral: Vec<f64>,
    last_y: Vec<f64>,
    rate: Vec<f64>,
}

impl Pid {
    /// A PID for `plant` on the states of interest `states` through `joints` (`PidSpec::joints`), one trial per
    /// entry of `gains`, at `period` s.
    pub fn new(
        plant: &dyn Plant,
        states: &[usize],
        joints: &[PidJoint],
        gains: Vec<Gains>,
        derivative_filter: f64,
        period: f64,
    ) -> Result<Self, ControlError> {
        if gains.is_empty() {
            return Err(ControlError::Pid { reason: "no gain sets (one per trial)".into() });
        }
        if !(period.is_finite() && period > 0.0 && derivative_filter.is_finite() && derivative_filter >= 0.0) {
            return Err(ControlError::Pid {
                reason: format!(
                    "the period ({period} s) must be positive and the derivative filter ({derivative_filter} s) zero or more"
                ),
            });
        }
        let channels = channels(plant, states, joints)?;
        let b = plant.bounds();
        let mid = b.u_mid();
        let cells = gains.len() * channels.len();
        Ok(Self {
            gains,
            channels,
            tau: derivative_filter,
            period,
            nx: plant.state_dim(),
            u_min: b.u_min.clone(),
            u_max: b.u_max.clone(),
            mid,
            integral: vec![0.0; cells],
            last_y: vec![0.0; cells],
            rate: vec![0.0; cells],
        })
    }

    pub fn gains(&self) -> &[Gains] {
        &self.gains
    }
}

impl Controller for Pid {
    fn name(&self) -> String {
        "pid".into()
    }

    fn trials(&self) -> usize {
        self.gains.len()
    }

    fn act(
        &mut self,
        step: usize,
        t: f64,
        measured: &[f64],
        _: &[f64],
        reference: &Reference,
    ) -> Result<Vec<f64>, ControlError> {
        let (nu, nc) = (self.mid.len(), self.channels.len());
        if measured.len() != self.gains.len() * self.nx {
            return Err(ControlError::Controller {
                controller: self.name(),
                step,
                reason: format!(
                    "{} measured values for {} trials × {} states",
                    measured.len(),
                    self.gains.len(),
                    self.nx
                ),
            });
        }
        let target = reference.at(t);
        // Backward-Euler discretization of τ ẏ_f + y_f = ẏ.
        let blend = self.period / (self.tau + self.period);
        let mut out = Vec::with_capacity(self.gains.len() * nu);
        for (k, g) in self.gains.iter().enumerate() {
            let x = &measured[k * self.nx..(k + 1) * self.nx];
            let mut u = self.mid.clone();
            for (c, ch) in self.channels.iter().enumerate() {
                let cell = k * nc + c;
                let y = x[ch.state];
                if step == 0 {
                    self.integral[cell] = 0.0;
                    self.last_y[cell] = y;
                    self.rate[cell] = 0.0;
                }
                let raw = (y - self.last_y[cell]) / self.period;
                self.rate[cell] += blend * (raw - self.rate[cell]);
                self.last_y[cell] = y;
                let e = target[c] - y;
                let diff = |integral: f64| g.kp * e + g.ki * integral - g.kd * self.rate[cell];
                let tentative = self.integral[cell] + e * self.period;
                let mut u_diff = diff(tentative);
                let saturated = |d: f64| {
                    let over = |j: usize, v: f64| v < self.u_min[j] || v > self.u_max[j];
                    over(ch.plus, self.mid[ch.plus] + d) || ch.minus.is_some_and(|j| over(j, self.mid[j] - d))
                };
                if saturated(u_diff) && e * u_diff > 0.0 {
                    u_diff = diff(self.integral[cell]);
                } else {
                    self.integral[cell] = tentative;
                }
                u[ch.plus] = (self.mid[ch.plus] + u_diff).clamp(self.u_min[ch.plus], self.u_max[ch.plus]);
                if let Some(j) = ch.minus {
                    u[j] = (self.mid[j] - u_diff).clamp(self.u_min[j], self.u_max[j]);
                }
            }
            out.extend_from_slice(&u);
        }
        Ok(out)
    }
}

/// What the tuner found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PidTuning {
    pub gains: Gains,
    /// Total IAE of `gains` on the trajectory, rad (paper eq. 5).
    pub iae: f64,
    /// The spec's gains and their IAE (infinite if that trial failed).
    pub initial: Gains,
    pub initial_iae: f64,
    /// Closed-loop trials run.
    pub evaluations: usize,
}

/// Candidates run per lock-step batch: bounds the memory held by trajectories, not the result.
const CHUNK: usize = 64;
/// Refinement stops when the multiplicative step is below 10^this (≈ 5 %), or after this many rounds.
const MIN_STEP_DECADES: f64 = 0.02;
const MAX_ROUNDS: usize = 40;

/// Tunes the PID gains to minimize the total IAE on the trajectory of `spec` from `x0`: a coarse grid in log-gain
/// space (gains scaled to the plant's input and state ranges, integral and derivative also at zero), then a
/// pattern search that tries every ±step combination around the best point in one batch, halving the step when
/// nothing improves. All candidates see the same measurement-noise stream, so they are compared fairly.
pub fn tune_pid(
    plant: &dyn Plant,
    spec: &ControlSpec,
    reference: &Reference,
    states: &[usize],
    x0: &[f64],
    seed: u64,
) -> Result<PidTuning, ControlError> {
    let task = ClosedLoop { plant, spec, reference, states, x0 };
    let chans = channels(plant, states, &spec.pid.joints)?;
    let b = plant.bounds();
    // Gain that spans half the input range over the whole state range: the natural unit of kp, ki and kd.
    let unit = chans
        .iter()
        .map(|c| 0.5 * (b.u_max[c.plus] - b.u_min[c.plus]) / (b.x_max[c.state] - b.x_min[c.state]))
        .fold(0.0, f64::max);
    let decades = |lo: i32, hi: i32, per: i32| -> Vec<f64> {
        (lo * per..=hi * per).map(|i| unit * 10f64.powf(i as f64 / per as f64)).collect()
    };
    let (kp_grid, ki_grid, kd_grid) = (decades(-1, 3, 2), decades(-2, 2, 1), decades(-3, 1, 1));
    // The smallest non-zero value per gain; below a tenth of it a gain snaps to zero.
    let floors = [kp_grid[0], ki_grid[0], kd_grid[0]];

    let mut seen: HashMap<[u64; 3], f64> = HashMap::new();
    let initial = Gains::from_spec(&spec.pid);
    let start = [initial.kp, initial.ki, initial.kd];
    let mut grid = vec![start];
    for &kp in &kp_grid {
        for &ki in std::iter::once(&0.0).chain(&ki_grid) {
            for &kd in std::iter::once(&0.0).chain(&kd_grid) {
                grid.push([kp, ki, kd]);
            }
        }
    }
    evaluate(&task, seed, &mut seen, &grid)?;
    let mut best = best_of(&grid, &seen);

    let mut step = 0.5;
    for _ in 0..MAX_ROUNDS {
        if step < MIN_STEP_DECADES {
            break;
        }
        let options: Vec<Vec<f64>> = (0..3).map(|i| neighbours(best[i], step, floors[i])).collect();
        let mut around = Vec::with_capacity(27);
        for &a in &options[0] {
            for &b in &options[1] {
                for &c in &options[2] {
                    around.push([a, b, c]);
                }
            }
        }
        evaluate(&task, seed, &mut seen, &around)?;
        let candidate = best_of(&around, &seen);
        if seen[&key(&candidate)] < seen[&key(&best)] {
            best = candidate;
        } else {
            step *= 0.5;
        }
    }
    let iae = seen[&key(&best)];
    if !iae.is_finite() {
        return Err(ControlError::Tune {
            reason: format!("all {} candidate gain sets failed their trials", seen.len()),
        });
    }
    Ok(PidTuning {
        gains: Gains { kp: best[0], ki: best[1], kd: best[2] },
        iae,
        initial,
        initial_iae: seen[&key(&start)],
        evaluations: seen.len(),
    })
}

/// Runs the candidates not yet in `seen`, in lock-step batches, and records their objectives there.
fn evaluate(
    task: &ClosedLoop,
    seed: u64,
    seen: &mut HashMap<[u64; 3], f64>,
    candidates: &[[f64; 3]],
) -> Result<(), ControlError> {
    let mut fresh: Vec<[f64; 3]> = Vec::new();
    for c in candidates {
        if !seen.contains_key(&key(c)) && !fresh.iter().any(|f| key(f) == key(c)) {
            fresh.push(*c);
        }
    }
    for chunk in fresh.chunks(CHUNK) {
        let gains = chunk.iter().map(|g| Gains { kp: g[0], ki: g[1], kd: g[2] }).collect();
        let mut pid = Pid::new(
            task.plant,
            task.states,
            &task.spec.pid.joints,
            gains,
            task.spec.pid.derivative_filter,
            task.spec.period(),
        )?;
        let results = task.run(&mut pid, seed, &vec![0; chunk.len()])?;
        for (g, r) in chunk.iter().zip(results) {
            seen.insert(key(g), r.objective());
        }
    }
    Ok(())
}

fn key(g: &[f64; 3]) -> [u64; 3] {
    g.map(f64::to_bits)
}

/// The lowest-IAE candidate (the first of equals, so that ties keep the earlier point).
fn best_of(candidates: &[[f64; 3]], seen: &HashMap<[u64; 3], f64>) -> [f64; 3] {
    let mut best = candidates[0];
    for c in candidates {
        if seen[&key(c)] < seen[&key(&best)] {
            best = *c;
        }
    }
    best
}

/// A gain, and one multiplicative step of `decades` down and up; zero's neighbour is the grid's `floor`.
fn neighbours(v: f64, decades: f64, floor: f64) -> Vec<f64> {
    if v == 0.0 {
        return vec![0.0, floor];
    }
    let factor = 10f64.powf(decades);
    let down = if v / factor < 0.1 * floor { 0.0 } else { v / factor };
    vec![v, down, v * factor]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::trial::run_trials;
    use crate::control::trial::tests::steps;
    use crate::plant::{Grub, Pendulum};
    use std::path::Path;

    fn reference(plant: &dyn Plant, spec: &ControlSpec, states: &[usize]) -> Reference {
        Reference::new(&spec.reference, &crate::plant::Robot::of(plant), states, Path::new(".")).unwrap()
    }

    #[test]
    fn one_step_by_hand_on_the_pendulum_and_the_grub() {
        let pendulum = Pendulum::default();
        let spec = ControlSpec { reference: steps(vec![vec![0.5]], 1.0), ..Default::default() };
        let r = reference(&pendulum, &spec, &[1]);
        let (dt, tau) = (0.01, 0.05);
        let g = Gains { kp: 2.0, ki: 3.0, kd: 0.4 };
        let mut pid = Pid::new(&pendulum, &[1], &[], vec![g], tau, dt).unwrap();
        // Step 0: no derivative yet; the integral already holds e·dt.
        let u0 = pid.act(0, 0.0, &[0.0, 0.1], &[0.0], &r).unwrap();
        let e0 = 0.4;
        assert!((u0[0] - (2.0 * e0 + 3.0 * e0 * dt)).abs() < 1e-15, "{u0:?}");
        // Step 1: θ rose by 0.02, so the measured rate is 2 rad/s, filtered by dt / (τ + dt).
        let u1 = pid.act(1, dt, &[9.0, 0.12], &[0.0], &r).unwrap();
        let e1 = 0.38;
        let rate = dt / (tau + dt) * 2.0;
        let expect = 2.0 * e1 + 3.0 * (e0 + e1) * dt - 0.4 * rate;
        assert!((u1[0] - expect).abs() < 1e-12, "{} vs {expect}", u1[0]);

        // The grub: θ error drives p0 up and p1 down around 137.5 kPa, φ error p2/p3, with the same gains.
        let grub = Grub::default();
        let spec = ControlSpec { reference: steps(vec![vec![0.2, -0.1]], 1.0), ..Default::default() };
        let r = reference(&grub, &spec, &[6, 7]);
        let mut pid = Pid::new(&grub, &[6, 7], &[], vec![Gains { kp: 100.0, ki: 0.0, kd: 0.0 }], tau, dt).unwrap();
        let x = [200.0, 200.0, 200.0, 200.0, 0.0, 0.0, 0.05, 0.1];
        let u = pid.act(0, 0.0, &x, &[0.0; 4], &r).unwrap();
        let (du, dv) = (100.0 * 0.15, 100.0 * -0.2);
        let expect = [137.5 + du, 137.5 - du, 137.5 + dv, 137.5 - dv];
        assert!(u.iter().zip(&expect).all(|(a, b)| (a - b).abs() < 1e-12), "{u:?}");
        // A huge gain saturates both chambers of a pair at their limits.
        let mut hot = Pid::new(&grub, &[6, 7], &[], vec![Gains { kp: 1e5, ki: 0.0, kd: 0.0 }], tau, dt).unwrap();
        assert_eq!(hot.act(0, 0.0, &x, &[0.0; 4], &r).unwrap(), vec![275.0, 0.0, 0.0, 275.0]);
        // States the PID cannot drive, and periods it cannot divide by, are refused.
        assert!(Pid::new(&grub, &[0], &[], vec![g], tau, dt).is_err());
        assert!(Pid::new(&grub, &[6], &[], vec![g], tau, 0.0).is_err());
    }

    #[test]
    fn anti_windup_stops_the_integral_while_saturated() {
        let pendulum = Pendulum::default();
        let spec = ControlSpec { reference: steps(vec![vec![1.0]], 1.0), ..Default::default() };
        let r = reference(&pendulum, &spec, &[1]);
        let g = Gains { kp: 0.0, ki: 1.0, kd: 0.0 };
        let mut pid = Pid::new(&pendulum, &[1], &[], vec![g], 0.0, 0.01).unwrap();
        // e = 1 for 1000 steps: a free integral would reach 10 and need ~800 steps of e = −1 to leave saturation.
        for step in 0..1000 {
            pid.act(step, step as f64 * 0.01, &[0.0, 0.0], &[0.0], &r).unwrap();
        }
        assert!(pid.integral[0] <= 2.0 + 1e-9, "integral {}", pid.integral[0]);
        let u = pid.act(1000, 10.0, &[0.0, 2.0], &[0.0], &r).unwrap();
        assert!(u[0] < 2.0, "still saturated: {u:?}");
    }

    #[test]
    fn a_batch_of_pids_equals_lone_runs() {
        let grub = Grub::default();
        let spec = ControlSpec {
            duration: 3.0,
            reference: steps(vec![vec![0.3, -0.2], vec![-0.1, 0.4]], 1.5),
            measurement_noise: 0.002,
            ..Default::default()
        };
        let r = reference(&grub, &spec, &[6, 7]);
        let x0 = grub.default_state();
        let gains = vec![
            Gains { kp: 50.0, ki: 10.0, kd: 1.0 },
            Gains { kp: 200.0, ki: 0.0, kd: 5.0 },
            Gains { kp: 400.0, ki: 100.0, kd: 0.0 },
        ];
        let pid = |g: Vec<Gains>| Pid::new(&grub, &[6, 7], &[], g, 0.05, spec.period()).unwrap();
        let task = ClosedLoop { plant: &grub, spec: &spec, reference: &r, states: &[6, 7], x0: &x0 };
        let batch = task.run(&mut pid(gains.clone()), 9, &[0, 1, 2]).unwrap();
        for (k, g) in gains.iter().enumerate() {
            let lone = task.run(&mut pid(vec![*g]), 9, &[k as u64]).unwrap();
            assert_eq!(lone[0].trajectory.state, batch[k].trajectory.state, "trial {k}");
            assert_eq!(lone[0].trajectory.command, batch[k].trajectory.command, "trial {k}");
            assert_eq!(lone[0].iae, batch[k].iae, "trial {k}");
        }
        // And the public runner gives trial k stream k: the same batch.
        let public = run_trials(&grub, &mut pid(gains.clone()), &spec, &r, &[6, 7], &x0, 9).unwrap();
        assert!((0..3).all(|k| public[k].trajectory.state == batch[k].trajectory.state));
        // The gains matter, so the comparison above could fail.
        assert_ne!(batch[0].trajectory.state, batch[1].trajectory.state);
    }

    #[test]
    fn tuner_beats_the_initial_gains_and_an_independent_grid() {
        let grub = Grub::default();
        let spec = ControlSpec {
            duration: 6.0,
            reference: steps(vec![vec![0.0, 0.0], vec![0.4, -0.3]], 1.0),
            pid: PidSpec { kp: 20.0, ..Default::default() },
            ..Default::default()
        };
        let r = reference(&grub, &spec, &[6, 7]);
        let x0 = grub.default_state();
        let tuned = tune_pid(&grub, &spec, &r, &[6, 7], &x0, 0).unwrap();
        assert!(tuned.iae <= tuned.initial_iae, "{tuned:?}");
        assert!(tuned.evaluations > 100, "{tuned:?}");
        let mut grid = Vec::new();
        for kp in [30.0, 150.0, 600.0] {
            for ki in [0.0, 20.0, 200.0] {
                for kd in [0.0, 2.0, 20.0] {
                    grid.push(Gains { kp, ki, kd });
                }
            }
        }
        let mut pid = Pid::new(&grub, &[6, 7], &[], grid.clone(), 0.05, spec.period()).unwrap();
        let results = run_trials(&grub, &mut pid, &spec, &r, &[6, 7], &x0, 0).unwrap();
        for (g, res) in grid.iter().zip(&results) {
            assert!(tuned.iae <= res.objective() + 1e-9, "{g:?}: {} beats tuned {tuned:?}", res.objective());
        }
        // The reported IAE is the one a fresh run of the tuned gains gets.
        let mut pid = Pid::new(&grub, &[6, 7], &[], vec![tuned.gains], 0.05, spec.period()).unwrap();
        let again = run_trials(&grub, &mut pid, &spec, &r, &[6, 7], &x0, 0).unwrap();
        assert_eq!(again[0].iae.total, tuned.iae);

        // The pendulum: one torque channel, no antagonist.
        let pendulum = Pendulum::default();
        let spec = ControlSpec {
            duration: 4.0,
            reference: steps(vec![vec![0.0], vec![0.3]], 2.0),
            pid: PidSpec { kp: 1.0, ..Default::default() },
            ..Default::default()
        };
        let r = reference(&pendulum, &spec, &[1]);
        let x0 = pendulum.default_state();
        let tuned = tune_pid(&pendulum, &spec, &r, &[1], &x0, 0).unwrap();
        assert!(tuned.iae <= tuned.initial_iae, "{tuned:?}");
        let grid: Vec<Gains> = [0.5, 2.0, 8.0]
            .iter()
            .flat_map(|&kp| [0.0, 1.0].into_iter().flat_map(move |ki| [0.0, 0.2].map(|kd| Gains { kp, ki, kd })))
            .collect();
        let mut pid = Pid::new(&pendulum, &[1], &[], grid.clone(), 0.05, spec.period()).unwrap();
        let results = run_trials(&pendulum, &mut pid, &spec, &r, &[1], &x0, 0).unwrap();
        for (g, res) in grid.iter().zip(&results) {
            assert!(tuned.iae <= res.objective() + 1e-9, "{g:?}: {} beats tuned {tuned:?}", res.objective());
        }
    }

    #[test]
    fn tuned_pid_tracks_a_grub_step() {
        let grub = Grub::default();
        let spec = ControlSpec { duration: 8.0, reference: steps(vec![vec![0.5, -0.3]], 8.0), ..Default::default() };
        let r = reference(&grub, &spec, &[6, 7]);
        let x0 = grub.default_state();
        let tuned = tune_pid(&grub, &spec, &r, &[6, 7], &x0, 0).unwrap();
        let mut pid = Pid::new(&grub, &[6, 7], &[], vec![tuned.gains], 0.05, spec.period()).unwrap();
        let out = &run_trials(&grub, &mut pid, &spec, &r, &[6, 7], &x0, 0).unwrap()[0];
        let last = &out.trajectory.state[out.trajectory.state.len() - 8..];
        assert!((last[6] - 0.5).abs() < 0.05 && (last[7] + 0.3).abs() < 0.03, "{tuned:?}: final {last:?}");
        // Without feedback the joint stays straight: every step costs the whole set point.
        let mut off =
            Pid::new(&grub, &[6, 7], &[], vec![Gains { kp: 0.0, ki: 0.0, kd: 0.0 }], 0.05, spec.period()).unwrap();
        let idle = &run_trials(&grub, &mut off, &spec, &r, &[6, 7], &x0, 0).unwrap()[0];
        assert!((idle.iae.total - 0.8 * 800.0).abs() < 1e-6, "{}", idle.iae.total);
        assert!(tuned.iae.is_finite() && tuned.iae < 0.5 * idle.iae.total, "{tuned:?}");
    }

    /// Times the tuner on the default grub task (the paper's 100 Hz, 20 s step trajectory); run with
    /// `cargo test --release -- --ignored --nocapture tuning_time`.
    #[test]
    #[ignore]
    fn tuning_time_on_the_default_grub_task() {
        let grub = Grub::default();
        let spec = ControlSpec::default();
        let r = reference(&grub, &spec, &[6, 7]);
        let start = std::time::Instant::now();
        let tuned = tune_pid(&grub, &spec, &r, &[6, 7], &grub.default_state(), 0).unwrap();
        println!("tuned in {:.2} s: {tuned:?}", start.elapsed().as_secs_f64());
    }
}
