//! What the tests start from: spec texts, the fixtures under `tests/data/`, and the tiny study most study tests run.

/// A valid grub spec with one more top-level section.
pub fn grub(section: &str) -> String {
    format!("name: x\nplant: {{kind: grub}}\ndata: {{source: simulate, samples: 100}}\n{section}\n")
}

/// A declared robot with `states` and `inputs` (YAML lists) read from a CSV, and `extra` lines under `data`.
pub fn robot(states: &str, inputs: &str, extra: &str) -> String {
    format!(
        "name: x\nplant: {{kind: robot, name: r, states: {states}, inputs: {inputs}}}\ndata:\n  source: recordings\n  files: [a.csv]\n  period: 0.1\n{extra}"
    )
}

pub const GOOD: &str = "name: demo\nplant:\n  kind: pendulum\ndata:\n  source: simulate\n  samples: 100\n";

/// The path of `name` under `tests/data/`.
pub fn fixture(name: &str) -> String {
    format!("{}/tests/data/{name}", env!("CARGO_MANIFEST_DIR"))
}

/// The tiny study of the end-to-end test.
pub fn tiny_study<'a>(extra: &[&'a str]) -> Vec<&'a str> {
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let mut args =
        vec!["run", spec, "--device", "cpu", "--results", "out", "--set", "tune.trials=3", "--set", "train.seeds=2"];
    args.extend_from_slice(extra);
    args
}
