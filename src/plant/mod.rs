//! Robots: what every robot has (`Robot`: signals, units, bounds), and the simulated ones (plants): the `Plant`
//! trait, the grub continuum joint, the inverted pendulum, RK4, and any MuJoCo model.

pub(crate) mod dynamics;
mod grub;
mod mujoco;
mod pendulum;
mod rk4;
mod robot;
mod rollout;

pub use dynamics::{intern, Bounds, Instances, Ode, Plant, Signal};
pub use grub::{Grub, GrubParams};
pub use mujoco::{
    mujoco_version_problem, Element, InputChoice, MujocoError, MujocoModel, MujocoPlant, StateChoice, Which,
    MUJOCO_VERSION,
};
pub use pendulum::{Pendulum, PendulumParams};
pub use rk4::{OdeInstances, Rk4};
pub use robot::{wrap_angle, Robot, SignalInfo};
pub use rollout::rollout;
