//! The memory a spec's largest allocations need, checked before anything runs: a spec that cannot fit in this
//! machine's memory is refused at validation, naming the key that drives the size, instead of aborting mid-run on a
//! failed allocation.
//!
//! The estimates count what a run keeps alive at once, not every temporary: a simulated dataset's f64 rows and its
//! f32 copies (dataset, split, normalized device split, the training kernel's host split); an ensemble's
//! parameters with their gradients, optimizer moments and best snapshot, and one batch of activations; NEMPC's
//! candidate rollouts for a lock-step batch of trials.

use super::data::DataSpec;
use super::experiment::ExperimentSpec;
use super::problems::Problems;

/// Bytes a simulated sample's values take over the copies a run keeps: f64 raw rows (8) and four f32 copies.
const BYTES_PER_DATA_VALUE: f64 = 8.0 + 4.0 * 4.0;
/// f32 copies of each parameter: the weights, gradient, two Adam moments and the best epoch's snapshot.
const PARAMETER_COPIES: f64 = 5.0;
/// f32 copies of each hidden activation in training: the forward value, its gradient and the activation's input.
const ACTIVATION_COPIES: f64 = 3.0;

/// One allocation's estimate and the key that sizes it.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// The key the estimate is blamed on: of the keys it grows with, the one furthest above its default.
    pub field: &'static str,
    pub bytes: f64,
    /// How the figure was reached, for the message.
    pub how: String,
}

/// The key of `factors` (key, its value, its default) whose value is the most times its default: the one to make
/// smaller. A huge `horizon` is named as such, not as the `population` it multiplies.
fn largest(factors: &[(&'static str, f64, f64)]) -> &'static str {
    factors
        .iter()
        .fold((factors[0].0, f64::NEG_INFINITY), |best, &(key, value, default)| {
            let ratio = value / default;
            if ratio > best.1 {
                (key, ratio)
            } else {
                best
            }
        })
        .0
}

/// The estimates of `spec`'s largest allocations, for a plant of `nx` states and `nu` inputs.
pub fn estimates(spec: &ExperimentSpec, nx: usize, nu: usize) -> Vec<Estimate> {
    let mut out = Vec::new();
    if let DataSpec::Simulate(s) = &spec.data {
        let values = 2 * nx + nu;
        out.push(Estimate {
            field: "data.samples",
            bytes: s.samples as f64 * values as f64 * BYTES_PER_DATA_VALUE,
            how: format!("{} samples × {values} values × {BYTES_PER_DATA_VALUE} B", s.samples),
        });
    }
    let t = &spec.train;
    let defaults = super::train::TrainSpec::default();
    let (h, layers) = (t.hidden_nodes as f64, t.extra_hidden_layers as f64);
    // In floats: user values this large would wrap a product of integers.
    let hidden_values = h * (layers + 1.0);
    let params = (nx + nu + 1) as f64 * h + layers * (h + 1.0) * h + (h + 1.0) * nx as f64;
    let seeds = t.seeds.max(1) as f64;
    let train_factors = [
        ("train.hidden_nodes", h, defaults.hidden_nodes as f64),
        ("train.seeds", seeds, defaults.seeds as f64),
        ("train.batch_size", t.batch_size as f64, defaults.batch_size as f64),
        ("train.extra_hidden_layers", layers + 1.0, defaults.extra_hidden_layers as f64 + 1.0),
    ];
    out.push(Estimate {
        field: largest(&train_factors),
        bytes: seeds * (params * PARAMETER_COPIES + t.batch_size as f64 * hidden_values * ACTIVATION_COPIES) * 4.0,
        how: format!(
            "{} seeds × ({params:.0} parameters × {PARAMETER_COPIES} copies + a batch of {} × {hidden_values} hidden \
             values × {ACTIVATION_COPIES}) × 4 B",
            t.seeds, t.batch_size,
        ),
    });
    if let DataSpec::Simulate(_) = &spec.data {
        // The open-loop validation keeps every member's predicted states (f32, stacked once more) and the
        // simulator's states and commands (f64 and f32) of every step.
        let steps = spec.validate.steps as f64;
        out.push(Estimate {
            field: largest(&[
                ("validate.steps", steps, super::validate::ValidateSpec::default().steps as f64),
                ("train.seeds", seeds, defaults.seeds as f64),
            ]),
            bytes: steps * (seeds * nx as f64 * 8.0 + (nx + nu) as f64 * 12.0),
            how: format!(
                "{} steps × ({} members × {nx} states × 8 B + {} values × 12 B)",
                spec.validate.steps,
                t.seeds,
                nx + nu
            ),
        });
    }
    // The controller with the largest rollout decides (a controller study runs each of its levels).
    let c = &spec.control;
    let controller = spec
        .controllers()
        .into_iter()
        .max_by_key(|&k| {
            let (p, h) = c.rollout_shape(k);
            p.saturating_mul(h)
        })
        .unwrap_or(c.controller);
    let (p, hz) = c.rollout_shape(controller);
    let (dp, dh) = super::ControlSpec::default().rollout_shape(controller);
    let (population, horizon) = (p as f64, hz as f64);
    let rollout = population * horizon * (nx + nu) as f64 + population * hidden_values;
    let (candidates_key, horizon_key) = controller.rollout_keys();
    let controller_factors = [
        (candidates_key, population, dp as f64),
        (horizon_key, horizon, dh as f64),
        ("train.seeds", seeds, defaults.seeds as f64),
        ("train.hidden_nodes", h, defaults.hidden_nodes as f64),
        ("train.extra_hidden_layers", layers + 1.0, defaults.extra_hidden_layers as f64 + 1.0),
    ];
    out.push(Estimate {
        field: largest(&controller_factors),
        bytes: seeds * rollout * 4.0,
        how: format!(
            "{} lock-step trials × {p} {controller} candidates × ({hz} steps × {} values + {hidden_values} hidden values) × 4 B",
            t.seeds,
            nx + nu,
        ),
    });
    out
}

/// Fails every estimate that exceeds `available` bytes.
pub(super) fn check_memory(c: &mut Problems, spec: &ExperimentSpec, nx: usize, nu: usize, available: u64) {
    for e in estimates(spec, nx, nu) {
        if e.bytes > available as f64 {
            c.fail(
                e.field,
                format!(
                    "needs about {} of memory ({}), more than the {} this machine has available",
                    crate::util::numbers::bytes(e.bytes),
                    e.how,
                    crate::util::numbers::bytes(available as f64)
                ),
            );
        }
    }
}

/// The memory this process may still take: the kernel's `MemAvailable`, or what is left under a cgroup v2 limit if
/// that is less (the limit less what the group uses, its reclaimable page cache not counted as used). `None`
/// where neither can be read (then nothing is refused).
pub fn available_bytes() -> Option<u64> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok();
    let available = meminfo.as_deref().and_then(|m| {
        let line = m.lines().find(|l| l.starts_with("MemAvailable:"))?;
        let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
        Some(kib * 1024)
    });
    let read = |name: &str| std::fs::read_to_string(format!("/sys/fs/cgroup/{name}")).ok();
    let limit = read("memory.max").and_then(|v| v.trim().parse::<u64>().ok());
    let current = read("memory.current").and_then(|v| v.trim().parse::<u64>().ok()).unwrap_or(0);
    let reclaimable = read("memory.stat")
        .and_then(|stat| {
            let line = stat.lines().find(|l| l.starts_with("inactive_file "))?;
            line.split_whitespace().nth(1)?.parse::<u64>().ok()
        })
        .unwrap_or(0);
    let cgroup = limit.map(|l| l.saturating_sub(current.saturating_sub(reclaimable)));
    match (available, cgroup) {
        (Some(a), Some(c)) => Some(a.min(c)),
        (a, c) => a.or(c),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::SpecSource;
    use std::path::Path;

    fn spec(text: &str) -> ExperimentSpec {
        SpecSource::from_text(Path::new("t.yaml"), text.to_string()).parse().unwrap()
    }

    #[test]
    fn estimates_follow_the_sizes_and_refuse_only_what_cannot_fit() {
        let s = spec("name: t\nplant: {kind: grub}\ndata: {source: simulate, samples: 1000}\n");
        let e = estimates(&s, 8, 4);
        // 1000 samples of 8 + 8 states and 4 inputs, 24 bytes each: computed by hand.
        assert_eq!(e[0].field, "data.samples");
        assert_eq!(e[0].bytes, 1000.0 * 20.0 * 24.0);
        let mut c = Problems::default();
        check_memory(&mut c, &s, 8, 4, 1 << 20);
        // 1000 samples need 480 kB and fit in 1 MiB; the default ensemble and NEMPC batch do not.
        let refused: Vec<&str> = c.0.iter().map(|(field, _)| field.as_str()).collect();
        assert_eq!(refused, ["train.hidden_nodes", "control.nempc.population"]);
        // Each estimate names the key furthest above its default: a huge horizon is the horizon's fault.
        let long = spec("name: t\nplant: {kind: grub}\ndata: {source: simulate, samples: 1000}\ncontrol: {nempc: {horizon: 100000000}}\nvalidate: {steps: 1000000000000}\n");
        let fields: Vec<&str> = estimates(&long, 8, 4).iter().map(|e| e.field).collect();
        assert_eq!(fields, ["data.samples", "train.hidden_nodes", "validate.steps", "control.nempc.horizon"]);
        let e = &estimates(&long, 8, 4)[2];
        // 10^12 steps × (20 members × 8 states × 8 B + 12 values × 12 B): by hand.
        assert_eq!(e.bytes, 1e12 * (20.0 * 8.0 * 8.0 + 12.0 * 12.0));
        // The shipped studies fit in the 4 GB the default study must stay under; 10^11 samples do not fit in 24 GB.
        for file in ["loss_study.yaml", "loss_study_paper.yaml", "quickstart.yaml"] {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments").join(file);
            let shipped = SpecSource::read(&path).unwrap().parse().unwrap();
            let (nx, nu) = (shipped.plant.robot().state_dim(), shipped.plant.robot().input_dim());
            let mut c = Problems::default();
            check_memory(&mut c, &shipped, nx, nu, 4 << 30);
            assert!(c.0.is_empty(), "{file}: {:?}", c.0);
        }
        let huge = spec("name: t\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100000000000}\n");
        let mut c = Problems::default();
        check_memory(&mut c, &huge, 2, 1, 24 << 30);
        assert_eq!(c.0.len(), 1, "{:?}", c.0);
        assert_eq!(c.0[0].0, "data.samples");
        assert!(
            c.0[0].1.starts_with("needs about 12.0 TB of memory (100000000000 samples × 5 values × 24 B)"),
            "{}",
            c.0[0].1
        );
        assert!(c.0[0].1.ends_with("more than the 25.8 GB this machine has available"), "{}", c.0[0].1);
    }

    #[test]
    fn this_machine_reports_some_memory() {
        let bytes = available_bytes().expect("/proc/meminfo is readable on Linux");
        assert!(bytes > 64 << 20, "{bytes} bytes available");
    }
}
