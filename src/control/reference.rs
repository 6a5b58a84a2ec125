//! Reference trajectories of the states of interest, built from the spec (or a CSV file), sampled at any time for
//! the trial runner and over a moving horizon for NEMPC.

use std::path::{Path, PathBuf};

use crate::control::error::ControlError;
use crate::plant::Robot;
use crate::spec::ReferenceSpec;

/// Where a step or a square wave switches, `t` (a step count over the rate) often lands a rounding error short of
/// the boundary (3.3 / 1.1 = 2.9999999999999996): this fraction of a hold or period, far below any control step,
/// puts it on the side it belongs to.
const BOUNDARY_SLACK: f64 = 1e-9;

/// The desired values of the states of interest as a function of time.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    n: usize,
    shape: Shape,
}

#[derive(Debug, Clone, PartialEq)]
enum Shape {
    Steps {
        points: Vec<Vec<f64>>,
        hold: f64,
    },
    Sine {
        amplitude: Vec<f64>,
        frequency: f64,
        offset: Vec<f64>,
    },
    Ramp {
        from: Vec<f64>,
        to: Vec<f64>,
        duration: f64,
    },
    Square {
        amplitude: Vec<f64>,
        period: f64,
    },
    /// Rows of (time, values), times strictly increasing.
    Table {
        times: Vec<f64>,
        values: Vec<Vec<f64>>,
    },
}

impl Reference {
    /// The reference of `spec` for the plant states `states` (indices); a `file` path is relative to `base_dir`.
    pub fn new(spec: &ReferenceSpec, plant: &Robot, states: &[usize], base_dir: &Path) -> Result<Self, ControlError> {
        let n = states.len();
        if n == 0 {
            return Err(ControlError::Reference {
                field: "control.states".into(),
                reason: "no states of interest".into(),
            });
        }
        let fit = |field: &str, values: &[f64]| -> Result<Vec<f64>, ControlError> {
            if values.len() != n {
                return Err(ControlError::Reference {
                    field: format!("control.reference.{field}"),
                    reason: format!("needs {n} values (one per state of interest), got {}", values.len()),
                });
            }
            Ok(values.to_vec())
        };
        let positive = |field: &str, value: f64| -> Result<f64, ControlError> {
            if value.is_finite() && value > 0.0 {
                Ok(value)
            } else {
                Err(ControlError::Reference {
                    field: format!("control.reference.{field}"),
                    reason: format!("must be a positive number, got {value}"),
                })
            }
        };
        let shape = match spec {
            ReferenceSpec::Steps(s) => {
                let defaults;
                let given = if s.points.is_empty() {
                    defaults = default_step_points(plant, states);
                    &defaults
                } else {
                    &s.points
                };
                let points =
                    given.iter().enumerate().map(|(k, p)| fit(&format!("points.{k}"), p)).collect::<Result<_, _>>()?;
                Shape::Steps { points, hold: positive("hold", s.hold)? }
            }
            ReferenceSpec::Sine(s) => Shape::Sine {
                amplitude: fit("amplitude", &s.amplitude)?,
                frequency: positive("frequency", s.frequency)?,
                offset: if s.offset.is_empty() { vec![0.0; n] } else { fit("offset", &s.offset)? },
            },
            ReferenceSpec::Ramp(r) => Shape::Ramp {
                from: fit("from", &r.from)?,
                to: fit("to", &r.to)?,
                duration: positive("duration", r.duration)?,
            },
            ReferenceSpec::Square(s) => {
                Shape::Square { amplitude: fit("amplitude", &s.amplitude)?, period: positive("period", s.period)? }
            }
            ReferenceSpec::File(f) => {
                let file = base_dir.join(&f.path);
                let text = std::fs::read_to_string(&file)
                    .map_err(|e| ControlError::ReferenceFile { file: file.clone(), reason: e.to_string() })?;
                read_table(&text, &file, plant, states)?
            }
        };
        Ok(Self { n, shape })
    }

    /// Number of states of interest.
    pub fn states(&self) -> usize {
        self.n
    }

    /// Desired values of the states of interest at time `t`, s.
    pub fn at(&self, t: f64) -> Vec<f64> {
        let mut out = vec![0.0; self.n];
        self.write(t, &mut out);
        out
    }

    /// `steps` rows of `n` desired values, row-major; row i is the reference at `t0 + i·dt`. NEMPC's moving
    /// reference: pass `t0 = t + dt` to compare with the states a horizon predicts after the command at `t`.
    pub fn horizon(&self, t0: f64, dt: f64, steps: usize) -> Vec<f64> {
        let mut out = vec![0.0; steps * self.n];
        for (i, row) in out.chunks_exact_mut(self.n).enumerate() {
            self.write(t0 + i as f64 * dt, row);
        }
        out
    }

    fn write(&self, t: f64, out: &mut [f64]) {
        match &self.shape {
            Shape::Steps { points, hold } => {
                let k = ((t / hold + BOUNDARY_SLACK).floor().max(0.0) as usize).min(points.len() - 1);
                out.copy_from_slice(&points[k]);
            }
            Shape::Sine { amplitude, frequency, offset } => {
                let s = (std::f64::consts::TAU * frequency * t).sin();
                for ((o, a), c) in out.iter_mut().zip(amplitude).zip(offset) {
                    *o = c + a * s;
                }
            }
            Shape::Ramp { from, to, duration } => {
                let f = (t / duration).clamp(0.0, 1.0);
                for ((o, a), b) in out.iter_mut().zip(from).zip(to) {
                    *o = a + f * (b - a);
                }
            }
            Shape::Square { amplitude, period } => {
                let sign = if (t / period + BOUNDARY_SLACK).rem_euclid(1.0) < 0.5 { 1.0 } else { -1.0 };
                for (o, a) in out.iter_mut().zip(amplitude) {
                    *o = sign * a;
                }
            }
            Shape::Table { times, values } => {
                // Index of the first row after t: t lies in [times[k − 1], times[k]).
                let k = times.partition_point(|&s| s <= t);
                if k == 0 {
                    out.copy_from_slice(&values[0]);
                } else if k == times.len() {
                    out.copy_from_slice(&values[k - 1]);
                } else {
                    let f = (t - times[k - 1]) / (times[k] - times[k - 1]);
                    for ((o, a), b) in out.iter_mut().zip(&values[k - 1]).zip(&values[k]) {
                        *o = a + f * (b - a);
                    }
                }
            }
        }
    }
}

/// Reads a reference CSV: a header naming `time` and the states of interest, then one row per time stamp.
fn read_table(text: &str, file: &Path, plant: &Robot, states: &[usize]) -> Result<Shape, ControlError> {
    let whole = |reason: String| ControlError::ReferenceFile { file: file.to_path_buf(), reason };
    let cell = |row: usize, column: &str, reason: String| ControlError::ReferenceCell {
        file: PathBuf::from(file),
        row,
        column: column.to_string(),
        reason,
    };
    // Line numbers as an editor shows them, blank lines counted but skipped.
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.is_empty());
    let (_, header) = lines.next().ok_or_else(|| whole("the file is empty".into()))?;
    let names: Vec<String> = header.split(',').map(|c| c.trim().trim_matches('"').to_string()).collect();
    let column = |name: &str| {
        names
            .iter()
            .position(|c| c == name)
            .ok_or_else(|| whole(format!("the header has no column `{name}` (columns: {})", names.join(", "))))
    };
    let time_col = column("time")?;
    let signals = &plant.states;
    let bounds = &plant.bounds;
    let state_cols = states.iter().map(|&i| column(&signals[i].name)).collect::<Result<Vec<_>, _>>()?;

    let (mut times, mut values) = (Vec::new(), Vec::new());
    for (row, line) in lines {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != names.len() {
            return Err(whole(format!("row {row}: expected {} columns, found {}", names.len(), cells.len())));
        }
        let number = |col: usize| -> Result<f64, ControlError> {
            let v: f64 =
                cells[col].parse().map_err(|_| cell(row, &names[col], format!("`{}` is not a number", cells[col])))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(cell(row, &names[col], format!("{v} is not finite")))
            }
        };
        let t = number(time_col)?;
        if let Some(&last) = times.last() {
            if t <= last {
                return Err(cell(row, "time", format!("{t} does not increase on the previous row's {last}")));
            }
        }
        let mut v = Vec::with_capacity(states.len());
        for (&state, &col) in states.iter().zip(&state_cols) {
            let x = number(col)?;
            let (lo, hi) = (bounds.x_min[state], bounds.x_max[state]);
            if x < lo || x > hi {
                return Err(cell(
                    row,
                    &names[col],
                    format!("a reference outside the plant's bounds: {x} is not in [{lo}, {hi}]"),
                ));
            }
            v.push(x);
        }
        times.push(t);
        values.push(v);
    }
    if times.is_empty() {
        return Err(whole("the file has a header but no rows".into()));
    }
    Ok(Shape::Table { times, values })
}

/// Set points when the spec lists none: rest, then a step of each state of interest either way and back to rest,
/// as fractions of each state's half-range (on the grub: about (0.5, −0.3) and (−0.4, 0.6) rad, the paper's style).
pub fn default_step_points(plant: &Robot, states: &[usize]) -> Vec<Vec<f64>> {
    const FRACTIONS: [[f64; 4]; 2] = [[0.0, 0.32, -0.25, 0.0], [0.0, -0.19, 0.38, 0.0]];
    let b = &plant.bounds;
    (0..4)
        .map(|k| {
            states
                .iter()
                .enumerate()
                .map(|(i, &s)| {
                    let (mid, half) = ((b.x_max[s] + b.x_min[s]) / 2.0, (b.x_max[s] - b.x_min[s]) / 2.0);
                    mid + FRACTIONS[i % 2][k] * half
                })
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Grub, Pendulum};
    use crate::spec::{FileReference, RampReference, SineReference, SquareReference, StepsReference};
    use crate::test_dir::TempDir;

    fn build(spec: ReferenceSpec) -> Reference {
        Reference::new(&spec, &Robot::of(&Grub::default()), &[6, 7], Path::new(".")).unwrap()
    }

    #[test]
    fn steps_hold_each_point_then_the_last() {
        let r = build(ReferenceSpec::Steps(StepsReference {
            points: vec![vec![0.1, 0.2], vec![0.3, -0.4], vec![-0.5, 0.6]],
            hold: 2.0,
        }));
        assert_eq!(r.at(0.0), vec![0.1, 0.2]);
        assert_eq!(r.at(1.999), vec![0.1, 0.2]);
        assert_eq!(r.at(2.0), vec![0.3, -0.4]);
        assert_eq!(r.at(4.5), vec![-0.5, 0.6]);
        assert_eq!(r.at(100.0), vec![-0.5, 0.6]);
        assert_eq!(r.states(), 2);
    }

    #[test]
    fn steps_switch_on_the_control_step_of_the_boundary() {
        // Holds that are whole numbers of control steps, where t / hold falls just short of an integer.
        for hold in [0.1, 0.3, 0.7, 1.1, 2.5] {
            for rate in [20.0f64, 50.0, 100.0] {
                let per_hold = (hold * rate).round() as usize;
                let r = build(ReferenceSpec::Steps(StepsReference {
                    points: (0..40).map(|k| vec![k as f64 * 0.01, 0.0]).collect(),
                    hold,
                }));
                for step in 0..(20 * per_hold) {
                    let k = r.at(step as f64 / rate)[0] / 0.01;
                    assert_eq!(k.round() as usize, step / per_hold, "hold {hold} s at {rate} Hz, step {step}");
                }
            }
        }
    }

    #[test]
    fn sine_ramp_and_square_follow_their_formulas() {
        let sine = build(ReferenceSpec::Sine(SineReference {
            amplitude: vec![0.5, 0.2],
            frequency: 0.25,
            offset: vec![0.1, 0.0],
        }));
        // A quarter period (1 s) is the crest, half a period the offset again.
        let crest = sine.at(1.0);
        assert!((crest[0] - 0.6).abs() < 1e-12 && (crest[1] - 0.2).abs() < 1e-12, "{crest:?}");
        let half = sine.at(2.0);
        assert!((half[0] - 0.1).abs() < 1e-12 && half[1].abs() < 1e-12);
        let x = 0.3_f64;
        assert!((sine.at(x)[0] - (0.1 + 0.5 * (std::f64::consts::PI * 0.5 * x).sin())).abs() < 1e-15);

        let ramp =
            build(ReferenceSpec::Ramp(RampReference { from: vec![0.0, 1.0], to: vec![1.0, -1.0], duration: 4.0 }));
        assert_eq!(ramp.at(0.0), vec![0.0, 1.0]);
        assert_eq!(ramp.at(1.0), vec![0.25, 0.5]);
        assert_eq!(ramp.at(4.0), vec![1.0, -1.0]);
        assert_eq!(ramp.at(9.0), vec![1.0, -1.0]);

        let square = build(ReferenceSpec::Square(SquareReference { amplitude: vec![0.3, -0.2], period: 2.0 }));
        assert_eq!(square.at(0.0), vec![0.3, -0.2]);
        assert_eq!(square.at(0.99), vec![0.3, -0.2]);
        assert_eq!(square.at(1.0), vec![-0.3, 0.2]);
        assert_eq!(square.at(2.5), vec![0.3, -0.2]);
    }

    #[test]
    fn horizon_rows_are_samples_at_successive_times() {
        let r = build(ReferenceSpec::Sine(SineReference { amplitude: vec![0.5, 0.2], frequency: 0.7, offset: vec![] }));
        let h = r.horizon(0.37, 0.02, 5);
        assert_eq!(h.len(), 10);
        for i in 0..5 {
            assert_eq!(&h[2 * i..2 * i + 2], r.at(0.37 + i as f64 * 0.02).as_slice(), "row {i}");
        }
        assert!(r.horizon(0.0, 0.01, 0).is_empty());
    }

    #[test]
    fn mismatched_lengths_are_errors_naming_the_key() {
        let spec = ReferenceSpec::Ramp(RampReference { from: vec![0.0], to: vec![0.1, 0.2], duration: 1.0 });
        let err = Reference::new(&spec, &Robot::of(&Grub::default()), &[6, 7], Path::new(".")).unwrap_err();
        assert!(err.to_string().contains("`control.reference.from`"), "{err}");
    }

    #[test]
    fn file_reference_interpolates_by_column_name_and_holds_its_ends() {
        // Columns out of the plant's order, an extra column, a blank line.
        let tmp = TempDir::new("reference");
        let dir = &tmp.0;
        tmp.write("ref.csv", "v, time, note, u\n0.0, 1.0, a, 0.0\n\n1.0, 3.0, b, -0.5\n0.5, 4.0, c, 0.5\n");
        let spec = ReferenceSpec::File(FileReference { path: "ref.csv".into() });
        let r = Reference::new(&spec, &Robot::of(&Grub::default()), &[6, 7], dir).unwrap();
        assert_eq!(r.at(0.0), vec![0.0, 0.0]);
        assert_eq!(r.at(2.0), vec![-0.25, 0.5]);
        assert_eq!(r.at(3.5), vec![0.0, 0.75]);
        assert_eq!(r.at(10.0), vec![0.5, 0.5]);
        // The pendulum's one state of interest from its own file.
        tmp.write("pend.csv", "time,theta\n0,0.2\n2,0.4\n");
        let spec = ReferenceSpec::File(FileReference { path: "pend.csv".into() });
        let r = Reference::new(&spec, &Robot::of(&Pendulum::default()), &[1], dir).unwrap();
        assert!((r.at(1.0)[0] - 0.3).abs() < 1e-15);
    }

    #[test]
    fn file_errors_name_the_file_row_and_column() {
        let tmp = TempDir::new("reference-bad");
        let load = |text: &str| {
            tmp.write("bad.csv", text);
            let spec = ReferenceSpec::File(FileReference { path: "bad.csv".into() });
            Reference::new(&spec, &Robot::of(&Grub::default()), &[6, 7], &tmp.0).unwrap_err().to_string()
        };
        let e = load("time,u,v\n0,0,0\n1,zero,0\n");
        assert!(e.contains("bad.csv") && e.contains("row 3") && e.contains("column `u`"), "{e}");
        let e = load("time,u,v\n0,0,0\n0,0.1,0\n");
        assert!(e.contains("row 3") && e.contains("column `time`") && e.contains("does not increase"), "{e}");
        let e = load("time,u,v\n0,0,2.0\n");
        assert!(e.contains("row 2") && e.contains("column `v`") && e.contains("outside the plant's bounds"), "{e}");
        let e = load("time,u\n0,0\n");
        assert!(e.contains("no column `v`"), "{e}");
        let e = load("time,u,v\n0,0\n");
        assert!(e.contains("row 2") && e.contains("expected 3 columns"), "{e}");
        let e = load("time,u,v\n");
        assert!(e.contains("no rows"), "{e}");
        let spec = ReferenceSpec::File(FileReference { path: "missing.csv".into() });
        let e = Reference::new(&spec, &Robot::of(&Grub::default()), &[6, 7], Path::new("/nonexistent"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("read reference file /nonexistent/missing.csv"), "{e}");
    }
}
