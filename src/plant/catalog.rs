//! Builds the plant a spec names, with its parameters.

use super::dynamics::Plant;
use super::grub::{Grub, GrubParams};
use super::pendulum::{Pendulum, PendulumParams};
use crate::spec::PlantSpec;

/// The plant described by `spec`.
pub fn build(spec: &PlantSpec) -> Box<dyn Plant> {
    match spec {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::{GrubSpec, PendulumSpec};

    #[test]
    fn spec_defaults_build_the_default_plants() {
        let g = build(&PlantSpec::Grub(GrubSpec::default()));
        assert_eq!((g.name(), g.state_dim(), g.input_dim()), ("grub", 8, 4));
        let reference = Grub::default();
        let (x, u) = (reference.default_state(), vec![250.0, 10.0, 40.0, 200.0]);
        let (mut a, mut b) = (vec![0.0; 8], vec![0.0; 8]);
        g.derivative(&x, &u, &mut a);
        reference.derivative(&x, &u, &mut b);
        assert_eq!(a, b);
        let p = build(&PlantSpec::Pendulum(PendulumSpec::default()));
        assert_eq!((p.name(), p.state_dim(), p.input_dim()), ("pendulum", 2, 1));
        assert_eq!(p.bounds(), Pendulum::default().bounds());
    }
}
