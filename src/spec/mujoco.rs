//! `plant: {kind: mujoco, …}`: an MJCF model as the plant, its states and inputs chosen by name; loading the model
//! (relative to the spec file) and checking the selection against it, before anything runs.

use std::path::Path;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::problems::Problem;
use super::robot::{RobotSpec, SignalSpec};
use crate::plant::{Element, InputChoice, MujocoError, MujocoModel, MujocoPlant, StateChoice, Which};

/// A MuJoCo model: every stage that simulates the plant steps MuJoCo itself.
#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MujocoSpec {
    /// The MJCF file, relative to the spec file. Its timestep, integrator and solver are MuJoCo's own settings.
    pub model: String,
    /// The robot's name in results, model cards and figures (default: the model file's name).
    #[serde(default)]
    pub name: Option<String>,
    /// MuJoCo steps per sample: `data.dt` must be this many of the model's timesteps.
    #[serde(default = "one")]
    pub substeps: usize,
    /// The states the models learn, in order: each reads one `joint`, `joint_velocity`, `tendon` (a fixed
    /// tendon's length), `tendon_velocity`, `activation` (an actuator's) or `sensor` of the model.
    pub states: Vec<MujocoStateSpec>,
    /// The commands, in order: each drives one actuator.
    pub inputs: Vec<MujocoInputSpec>,
    /// The model file's SHA-256, which moldy fills in when it loads the model (so that an edited model is not
    /// taken for the one a result came from); one given in the spec must match the file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(skip)]
    pub model_sha256: Option<String>,
    /// The loaded plant, or why the selection does not fit the model (reported by the spec check).
    #[serde(skip)]
    #[schemars(skip)]
    pub loaded: Option<Result<MujocoPlant, Problem>>,
}

fn one() -> usize {
    1
}

impl PartialEq for MujocoSpec {
    fn eq(&self, other: &Self) -> bool {
        (&self.model, &self.name, self.substeps, &self.states, &self.inputs, &self.model_sha256)
            == (&other.model, &other.name, other.substeps, &other.states, &other.inputs, &other.model_sha256)
    }
}

/// One state: exactly one of the element keys names what it reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MujocoStateSpec {
    /// A hinge or slide joint's position.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint: Option<String>,
    /// A hinge or slide joint's velocity.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_velocity: Option<String>,
    /// A fixed tendon's length (the weighted sum of its joints' positions); a state put into the model spreads it
    /// over those joints alike (the least-norm split).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tendon: Option<String>,
    /// A fixed tendon's velocity.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tendon_velocity: Option<String>,
    /// An actuator's activation (a chamber's pressure under `dyntype="filter"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub activation: Option<String>,
    /// A sensor's value, read after each step; MuJoCo computes it from the other states.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensor: Option<String>,
    /// Which of a sensor's values (default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub component: Option<usize>,
    /// The state's name in moldy (default: the element's, with `_dot` for a velocity).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Unit, for figures and model cards.
    #[serde(default)]
    pub unit: String,
    pub min: f64,
    pub max: f64,
    /// An angle that wraps at ±π.
    #[serde(default)]
    pub wrap: bool,
    /// A state of interest (default: the states in rad).
    #[serde(default)]
    pub interest: bool,
}

/// One input: an actuator, whose `ctrlrange` gives its bounds unless `min` and `max` narrow them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MujocoInputSpec {
    pub actuator: String,
    /// The input's name in moldy (default: the actuator's with `_cmd`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    #[serde(default)]
    pub unit: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<f64>,
}

/// The element keys of a state, with the name each gives it by default.
fn elements(s: &MujocoStateSpec) -> Vec<(&'static str, &str)> {
    let keys = [
        ("joint", &s.joint),
        ("joint_velocity", &s.joint_velocity),
        ("tendon", &s.tendon),
        ("tendon_velocity", &s.tendon_velocity),
        ("activation", &s.activation),
        ("sensor", &s.sensor),
    ];
    keys.into_iter().filter_map(|(k, v)| v.as_deref().map(|v| (k, v))).collect()
}

impl MujocoStateSpec {
    fn element(&self) -> Option<Element> {
        let [(key, name)] = elements(self)[..] else { return None };
        let name = name.to_string();
        Some(match key {
            "joint" => Element::Joint(name),
            "joint_velocity" => Element::JointVelocity(name),
            "tendon" => Element::Tendon(name),
            "tendon_velocity" => Element::TendonVelocity(name),
            "activation" => Element::Activation(name),
            _ => Element::Sensor(name, self.component.unwrap_or(0)),
        })
    }

    fn moldy_name(&self) -> String {
        if let Some(n) = &self.name {
            return n.clone();
        }
        match elements(self).first() {
            Some((key, name)) if key.ends_with("_velocity") => format!("{name}_dot"),
            Some(("sensor", name)) if self.component.is_some_and(|c| c > 0) => {
                format!("{name}_{}", self.component.unwrap_or(0))
            }
            Some((_, name)) => name.to_string(),
            None => String::new(),
        }
    }
}

impl MujocoInputSpec {
    fn moldy_name(&self) -> String {
        self.name.clone().unwrap_or_else(|| format!("{}_cmd", self.actuator))
    }
}

impl MujocoSpec {
    /// The robot's name.
    pub fn robot_name(&self) -> String {
        self.name.clone().unwrap_or_else(|| {
            Path::new(&self.model).file_stem().map_or_else(|| "mujoco".into(), |s| s.to_string_lossy().into_owned())
        })
    }

    /// The plant once loaded and fitted.
    pub fn plant(&self) -> Option<&MujocoPlant> {
        self.loaded.as_ref()?.as_ref().ok()
    }

    /// The states and inputs as a declared robot's, for the checks every robot gets and the robot every stage
    /// sees; an input's bounds are the loaded plant's (its actuator's `ctrlrange` unless narrowed).
    pub fn declared(&self) -> RobotSpec {
        let bounds = self.plant().map(|p| crate::plant::Plant::bounds(p).clone());
        RobotSpec {
            name: self.robot_name(),
            states: self
                .states
                .iter()
                .map(|s| SignalSpec {
                    name: s.moldy_name(),
                    unit: s.unit.clone(),
                    min: s.min,
                    max: s.max,
                    wrap: s.wrap,
                    interest: s.interest,
                })
                .collect(),
            inputs: self
                .inputs
                .iter()
                .enumerate()
                .map(|(j, i)| {
                    let (lo, hi) = bounds.as_ref().map_or((0.0, 1.0), |b| (b.u_min[j], b.u_max[j]));
                    SignalSpec {
                        name: i.moldy_name(),
                        unit: i.unit.clone(),
                        min: i.min.unwrap_or(lo),
                        max: i.max.unwrap_or(hi),
                        wrap: false,
                        interest: false,
                    }
                })
                .collect(),
        }
    }

    /// Loads the model from `dir` (the spec file's directory) and fits the selection to it: problems with the file
    /// itself are returned; one with the selection is kept in `loaded` for the spec check, which also judges the
    /// names and bounds.
    pub fn load(&mut self, dir: &Path) -> Vec<Problem> {
        let fail = |field: &str, message: String| vec![Problem { field: field.into(), message }];
        let path = dir.join(&self.model);
        if let Some(reason) = crate::util::files::readable_file(&path) {
            return fail("plant.model", reason);
        }
        let sha = match crate::util::hash::sha256_file(&path) {
            Ok(sha) => sha,
            Err(e) => return fail("plant.model", format!("{}: {e}", path.display())),
        };
        if let Some(given) = &self.model_sha256 {
            if *given != sha {
                return fail(
                    "plant.model",
                    format!(
                        "{} has changed since this spec was written out (sha256 {sha}, expected {given})",
                        path.display()
                    ),
                );
            }
        }
        let model = match MujocoModel::load(&path) {
            Ok(m) => m,
            Err(MujocoError::NoActuators) => {
                return fail(
                    "plant.model",
                    format!("{}: the model has no actuators, so nothing can drive it", path.display()),
                )
            }
            Err(e) => return fail("plant.model", e.to_string()),
        };
        self.model_sha256 = Some(sha);
        self.loaded = Some(self.fit(&model));
        Vec::new()
    }

    fn fit(&self, model: &MujocoModel) -> Result<MujocoPlant, Problem> {
        let mut states = Vec::with_capacity(self.states.len());
        for (i, s) in self.states.iter().enumerate() {
            let Some(element) = s.element() else {
                let given: Vec<&str> = elements(s).iter().map(|(k, _)| *k).collect();
                return Err(Problem {
                    field: format!("plant.states.{i}"),
                    message: format!(
                        "name exactly one of joint, joint_velocity, tendon, tendon_velocity, activation, sensor \
                         (given: {})",
                        if given.is_empty() { "none".to_string() } else { given.join(", ") }
                    ),
                });
            };
            if s.component.is_some() && !matches!(element, Element::Sensor(..)) {
                return Err(Problem {
                    field: format!("plant.states.{i}.component"),
                    message: "`component` picks one of a sensor's values".into(),
                });
            }
            states.push(StateChoice { element, name: s.moldy_name(), unit: s.unit.clone(), min: s.min, max: s.max });
        }
        let inputs: Vec<InputChoice> = self
            .inputs
            .iter()
            .map(|i| InputChoice {
                actuator: i.actuator.clone(),
                name: i.moldy_name(),
                unit: i.unit.clone(),
                min: i.min,
                max: i.max,
            })
            .collect();
        MujocoPlant::new(model, &self.robot_name(), &states, &inputs).map_err(|e| match e {
            MujocoError::Selection { which, message } => {
                let field = match which {
                    Which::State(i) => {
                        let key = elements(&self.states[i]).first().map_or("", |(k, _)| k);
                        format!("plant.states.{i}.{key}")
                    }
                    Which::Input(i) => format!("plant.inputs.{i}.actuator"),
                };
                Problem { field, message }
            }
            other => Problem { field: "plant.model".into(), message: other.to_string() },
        })
    }
}
