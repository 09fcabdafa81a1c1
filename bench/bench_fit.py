"""Benchmark: step analyses per second on emulated 1 kHz step responses, beside bare curve_fit.

Project: pipeline.analysis.stepfit.fit_step: the measured 63.2 % time (local cubic fit), its
residual-bootstrap interval (200 draws), t10 / t90 / cruise speed, and the dead-time +
velocity-lag + end-stop model fitted beside it. Baseline: a bare scipy.optimize.curve_fit of
the classic FOPDT model (nominal covariance only) on the same responses. Same data, same
process; each is repeated and the medians are printed with their ratio, then the coverage of
the project's interval on these responses. Also knee tables per second (9 levels).

The responses: the simulator's emulated 5 bar sweep (p_r0 0..4 bar, 3 s records), each level
simulated once, then seeded rig noise (0.2 mm rms) and 1/6000 quantization per response.

    .venv/bin/python bench/bench_fit.py [--runs 200] [--repeats 5]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy import optimize

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.analysis import knee as kn  # noqa: E402
from pipeline.analysis import stepfit as sf  # noqa: E402
from pipeline.analysis import steptrials as st  # noqa: E402
from pipeline.params import load_params  # noqa: E402
from pipeline.stages.fit import fit_params  # noqa: E402

LEVELS = np.arange(9) * 0.5e5


def responses(n_runs: int, seed: int = 1):
    out = []
    for i in range(n_runs):
        truth = st.truth_run("emulated", 5e5, float(LEVELS[i % LEVELS.size]))
        t, x = st.noisy_trial(truth, 1000.0, np.random.default_rng([seed, i]))
        out.append((t, x, truth.t63_s))
    return out


def bench_project(data, params):
    ok = 0
    for t, x, _ in data:
        f = sf.fit_step(t, x, 0.0, params, stroke_m=0.35)
        ok += f.tau_c_lo_s > 0
    return ok


def bench_curve_fit(data):
    ok = 0
    model = lambda tt, x0, k, th, tau: sf.fopdt(tt, x0, k, th, tau)  # noqa: E731
    for t, x, t63 in data:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            p, cov = optimize.curve_fit(model, t, x, p0=[0.0, 0.35, 0.05, t63])
        ok += bool(np.all(np.isfinite(np.diag(cov))))
    return ok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    fp = fit_params(load_params(Path(__file__).resolve().parents[1] / "params.yaml"))
    data = responses(args.runs)
    rates = {"project fit_step": [], "bare curve_fit": []}
    cpu_rates = {k: [] for k in rates}
    for _ in range(args.repeats):
        for name, fn in (("project fit_step", lambda: bench_project(data, fp.step)),
                         ("bare curve_fit", lambda: bench_curve_fit(data))):
            t0, c0 = time.perf_counter(), time.process_time()
            n_ok = fn()
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            assert n_ok == len(data), f"{name}: {len(data) - n_ok} analyses without a result"
            rates[name].append(len(data) / dt)
            cpu_rates[name].append(len(data) / dc)
    med = {k: statistics.median(v) for k, v in rates.items()}
    print(f"step analyses, {args.runs} emulated responses of 3 s at 1 kHz, {args.repeats} "
          f"repeats (median; per CPU-second of this process beside it, which a shared "
          f"machine's load moves less):")
    for k, v in med.items():
        print(f"  {k:18s} {v:8.0f} /s   (min {min(rates[k]):.0f}, max {max(rates[k]):.0f}); "
              f"{statistics.median(cpu_rates[k]):.0f} per CPU-s")
    print(f"  ratio project / curve_fit: {med['project fit_step'] / med['bare curve_fit']:.2f}")
    cover = sum(f.tau_c_lo_s <= tc <= f.tau_c_hi_s for f, tc in
                ((sf.fit_step(t, x, 0.0, fp.step, stroke_m=0.35), tc) for t, x, tc in data))
    print(f"  project 95 % interval covered the true t63 in {cover}/{len(data)} responses")
    # knee tables of 9-level sweeps built from the same analyses
    import pandas as pd

    rows = [{"run_id": f"r{i}", "source": "emulated", "rig_id": "b", "p_s_gauge_pa": 5e5,
             "p_r0_gauge_pa": float(LEVELS[i % 9]), "p_atm_pa": 101325.0,
             **sf.fit_step(t, x, 0.0, fp.step, stroke_m=0.35).as_row()}
            for i, (t, x, _) in enumerate(data[:9 * 10])]
    sweeps = [pd.DataFrame(rows[9 * k:9 * k + 9]) for k in range(len(rows) // 9)]
    krates = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        for s in sweeps:
            kn.knee_table(s, fp.knee, fp.knee.seed, fp.kappa)
        krates.append(len(sweeps) / (time.perf_counter() - t0))
    print(f"knee tables (9 levels, threshold knee with {fp.knee.interval_draws} draws + hinge "
          f"with {fp.knee.null_draws} null draws): {statistics.median(krates):.0f} /s "
          f"(median of {args.repeats})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
