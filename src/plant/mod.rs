//! Robots: the `Layout` every robot has (signals, units, bounds), and the simulated ones (plants): the `Plant`
//! trait, the grub continuum joint, the inverted pendulum, and RK4.

pub(crate) mod dynamics;
mod grub;
mod layout;
mod pendulum;
mod rk4;
mod rollout;

pub use dynamics::{Bounds, Plant, Signal};
pub use grub::{Grub, GrubParams};
pub use layout::{wrap_angle, Layout, SignalInfo};
pub use pendulum::{Pendulum, PendulumParams};
pub use rk4::Rk4;
pub use rollout::rollout;
