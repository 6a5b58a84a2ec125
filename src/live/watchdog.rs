//! The watchdog: its judgement of every state, while the start holds and while control runs. A state is stale
//! from `stale_periods` periods after its arrival on, and out of bounds when it leaves the declared bounds by more
//! than the margin (or is not a number); either stops control.

use std::ops::ControlFlow;
use std::time::Instant;

use moldy_links::StateMsg;

use super::stop::StopReason;
use crate::plant::Robot;
use crate::spec::LiveSpec;

/// The watchdog's rules for one robot at one control period.
pub(super) struct Watchdog<'a> {
    robot: &'a Robot,
    margin: f64,
    stale_periods: usize,
    /// Seconds from a state's arrival to its being stale.
    stale_after: f64,
}

impl<'a> Watchdog<'a> {
    pub fn new(robot: &'a Robot, live: &LiveSpec, period: f64) -> Self {
        Self {
            robot,
            margin: live.bounds_margin,
            stale_periods: live.stale_periods,
            stale_after: live.stale_periods as f64 * period,
        }
    }

    /// Whether control may go on with `state` as the newest at `now`: it must be fresh and inside its bounds.
    pub fn judge(&self, state: &StateMsg, now: Instant) -> ControlFlow<StopReason> {
        let age = now.saturating_duration_since(state.received).as_secs_f64();
        if age >= self.stale_after {
            return ControlFlow::Break(StopReason::Stale { seconds: age, periods: self.stale_periods });
        }
        match out_of_bounds(self.robot, self.margin, &state.values) {
            Some(reason) => ControlFlow::Break(reason),
            None => ControlFlow::Continue(()),
        }
    }
}

/// A state `x` outside the robot's declared bounds by more than `margin` of their range, or not a number.
pub(super) fn out_of_bounds(robot: &Robot, margin: f64, x: &[f64]) -> Option<StopReason> {
    let b = &robot.bounds;
    x.iter().enumerate().find_map(|(i, &v)| {
        let slack = margin * (b.x_max[i] - b.x_min[i]);
        (!(v >= b.x_min[i] - slack && v <= b.x_max[i] + slack)).then(|| StopReason::OutOfBounds {
            state: robot.states[i].name.clone(),
            value: v,
            min: b.x_min[i],
            max: b.x_max[i],
        })
    })
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::live::testing::{robot, spec};

    #[test]
    fn the_watchdog_allows_the_margin_and_not_more() {
        let r = robot();
        assert_eq!(out_of_bounds(&r, 0.1, &[1.19, 5.0]), None, "0.19 past max is inside 10% of the range 2");
        match out_of_bounds(&r, 0.1, &[1.21, 5.0]) {
            Some(StopReason::OutOfBounds { state, value, .. }) => assert_eq!((state.as_str(), value), ("a", 1.21)),
            other => panic!("{other:?}"),
        }
        assert!(out_of_bounds(&r, 0.0, &[0.0, f64::NAN]).is_some(), "NaN is never inside");
        assert!(out_of_bounds(&r, 0.0, &[0.0, -0.01]).is_some());
    }

    #[test]
    fn a_state_is_stale_from_stale_periods_after_its_arrival_on() {
        let r = robot();
        let (_, live) = spec(50.0);
        // 3 periods of 20 ms: stale from 60 ms after the arrival.
        let watchdog = Watchdog::new(&r, &live, 0.02);
        let arrived = Instant::now();
        let state = StateMsg { seq: 1, stamp: 0.0, received: arrived, values: vec![0.0, 5.0] };
        let at = |ms: u64| watchdog.judge(&state, arrived + Duration::from_millis(ms));
        assert_eq!(at(0), ControlFlow::Continue(()));
        assert_eq!(at(59), ControlFlow::Continue(()));
        match at(60) {
            ControlFlow::Break(StopReason::Stale { seconds, periods: 3 }) => assert!((seconds - 0.06).abs() < 1e-9),
            other => panic!("{other:?}"),
        }
        // A fresh state out of bounds stops too; one that arrived after the judging moment is fresh.
        let outside = StateMsg { values: vec![3.0, 5.0], ..state.clone() };
        assert!(matches!(watchdog.judge(&outside, arrived), ControlFlow::Break(StopReason::OutOfBounds { .. })));
        assert_eq!(watchdog.judge(&state, arrived - Duration::from_millis(5)), ControlFlow::Continue(()));
    }
}
