"""Benchmark: simulated seconds per wall second for the 36 s cyclic capture scenario.

Baseline (same process, same equations, same parameter set): a straightforward
scipy.integrate.solve_ivp(RK45) per command piece with a fixed small max_step, the
unregularized orifice of eq. 1 and solve_ivp's own events for the end stops. The project:
pipeline.model.simulate with each solver: lsoda (LSODA pieces, Python right-hand side),
dopri5 (the Dormand-Prince kernel compiled with numba, the default since issue 23) and
dopri5-python (the same kernel uncompiled, its reference), all in the same run.

    .venv/bin/python bench/bench_simulate.py [--repeats 7] [--baseline-repeats 3] [--fresh]

Prints medians of several runs (wall and CPU time) and the ratios, with the load average (the
machine is shared and noisy). --fresh also times a fresh process's first dopri5 run, with the
compiled kernel loaded from the disk cache and with an empty cache (NUMBA_CACHE_DIR).
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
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
    t0, c0 = time.perf_counter(), time.process_time()
    res = sim_mod.simulate(model, spec)
    return time.perf_counter() - t0, res, time.process_time() - c0


FRESH = """
import time
t0 = time.perf_counter()
from pipeline.model.params import model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.model.simulate import simulate
from pipeline.params import load_params
p = load_params({params!r})
t1 = time.perf_counter()
simulate(model_params(p).replace(solver="dopri5"), scenario_specs(p, "cyclic-reservoir")[0])
t2 = time.perf_counter()
simulate(model_params(p).replace(solver="dopri5"), scenario_specs(p, "cyclic-reservoir")[0])
print(t1 - t0, t2 - t1, time.perf_counter() - t2)
"""


def fresh_process(cache_dir: str | None) -> tuple[float, float, float]:
    """(imports, first dopri5 run, second run), s, in a new interpreter."""
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    out = subprocess.run([sys.executable, "-c", FRESH.format(params=str(ROOT / "params.yaml"))],
                         env=env, cwd=ROOT, check=True, capture_output=True, text=True).stdout
    return tuple(float(v) for v in out.split())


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
    ap.add_argument("--python-repeats", type=int, default=3)
    ap.add_argument("--compiled-repeats", type=int, default=31)
    ap.add_argument("--fresh", action="store_true", help="also time fresh processes")
    args = ap.parse_args()
    params = load_params(ROOT / "params.yaml")
    model = model_params(params).replace(solver="lsoda")   # the default is dopri5 (issue 23)
    spec = scenario_specs(params, "cyclic-reservoir")[0]
    load0 = os.getloadavg()[0]
    compiled, python = model.replace(solver="dopri5"), model.replace(solver="dopri5-python")
    run_project(model, spec)  # warm-up (imports, caches)
    run_project(compiled, spec)  # loads (or compiles) the kernel
    runs = {
        "lsoda": [run_project(model, spec) for _ in range(args.repeats)],
        "dopri5": [run_project(compiled, spec) for _ in range(args.compiled_repeats)],
        "dopri5-python": [run_project(python, spec) for _ in range(args.python_repeats)],
    }
    base = [run_baseline(model, spec) for _ in range(args.baseline_repeats)]
    load1 = os.getloadavg()[0]
    t_base = statistics.median(t for t, _ in base)
    r_base = base[0][1]
    print(f"scenario cyclic-reservoir, {spec.t_end_s:g} s simulated at 1 kHz, parameter set "
          f"{model.name}; load average {load0:.1f} -> {load1:.1f} on {os.cpu_count()} cores")
    print(f"baseline solve_ivp RK45 max_step={BASELINE_MAX_STEP_S:g} s, unregularized: "
          f"median {t_base:.3f} s over {len(base)} runs "
          f"({spec.t_end_s / t_base:.0f}x real time, {r_base.stats['rhs_calls']} rhs calls)")
    medians = {}
    for name, rs in runs.items():
        wall = statistics.median(t for t, _, _ in rs)
        cpu = statistics.median(c for _, _, c in rs)
        medians[name] = wall
        r = rs[0][1]
        print(f"aircap solver {name:14s} median {wall * 1e3:8.2f} ms wall ({spec.t_end_s / wall:6.0f}x "
              f"real time), {cpu * 1e3:8.2f} ms CPU ({spec.t_end_s / cpu:6.0f}x), over {len(rs)} runs, "
              f"{r.stats['rhs_calls']} rhs calls, {r.stats['steps']} steps")
    print(f"ratio baseline/lsoda: {t_base / medians['lsoda']:.1f}x; lsoda/dopri5: "
          f"{medians['lsoda'] / medians['dopri5']:.1f}x; dopri5-python/dopri5: "
          f"{medians['dopri5-python'] / medians['dopri5']:.0f}x")
    r_ls, r_rk, r_py = (runs[k][0][1] for k in ("lsoda", "dopri5", "dopri5-python"))
    for label, a, b in (("lsoda vs baseline", r_ls, r_base), ("dopri5 vs lsoda", r_rk, r_ls),
                        ("dopri5 vs dopri5-python", r_rk, r_py)):
        dx = np.max(np.abs(a.x_m - b.x_m)) * 1e3
        dpr = np.nanmax(np.abs(a.p_r_pa - b.p_r_pa))
        print(f"difference {label}: max |dx| {dx:.3g} mm, max |dp_r| {dpr:.3g} Pa")
    if args.fresh:
        imports, first, second = fresh_process(None)
        print(f"fresh process, kernel from the disk cache: imports {imports:.2f} s, first dopri5 "
              f"run {first:.2f} s, second {second * 1e3:.1f} ms")
        with tempfile.TemporaryDirectory() as empty:
            imports, first, second = fresh_process(empty)
        print(f"fresh process, empty cache (compiles): imports {imports:.2f} s, first dopri5 run "
              f"{first:.2f} s, second {second * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
