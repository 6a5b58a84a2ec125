//! The experiment spec: types that mirror the YAML file exactly, its loader with located errors, `--set`
//! overrides, cross-field checks and the JSON Schema generated from the same types.

mod check;
mod data;
mod error;
mod experiment;
mod plant;
mod position;
mod resources;
mod schema;
mod source;
pub(crate) mod tagged;

pub use check::{check, Problem};
pub use data::{
    DataSpec, FileSpec, GeneratorSpec, Normalization, RandomGenerator, SimulateSpec, SineGenerator, StepGenerator,
    Target,
};
pub use error::{Origin, SpecError, SpecErrors};
pub use experiment::ExperimentSpec;
pub use plant::{GrubSpec, PendulumSpec, PlantSpec};
pub use position::Location;
pub use resources::{DeviceChoice, ResourcesSpec};
pub use schema::experiment_schema;
pub use source::{Override, SpecSource};
