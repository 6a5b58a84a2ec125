//! Plant section of the spec: a simulated robot with its physical parameters, or a robot of the user's own declared
//! by its signals (learned from recordings, no simulator); what every stage reads of it, and the simulator if any.

use schemars::JsonSchema;
use serde::Serialize;

use super::mujoco::MujocoSpec;
use super::problems::Problem;
pub use super::robot::{RobotSpec, SignalSpec};
use super::tagged::tagged_enum;
use crate::plant::{Bounds, Grub, GrubParams, Pendulum, PendulumParams, Plant, Robot, SignalInfo};

/// The plant, chosen by `kind`; unknown parameters for that kind are rejected.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PlantSpec {
    /// The single-link pneumatic continuum joint of the MoLDy paper (8 states, 4 pressure inputs).
    Grub(GrubSpec),
    /// An inverted pendulum (2 states, 1 torque input), for fast tests and the quickstart.
    Pendulum(PendulumSpec),
    /// A robot of your own, declared by its signals: learned from its recordings, with no simulator.
    Robot(RobotSpec),
    /// Any MuJoCo model (MJCF), its states and inputs chosen by name.
    Mujoco(MujocoSpec),
}

tagged_enum!(PlantSpec, "kind", {
    "grub" => Grub(GrubSpec),
    "pendulum" => Pendulum(PendulumSpec),
    "robot" => Robot(RobotSpec),
    "mujoco" => Mujoco(MujocoSpec),
});

/// Grub parameters; defaults are the identified values of the MoLDy paper's simulator.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct GrubSpec {
    /// Link mass m, kg.
    pub mass: f64,
    /// Link height h (arc length), m.
    pub height: f64,
    /// Link radius r, m (inertia of the disks along the arc).
    pub radius: f64,
    /// Bending stiffness K per joint, N·m/rad.
    pub stiffness: f64,
    /// Bending damping D per joint, N·m·s/rad.
    pub damping: f64,
    /// α of the pressure response ṗ = α (p_cmd − p), 1/s.
    pub pressure_rate: f64,
    /// Torque per kPa of pressure difference, N·m/kPa.
    pub torque_per_kpa: f64,
    /// Gravitational acceleration, m/s².
    pub gravity: f64,
}

impl Default for GrubSpec {
    /// The simulator's own defaults (the paper's grub), so the two cannot drift apart.
    fn default() -> Self {
        let GrubParams { mass, height, radius, stiffness, damping, alpha, torque_per_kpa, gravity } =
            GrubParams::default();
        Self { mass, height, radius, stiffness, damping, pressure_rate: alpha, torque_per_kpa, gravity }
    }
}

/// Inverted pendulum parameters (θ = 0 upright).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct PendulumSpec {
    /// Bob mass m, kg.
    pub mass: f64,
    /// Length l, m (inertia m l²).
    pub length: f64,
    /// Viscous damping b, N·m·s/rad.
    pub damping: f64,
    /// Gravitational acceleration, m/s².
    pub gravity: f64,
}

impl Default for PendulumSpec {
    /// The simulator's own defaults.
    fn default() -> Self {
        let PendulumParams { mass, length, damping, gravity } = PendulumParams::default();
        Self { mass, length, damping, gravity }
    }
}

/// Parameter names with the factor each was multiplied by.
pub type Factors = Vec<(String, f64)>;

impl PlantSpec {
    /// The robot's signals and bounds.
    pub fn robot(&self) -> Robot {
        let declared;
        let r = match self {
            PlantSpec::Robot(r) => r,
            PlantSpec::Mujoco(m) => {
                declared = m.declared();
                &declared
            }
            _ => return Robot::of(self.simulator().expect("a simulated plant").as_ref()),
        };
        let info = |s: &[SignalSpec]| -> Vec<SignalInfo> {
            s.iter().map(|s| SignalInfo { name: s.name.clone(), unit: s.unit.clone() }).collect()
        };
        let marked: Vec<usize> = (0..r.states.len()).filter(|&i| r.states[i].interest).collect();
        let interest = if marked.is_empty() {
            (0..r.states.len()).filter(|&i| r.states[i].unit == "rad").collect()
        } else {
            marked
        };
        Robot {
            name: r.name.clone(),
            states: info(&r.states),
            inputs: info(&r.inputs),
            bounds: Bounds {
                x_min: r.states.iter().map(|s| s.min).collect(),
                x_max: r.states.iter().map(|s| s.max).collect(),
                u_min: r.inputs.iter().map(|s| s.min).collect(),
                u_max: r.inputs.iter().map(|s| s.max).collect(),
            },
            wraps: r.states.iter().map(|s| s.wrap).collect(),
            interest,
        }
    }

    /// Why this robot cannot be simulated, if it cannot: what the stages that need a simulator report when they skip.
    pub fn no_simulator(&self) -> Option<String> {
        match self {
            PlantSpec::Robot(r) => Some(format!(
                "the robot `{}` is declared by its signals and has no simulator (closed-loop trials on it need live \
                 control)",
                r.name
            )),
            _ => None,
        }
    }

    /// The simulator with every physical parameter but gravity off by a factor drawn uniformly in
    /// [1 − percent/100, 1 + percent/100] (MoLDy's `vary_params_percent`), and the factors by parameter name.
    pub fn varied(&self, percent: f64, rng: &mut crate::util::rng::Rng) -> Option<(Box<dyn Plant>, Factors)> {
        let mut factors = Vec::new();
        let mut vary = |name: &str, value: f64| {
            if percent <= 0.0 {
                return value;
            }
            let f = 1.0 + percent / 100.0 * rng.range(-1.0, 1.0);
            factors.push((name.to_string(), f));
            value * f
        };
        let varied = match self {
            PlantSpec::Grub(g) => PlantSpec::Grub(GrubSpec {
                mass: vary("mass", g.mass),
                height: vary("height", g.height),
                radius: vary("radius", g.radius),
                stiffness: vary("stiffness", g.stiffness),
                damping: vary("damping", g.damping),
                pressure_rate: vary("pressure_rate", g.pressure_rate),
                torque_per_kpa: vary("torque_per_kpa", g.torque_per_kpa),
                gravity: g.gravity,
            }),
            PlantSpec::Pendulum(p) => PlantSpec::Pendulum(PendulumSpec {
                mass: vary("mass", p.mass),
                length: vary("length", p.length),
                damping: vary("damping", p.damping),
                gravity: p.gravity,
            }),
            PlantSpec::Robot(_) => return None,
            // Refused at validation when asked for: the model's parameters are the MJCF file's.
            PlantSpec::Mujoco(_) => self.clone(),
        };
        Some((varied.simulator()?, factors))
    }

    /// The simulator this section describes, with its parameters; None for a declared robot.
    pub fn simulator(&self) -> Option<Box<dyn Plant>> {
        Some(match self {
            PlantSpec::Grub(g) => Box::new(Grub::new(GrubParams {
                mass: g.mass,
                height: g.height,
                radius: g.radius,
                stiffness: g.stiffness,
                damping: g.damping,
                alpha: g.pressure_rate,
                torque_per_kpa: g.torque_per_kpa,
                gravity: g.gravity,
            })),
            PlantSpec::Pendulum(p) => Box::new(Pendulum::new(PendulumParams {
                mass: p.mass,
                length: p.length,
                damping: p.damping,
                gravity: p.gravity,
            })),
            PlantSpec::Robot(_) => return None,
            PlantSpec::Mujoco(m) => Box::new(m.plant()?.clone()),
        })
    }

    /// The simulator's own step, s (a MuJoCo model's timestep); None for an integrated or declared plant.
    pub fn timestep(&self) -> Option<f64> {
        match self {
            PlantSpec::Mujoco(m) => m.plant().and_then(|p| p.timestep()),
            _ => None,
        }
    }

    /// Loads what the plant section names on disk (a MuJoCo model, relative to `dir`, the spec file's directory):
    /// the problems with those files; none for a plant that names none.
    pub fn load(&mut self, dir: &std::path::Path) -> Vec<Problem> {
        match self {
            PlantSpec::Mujoco(m) => m.load(dir),
            _ => Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Grub, Pendulum};

    #[test]
    fn spec_defaults_build_the_default_plants() {
        let g = PlantSpec::Grub(GrubSpec::default()).simulator().unwrap();
        assert_eq!((g.name(), g.state_dim(), g.input_dim()), ("grub", 8, 4));
        let reference = Grub::default();
        let (x, u) = (reference.default_state(), vec![250.0, 10.0, 40.0, 200.0]);
        let (mut a, mut b) = (g.instances(&x), reference.instances(&x));
        a.step(None, &u, 0.01, 2);
        b.step(None, &u, 0.01, 2);
        assert_eq!(a.states(), b.states());
        assert_ne!(a.states(), x.as_slice());
        let p = PlantSpec::Pendulum(PendulumSpec::default()).simulator().unwrap();
        assert_eq!((p.name(), p.state_dim(), p.input_dim()), ("pendulum", 2, 1));
        assert_eq!(p.bounds(), Pendulum::default().bounds());
    }

    #[test]
    fn a_declared_robot_has_its_signals_and_no_simulator() {
        let signal = |name: &str, unit: &str, min: f64, max: f64| SignalSpec {
            name: name.into(),
            unit: unit.into(),
            min,
            max,
            wrap: false,
            interest: false,
        };
        let mut robot = RobotSpec {
            name: "arm".into(),
            states: vec![
                signal("q", "rad", -1.0, 1.0),
                signal("q_dot", "rad/s", -5.0, 5.0),
                signal("z", "rad", 0.0, 2.0),
            ],
            inputs: vec![signal("p", "kPa", 0.0, 300.0)],
        };
        let l = PlantSpec::Robot(robot.clone()).robot();
        assert_eq!((l.name.as_str(), l.state_dim(), l.input_dim()), ("arm", 3, 1));
        assert_eq!(l.bounds.x_max, [1.0, 5.0, 2.0]);
        assert_eq!(l.bounds.u_min, [0.0]);
        assert_eq!(l.interest, [0, 2], "the states in rad");
        robot.states[1].interest = true;
        robot.states[2].wrap = true;
        let l = PlantSpec::Robot(robot.clone()).robot();
        assert_eq!((l.interest.as_slice(), l.wraps.as_slice()), ([1].as_slice(), [false, false, true].as_slice()));
        assert!(PlantSpec::Robot(robot.clone()).simulator().is_none());
        assert!(PlantSpec::Robot(robot).no_simulator().unwrap().contains("`arm`"));
        assert!(PlantSpec::Grub(GrubSpec::default()).no_simulator().is_none());
    }
}
