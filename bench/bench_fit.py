"""Benchmark: FOPDT step fits per second on 2 s, 1 kHz step responses (AR(1) noise, phi 0.98).

Project: pipeline.analysis.stepfit.fit_step (lmfit, analytic Jacobian, AR(1)-sandwich standard
errors, model-free t63, flags). Baseline: a bare scipy.optimize.curve_fit of the same model
from the same initial guess (nominal covariance only). Same data, same process; each is
repeated several times and the medians are printed with their ratio. Also knee fits per second
(9-point hinge with profile interval and the Monte Carlo knee test).

    .venv/bin/python bench/bench_fit.py [--runs 200] [--repeats 5]
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy import optimize, signal

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.analysis import knee as kn  # noqa: E402
from pipeline.analysis import stepfit as sf  # noqa: E402


def responses(n_runs: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    t = np.arange(-0.05, 1.95, 1e-3)   # 2 s at 1 kHz, step at t = 0
    out = []
    for _ in range(n_runs):
        tau = rng.uniform(0.1, 0.4)
        theta = rng.uniform(0.01, 0.06)
        e = rng.normal(0, 2e-4 * math.sqrt(1 - 0.98 ** 2), t.size)
        noise = signal.lfilter([1.0], [1.0, -0.98], e)
        out.append((sf.fopdt(t, 0.001, 0.3, theta, tau) + noise, theta + tau))
    return t, out


def bench_project(t, data, params):
    ok = 0
    for x, _ in data:
        f = sf.fit_step(t, x, 0.0, params, stroke_m=0.3)
        ok += math.isfinite(f.se_tau_c_s)
    return ok


def bench_curve_fit(t, data):
    ok = 0
    model = lambda tt, x0, k, th, tau: sf.fopdt(tt, x0, k, th, tau)  # noqa: E731
    for x, _ in data:
        g = sf.guess(t, x, 0.0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            p, cov = optimize.curve_fit(model, t, x, p0=[g["x0"], g["k"], g["theta"], g["tau"]])
        ok += bool(np.all(np.isfinite(np.diag(cov))))
    return ok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    t, data = responses(args.runs)
    params = sf.StepFitParams()
    rates = {"project fit_step": [], "bare curve_fit": []}
    for _ in range(args.repeats):
        for name, fn in (("project fit_step", lambda: bench_project(t, data, params)),
                         ("bare curve_fit", lambda: bench_curve_fit(t, data))):
            t0 = time.perf_counter()
            n_ok = fn()
            dt = time.perf_counter() - t0
            assert n_ok == len(data), f"{name}: {len(data) - n_ok} fits without standard errors"
            rates[name].append(len(data) / dt)
    med = {k: statistics.median(v) for k, v in rates.items()}
    print(f"step fits, {args.runs} responses of 2 s at 1 kHz, {args.repeats} repeats (median):")
    for k, v in med.items():
        print(f"  {k:18s} {v:8.0f} fits/s   (min {min(rates[k]):.0f}, max {max(rates[k]):.0f})")
    print(f"  ratio project / curve_fit: {med['project fit_step'] / med['bare curve_fit']:.2f}")
    # accuracy beside speed: coverage of the project's interval on these responses
    cover = sum(f.tau_c_lo_s <= tc <= f.tau_c_hi_s for f, tc in
                ((sf.fit_step(t, x, 0.0, params, stroke_m=0.3), tc) for x, tc in data))
    print(f"  project 95 % interval covered the true tau_c in {cover}/{len(data)} responses")

    # knee fits
    rng = np.random.default_rng(2)
    p = 101325.0 + np.arange(9) * 0.5e5
    curves = [kn.hinge(p, 101325.0 + 2.2e5, 0.2, 5e-8, 1.5e-6) + rng.normal(0, 0.005, 9)
              for _ in range(50)]
    kp = kn.KneeParams()
    krates = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        for y in curves:
            kn.fit_knee(p, y, np.full(9, 0.005), kp, rng)
        krates.append(len(curves) / (time.perf_counter() - t0))
    print(f"knee fits (9 points, {kp.null_draws} null draws): {statistics.median(krates):.0f} "
          f"fits/s (median of {args.repeats})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
