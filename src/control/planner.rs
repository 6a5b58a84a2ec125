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

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::control::analytical::AnalyticalModel;
    use crate::control::learned_rollout::tests::random_model;
    use crate::control::learned_rollout::{LearnedRollout, RolloutKernel};
    use crate::control::reference::Reference;
    use crate::control::trial::run_trials;
    use crate::plant::{Pendulum, Plant};
    use crate::spec::{
        Activation, CemSpec, MppiSpec, NoiseValue, PlanNoise, ReferenceSpec, RolloutPrecision, StepsReference, Target,
    };

    fn spec(duration: f64) -> ControlSpec {
        ControlSpec {
            rate: 50.0,
            duration,
            substeps: 2,
            reference: ReferenceSpec::Steps(StepsReference { points: vec![vec![0.3]], hold: 100.0 }),
            mppi: MppiSpec {
                samples: 64,
                horizon: 12,
                knots: Some(4),
                iterations: 2,
                temperature: 0.005,
                ..Default::default()
            },
            cem: CemSpec {
                population: 64,
                elites: 8,
                iterations: 2,
                keep_elites: 3,
                horizon: 12,
                noise: PlanNoise::Fraction(NoiseValue { value: 0.3 }),
                ..Default::default()
            },
            ..Default::default()
        }
    }

    fn reference(plant: &dyn Plant, c: &ControlSpec) -> Reference {
        Reference::new(&c.reference, &crate::plant::Robot::of(plant), &[1], std::path::Path::new(".")).unwrap()
    }

    #[test]
    fn a_batched_trial_equals_the_same_trial_alone_and_a_seed_repeats() {
        let plant: Arc<dyn Plant> = Arc::new(Pendulum::default());
        let c = spec(0.3);
        let r = reference(plant.as_ref(), &c);
        let (nets, seeds) = ([31u64, 32, 33], [4u64, 5, 6]);
        let x0 = [0.0, 0.1, 0.3, -0.2, -0.5, 0.05];
        for controller in [ControllerChoice::Mppi, ControllerChoice::Cem] {
            for kernel in [RolloutKernel::Auto, RolloutKernel::Libtorch] {
                let model = |members: &[u64]| -> Box<dyn RolloutModel> {
                    let m = random_model(2, 1, 24, Activation::Tanh, Target::DeltaX, members);
                    Box::new(LearnedRollout::with(m, kernel, RolloutPrecision::F32))
                };
                let run = |members: &[u64], seeds: &[u64], x0: &[f64]| {
                    let mut p = planner(controller, model(members), &c, plant.bounds(), &[1], seeds).unwrap();
                    run_trials(plant.as_ref(), p.as_mut(), &c, &r, &[1], x0, 0).unwrap()
                };
                let together = run(&nets, &seeds, &x0);
                for k in 0..3 {
                    let alone = run(&nets[k..k + 1], &seeds[k..k + 1], &x0[2 * k..2 * k + 2]);
                    let (a, b) = (&together[k].trajectory.command, &alone[0].trajectory.command);
                    assert_eq!(a.len(), 15);
                    for (i, (p, q)) in a.iter().zip(b).enumerate() {
                        assert!((p - q).abs() < 1e-5, "{controller} {kernel:?} trial {k} step {i}: {p} vs {q}");
                    }
                }
                assert_ne!(together[0].trajectory.command, together[1].trajectory.command);
                // The same seed repeats; another differs.
                let again = run(&nets[..1], &seeds[..1], &x0[..2]);
                assert_eq!(again[0].trajectory.command, run(&nets[..1], &seeds[..1], &x0[..2])[0].trajectory.command);
                let other = run(&nets[..1], &[99], &x0[..2]);
                assert_ne!(again[0].trajectory.command, other[0].trajectory.command, "{controller}");
            }
        }
    }

    #[test]
    fn every_planner_keeps_its_commands_and_plans_inside_the_bounds_and_holds_the_pendulum() {
        let plant: Arc<dyn Plant> = Arc::new(Pendulum::default());
        // Narrow torque bounds that the set point needs most of.
        let mut bounds = plant.bounds().clone();
        bounds.u_min = vec![-1.5];
        bounds.u_max = vec![1.5];
        let c = spec(2.0);
        let r = reference(plant.as_ref(), &c);
        let x0 = plant.default_state();
        for controller in ControllerChoice::ALL {
            let mut c = c.clone();
            c.nempc = crate::spec::NempcSpec { population: 64, parents: 20, strangers: 10, horizon: 12, ..c.nempc };
            let model = Box::new(AnalyticalModel::new(plant.clone(), c.period(), c.substeps, 1));
            let mut p = planner(controller, model, &c, &bounds, &[1], &[3]).unwrap();
            let res = run_trials(plant.as_ref(), p.as_mut(), &c, &r, &[1], &x0, 0).unwrap().remove(0);
            let commands = &res.trajectory.command;
            assert!(commands.iter().all(|u| (-1.5..=1.5).contains(u)), "{controller}: {commands:?}");
            let ahead = p.plan_ahead();
            assert_eq!(ahead.len(), 11, "{controller}: the 12-step plan after its first command");
            assert!(ahead.iter().flatten().all(|u| (-1.5..=1.5).contains(u)), "{controller}");
            assert!(commands.iter().any(|u| u.abs() > 0.5), "{controller}: the bounds must matter");
            let theta: Vec<f64> = res.trajectory.state.chunks_exact(2).map(|x| x[1]).collect();
            let last = theta[theta.len() - 10..].iter().map(|t| (t - 0.3).abs()).fold(0.0, f64::max);
            assert!(last < 0.02, "{controller}: final error {last}");
        }
    }

    #[test]
    fn bad_settings_name_their_key() {
        let plant: Arc<dyn Plant> = Arc::new(Pendulum::default());
        let build = |c: &ControlSpec, k| {
            let model = Box::new(AnalyticalModel::new(plant.clone(), c.period(), c.substeps, 1));
            planner(k, model, c, plant.bounds(), &[1], &[0]).err().expect("refused").to_string()
        };
        let mut c = spec(1.0);
        c.mppi.temperature = 0.0;
        assert!(build(&c, ControllerChoice::Mppi).contains("`control.mppi.temperature`"));
        assert!(planner(
            ControllerChoice::Cem,
            Box::new(AnalyticalModel::new(plant.clone(), c.period(), 2, 1)),
            &c,
            plant.bounds(),
            &[1],
            &[0]
        )
        .is_ok());
        let mut c = spec(1.0);
        c.cem.elites = 65;
        assert!(build(&c, ControllerChoice::Cem).contains("`control.cem.elites`"));
        c.cem.elites = 8;
        c.cem.noise = PlanNoise::Absolute(crate::spec::NoiseValues { values: vec![-0.1] });
        assert!(build(&c, ControllerChoice::Cem).contains("`control.cem.noise.values`: must be positive numbers"));
    }
}
