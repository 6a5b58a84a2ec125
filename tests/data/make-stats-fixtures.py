#!/usr/bin/env python3
"""Writes tests/data/stats/reference.json: reference values for moldy's statistics (crates/results/src/stats.rs), computed by scipy,
not by moldy, on fixed arrays.

  mann_whitney   scipy.stats.mannwhitneyu(a, b, alternative="two-sided", method=...): U of `a` and the p-value, by the
                 exact distribution (no ties, a sample of at most 8) and by the normal approximation with continuity
                 and tie corrections (method="asymptotic"), as scipy's method="auto" chooses between them
  wilcoxon       scipy.stats.wilcoxon(x, y, zero_method="wilcox", correction=False, method=...): the signed-rank
                 statistic (the smaller rank sum) and the p-value, exact (n <= 50, no ties, no zeros) and "approx"
  bootstrap      scipy.stats.bootstrap((data,), np.mean / np.median, method="percentile", confidence_level=0.95,
                 n_resamples=40000): the percentile interval; a different random stream than moldy's, so the tests
                 compare endpoints to a tolerance
  cliffs_delta   (#{a > b} - #{a < b}) / (n_a n_b), by numpy broadcasting
  holm           Holm's step-down adjusted p-values, with their running maximum and the cap at 1

Install and run, from the repository root (scipy 1.17.1 made the committed file):

  pip install scipy numpy
  python3 tests/data/make-stats-fixtures.py
"""

import json
from pathlib import Path

import numpy as np
from scipy import stats

rng = np.random.default_rng(20261217)
out = {"scipy": __import__("scipy").__version__}

def r(x):
    return [float(v) for v in x]

mw_cases = [
    ([3.1, 4.7, 2.2, 5.9, 4.1], [6.3, 7.7, 5.2, 8.8, 6.9, 7.1]),            # small, no ties: exact
    ([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]),                                        # complete separation
    (r(rng.normal(40, 6, 20)), r(rng.normal(35, 5, 20))),                     # the study's size
    (r(np.round(rng.normal(10, 2, 15), 0)), r(np.round(rng.normal(11, 2, 12), 0))),  # ties
    (r(rng.normal(0, 1, 9)), r(rng.normal(0.3, 1, 30))),
]
out["mann_whitney"] = []
for a, b in mw_cases:
    ties = len(set(a + b)) < len(a) + len(b)
    case = {"a": a, "b": b}
    asym = stats.mannwhitneyu(a, b, alternative="two-sided", method="asymptotic", use_continuity=True)
    case["u"] = float(asym.statistic)
    case["p_asymptotic"] = float(asym.pvalue)
    if not ties:
        case["p_exact"] = float(stats.mannwhitneyu(a, b, alternative="two-sided", method="exact").pvalue)
    case["p_auto"] = float(stats.mannwhitneyu(a, b, alternative="two-sided", method="auto").pvalue)
    out["mann_whitney"].append(case)

wx_cases = [
    (r(rng.normal(40, 6, 12)), None),
    (r(rng.normal(40, 6, 20)), None),
    (r(np.round(rng.normal(10, 2, 16), 0)), r(np.round(rng.normal(10.5, 2, 16), 0))),  # ties and zeros
]
out["wilcoxon"] = []
for x, y in wx_cases:
    if y is None:
        y = r(np.array(x) + rng.normal(-2.0, 3.0, len(x)))
    d = np.array(x) - np.array(y)
    case = {"x": x, "y": y}
    approx = stats.wilcoxon(x, y, zero_method="wilcox", correction=False, method="approx")
    case["statistic"] = float(approx.statistic)
    case["p_approx"] = float(approx.pvalue)
    nz = d[d != 0]
    if len(set(np.abs(nz))) == len(nz) and len(nz) == len(d):
        case["p_exact"] = float(stats.wilcoxon(x, y, zero_method="wilcox", method="exact").pvalue)
    out["wilcoxon"].append(case)

out["bootstrap"] = []
for data in [r(rng.normal(40, 6, 20)), r(rng.lognormal(3.5, 0.3, 20))]:
    case = {"data": data}
    for name, f in [("mean", np.mean), ("median", np.median)]:
        res = stats.bootstrap((np.array(data),), f, method="percentile", confidence_level=0.95,
                              n_resamples=40000, random_state=np.random.default_rng(7))
        case[name] = [float(res.confidence_interval.low), float(res.confidence_interval.high)]
    out["bootstrap"].append(case)

out["cliffs_delta"] = []
for a, b in mw_cases:
    A, B = np.array(a)[:, None], np.array(b)[None, :]
    delta = ((A > B).sum() - (A < B).sum()) / (A.size * B.size)
    out["cliffs_delta"].append({"a": a, "b": b, "delta": float(delta)})

def holm(p):
    p = np.asarray(p, float)
    order = np.argsort(p, kind="stable")
    m = len(p)
    adj = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, (m - rank) * p[i])
        adj[i] = min(1.0, running)
    return adj

out["holm"] = []
for p in [[0.01, 0.04, 0.03, 0.005], [0.2, 0.5, 0.001], [0.04, 0.04, 0.5, 0.9, 0.01]]:
    out["holm"].append({"p": p, "adjusted": r(holm(p))})

path = Path(__file__).parent / "stats" / "reference.json"
path.parent.mkdir(exist_ok=True)
path.write_text(json.dumps(out, indent=1) + "\n")
print(f"wrote {path}")
