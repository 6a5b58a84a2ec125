//! `ExperimentSpec`: what one experiment YAML file says, field for field. Checked into a plan before anything runs.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::control::ControlSpec;
use super::data::DataSpec;
use super::live::{EmulatorSpec, LiveSpec};
use super::plant::PlantSpec;
use super::resources::ResourcesSpec;
use super::schedule::ScheduleSpec;
use super::study::StudySpec;
use super::train::TrainSpec;
use super::tune::TuneSpec;
use super::validate::ValidateSpec;

/// One moldy experiment: a plant, its data, and the study run on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ExperimentSpec {
    /// Names the experiment in the results database and directory: letters, digits, `-` and `_`.
    pub name: String,
    /// Free text for humans; stored with the results.
    #[serde(default)]
    pub description: String,
    /// Master seed: every random draw of the study derives from it.
    #[serde(default)]
    pub seed: u64,
    /// The robot: a simulated plant (ground truth for data and control), or one declared by its signals.
    pub plant: PlantSpec,
    /// Where the training data comes from and how it is prepared.
    pub data: DataSpec,
    /// The factor compared across levels and the hyperparameter sources. Absent: one configuration, the `train`
    /// section as written.
    #[serde(default)]
    pub study: Option<StudySpec>,
    /// Figures rendered at the end of `moldy run` (names as `moldy figures` takes them).
    #[serde(default)]
    pub figures: Vec<String>,
    /// Hyperparameter search per study level: space, sampler, scheduler, budget, objective. Absent: no tuning,
    /// the `train` options are used as written.
    #[serde(default)]
    pub tune: Option<TuneSpec>,
    /// The network and how it is trained (the fixed options; tuning varies some of them).
    #[serde(default)]
    pub train: TrainSpec,
    /// The open-loop prediction test of every trained model.
    #[serde(default)]
    pub validate: ValidateSpec,
    /// Closed-loop control trials: rate, reference, NEMPC and PID settings, baselines, which models run.
    #[serde(default)]
    pub control: ControlSpec,
    /// The data-collection schedule `moldy schedule` writes.
    #[serde(default)]
    pub schedule: ScheduleSpec,
    /// Live control of the robot (`moldy live`): the link and the loop's safety rules.
    #[serde(default)]
    pub live: LiveSpec,
    /// The hardware-like emulator `moldy emulate` runs behind the link.
    #[serde(default)]
    pub emulator: EmulatorSpec,
    /// Compute resources: device, parallel workers, threads.
    #[serde(default)]
    pub resources: ResourcesSpec,
}

impl ExperimentSpec {
    /// The controllers the control stage runs on every configuration's models, in order: a controller study's
    /// levels, else `control.controller`.
    pub fn controllers(&self) -> Vec<super::ControllerChoice> {
        match &self.study {
            Some(study) if study.compares_controllers() => study.controllers(),
            _ => vec![self.control.controller],
        }
    }

    /// The spec as what it computes: where its jobs run (`resources.executor`) left out, so that a model trained
    /// by a Slurm worker carries the spec hash of the same model trained here.
    pub fn computed(&self) -> ExperimentSpec {
        let mut spec = self.clone();
        spec.resources.executor = super::ExecutorSpec::default();
        spec
    }
}
