"""Benchmark: simulated seconds per wall second for the 36 s cyclic capture scenario.

Baseline (same process, same equations, same parameter set): a straightforward
scipy.integrate.solve_ivp(RK45) per command piece with a fixed small max_step, the
unregularized orifice of eq. 1 and solve_ivp's own events for the end stops. The project:
pipeline.model.simulate (LSODA pieces, regularized orifice, located events).

    .venv/bin/python bench/bench_simulate.py [--repeats 7] [--baseline-repeats 3]

Prints medians of several runs and the ratios (the machine is shared and noisy).
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

import pipeline.model.simulate as sim_mod
from pipeline.model.integrate import PieceResult
from pipeline.model.params import model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.params import load_params

ROOT = Path(__file__).resolve().parents[1]


def baseline_piece(rhs, t0, t1, y0, events, t_samples, *, rtol, atol, max_step, **_):
    evs = []
    for name, g, direction in events:
        fn = (lambda g: (lambda t, y: float(g(y[None, :])[0])))(g)
        fn.terminal, fn.direction = True, direction
        evs.append(fn)
    sol = solve_ivp(rhs, (t0, t1), np.asarray(y0, float), method="RK45", rtol=rtol,
                    atol=np.minimum(atol, 1e-3), events=evs or None, dense_output=True,
                    max_step=BASELINE_MAX_STEP_S)
    event, t_end = None, float(sol.t[-1])
    if sol.status == 1:
        for j, te in enumerate(sol.t_events):
            if len(te):
                event, t_end = events[j][0], float(te[0])
    t_samples = np.asarray(t_samples)
    n = int(np.searchsorted(t_samples, t_end, side="left" if event else "right"))
    y_out = sol.sol(t_samples[:n]).T if n else np.empty((0, len(y0)))
    y_end = sol.sol(t_end) if event else sol.y[:, -1]
    return PieceResult(y_out, n, t_end, np.asarray(y_end), event, len(sol.t), sol.nfev)


BASELINE_MAX_STEP_S = 1e-3


def run_project(model, spec):
    t0 = time.perf_counter()
    res = sim_mod.simulate(model, spec)
    return time.perf_counter() - t0, res


def run_baseline(model, spec):
    original = sim_mod.integrate_piece
    sim_mod.integrate_piece = baseline_piece
    try:
        t0 = time.perf_counter()
        res = sim_mod.simulate(model, spec, regularized=False)
        return time.perf_counter() - t0, res
    finally:
        sim_mod.integrate_piece = original


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--baseline-repeats", type=int, default=3)
    args = ap.parse_args()
    params = load_params(ROOT / "params.yaml")
    model = model_params(params)
    spec = scenario_specs(params, "cyclic-reservoir")[0]
    run_project(model, spec)  # warm-up (imports, caches)
    ours = [run_project(model, spec) for _ in range(args.repeats)]
    base = [run_baseline(model, spec) for _ in range(args.baseline_repeats)]
    t_ours = statistics.median(t for t, _ in ours)
    t_base = statistics.median(t for t, _ in base)
    r_ours, r_base = ours[0][1], base[0][1]
    dx = np.max(np.abs(r_ours.x_m - r_base.x_m)) * 1e3
    dpr = np.nanmax(np.abs(r_ours.p_r_pa - r_base.p_r_pa))
    print(f"scenario cyclic-reservoir, {spec.t_end_s:g} s simulated, parameter set {model.name}")
    print(f"baseline solve_ivp RK45 max_step={BASELINE_MAX_STEP_S:g} s, unregularized: "
          f"median {t_base:.3f} s over {len(base)} runs "
          f"({spec.t_end_s / t_base:.0f}x real time, {r_base.stats['rhs_calls']} rhs calls)")
    print(f"aircap (LSODA pieces, regularized):          median {t_ours:.4f} s over {len(ours)} runs "
          f"({spec.t_end_s / t_ours:.0f}x real time, {r_ours.stats['rhs_calls']} rhs calls)")
    print(f"ratio baseline/aircap: {t_base / t_ours:.1f}x")
    print(f"difference between the two: max |dx| {dx:.3f} mm, max |dp_r| {dpr:.0f} Pa")


if __name__ == "__main__":
    main()
