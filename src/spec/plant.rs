//! Plant section of the spec: which simulated robot, with which physical parameters, and the plant it builds.

use schemars::JsonSchema;
use serde::Serialize;

use super::tagged::tagged_enum;
use crate::plant::{Grub, GrubParams, Pendulum, PendulumParams, Plant};

/// The plant, chosen by `kind`; unknown parameters for that kind are rejected.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PlantSpec {
    /// The single-link pneumatic continuum joint of the MoLDy paper (8 states, 4 pressure inputs).
    Grub(GrubSpec),
    /// An inverted pendulum (2 states, 1 torque input), for fast tests and the quickstart.
    Pendulum(PendulumSpec),
}

tagged_enum!(PlantSpec, "kind", { "grub" => Grub(GrubSpec), "pendulum" => Pendulum(PendulumSpec) });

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
    fn default() -> Self {
        Self {
            mass: 5.0,
            height: 0.23,
            radius: 0.095,
            stiffness: 14.07,
            damping: 2.73,
            pressure_rate: 2.856,
            torque_per_kpa: 0.15,
            gravity: 9.81,
        }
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
    fn default() -> Self {
        Self { mass: 0.2, length: 1.0, damping: 0.1, gravity: 9.81 }
    }
}

impl PlantSpec {
    /// The plant this section describes, with its parameters.
    pub fn build(&self) -> Box<dyn Plant> {
        match self {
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
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Grub, Pendulum};

    #[test]
    fn spec_defaults_build_the_default_plants() {
        let g = PlantSpec::Grub(GrubSpec::default()).build();
        assert_eq!((g.name(), g.state_dim(), g.input_dim()), ("grub", 8, 4));
        let reference = Grub::default();
        let (x, u) = (reference.default_state(), vec![250.0, 10.0, 40.0, 200.0]);
        let (mut a, mut b) = (vec![0.0; 8], vec![0.0; 8]);
        g.derivative(&x, &u, &mut a);
        reference.derivative(&x, &u, &mut b);
        assert_eq!(a, b);
        let p = PlantSpec::Pendulum(PendulumSpec::default()).build();
        assert_eq!((p.name(), p.state_dim(), p.input_dim()), ("pendulum", 2, 1));
        assert_eq!(p.bounds(), Pendulum::default().bounds());
    }
}
