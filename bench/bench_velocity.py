"""Benchmark: velocity of 3.6 M samples (one hour at 1 kHz) with the pipeline's method.

Run: .venv/bin/python bench/bench_velocity.py [--repeats 7] [--samples 3600000]

Baseline and project run in the same process on the same data, alternating, `--repeats`
times; medians and the ratio to numpy.gradient are printed. Target (issue 4): at least
20 M samples/s. The data are whole cycles of the analytic synthetic run (full strokes with
end-stop impacts), with the rig's sensor noise, tiled to the requested length.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from pipeline.analysis.kinematics_synth import measure_position, synthetic_run
from pipeline.analysis.velocity import VelocityParams, segmented_velocity


def make_data(n: int, fs: float = 1000.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    run = synthetic_run(fs, n_strokes=20)
    i0 = int(round(0.2 * fs))
    cycle = run.x_m[i0:i0 + int(round(30.0 * fs))]    # 10 whole cycles, x returns to 0
    reps = -(-n // cycle.size)
    x = np.tile(cycle, reps)[:n]
    t = np.arange(n) / fs
    return t, measure_position(x, np.random.default_rng(seed))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--samples", type=int, default=3_600_000)
    args = ap.parse_args()
    t, x = make_data(args.samples)
    params = VelocityParams()
    segmented_velocity(t, x, params)                    # warm-up
    base, proj = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        np.gradient(x, t)
        t1 = time.perf_counter()
        res = segmented_velocity(t, x, params)
        t2 = time.perf_counter()
        base.append(t1 - t0)
        proj.append(t2 - t1)
    mb, mp = statistics.median(base), statistics.median(proj)
    n = args.samples
    print(f"samples: {n}  repeats: {args.repeats}  breaks found: {res.breaks.size}")
    print(f"numpy.gradient      median {mb * 1e3:8.1f} ms  {n / mb / 1e6:8.1f} M samples/s")
    print(f"segmented_velocity  median {mp * 1e3:8.1f} ms  {n / mp / 1e6:8.1f} M samples/s  "
          f"(min {min(proj) * 1e3:.1f} ms)")
    print(f"ratio segmented / gradient (time): {mp / mb:.1f}x   target >= 20 M samples/s: "
          f"{'met' if n / mp >= 20e6 else 'NOT met'}")


if __name__ == "__main__":
    main()
