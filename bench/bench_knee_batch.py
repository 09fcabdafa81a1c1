"""The what-if table's knees of the calibration draws: knee.deterministic_knee once per draw
(session 12's way) against knee.deterministic_knees for all draws of a curve in one compiled
loop, in one process, alternating (issue 29: 5 636 such knees in a knee parameter's `dvc exp
run`).

    .venv/bin/python bench/bench_knee_batch.py [--rounds 5] [--curves 28] [--draws 200]

The curves: seeded random noise-free sweeps as the what-if table has them (p_r0 = 0, 0.5, ...
bar below a 4-6 bar supply, se 0, flat then rising), each with `draws` shifted copies (the
calibration draws' linearized shifts). Printed per round: CPU ms per round for each and their
ratio; then the medians, the load, and whether both gave the same bits.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pipeline.analysis import knee  # noqa: E402
from pipeline.analysis.knee_params import KneeParams  # noqa: E402
from pipeline.analysis.knee_threshold import Levels  # noqa: E402


def curves(n: int, draws: int, seed: int = 29) -> list[tuple]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        ps = float(rng.choice([4e5, 5e5, 6e5]))
        p = np.arange(0.0, ps, 0.5e5)
        knee_at = rng.uniform(0.35, 0.7) * ps
        v = 0.6 + np.where(p > knee_at, (p - knee_at) / 1e5 * rng.uniform(0.1, 0.6), 0.0)
        lv = Levels(p, v, np.zeros(p.size), np.zeros(p.size, bool), np.ones(p.size, int))
        shifts = rng.normal(0.0, 0.01, (draws, p.size)) * (1 + p / ps)
        out.append((lv, v[None, :] + shifts, ps))
    return out


def per_call(cs, params):
    return [np.array([knee.deterministic_knee(Levels(lv.p_pa, r, lv.se_s, lv.censored, lv.n),
                                              ps, params) for r in rows]) for lv, rows, ps in cs]


def batch(cs, params):
    return [knee.deterministic_knees(lv, rows, ps, params) for lv, rows, ps in cs]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--curves", type=int, default=28)
    ap.add_argument("--draws", type=int, default=200)
    a = ap.parse_args()
    params = KneeParams(rise_fraction=0.06)
    cs = curves(a.curves, a.draws)
    t = time.process_time()
    knee.load_knee_kernels()
    print(f"knee kernels loaded in {time.process_time() - t:.3f} s CPU (once per process)")
    old_t, new_t, same = [], [], True
    for i in range(a.rounds):
        t = time.process_time()
        old = per_call(cs, params)
        old_t.append(time.process_time() - t)
        t = time.process_time()
        new = batch(cs, params)
        new_t.append(time.process_time() - t)
        same &= all(np.array_equal(x.view(np.int64), y.view(np.int64)) for x, y in zip(old, new))
        print(f"round {i + 1}: per call {old_t[-1] * 1e3:8.1f} ms, batch {new_t[-1] * 1e3:7.2f} ms, "
              f"{old_t[-1] / new_t[-1]:6.1f}x")
    mo, mn = statistics.median(old_t), statistics.median(new_t)
    print(f"{a.curves} curves x {a.draws} draws: median per call {mo * 1e3:.1f} ms, batch "
          f"{mn * 1e3:.2f} ms CPU: {mo / mn:.1f}x; same bits: {same}; load "
          f"{os.getloadavg()[0]:.2f}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
