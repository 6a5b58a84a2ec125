//! Data-collection schedules (the paper's hardware protocol): every input steps to a random value within its bounds
//! and holds it a random time, independently of the others, between steady stretches at the start and the end;
//! pairs of inputs may be kept within a maximum difference of each other.

use crate::plant::Robot;
use crate::spec::ScheduleSpec;
use crate::util::rng::Rng;

/// The schedule's commands, rows × inputs row-major, one row per `period` seconds, every draw from `rng`; `Err`
/// when the steady command breaks a pair limit.
pub fn schedule(spec: &ScheduleSpec, robot: &Robot, period: f64, rng: &mut Rng) -> Result<Vec<f64>, String> {
    let b = &robot.bounds;
    let nu = robot.input_dim();
    let rows = (spec.duration / period).round() as usize;
    let steady_rows = ((spec.steady / period).round() as usize).min(rows / 2);
    let steady = if spec.steady_command.is_empty() { b.u_mid() } else { spec.steady_command.clone() };
    let pairs: Vec<(usize, usize, f64)> = spec
        .limits
        .iter()
        .filter_map(|l| {
            let index = |n: &str| robot.inputs.iter().position(|s| s.name == n);
            Some((index(&l.inputs[0])?, index(&l.inputs[1])?, l.max_difference))
        })
        .collect();
    for &(i, j, m) in &pairs {
        if (steady[i] - steady[j]).abs() > m {
            return Err(format!(
                "the steady command gives `{}` {} and `{}` {}, more than their limit of {m} apart",
                robot.inputs[i].name, steady[i], robot.inputs[j].name, steady[j]
            ));
        }
    }
    let mut out = Vec::with_capacity(rows * nu);
    let mut value = steady.clone();
    let mut left = vec![0usize; nu];
    for row in 0..rows {
        if row < steady_rows || row >= rows - steady_rows {
            value.copy_from_slice(&steady);
            left.iter_mut().for_each(|l| *l = 0);
        } else {
            for j in 0..nu {
                if left[j] > 0 {
                    left[j] -= 1;
                    continue;
                }
                // Uniform over what the bounds and the other inputs' current values allow.
                let (mut lo, mut hi) = (b.u_min[j], b.u_max[j]);
                for &(p, q, m) in &pairs {
                    let other = if p == j {
                        q
                    } else if q == j {
                        p
                    } else {
                        continue;
                    };
                    lo = lo.max(value[other] - m);
                    hi = hi.min(value[other] + m);
                }
                let draw = rng.range(0.0, 1.0);
                let hold = rng.range(spec.hold_min, spec.hold_max);
                if lo <= hi {
                    value[j] = lo + draw * (hi - lo);
                }
                left[j] = ((hold / period).round() as usize).max(1) - 1;
            }
        }
        out.extend_from_slice(&value);
    }
    Ok(out)
}

/// The schedule as CSV: `time` and one column per input (what `moldy simulate --commands` reads).
pub fn schedule_csv(commands: &[f64], robot: &Robot, period: f64) -> String {
    use std::fmt::Write as _;
    let nu = robot.input_dim().max(1);
    let mut csv = String::from("time");
    for s in &robot.inputs {
        let _ = write!(csv, ",{}", s.name);
    }
    csv.push('\n');
    for (r, row) in commands.chunks(nu).enumerate() {
        let _ = write!(csv, "{}", crate::util::numbers::shortest(r as f64 * period));
        for v in row {
            let _ = write!(csv, ",{}", crate::util::numbers::shortest(*v));
        }
        csv.push('\n');
    }
    csv
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::Grub;
    use crate::spec::PairLimit;

    fn spec() -> ScheduleSpec {
        ScheduleSpec { duration: 120.0, hold_min: 1.0, hold_max: 3.0, steady: 2.0, ..Default::default() }
    }

    #[test]
    fn inputs_step_within_bounds_hold_their_values_and_rest_at_both_ends() {
        let robot = Robot::of(&Grub::default());
        let (period, nu) = (0.02, 4);
        let u = schedule(&spec(), &robot, period, &mut Rng::new(7)).unwrap();
        let rows = u.len() / nu;
        assert_eq!(rows, 6000);
        let mid = robot.bounds.u_mid();
        for r in (0..100).chain(rows - 100..rows) {
            assert_eq!(&u[r * nu..(r + 1) * nu], mid.as_slice(), "row {r} is not steady");
        }
        for j in 0..nu {
            let column: Vec<f64> = (100..rows - 100).map(|r| u[r * nu + j]).collect();
            assert!(column.iter().all(|v| (robot.bounds.u_min[j]..=robot.bounds.u_max[j]).contains(v)));
            // Runs of one value: every hold but the last lasts between 1 and 3 s (50 to 150 rows).
            let mut runs = vec![1usize];
            for w in column.windows(2) {
                if w[1] == w[0] {
                    *runs.last_mut().unwrap() += 1;
                } else {
                    runs.push(1);
                }
            }
            let inner = &runs[1..runs.len() - 1];
            assert!(inner.len() > 20, "input {j} changed only {} times", runs.len());
            assert!(inner.iter().all(|&n| (50..=150).contains(&n)), "input {j} holds {inner:?}");
            // The values spread over the range, not one corner of it.
            let (lo, hi) = column.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
            let range = robot.bounds.u_max[j] - robot.bounds.u_min[j];
            assert!(hi - lo > 0.7 * range, "input {j} spans only [{lo}, {hi}]");
        }
        // Same seed, same schedule; another seed, another.
        assert_eq!(schedule(&spec(), &robot, period, &mut Rng::new(7)).unwrap(), u);
        assert_ne!(schedule(&spec(), &robot, period, &mut Rng::new(8)).unwrap(), u);
    }

    #[test]
    fn paired_inputs_stay_within_their_difference() {
        let robot = Robot::of(&Grub::default());
        let pair = |a: &str, b: &str| PairLimit { inputs: [a.into(), b.into()], max_difference: 50.0 };
        let s = ScheduleSpec { limits: vec![pair("p0_cmd", "p1_cmd"), pair("p2_cmd", "p3_cmd")], ..spec() };
        let u = schedule(&s, &robot, 0.02, &mut Rng::new(3)).unwrap();
        let worst = u.chunks(4).map(|r| (r[0] - r[1]).abs().max((r[2] - r[3]).abs())).fold(0.0, f64::max);
        assert!(worst <= 50.0 + 1e-9, "a pair differs by {worst}");
        // Unpaired inputs still roam: p0 against p2 differs by far more somewhere.
        assert!(u.chunks(4).any(|r| (r[0] - r[2]).abs() > 100.0));
        let bad = ScheduleSpec { steady_command: vec![10.0, 300.0, 10.0, 10.0], ..s };
        assert!(schedule(&bad, &robot, 0.02, &mut Rng::new(3)).unwrap_err().contains("more than their limit"));
    }

    #[test]
    fn the_csv_names_time_and_the_inputs() {
        let robot = Robot::of(&Grub::default());
        let csv = schedule_csv(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0], &robot, 0.5);
        assert_eq!(csv, "time,p0_cmd,p1_cmd,p2_cmd,p3_cmd\n0,1,2,3,4\n0.5,5,6,7,8\n");
    }
}
