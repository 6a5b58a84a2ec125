//! A robot's recordings turned into evenly sampled sessions: every declared signal read from its file (bag topic and
//! field, or CSV/NPY column), checked against its bounds, cleaned of outliers, resampled onto one period over the
//! span all signals cover, split where any signal falls silent, smoothed and differentiated as the spec asks.

use std::path::{Path, PathBuf};

use super::dataset::{HeldOut, SessionReport};
use super::error::DataError;
use super::import::Recording;
use crate::plant::{wrap_angle, Robot};
use crate::spec::{Interpolation, RecordingsSpec, SignalSource, StampSource};
use moldy_recordings::bag::{self, FieldRequest, Stamp};
use moldy_recordings::timeline;

/// A signal may leave its declared bounds on this share of its samples (sensor noise at a limit) before the bounds
/// or units are judged to contradict the data.
pub const OUT_OF_BOUNDS_TOLERANCE: f64 = 0.01;

/// One recording, resampled: the pieces of it between gaps.
#[derive(Debug, Clone, PartialEq)]
pub struct Session {
    pub name: String,
    pub file: PathBuf,
    pub segments: Vec<Segment>,
    pub report: SessionReport,
}

/// An unbroken, evenly sampled stretch of a session.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Time of the first sample, s after the session's first recorded sample.
    pub start: f64,
    /// Samples × states, row-major.
    pub x: Vec<f64>,
    /// Samples × inputs, row-major.
    pub u: Vec<f64>,
}

impl Segment {
    pub fn samples(&self, nx: usize) -> usize {
        self.x.len() / nx.max(1)
    }
}

/// Every file the spec's `files` name (globs expanded, sorted within each pattern), relative to `spec_dir`.
pub fn recording_files(spec: &RecordingsSpec, spec_dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let mut files = Vec::new();
    for pattern in &spec.files {
        let full = spec_dir.join(pattern);
        let text = full.to_string_lossy().into_owned();
        if !text.contains(['*', '?', '[']) {
            files.push(full);
            continue;
        }
        let paths = glob::glob(&text)
            .map_err(|e| DataError::Glob { pattern: pattern.clone(), reason: e.to_string() })?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| DataError::Glob { pattern: pattern.clone(), reason: e.to_string() })?;
        if paths.is_empty() {
            return Err(DataError::Glob { pattern: pattern.clone(), reason: "matches no file".into() });
        }
        files.extend(paths);
    }
    let mut seen = std::collections::HashSet::new();
    for f in &files {
        let name = session_name(f);
        if !seen.insert(name.clone()) {
            return Err(DataError::Session {
                file: f.clone(),
                reason: format!("a second session named `{name}` (sessions are named by their file names)"),
            });
        }
    }
    Ok(files)
}

/// A session's name: its file name without the extension.
pub fn session_name(file: &Path) -> String {
    file.file_stem().map_or_else(String::new, |s| s.to_string_lossy().into_owned())
}

/// A measured signal as read: where it came from (for messages), its times and values.
struct Raw {
    what: String,
    t: Vec<f64>,
    v: Vec<f64>,
}

impl Raw {
    /// Keeps the samples whose `keep` is true.
    fn keep(&mut self, keep: &[bool]) {
        let mut k = keep.iter();
        self.t.retain(|_| *k.next().expect("a flag per sample"));
        let mut k = keep.iter();
        self.v.retain(|_| *k.next().expect("a flag per sample"));
    }
}

/// Reads and resamples every session of `spec` for `robot`.
pub fn read_sessions(spec: &RecordingsSpec, robot: &Robot, spec_dir: &Path) -> Result<Vec<Session>, DataError> {
    recording_files(spec, spec_dir)?.iter().map(|f| read_session(spec, robot, f)).collect()
}

/// The signals in the model's order (states, then inputs) with their sources.
fn sources(spec: &RecordingsSpec, robot: &Robot) -> Vec<(String, SignalSource)> {
    robot
        .state_names()
        .into_iter()
        .chain(robot.input_names())
        .map(|n| {
            let s = spec.signals.get(&n).cloned().unwrap_or_default();
            (n, s)
        })
        .collect()
}

fn is_bag(file: &Path) -> bool {
    file.extension().is_some_and(|e| e.eq_ignore_ascii_case("bag") || e.eq_ignore_ascii_case("mcap"))
}

/// Reads the measured signals of one file: `None` in the place of a derivative state.
fn read_raw(spec: &RecordingsSpec, robot: &Robot, file: &Path) -> Result<Vec<Option<Raw>>, DataError> {
    let signals = sources(spec, robot);
    if is_bag(file) {
        let mut requests = Vec::new();
        for (name, s) in &signals {
            if s.derivative_of.is_some() {
                continue;
            }
            let (Some(topic), Some(field)) = (&s.topic, &s.field) else {
                return Err(DataError::Mismatch {
                    file: file.to_path_buf(),
                    field: "data.signals",
                    reason: format!("`{name}` needs a `topic` and a `field` to be read from a bag"),
                });
            };
            let stamp = match s.stamp {
                StampSource::Receive => Stamp::Receive,
                StampSource::Header => Stamp::Header,
            };
            requests.push(FieldRequest { topic: topic.clone(), field: field.clone(), stamp });
        }
        let mut series = bag::read_fields(file, &requests)?.into_iter();
        return Ok(signals
            .iter()
            .map(|(_, s)| {
                if s.derivative_of.is_some() {
                    return None;
                }
                let got = series.next().expect("one series per request");
                let what =
                    format!("topic {} field {}", s.topic.as_deref().unwrap_or(""), s.field.as_deref().unwrap_or(""));
                Some(Raw { what, t: got.t, v: got.v })
            })
            .collect());
    }
    let rec = Recording::read(file, spec.columns.as_deref())?;
    let column = |name: &str, field: &'static str| {
        rec.columns.iter().position(|c| c == name).ok_or_else(|| DataError::MissingColumn {
            file: file.to_path_buf(),
            column: name.to_string(),
            field,
            available: rec.columns.join(", "),
        })
    };
    let width = rec.columns.len();
    let tc = column(&spec.time_column, "data.time_column")?;
    let t: Vec<f64> = (0..rec.rows()).map(|r| rec.data[r * width + tc]).collect();
    for r in 1..t.len() {
        if t[r] <= t[r - 1] {
            return Err(DataError::Cell {
                file: file.to_path_buf(),
                row: rec.lines[r],
                column: spec.time_column.clone(),
                reason: format!("time does not increase ({} after {})", t[r], t[r - 1]),
            });
        }
    }
    signals
        .iter()
        .map(|(name, s)| {
            if s.derivative_of.is_some() {
                return Ok(None);
            }
            let col_name = s.column.as_deref().unwrap_or(name);
            let c = column(col_name, "data.signals")?;
            let v = (0..rec.rows()).map(|r| rec.data[r * width + c]).collect();
            Ok(Some(Raw { what: format!("column `{col_name}`"), t: t.clone(), v }))
        })
        .collect()
}

/// Reads one recording into a session.
pub fn read_session(spec: &RecordingsSpec, robot: &Robot, file: &Path) -> Result<Session, DataError> {
    let name = session_name(file);
    let session_err = |reason: String| DataError::Session { file: file.to_path_buf(), reason };
    let (nx, nu) = (robot.state_dim(), robot.input_dim());
    let signals = sources(spec, robot);
    let mut raw = read_raw(spec, robot, file)?;
    let t0 = raw.iter().flatten().filter_map(|r| r.t.first().copied()).fold(f64::INFINITY, f64::min);
    let t_end = raw.iter().flatten().filter_map(|r| r.t.last().copied()).fold(f64::NEG_INFINITY, f64::max);
    let b = &robot.bounds;
    let (lo, hi): (Vec<f64>, Vec<f64>) =
        (b.x_min.iter().chain(&b.u_min).copied().collect(), b.x_max.iter().chain(&b.u_max).copied().collect());
    let mut dropped = Vec::new();
    for (i, r) in raw.iter_mut().enumerate() {
        let Some(r) = r else { continue };
        let name = &signals[i].0;
        if r.t.len() < 2 {
            return Err(session_err(format!(
                "`{name}` ({}) has {} sample(s); at least 2 are needed",
                r.what,
                r.t.len()
            )));
        }
        for t in &mut r.t {
            *t -= t0;
        }
        // Stamps a few hundred nanoseconds apart can become the same seconds in f64; keep the first of each.
        let before = r.t.len();
        let keep: Vec<bool> = (0..r.t.len()).map(|k| k == 0 || r.t[k] > r.t[k - 1]).collect();
        r.keep(&keep);
        if r.t.len() < before {
            dropped.push(format!("{} sample(s) of `{name}` with a repeated time stamp", before - r.t.len()));
        }
        let outside: Vec<usize> = (0..r.v.len()).filter(|&k| r.v[k] < lo[i] || r.v[k] > hi[i]).collect();
        let share = outside.len() as f64 / r.v.len() as f64;
        if share > OUT_OF_BOUNDS_TOLERANCE {
            let k = outside[0];
            return Err(session_err(format!(
                "`{name}` ({}) lies outside its bounds [{}, {}] on {:.1}% of its samples, first {} at t = {:.3} s: \
                 check the signal's unit and bounds in `plant`",
                r.what,
                lo[i],
                hi[i],
                100.0 * share,
                crate::util::numbers::significant(r.v[k], 6),
                r.t[k]
            )));
        }
        if let Some(k) = spec.outliers {
            let bad = timeline::outliers(&r.v, k);
            if !bad.is_empty() {
                dropped.push(format!("{} outlier sample(s) of `{name}` (|z| > {k})", bad.len()));
                let mut keep = vec![true; r.v.len()];
                bad.iter().for_each(|&j| keep[j] = false);
                r.keep(&keep);
            }
        }
        if robot.wraps.get(i).copied().unwrap_or(false) {
            unwrap_angles(&mut r.v);
        }
    }
    let max_gap = spec.max_gap.unwrap_or(5.0 * spec.period);
    let times: Vec<&[f64]> = raw.iter().flatten().map(|r| r.t.as_slice()).collect();
    let spans = timeline::common_spans(&times, max_gap);
    if spans.len() > 1 {
        dropped.push(format!("{} gap(s) longer than {max_gap} s split the session", spans.len() - 1));
    }
    let method = match spec.interpolation {
        Interpolation::Linear => timeline::Interpolation::Linear,
        Interpolation::Pchip => timeline::Interpolation::Pchip,
    };
    let smooth_min = spec.smoothing.as_ref().map_or(0, |s| s.window);
    let mut segments = Vec::new();
    for (start, end) in spans {
        let grid = timeline::grid(start, end, spec.period);
        let n = grid.len();
        if n <= spec.stride || n < smooth_min {
            let need = (spec.stride + 1).max(smooth_min);
            dropped.push(format!(
                "{:.3} s at t = {start:.3} s: {n} sample(s), fewer than the {need} one transition{} needs",
                end - start,
                if smooth_min > spec.stride + 1 { " and the smoothing window" } else { "" }
            ));
            continue;
        }
        // States are measurements, read between their samples and smoothed; inputs are commands, which the robot
        // holds from one to the next, so they are read as held (and never smoothed, which would ring at steps).
        let mut columns: Vec<Option<Vec<f64>>> = raw
            .iter()
            .enumerate()
            .map(|(i, r)| {
                r.as_ref().map(|r| {
                    if i >= nx {
                        return held(&r.t, &r.v, &grid);
                    }
                    let v = timeline::interpolate(&r.t, &r.v, &grid, method);
                    match &spec.smoothing {
                        Some(s) => timeline::savitzky_golay(&v, s.window, s.order, 0, spec.period).unwrap_or(v),
                        None => v,
                    }
                })
            })
            .collect();
        for i in 0..columns.len() {
            if let Some(of) = &signals[i].1.derivative_of {
                let j = robot.state(of).expect("checked at validation");
                let Some(source) = raw[j].as_ref() else { continue };
                let v = timeline::interpolate(&source.t, &source.v, &grid, method);
                let d = match &spec.smoothing {
                    Some(s) => timeline::savitzky_golay(&v, s.window, s.order, 1, spec.period)
                        .unwrap_or_else(|_| timeline::derivative(&v, spec.period)),
                    None => timeline::derivative(&v, spec.period),
                };
                columns[i] = Some(d);
            }
        }
        let columns: Vec<Vec<f64>> = columns.into_iter().map(|c| c.expect("every signal has values")).collect();
        let mut x = Vec::with_capacity(n * nx);
        let mut u = Vec::with_capacity(n * nu);
        for k in 0..n {
            for (i, c) in columns.iter().enumerate().take(nx) {
                x.push(if robot.wraps[i] { wrap_angle(c[k]) } else { c[k] });
            }
            u.extend(columns[nx..].iter().map(|c| c[k]));
        }
        segments.push(Segment { start, x, u });
    }
    if segments.is_empty() {
        return Err(session_err(format!(
            "no stretch of the recording is long enough for one transition ({} samples of {} s, every signal \
             present)",
            spec.stride + 1,
            spec.period
        )));
    }
    let samples: usize = segments.iter().map(|s| s.samples(nx)).sum();
    let kept_seconds = segments.iter().map(|s| (s.samples(nx) - 1) as f64 * spec.period).sum();
    let report = SessionReport {
        name: name.clone(),
        file: file.display().to_string(),
        recorded_seconds: t_end - t0,
        kept_seconds,
        samples,
        segments: segments.len(),
        dropped,
    };
    Ok(Session { name, file: file.to_path_buf(), segments, report })
}

/// Transitions of every session and which of them validate.
pub struct SessionSplit {
    pub transitions: super::transitions::Transitions,
    pub train: Vec<usize>,
    pub validation: Vec<usize>,
    pub held_out: Vec<HeldOut>,
}

/// The transitions (`stride` samples ahead, never across a gap or a session) and their split: the sessions the spec
/// names, else whole sessions drawn until the validation share is nearest `validation_fraction`, else (one session)
/// contiguous blocks. Every unbroken run of validation transitions becomes a held-out stretch.
pub fn split_sessions(
    sessions: &[Session],
    spec: &RecordingsSpec,
    robot: &Robot,
    rng: &mut crate::util::rng::Rng,
) -> Result<SessionSplit, DataError> {
    let (nx, nu) = (robot.state_dim(), robot.input_dim());
    let stride = spec.stride;
    let (mut x, mut u, mut x_next) = (Vec::new(), Vec::new(), Vec::new());
    // Per transition: (session, segment, sample).
    let mut origin = Vec::new();
    for (si, s) in sessions.iter().enumerate() {
        for (gi, g) in s.segments.iter().enumerate() {
            let n = g.samples(nx);
            for k in 0..n.saturating_sub(stride) {
                x.extend_from_slice(&g.x[k * nx..(k + 1) * nx]);
                u.extend_from_slice(&g.u[k * nu..(k + 1) * nu]);
                // A wrapping angle's next value continues from this one the short way round, so that its change
                // (the target) never jumps by 2π where the joint crosses ±π.
                let (now, next) = (&g.x[k * nx..(k + 1) * nx], &g.x[(k + stride) * nx..(k + stride + 1) * nx]);
                x_next.extend((0..nx).map(|i| now[i] + robot.difference(i, next[i], now[i])));
                origin.push((si, gi, k));
            }
        }
    }
    let rows = origin.len();
    let names: Vec<&str> = sessions.iter().map(|s| s.name.as_str()).collect();
    let first = sessions.first().map_or_else(PathBuf::new, |s| s.file.clone());
    let mismatch =
        |reason: String| DataError::Mismatch { file: first.clone(), field: "data.validation_sessions", reason };
    let held: Vec<bool> = if !spec.validation_sessions.is_empty() {
        for v in &spec.validation_sessions {
            if !names.contains(&v.as_str()) {
                return Err(mismatch(format!("no session is named `{v}` (sessions: {})", names.join(", "))));
            }
        }
        let held: Vec<bool> = names.iter().map(|n| spec.validation_sessions.iter().any(|v| v == n)).collect();
        if held.iter().all(|&h| h) {
            return Err(mismatch("every session is held out, so none is left to train on".into()));
        }
        origin.iter().map(|&(si, _, _)| held[si]).collect()
    } else if sessions.len() > 1 {
        let size = |si: usize| origin.iter().filter(|o| o.0 == si).count();
        let target = spec.validation_fraction * rows as f64;
        let mut order: Vec<usize> = (0..sessions.len()).collect();
        rng.shuffle(&mut order);
        let mut chosen = vec![false; sessions.len()];
        let mut taken = 0usize;
        for &si in &order[..order.len() - 1] {
            let with = taken + size(si);
            if taken == 0 || (with as f64 - target).abs() < (taken as f64 - target).abs() {
                chosen[si] = true;
                taken = with;
            }
        }
        origin.iter().map(|&(si, _, _)| chosen[si]).collect()
    } else {
        let (_, val) = super::transitions::split_indices(rows, spec.validation_fraction, true, rng);
        let mut held = vec![false; rows];
        val.into_iter().for_each(|r| held[r] = true);
        held
    };
    let (validation, train): (Vec<usize>, Vec<usize>) = (0..rows).partition(|&r| held[r]);
    if train.is_empty() || validation.is_empty() {
        return Err(mismatch(format!("{} transitions cannot be split into training and validation", rows)));
    }
    // Unbroken runs of held-out transitions within one segment.
    let mut held_out = Vec::new();
    let mut r = 0;
    while r < rows {
        if !held[r] {
            r += 1;
            continue;
        }
        let (si, gi, a) = origin[r];
        let mut b = a;
        while r + 1 < rows && held[r + 1] && origin[r + 1].0 == si && origin[r + 1].1 == gi {
            r += 1;
            b = origin[r].2;
        }
        r += 1;
        let g = &sessions[si].segments[gi];
        let steps = (b - a) / stride + 1;
        let at = |j: usize| a + j * stride;
        held_out.push(HeldOut {
            session: sessions[si].name.clone(),
            start: g.start + a as f64 * spec.period,
            states: (0..=steps).flat_map(|j| g.x[at(j) * nx..(at(j) + 1) * nx].iter().copied()).collect(),
            commands: (0..=steps).flat_map(|j| g.u[at(j) * nu..(at(j) + 1) * nu].iter().copied()).collect(),
        });
    }
    let transitions = super::transitions::Transitions { nx, nu, x, u, x_next, sequential: true };
    Ok(SessionSplit { transitions, train, validation, held_out })
}

/// The value in force at each of the sorted times `at`: that of the latest sample at or before it (zero-order hold).
fn held(t: &[f64], v: &[f64], at: &[f64]) -> Vec<f64> {
    let mut k = 0;
    at.iter()
        .map(|&a| {
            while k + 1 < t.len() && t[k + 1] <= a {
                k += 1;
            }
            v[k]
        })
        .collect()
}

/// Removes the jumps of 2π an angle makes when it wraps, so that interpolation and derivatives see a continuous
/// signal (wrapped again after resampling).
fn unwrap_angles(v: &mut [f64]) {
    let mut offset = 0.0;
    let mut previous = match v.first() {
        Some(&p) => p,
        None => return,
    };
    for a in v.iter_mut().skip(1) {
        let raw = *a;
        offset += wrap_angle(raw - previous) - (raw - previous);
        previous = raw;
        *a = raw + offset;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_dir::TempDir;

    /// A robot whose states are a clock (`clock` = time, exact under any interpolation), a session tag and a sine,
    /// with one input; the bounds hold everything the tests write.
    fn robot(extra: &str) -> Robot {
        let yaml = format!(
            "kind: robot\nname: probe\nstates:\n  - {{name: clock, min: -1, max: 1000}}\n  - {{name: tag, min: 0, max: 9}}\n  \
             - {{name: s, unit: rad, min: -2, max: 2}}\n{extra}inputs:\n  - {{name: cmd, min: -10, max: 10}}\n"
        );
        serde_yaml::from_str::<crate::spec::PlantSpec>(&yaml).unwrap().robot()
    }

    fn spec(yaml: &str) -> RecordingsSpec {
        serde_yaml::from_str(yaml).unwrap()
    }

    /// A CSV session: `rows` samples from `t0` every `dt` (skipping times in `gap`), clock = t, tag, s = sin t.
    fn session_csv(dir: &TempDir, name: &str, tag: f64, rows: usize, dt: f64, gap: (f64, f64)) -> PathBuf {
        let mut text = String::from("time,clock,tag,s,cmd\n");
        for k in 0..rows {
            let t = k as f64 * dt + 0.003 * ((k * 7) % 5) as f64 * dt; // jitter of up to 1.2 % of a step
            if t > gap.0 && t < gap.1 {
                continue;
            }
            text += &format!("{t},{t},{tag},{},{}\n", t.sin(), if (t as usize).is_multiple_of(2) { 1.0 } else { -1.0 });
        }
        dir.write(name, text.as_bytes())
    }

    #[test]
    fn resampling_follows_the_signals_and_no_transition_crosses_a_gap_or_a_session() {
        let dir = TempDir::new("sessions");
        session_csv(&dir, "one.csv", 1.0, 500, 0.01, (2.0, 2.3));
        session_csv(&dir, "two.csv", 2.0, 300, 0.01, (9.0, 9.0));
        let r = spec("files: ['*.csv']\nperiod: 0.02\nstride: 3\nmax_gap: 0.1\nvalidation_sessions: [two]\n");
        let layout = robot("");
        let sessions = read_sessions(&r, &layout, &dir.0).unwrap();
        assert_eq!(sessions.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(), ["one", "two"]);
        assert_eq!(sessions[0].segments.len(), 2, "the 0.3 s gap splits session one");
        assert_eq!(sessions[1].segments.len(), 1);
        assert!(sessions[0].report.dropped[0].contains("1 gap(s)"), "{:?}", sessions[0].report);
        for s in &sessions {
            for g in &s.segments {
                for k in 0..g.samples(3) {
                    let (clock, sine) = (g.x[k * 3], g.x[k * 3 + 2]);
                    let t = g.start + k as f64 * 0.02;
                    // The clock is linear, so PCHIP returns it exactly; the sine within the interpolation error.
                    assert!((clock - t).abs() < 1e-9, "clock {clock} at {t}");
                    assert!((sine - t.sin()).abs() < 1e-6, "sin at {t}: {sine}");
                    // The command is held: ±1 by the whole second the last sample fell in.
                    assert_eq!(g.u[k].abs(), 1.0);
                }
            }
        }
        let split = split_sessions(&sessions, &r, &layout, &mut crate::util::rng::Rng::new(1)).unwrap();
        let t = &split.transitions;
        for row in 0..t.rows() {
            let (x, xn) = (&t.x[row * 3..row * 3 + 3], &t.x_next[row * 3..row * 3 + 3]);
            assert!((xn[0] - x[0] - 0.06).abs() < 1e-9, "row {row} jumps from t = {} to {}", x[0], xn[0]);
            assert_eq!(xn[1], x[1], "row {row} crosses sessions");
        }
        // Validation is session two, whole; training never sees it.
        assert!(split.validation.iter().all(|&row| t.x[row * 3 + 1] == 2.0));
        assert!(split.train.iter().all(|&row| t.x[row * 3 + 1] == 1.0));
        assert_eq!(split.held_out.len(), 1);
        let h = &split.held_out[0];
        assert_eq!(h.session, "two");
        // Every third sample of the session's segment, from its first state to its last reachable one.
        let n = sessions[1].segments[0].samples(3);
        assert_eq!(h.states.len() / 3, (n - 1 - 3) / 3 + 2);
        assert!((h.states[3] - h.states[0] - 0.06).abs() < 1e-9);
    }

    #[test]
    fn a_turning_joint_is_resampled_and_differenced_on_the_circle() {
        use std::f64::consts::PI;
        let dir = TempDir::new("sessions-wrap");
        // A joint turning at 1 rad/s for 20 s (three turns), recorded wrapped into [−π, π), jittered.
        let mut csv = String::from("time,q,c\n");
        for k in 0..2000 {
            let t = k as f64 * 0.01 + 0.002 * ((k * 3) % 4) as f64;
            csv += &format!("{t},{},0\n", wrap_angle(t));
        }
        let file = dir.write("turn.csv", csv.as_bytes());
        let robot: Robot = serde_yaml::from_str::<crate::spec::PlantSpec>(
            "kind: robot\nname: j\nstates: [{name: q, unit: rad, min: -3.1416, max: 3.1416, wrap: true}]\ninputs: [{name: c, min: -1, max: 1}]\n",
        )
        .unwrap()
        .robot();
        let r = spec("files: [turn.csv]\nperiod: 0.02\n");
        let session = read_session(&r, &robot, &file).unwrap();
        let g = &session.segments[0];
        for (k, &q) in g.x.iter().enumerate() {
            let t = g.start + k as f64 * 0.02;
            assert!((-PI..PI).contains(&q), "{q} left the circle");
            assert!(wrap_angle(q - t).abs() < 1e-6, "q({t}) = {q}: interpolated across the wrap");
        }
        let split = split_sessions(&[session], &r, &robot, &mut crate::util::rng::Rng::new(3)).unwrap();
        let t = &split.transitions;
        for (x, xn) in t.x.iter().zip(&t.x_next) {
            assert!((xn - x - 0.02).abs() < 1e-6, "a change of {} where the joint turned 0.02 rad", xn - x);
        }
    }

    #[test]
    fn a_numpy_recording_reads_as_its_csv_does() {
        let dir = TempDir::new("sessions-npy");
        let csv = session_csv(&dir, "run.csv", 1.0, 200, 0.01, (9.0, 9.0));
        let rec = Recording::read(&csv, None).unwrap();
        let npy = dir.write("run.npy", crate::data::npy::encode_f64(rec.rows(), rec.columns.len(), &rec.data));
        let columns = "[time, clock, tag, s, cmd]";
        let r = spec(&format!("files: [run.csv]\nperiod: 0.02\ncolumns: {columns}\n"));
        let (a, b) = (read_session(&r, &robot(""), &csv).unwrap(), read_session(&r, &robot(""), &npy).unwrap());
        assert_eq!(a.segments, b.segments);
        let unnamed = spec("files: [run.npy]\nperiod: 0.02\n");
        let err = read_session(&unnamed, &robot(""), &npy).unwrap_err().to_string();
        assert!(err.contains("run.npy") && err.contains("data.columns"), "{err}");
    }

    #[test]
    fn one_session_is_split_in_blocks_and_derivatives_outliers_and_bounds_are_handled() {
        let dir = TempDir::new("sessions-one");
        session_csv(&dir, "run.csv", 1.0, 1000, 0.01, (99.0, 99.0));
        let derived = robot("  - {name: s_dot, min: -2, max: 2}\n");
        let r = spec(
            "files: [run.csv]\nperiod: 0.02\nsignals: {s_dot: {derivative_of: s}}\nsmoothing: {window: 7, order: 3}\n",
        );
        let sessions = read_sessions(&r, &derived, &dir.0).unwrap();
        let g = &sessions[0].segments[0];
        for k in 5..g.samples(4) - 5 {
            let t = g.start + k as f64 * 0.02;
            assert!((g.x[k * 4 + 3] - t.cos()).abs() < 1e-4, "d/dt sin at {t}: {}", g.x[k * 4 + 3]);
        }
        let split = split_sessions(&sessions, &r, &derived, &mut crate::util::rng::Rng::new(2)).unwrap();
        let share = split.validation.len() as f64 / split.transitions.rows() as f64;
        assert!((share - 0.2).abs() < 0.02, "{share}");
        assert!(!split.held_out.is_empty() && split.held_out.len() <= 2);

        // A spike is an outlier; dropped, it leaves the sine clean.
        let text = std::fs::read_to_string(dir.0.join("run.csv")).unwrap();
        let mut lines: Vec<String> = text.lines().map(String::from).collect();
        let mut cells: Vec<String> = lines[300].split(',').map(String::from).collect();
        cells[3] = "1.9".into();
        lines[300] = cells.join(",");
        let spiky = dir.write("spiky.csv", (lines.join("\n") + "\n").as_bytes());
        // A sine of amplitude 1 reaches |z| = √2 at most; the spike at 1.9, about 2.6.
        let r = spec("files: [spiky.csv]\nperiod: 0.02\noutliers: 2.0\n");
        let s = read_session(&r, &robot(""), &spiky).unwrap();
        assert!(
            s.report.dropped.iter().any(|d| d.contains("1 outlier sample(s) of `s` (|z| > 2)")),
            "{:?}",
            s.report.dropped
        );

        // Degrees where radians were declared: refused with the share out of bounds.
        let degrees: String = std::fs::read_to_string(dir.0.join("run.csv"))
            .unwrap()
            .lines()
            .enumerate()
            .map(|(i, l)| {
                if i == 0 {
                    return format!("{l}\n");
                }
                let c: Vec<&str> = l.split(',').collect();
                format!("{},{},{},{},{}\n", c[0], c[1], c[2], c[3].parse::<f64>().unwrap().to_degrees(), c[4])
            })
            .collect();
        let deg = dir.write("deg.csv", degrees.as_bytes());
        let err = read_session(&spec("files: [deg.csv]\nperiod: 0.02\n"), &robot(""), &deg).unwrap_err().to_string();
        assert!(err.contains("deg.csv") && err.contains("`s` (column `s`) lies outside its bounds [-2, 2]"), "{err}");
        assert!(err.contains("% of its samples"), "{err}");
    }
}

#[cfg(test)]
mod wrap_tests {
    use super::*;

    #[test]
    fn commands_are_held_from_one_sample_to_the_next() {
        let (t, v) = ([0.0, 1.0, 2.5], [10.0, 20.0, 30.0]);
        assert_eq!(held(&t, &v, &[0.0, 0.5, 1.0, 2.4, 2.5, 3.0]), [10.0, 10.0, 20.0, 20.0, 30.0, 30.0]);
    }

    #[test]
    fn unwrapping_removes_the_jumps_of_a_turning_joint() {
        use std::f64::consts::PI;
        // A joint turning at 1 rad/s, recorded wrapped into [−π, π).
        let truth: Vec<f64> = (0..100).map(|k| k as f64 * 0.1).collect();
        let mut v: Vec<f64> = truth.iter().map(|&a| wrap_angle(a)).collect();
        assert!(v.windows(2).any(|w| (w[1] - w[0]).abs() > PI));
        unwrap_angles(&mut v);
        for (a, b) in v.iter().zip(&truth) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
    }
}
