//! Our half of `bench/tpe_vs_optuna`: runs moldy's TPE on the benchmark functions (defined identically in
//! `bench/tpe_vs_optuna/tpe_vs_optuna.py`) and writes each repetition's best value as JSON, or with `--ask-cost`
//! prints the sampler's cost per ask at 300 completed trials.
//!
//! `cargo run --release --example tpe_vs_optuna -- [--reps 30] [--trials 100] [--multivariate] [--out FILE]`
//! `cargo run --release --example tpe_vs_optuna -- --ask-cost`

use std::f64::consts::PI;
use std::time::Instant;

use moldy::tune::{Direction, NoScheduler, SearchSpace, Study, TpeConfig, TpeSampler, Trial, TrialResult};

struct Problem {
    name: &'static str,
    space: SearchSpace,
    optimum: f64,
    f: fn(&Trial) -> f64,
}

fn get(t: &Trial, name: &str) -> f64 {
    t.f64(name).expect("the benchmark spaces are numeric where read as numbers")
}

/// Shaped like Table I of the MoLDy paper: depth, width, log learning rate and activation; a smooth synthetic loss
/// whose best learning rate moves with depth and activation, and whose width matters only with hidden layers.
fn mlp(t: &Trial) -> f64 {
    let layers = t.usize("hidden_layers").expect("int choice");
    let nodes = get(t, "hidden_nodes");
    let u = get(t, "learning_rate").log10();
    let (offset, shift) = match t.str("activation").expect("string choice") {
        "relu" => (0.0, 0.0),
        "leaky_relu" => (0.01, 0.0),
        "tanh" => (0.06, -0.2),
        _ => (0.2, 0.5),
    };
    let l = layers as f64;
    let best_u = -3.3 - 0.35 * l + shift;
    let width = if layers > 0 { 0.05 * (nodes.log2() - (6.0 + l)).powi(2) } else { 0.0 };
    0.3 * (1.0 + 0.1 * l) * (u - best_u).powi(2) + width + [0.5, 0.12, 0.0, 0.03][layers] + offset
}

fn branin(t: &Trial) -> f64 {
    let (x1, x2) = (get(t, "x1"), get(t, "x2"));
    let b = 5.1 / (4.0 * PI * PI);
    let c = 5.0 / PI;
    (x2 - b * x1 * x1 + c * x1 - 6.0).powi(2) + 10.0 * (1.0 - 1.0 / (8.0 * PI)) * x1.cos() + 10.0
}

const HARTMANN_ALPHA: [f64; 4] = [1.0, 1.2, 3.0, 3.2];
const HARTMANN_A: [[f64; 6]; 4] = [
    [10.0, 3.0, 17.0, 3.5, 1.7, 8.0],
    [0.05, 10.0, 17.0, 0.1, 8.0, 14.0],
    [3.0, 3.5, 1.7, 10.0, 17.0, 8.0],
    [17.0, 8.0, 0.05, 10.0, 0.1, 14.0],
];
const HARTMANN_P: [[f64; 6]; 4] = [
    [0.1312, 0.1696, 0.5569, 0.0124, 0.8283, 0.5886],
    [0.2329, 0.4135, 0.8307, 0.3736, 0.1004, 0.9991],
    [0.2348, 0.1451, 0.3522, 0.2883, 0.3047, 0.6650],
    [0.4047, 0.8828, 0.8732, 0.5743, 0.1091, 0.0381],
];

fn hartmann6(t: &Trial) -> f64 {
    let x: Vec<f64> = (0..6).map(|j| get(t, &format!("x{j}"))).collect();
    -(0..4)
        .map(|i| {
            let r: f64 = (0..6).map(|j| HARTMANN_A[i][j] * (x[j] - HARTMANN_P[i][j]).powi(2)).sum();
            HARTMANN_ALPHA[i] * (-r).exp()
        })
        .sum::<f64>()
}

const SHIFT: [f64; 5] = [1.3, -2.1, 0.7, 3.4, -0.6];

fn sphere5(t: &Trial) -> f64 {
    (0..5).map(|j| (get(t, &format!("x{j}")) - SHIFT[j]).powi(2)).sum()
}

/// Integer-heavy: four integers (one log-scaled) and one float, with a coupling between two of the integers.
fn int_mix(t: &Trial) -> f64 {
    let p = (get(t, "a") - 3.0) / 4.0;
    let q = (get(t, "b") - 37.0) / 10.0;
    let r = (get(t, "c") / 120.0).ln();
    let s = (get(t, "d") - 5.0) / 2.0;
    let x = get(t, "x") - 0.3;
    p * p + q * q + 0.5 * p * q + 0.5 * r * r + s * s + 4.0 * x * x
}

fn problems() -> Vec<Problem> {
    let cube = |n: usize, lo: f64, hi: f64| {
        (0..n).fold(SearchSpace::builder(), |b, j| b.uniform(&format!("x{j}"), lo, hi)).build().expect("valid space")
    };
    vec![
        Problem {
            name: "mlp_table1",
            space: SearchSpace::builder()
                .choice("hidden_layers", [0, 1, 2, 3])
                .choice("hidden_nodes", [16, 32, 64, 128, 256, 512, 1024])
                .loguniform("learning_rate", 1e-5, 1e-3)
                .choice("activation", ["relu", "tanh", "sigmoid", "leaky_relu"])
                .build()
                .expect("valid space"),
            optimum: 0.0,
            f: mlp,
        },
        Problem {
            name: "branin",
            space: SearchSpace::builder().uniform("x1", -5.0, 10.0).uniform("x2", 0.0, 15.0).build().expect("valid"),
            optimum: 0.397_887_357_729_738_8,
            f: branin,
        },
        Problem { name: "hartmann6", space: cube(6, 0.0, 1.0), optimum: -3.322_368_011_415_51, f: hartmann6 },
        Problem { name: "sphere5", space: cube(5, -5.0, 5.0), optimum: 0.0, f: sphere5 },
        Problem {
            name: "int_mix",
            space: SearchSpace::builder()
                .int("a", -10, 10)
                .int("b", 0, 50)
                .int_log("c", 1, 1000)
                .int("d", 1, 8)
                .uniform("x", 0.0, 1.0)
                .build()
                .expect("valid space"),
            optimum: 0.0,
            f: int_mix,
        },
    ]
}

fn study(problem: &Problem, multivariate: bool, seed: u64) -> Study {
    let tpe = TpeSampler::new(TpeConfig { multivariate, ..TpeConfig::default() }).expect("valid config");
    Study::new(problem.space.clone(), tpe, NoScheduler, Direction::Minimize, seed)
}

/// Best value found in `trials` sequential ask/tell rounds.
fn best_of(problem: &Problem, multivariate: bool, seed: u64, trials: usize) -> f64 {
    let mut s = study(problem, multivariate, seed);
    let mut best = f64::INFINITY;
    for _ in 0..trials {
        let t = s.ask().expect("ask");
        let v = (problem.f)(&t);
        best = best.min(v);
        s.tell(t.number, TrialResult::Complete(v)).expect("tell");
    }
    best
}

/// Mean milliseconds per ask with 300 completed trials in the history.
fn ask_cost(problem: &Problem, multivariate: bool) -> f64 {
    let mut s = study(problem, multivariate, 0);
    for _ in 0..300 {
        let t = s.ask().expect("ask");
        let v = (problem.f)(&t);
        s.tell(t.number, TrialResult::Complete(v)).expect("tell");
    }
    let asks = 50;
    let start = Instant::now();
    for _ in 0..asks {
        let t = s.ask().expect("ask");
        // Failed trials are invisible to TPE, so every timed ask sees the same 300 completed trials.
        s.tell(t.number, TrialResult::Failed("timing only".into())).expect("tell");
    }
    start.elapsed().as_secs_f64() * 1e3 / asks as f64
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |flag: &str| args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)).cloned();
    let reps: u64 = value("--reps").map_or(30, |v| v.parse().expect("--reps takes a number"));
    let trials: usize = value("--trials").map_or(100, |v| v.parse().expect("--trials takes a number"));
    let multivariate = args.iter().any(|a| a == "--multivariate");

    if args.iter().any(|a| a == "--ask-cost") {
        println!("moldy TPE cost per ask at 300 completed trials (ms):");
        println!("{:<12} {:>11} {:>13}", "function", "univariate", "multivariate");
        for p in problems() {
            println!("{:<12} {:>11.3} {:>13.3}", p.name, ask_cost(&p, false), ask_cost(&p, true));
        }
        return;
    }

    let mut entries = Vec::new();
    for p in problems() {
        let best: Vec<String> =
            (0..reps).map(|seed| format!("{:?}", best_of(&p, multivariate, seed, trials))).collect();
        entries.push(format!("\"{}\": {{\"optimum\": {:?}, \"best\": [{}]}}", p.name, p.optimum, best.join(", ")));
        eprintln!("moldy tpe: {} done", p.name);
    }
    let json = format!(
        "{{\"sampler\": \"moldy\", \"multivariate\": {multivariate}, \"trials\": {trials}, \"functions\": {{{}}}}}\n",
        entries.join(", ")
    );
    match value("--out") {
        Some(path) => std::fs::write(&path, json).expect("write --out file"),
        None => print!("{json}"),
    }
}
