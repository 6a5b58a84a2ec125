//! `TrialObjective`: what a tuning trial minimizes when it is not its validation loss — the open-loop prediction IAE
//! of its model, or the tracking IAE of NEMPC control with it on the first seconds of the control task. These are
//! evaluated at the scheduler's rungs and at the end, so ASHA stops trials on the quantity the study optimizes.

use crate::data::Prepared;
use crate::model::{open_loop, LearnedModel, MemberEnd, MemberResult, Network};
use crate::spec::{ExperimentSpec, Objective, TrainSpec};

use crate::pipeline::console::interrupt::stop_if_interrupted;
use crate::pipeline::error::PipelineError;
use crate::pipeline::work::control_task::{planner_trials, Task};
use crate::pipeline::work::training::{card, open_loop_truth, OpenLoopTruth};

/// The model a tuning trial judges: member `member` of `network`, trained with `train`; `seed` seeds the
/// controller's population.
#[derive(Clone, Copy)]
pub struct TrialModel<'a> {
    pub train: &'a TrainSpec,
    pub network: &'a Network,
    pub member: usize,
    pub seed: u64,
}

/// How a trial's model is judged.
pub enum TrialObjective {
    ValidationLoss,
    OpenLoop(OpenLoopTruth),
    /// The spec with `control.duration` cut to the objective's, and its task.
    Control(Box<ExperimentSpec>, Box<Task>),
}

impl TrialObjective {
    pub fn new(spec: &ExperimentSpec, spec_dir: &std::path::Path) -> Result<Self, crate::Error> {
        let Some(tune) = &spec.tune else { return Ok(Self::ValidationLoss) };
        match tune.objective {
            Objective::ValidationLoss => Ok(Self::ValidationLoss),
            Objective::OpenLoopIae => open_loop_truth(spec, crate::util::rng::streams::TUNE_OPEN_LOOP)
                .map(Self::OpenLoop)
                .ok_or_else(|| PipelineError::OpenLoopNeedsSimulation.into()),
            Objective::ControlIae => {
                let mut short = spec.clone();
                short.control.duration = tune.control_duration.unwrap_or(spec.control.duration / 4.0);
                let task = Task::new(&short, spec_dir)?;
                Ok(Self::Control(Box::new(short), Box::new(task)))
            }
        }
    }

    /// Whether the objective is the validation loss, which every epoch reports for free.
    pub fn is_validation_loss(&self) -> bool {
        matches!(self, Self::ValidationLoss)
    }

    /// The objective of `candidate`'s member (infinite when its rollout or its control fails, so it ranks last
    /// instead of carrying no information).
    pub fn evaluate(
        &self,
        spec: &ExperimentSpec,
        prepared: &Prepared,
        candidate: TrialModel,
        device: tch::Device,
    ) -> Result<f64, crate::Error> {
        let TrialModel { train, network, member, seed } = candidate;
        let net = network.select(&[member]);
        let plant = spec.plant.robot();
        let result = MemberResult {
            seed,
            curve: Vec::new(),
            best_epoch: None,
            best_val_loss: f64::NAN,
            end: MemberEnd::Finished,
        };
        let card = card(spec, prepared, train, &net.sizes, &result, &plant);
        let model = LearnedModel::new(net.to_device(device), vec![card])?;
        let value = match self {
            Self::ValidationLoss => return Err(PipelineError::NotARollout.into()),
            Self::OpenLoop(truth) => {
                open_loop(&model, &truth.states[..truth.nx], &truth.commands, &truth.states).total[0]
            }
            Self::Control(short, task) => {
                // The closed loop of the run's own controller (a controller study's: its spec's choice).
                let controller = short.control.controller;
                let precision = short.control.precision(controller);
                let rollout = Box::new(crate::control::LearnedRollout::for_spec(model, precision));
                let results =
                    planner_trials(short, task, controller, rollout, &[seed], &mut |_, _| stop_if_interrupted())?;
                results[0].objective()
            }
        };
        Ok(if value.is_finite() { value } else { f64::INFINITY })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::SpecSource;
    use std::path::Path;

    fn spec(objective: &str) -> ExperimentSpec {
        let text = format!(
            "name: t
seed: 3
plant: {{kind: pendulum}}
data: {{source: simulate, samples: 1500, dt: 0.02}}
tune:
  trials: 2
  max_epochs: 2
  objective: {objective}
  space: {{learning_rate: {{kind: loguniform, low: 1.0e-3, high: 1.0e-2}}}}
train: {{hidden_nodes: 16, epochs: 8, batch_size: 128, seeds: 2}}
validate: {{steps: 60}}
control:
  rate: 50.0
  duration: 4.0
  states: [theta]
  reference: {{kind: steps, points: [[0.0], [0.3]], hold: 2.0}}
  nempc: {{population: 40, parents: 20, strangers: 8, horizon: 10, q: [1.0], r: [0.0]}}
"
        );
        SpecSource::from_text(Path::new("t.yaml"), text).load().unwrap()
    }

    /// A trained model beats an untrained one on both IAE objectives, and the values are what the underlying
    /// open-loop validation and closed-loop trial give on their own.
    #[test]
    fn iae_objectives_rank_a_trained_model_above_an_untrained_one() {
        let tmp = crate::test_dir::TempDir::new("objective");
        let dir = &tmp.0;
        for objective in ["open_loop_iae", "control_iae"] {
            let s = spec(objective);
            let prepared = crate::data::prepare(&s, Path::new("."), dir).unwrap();
            let trained =
                crate::model::train(&prepared.dataset, &s.train, &[1, 2], tch::Device::Cpu, &mut |_| vec![]).unwrap();
            let untrained = crate::model::train(
                &prepared.dataset,
                &TrainSpec { epochs: 0, ..s.train.clone() },
                &[1, 2],
                tch::Device::Cpu,
                &mut |_| vec![],
            );
            let o = TrialObjective::new(&s, Path::new(".")).unwrap();
            assert!(!o.is_validation_loss());
            let value = |net: &Network| {
                let candidate = TrialModel { train: &s.train, network: net, member: 0, seed: 5 };
                o.evaluate(&s, &prepared, candidate, tch::Device::Cpu).unwrap()
            };
            let good = value(&trained.network);
            assert!(good.is_finite() && good > 0.0, "{objective}: {good}");
            // Zero epochs keeps the initial weights (or refuses); either way a trained model must do better.
            if let Ok(u) = untrained {
                let bad = value(&u.network);
                assert!(good < bad, "{objective}: trained {good} vs untrained {bad}");
            }
            // Deterministic: the same model, the same value.
            assert_eq!(good, value(&trained.network), "{objective}");
            if let TrialObjective::OpenLoop(truth) = &o {
                // Independent of the member picked: member 1 alone gives the batch's member-1 IAE.
                let card = |m: &crate::model::MemberResult| {
                    card(&s, &prepared, &s.train, &trained.network.sizes, m, &s.plant.robot())
                };
                let cards = trained.members.iter().map(card).collect();
                let both = LearnedModel::new(trained.network.select(&[0, 1]), cards).unwrap();
                let ol = open_loop(&both, &truth.states[..truth.nx], &truth.commands, &truth.states);
                let candidate = TrialModel { train: &s.train, network: &trained.network, member: 1, seed: 5 };
                let one = o.evaluate(&s, &prepared, candidate, tch::Device::Cpu).unwrap();
                assert!((ol.total[1] - one).abs() < 1e-9 * one.max(1.0), "{} vs {one}", ol.total[1]);
                assert!((ol.total[0] - good).abs() < 1e-9 * good.max(1.0));
            }
        }
    }
}
