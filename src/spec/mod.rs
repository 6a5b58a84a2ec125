//! The experiment spec: types that mirror the YAML file exactly, its loader with located errors, `--set`
//! overrides, cross-field checks and the JSON Schema generated from the same types.

mod check;
mod control;
mod data;
mod error;
mod experiment;
mod files;
mod finite;
mod live;
mod memory;
mod mujoco;
mod params;
mod planners;
mod plant;
mod position;
mod problems;
mod resources;
mod robot;
mod schedule;
mod schema;
mod slurm_args;
mod source;
mod study;
pub(crate) mod tagged;
mod template;
mod train;
mod tune;
mod validate;

pub use check::{check, Problem};
pub use control::{
    check_control, AllModels, Baseline, ControlSpec, ElitismSelection, FileReference, ModelSelection, MutationNoise,
    NempcSpec, PidJoint, PidSpec, RampReference, ReferenceSpec, Selection, SineReference, SquareReference,
    StepsReference, TopK, TournamentSelection,
};
pub use data::{
    DataSpec, FileSpec, GeneratorSpec, Interpolation, Normalization, RandomGenerator, RecordingsSpec, SignalSource,
    SimulateSpec, SineGenerator, Smoothing, StampSource, StepGenerator, Target,
};
pub use error::{Origin, SpecError, SpecErrors};
pub use experiment::ExperimentSpec;
pub use files::{check_inputs, path_component, readable_file, NAME_MAX};
pub use live::{EmulatorSpec, LinkSpec, LiveSpec, Ros1LinkSpec, Ros2LinkSpec, TopicSpec, UdpLinkSpec};
pub use memory::{available_bytes, estimates as memory_estimates, Estimate};
pub use moldy_results::figures::{FigureKind, UnknownFigure};
pub use mujoco::{MujocoInputSpec, MujocoSpec, MujocoStateSpec};
pub use params::{with_param, with_params};
pub use planners::{
    cem_problems, knots_of, mppi_problems, CemSpec, ControllerChoice, MppiSpec, NoiseValue, NoiseValues, PlanNoise,
    RolloutPrecision, WarmStart,
};
pub use plant::{GrubSpec, PendulumSpec, PlantSpec, RobotSpec, SignalSpec};
pub use position::Location;
pub use resources::{DeviceChoice, ExecutorSpec, ResourcesSpec, SlurmSpec};
pub use schedule::{PairLimit, ScheduleSpec};
pub use schema::experiment_schema;
pub use source::{Override, SpecSource};
pub use study::{Source, StudySpec};
pub use template::template;
pub use train::{
    Activation, ConstantSchedule, CyclicSchedule, Init, LinearSchedule, LossMetric, LrSchedule, OptimizerKind,
    PlateauSchedule, StartFrom, TrainSpec,
};
pub use tune::{
    AshaSpec, ChoiceSpec, FixedSpec, GridSpec, IntSpec, LogUniformSpec, NoSchedulerSpec, Objective, ParamSpec,
    RandomSpec, SamplerSpec, SchedulerSpec, TpeSpec, TuneSpec, UniformSpec,
};
pub use validate::ValidateSpec;
