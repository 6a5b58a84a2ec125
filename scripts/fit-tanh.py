#!/usr/bin/env python3
"""Fits the rational tanh of crates/kernels/src/math.rs: tanh x = x · P(x²) / Q(x²) on [0, C], P of degree 6 with
P(0) = 1 and Q of degree 3 with Q(0) = 1, for the least worst relative error. Prints the coefficients rounded to f32
(math.rs's TANH_P and TANH_Q) and their worst error in units of f32's last place, evaluated in f32.

The fit is linear least squares on the linearized relative error |P(s) − f(s) Q(s)| / f(s), f = tanh(x)/x, in the
scaled variable s = x²/C² (which keeps the system well conditioned), re-weighted by each point's error (Lawson's
iteration) towards the minimax solution; the best iterate is kept. Exact values come from mpmath at 40 digits.

    .venv/bin/python scripts/fit-tanh.py            # numpy and mpmath, both in make setup's .venv
"""
import mpmath as mp
import numpy as np

mp.mp.dps = 40
P_DEGREE, Q_DEGREE, C = 6, 3, 10.0

nodes = 4000
x = (np.cos(np.linspace(np.pi, 0.0, nodes)) * 0.5 + 0.5) * C  # dense near both ends of the interval
x[0] = 1e-6
f = np.array([float(mp.tanh(mp.mpf(v)) / mp.mpf(v)) for v in x])
s = x * x / (C * C)
powers_p = np.vander(s, P_DEGREE + 1, increasing=True)[:, 1:]
powers_q = np.vander(s, Q_DEGREE + 1, increasing=True)[:, 1:]
# Unknowns p1..p6, q1..q3: (1 + Σ p_k s^k − f (1 + Σ q_k s^k)) / f = 0.
a = np.hstack([powers_p, -(f[:, None] * powers_q)]) / f[:, None]
b = 1.0 - 1.0 / f
weights = np.ones(nodes)
best = None
for _ in range(60):
    root = np.sqrt(weights)
    coef, *_ = np.linalg.lstsq(a * root[:, None], b * root, rcond=None)
    p = np.concatenate([[1.0], coef[:P_DEGREE]])
    q = np.concatenate([[1.0], coef[P_DEGREE:]])
    err = np.abs(np.polyval(p[::-1], s) / np.polyval(q[::-1], s) / f - 1.0)
    if best is None or err.max() < best[0]:
        best = (err.max(), p, q)
    weights = weights * err / err.max()
    weights = weights / weights.sum() * nodes
fit_error, p, q = best
# Back to powers of x² itself, then to f32.
p32 = np.array([p[k] / C ** (2 * k) for k in range(len(p))], dtype=np.float32)
q32 = np.array([q[k] / C ** (2 * k) for k in range(len(q))], dtype=np.float32)


def horner(coefs, v):
    acc = np.full_like(v, coefs[-1])
    for c in coefs[-2::-1]:
        acc = (acc * v + c).astype(np.float32)
    return acc


xs = np.linspace(0.0, C, 40001, dtype=np.float32)[1:]
x2 = (xs * xs).astype(np.float32)
y = np.minimum((xs * horner(p32, x2) / horner(q32, x2)).astype(np.float32), np.float32(1.0))
exact = np.array([float(mp.tanh(mp.mpf(float(v)))) for v in xs])
ulps = np.abs(y.astype(np.float64) - exact) / np.spacing(np.abs(exact).astype(np.float32)).astype(np.float64)
print(f"fit: worst relative error {fit_error:.3e}; in f32 (Horner without FMA): {ulps.max():.2f} ulp at x = {xs[ulps.argmax()]}")
print("TANH_P:", [float(v) for v in p32])
print("TANH_Q:", [float(v) for v in q32])
