//! `Robot`: what every stage knows of a robot, simulated or declared in the spec — its name, its state and input
//! signals with units, their bounds, and which states wrap around (angles measured modulo 2π).

use super::dynamics::{Bounds, Plant};

/// One named signal with its unit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SignalInfo {
    pub name: String,
    pub unit: String,
}

/// A robot's signals and bounds, owned (a declared robot's names come from the spec).
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    pub name: String,
    pub states: Vec<SignalInfo>,
    pub inputs: Vec<SignalInfo>,
    pub bounds: Bounds,
    /// Per state: true when it is an angle that wraps at ±π, so differences are taken on the circle.
    pub wraps: Vec<bool>,
    /// The states of interest when the control section names none.
    pub interest: Vec<usize>,
}

impl Robot {
    /// The robot of a simulated plant: no state wraps, and the states of interest are its angles (unit rad), which
    /// is what the paper's IAE measures.
    pub fn of(plant: &dyn Plant) -> Self {
        let info = |s: &[super::Signal]| -> Vec<SignalInfo> {
            s.iter().map(|s| SignalInfo { name: s.name.to_string(), unit: s.unit.to_string() }).collect()
        };
        let states = info(plant.states());
        let interest = (0..states.len()).filter(|&i| states[i].unit == "rad").collect();
        Self {
            name: plant.name().to_string(),
            wraps: vec![false; states.len()],
            states,
            inputs: info(plant.inputs()),
            bounds: plant.bounds().clone(),
            interest,
        }
    }

    pub fn state_dim(&self) -> usize {
        self.states.len()
    }

    pub fn input_dim(&self) -> usize {
        self.inputs.len()
    }

    pub fn state_names(&self) -> Vec<String> {
        self.states.iter().map(|s| s.name.clone()).collect()
    }

    pub fn input_names(&self) -> Vec<String> {
        self.inputs.iter().map(|s| s.name.clone()).collect()
    }

    /// Index of the state called `name`.
    pub fn state(&self, name: &str) -> Option<usize> {
        self.states.iter().position(|s| s.name == name)
    }

    /// The state names joined for messages: `p0, p1, u`.
    pub fn state_list(&self) -> String {
        self.state_names().join(", ")
    }

    /// `a − b` for state `i`, on the circle when the state wraps (the result in [−π, π)).
    pub fn difference(&self, i: usize, a: f64, b: f64) -> f64 {
        let d = a - b;
        if self.wraps.get(i).copied().unwrap_or(false) {
            wrap_angle(d)
        } else {
            d
        }
    }
}

/// `a` mapped into [−π, π).
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    (a + PI).rem_euclid(TAU) - PI
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Grub, Pendulum};

    #[test]
    fn simulated_plants_give_their_signals_and_angles_of_interest() {
        let g = Robot::of(&Grub::default());
        assert_eq!((g.name.as_str(), g.state_dim(), g.input_dim()), ("grub", 8, 4));
        assert_eq!(g.interest.iter().map(|&i| g.states[i].name.as_str()).collect::<Vec<_>>(), ["u", "v"]);
        assert_eq!(g.bounds, *Grub::default().bounds());
        let p = Robot::of(&Pendulum::default());
        assert_eq!(p.state_names(), ["theta_dot", "theta"].map(String::from));
    }

    #[test]
    fn wrapped_differences_take_the_short_way_round() {
        use std::f64::consts::PI;
        let mut l = Robot::of(&Pendulum::default());
        l.wraps = vec![false, true];
        assert!((l.difference(1, 3.0, -3.0) - (6.0 - 2.0 * PI)).abs() < 1e-12);
        assert_eq!(l.difference(0, 3.0, -3.0), 6.0);
        assert!((wrap_angle(3.0 * PI + 0.25) - (-PI + 0.25)).abs() < 1e-12);
        assert_eq!(wrap_angle(0.5), 0.5);
    }
}
