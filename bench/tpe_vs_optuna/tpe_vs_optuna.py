"""Optuna's half of bench/tpe_vs_optuna, and the comparison.

Runs optuna.samplers.TPESampler on the benchmark functions, defined exactly as in examples/tpe_vs_optuna.rs,
then reads moldy's results (JSON written by that example) and prints, per function, the median best value found,
the median regret (best - optimum) of each side, their ratio (moldy / Optuna) and a Mann-Whitney test.

    python tpe_vs_optuna.py --reps 30 --trials 100 --ours ours.json [--ours-multivariate ours-mv.json]
    python tpe_vs_optuna.py --ask-cost
"""

import argparse
import json
import math
import os
import statistics
import time
import warnings
from concurrent.futures import ProcessPoolExecutor

import optuna

optuna.logging.set_verbosity(optuna.logging.WARNING)
warnings.simplefilter("ignore")


# --- The functions; keep in step with examples/tpe_vs_optuna.rs. ---


def mlp_space(t):
    return {
        "hidden_layers": t.suggest_categorical("hidden_layers", [0, 1, 2, 3]),
        "hidden_nodes": t.suggest_categorical("hidden_nodes", [16, 32, 64, 128, 256, 512, 1024]),
        "learning_rate": t.suggest_float("learning_rate", 1e-5, 1e-3, log=True),
        "activation": t.suggest_categorical("activation", ["relu", "tanh", "sigmoid", "leaky_relu"]),
    }


def mlp(p):
    layers = p["hidden_layers"]
    u = math.log10(p["learning_rate"])
    offset, shift = {"relu": (0.0, 0.0), "leaky_relu": (0.01, 0.0), "tanh": (0.06, -0.2)}.get(
        p["activation"], (0.2, 0.5)
    )
    best_u = -3.3 - 0.35 * layers + shift
    width = 0.05 * (math.log2(p["hidden_nodes"]) - (6.0 + layers)) ** 2 if layers > 0 else 0.0
    return 0.3 * (1.0 + 0.1 * layers) * (u - best_u) ** 2 + width + [0.5, 0.12, 0.0, 0.03][layers] + offset


def branin_space(t):
    return {"x1": t.suggest_float("x1", -5.0, 10.0), "x2": t.suggest_float("x2", 0.0, 15.0)}


def branin(p):
    x1, x2 = p["x1"], p["x2"]
    b = 5.1 / (4.0 * math.pi**2)
    c = 5.0 / math.pi
    return (x2 - b * x1 * x1 + c * x1 - 6.0) ** 2 + 10.0 * (1.0 - 1.0 / (8.0 * math.pi)) * math.cos(x1) + 10.0


HARTMANN_ALPHA = [1.0, 1.2, 3.0, 3.2]
HARTMANN_A = [
    [10.0, 3.0, 17.0, 3.5, 1.7, 8.0],
    [0.05, 10.0, 17.0, 0.1, 8.0, 14.0],
    [3.0, 3.5, 1.7, 10.0, 17.0, 8.0],
    [17.0, 8.0, 0.05, 10.0, 0.1, 14.0],
]
HARTMANN_P = [
    [0.1312, 0.1696, 0.5569, 0.0124, 0.8283, 0.5886],
    [0.2329, 0.4135, 0.8307, 0.3736, 0.1004, 0.9991],
    [0.2348, 0.1451, 0.3522, 0.2883, 0.3047, 0.6650],
    [0.4047, 0.8828, 0.8732, 0.5743, 0.1091, 0.0381],
]


def cube_space(n, lo, hi):
    return lambda t: {f"x{j}": t.suggest_float(f"x{j}", lo, hi) for j in range(n)}


def hartmann6(p):
    x = [p[f"x{j}"] for j in range(6)]
    total = 0.0
    for i in range(4):
        r = sum(HARTMANN_A[i][j] * (x[j] - HARTMANN_P[i][j]) ** 2 for j in range(6))
        total += HARTMANN_ALPHA[i] * math.exp(-r)
    return -total


SHIFT = [1.3, -2.1, 0.7, 3.4, -0.6]


def sphere5(p):
    return sum((p[f"x{j}"] - SHIFT[j]) ** 2 for j in range(5))


def int_mix_space(t):
    return {
        "a": t.suggest_int("a", -10, 10),
        "b": t.suggest_int("b", 0, 50),
        "c": t.suggest_int("c", 1, 1000, log=True),
        "d": t.suggest_int("d", 1, 8),
        "x": t.suggest_float("x", 0.0, 1.0),
    }


def int_mix(p):
    a = (p["a"] - 3.0) / 4.0
    b = (p["b"] - 37.0) / 10.0
    c = math.log(p["c"] / 120.0)
    d = (p["d"] - 5.0) / 2.0
    x = p["x"] - 0.3
    return a * a + b * b + 0.5 * a * b + 0.5 * c * c + d * d + 4.0 * x * x


PROBLEMS = {
    "mlp_table1": (mlp_space, mlp, 0.0),
    "branin": (branin_space, branin, 0.3978873577297388),
    "hartmann6": (cube_space(6, 0.0, 1.0), hartmann6, -3.32236801141551),
    "sphere5": (cube_space(5, -5.0, 5.0), sphere5, 0.0),
    "int_mix": (int_mix_space, int_mix, 0.0),
}


# --- Runs. ---


def best_of(args):
    name, seed, trials, multivariate = args
    space, f, _ = PROBLEMS[name]
    sampler = optuna.samplers.TPESampler(seed=seed, multivariate=multivariate)
    study = optuna.create_study(sampler=sampler, direction="minimize")
    study.optimize(lambda t: f(space(t)), n_trials=trials)
    return study.best_value


def ask_cost(name, multivariate, history=300, asks=20):
    space, f, _ = PROBLEMS[name]
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=0, multivariate=multivariate))
    study.optimize(lambda t: f(space(t)), n_trials=history)
    start = time.perf_counter()
    for _ in range(asks):
        t = study.ask()
        space(t)  # Optuna samples inside the suggest calls
        study.tell(t, state=optuna.trial.TrialState.FAIL)
    return (time.perf_counter() - start) * 1e3 / asks


# --- Statistics. ---


def mann_whitney(xs, ys):
    """P(x < y) + P(x = y) / 2 and the two-sided p-value (normal approximation with tie correction)."""
    n, m = len(xs), len(ys)
    pooled = sorted([(v, 0) for v in xs] + [(v, 1) for v in ys])
    ranks = [0.0] * len(pooled)
    ties = 0.0
    i = 0
    while i < len(pooled):
        j = i
        while j + 1 < len(pooled) and pooled[j + 1][0] == pooled[i][0]:
            j += 1
        for k in range(i, j + 1):
            ranks[k] = (i + j) / 2.0 + 1.0
        t = j - i + 1
        ties += t**3 - t
        i = j + 1
    rank_x = sum(r for r, (_, side) in zip(ranks, pooled) if side == 0)
    u_x = rank_x - n * (n + 1) / 2.0  # pairs where x > y (plus half the ties)
    better = 1.0 - u_x / (n * m)
    var = n * m / 12.0 * ((n + m + 1) - ties / ((n + m) * (n + m - 1)))
    if var <= 0:
        return better, 1.0
    z = (u_x - n * m / 2.0) / math.sqrt(var)
    return better, math.erfc(abs(z) / math.sqrt(2.0))


def compare(ours_path, multivariate, reps, trials, jobs, only):
    with open(ours_path) as fh:
        ours = json.load(fh)
    if ours["trials"] != trials or ours["multivariate"] != multivariate:
        raise SystemExit(f"{ours_path} was run with other settings: {ours['trials']} trials, mv={ours['multivariate']}")
    mode = "multivariate" if multivariate else "univariate"
    print(f"\n## {mode} TPE: {reps} repetitions x {trials} trials (seeds 0..{reps - 1}), minimizing\n")
    header = (
        f"| {'function':<10} | {'optimum':>9} | {'moldy best':>11} | {'optuna best':>11} | {'moldy regret':>12} "
        f"| {'optuna regret':>13} | {'ratio':>6} | {'P(moldy<optuna)':>15} | {'p':>5} | verdict |"
    )
    print(header)
    print("|" + "|".join("-" * (len(c)) for c in header.split("|")[1:-1]) + "|")
    ratios = []
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        for name, (_, _, optimum) in PROBLEMS.items():
            if only and name not in only:
                continue
            mine = ours["functions"][name]["best"][:reps]
            theirs = list(pool.map(best_of, [(name, seed, trials, multivariate) for seed in range(reps)]))
            r_mine = [max(v - optimum, 0.0) for v in mine]
            r_theirs = [max(v - optimum, 0.0) for v in theirs]
            med_mine, med_theirs = statistics.median(r_mine), statistics.median(r_theirs)
            ratio = med_mine / med_theirs if med_theirs > 0 else math.inf
            ratios.append(ratio)
            better, p = mann_whitney(r_mine, r_theirs)
            verdict = "tie" if p >= 0.05 else ("moldy" if better > 0.5 else "OPTUNA")
            print(
                f"| {name:<10} | {optimum:>9.4f} | {statistics.median(mine):>11.5f} | {statistics.median(theirs):>11.5f} "
                f"| {med_mine:>12.3e} | {med_theirs:>13.3e} | {ratio:>6.2f} | {better:>15.2f} | {p:>5.2f} | {verdict:<7} |"
            )
    print(f"\nmedian regret ratio (moldy / optuna) over functions: {statistics.median(ratios):.2f}")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reps", type=int, default=30)
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--ours", help="moldy's univariate results (JSON)")
    parser.add_argument("--ours-multivariate", help="moldy's multivariate results (JSON)")
    parser.add_argument("--ask-cost", action="store_true", help="print Optuna's cost per ask at 300 trials")
    parser.add_argument("--jobs", type=int, default=os.cpu_count())
    parser.add_argument("--only", default="", help="comma-separated function names (default: all)")
    args = parser.parse_args()
    only = [n for n in args.only.split(",") if n]
    print(f"optuna {optuna.__version__}")
    if args.ask_cost:
        print("optuna TPE cost per ask at 300 completed trials (ms):")
        print(f"{'function':<12} {'univariate':>11} {'multivariate':>13}")
        for name in PROBLEMS:
            print(f"{name:<12} {ask_cost(name, False):>11.3f} {ask_cost(name, True):>13.3f}")
    if args.ours:
        compare(args.ours, False, args.reps, args.trials, args.jobs, only)
    if args.ours_multivariate:
        compare(args.ours_multivariate, True, args.reps, args.trials, args.jobs, only)


if __name__ == "__main__":
    main()
