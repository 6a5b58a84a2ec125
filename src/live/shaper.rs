//! The command as it leaves for the robot: the controller's command through the first-order command filter, the
//! rate limit and the input bounds, each step taken from the command published last.

use crate::plant::Robot;
use crate::spec::{ControlSpec, LiveSpec};

/// The command filter, rate limit and input bounds of one live trial.
pub(super) struct Shaper {
    blend: f64,
    max_step: Vec<f64>,
    u_min: Vec<f64>,
    u_max: Vec<f64>,
}

impl Shaper {
    pub fn new(robot: &Robot, control: &ControlSpec, live: &LiveSpec) -> Self {
        let period = control.period();
        let tau = control.command_filter;
        Self {
            blend: if tau > 0.0 { 1.0 - (-period / tau).exp() } else { 1.0 },
            max_step: live.rate_limit.iter().map(|r| r * period).collect(),
            u_min: robot.bounds.u_min.clone(),
            u_max: robot.bounds.u_max.clone(),
        }
    }

    /// The controller's command `u` filtered, limited and clamped, given the command published last, `last`.
    pub fn shape(&self, u: &[f64], last: &[f64]) -> Vec<f64> {
        u.iter()
            .zip(last)
            .enumerate()
            .map(|(j, (&u, &last))| {
                // A non-finite command is never sent: the last one stays.
                let target = if u.is_finite() { u } else { last };
                let mut v = if self.blend < 1.0 { last + self.blend * (target - last) } else { target };
                if let Some(&step) = self.max_step.get(j) {
                    v = v.clamp(last - step, last + step);
                }
                v.clamp(self.u_min[j], self.u_max[j])
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::live::testing::robot;

    #[test]
    fn the_shaper_filters_then_limits_then_clamps() {
        let r = robot();
        let control = ControlSpec { rate: 10.0, command_filter: 0.1, ..Default::default() };
        let live = LiveSpec::default();
        let s = Shaper::new(&r, &control, &live);
        // τ = T: the filter moves 1 − e^{-1} of the way.
        let v = s.shape(&[1.0], &[0.0]);
        assert!((v[0] - (1.0 - (-1.0f64).exp())).abs() < 1e-12, "{v:?}");
        let live = LiveSpec { rate_limit: vec![1.0], ..Default::default() };
        let s = Shaper::new(&r, &ControlSpec { rate: 10.0, ..Default::default() }, &live);
        assert_eq!(s.shape(&[5.0], &[0.0]), [0.1], "1 per second at 10 Hz: 0.1 per period");
        assert_eq!(s.shape(&[f64::NAN], &[0.3]), [0.3], "a NaN command keeps the last one");
        let s = Shaper::new(&r, &ControlSpec { rate: 10.0, ..Default::default() }, &LiveSpec::default());
        assert_eq!(s.shape(&[5.0], &[0.0]), [2.0], "the input bounds");
    }
}
