"""Benchmark: velocity of 3.6 M samples (one hour at 1 kHz) with the pipeline's method.

Run: .venv/bin/python bench/bench_velocity.py [--repeats 7] [--samples 3600000] [--profile]

Baseline (numpy.gradient) and project (segmented_velocity with 1 thread, the default, and with
2 threads) run in the same process on the same data, alternating, `--repeats` times (>= 5);
medians, the ratio to numpy.gradient and the machine's load average before and after are
printed. Target (issue 4): at least 20 M samples/s. The data are whole cycles of the analytic
synthetic run (full strokes with end-stop impacts), with the rig's sensor noise, tiled to the
requested length. `--profile` prints the cProfile of one call instead.
"""
from __future__ import annotations

import argparse
import cProfile
import os
import pstats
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


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--samples", type=int, default=3_600_000)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    if args.repeats < 5:
        ap.error("--repeats must be >= 5 (medians of several runs on a shared machine)")
    t, x = make_data(args.samples)
    params = VelocityParams()
    if args.profile:
        segmented_velocity(t, x, params, workers=1)
        prof = cProfile.Profile()
        prof.runcall(segmented_velocity, t, x, params, workers=1)
        pstats.Stats(prof).sort_stats("tottime").print_stats(15)
        return
    nw = 2
    load0 = load()
    segmented_velocity(t, x, params)                    # warm-up
    times: dict[str, list[float]] = {"gradient": [], "1 thread": [], f"{nw} threads": []}
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        np.gradient(x, t)
        t1 = time.perf_counter()
        segmented_velocity(t, x, params, workers=1)
        t2 = time.perf_counter()
        res = segmented_velocity(t, x, params, workers=nw)
        t3 = time.perf_counter()
        times["gradient"].append(t1 - t0)
        times["1 thread"].append(t2 - t1)
        times[f"{nw} threads"].append(t3 - t2)
    n = args.samples
    mb = statistics.median(times["gradient"])
    print(f"samples: {n}  repeats: {args.repeats}  breaks found: {res.breaks.size}  "
          f"cores: {os.cpu_count()}  load average (1/5/15 min) before: {load0}  "
          f"after: {load()}")
    print(f"numpy.gradient                    median {mb * 1e3:7.1f} ms  "
          f"{n / mb / 1e6:6.1f} M samples/s")
    for name in list(times)[1:]:
        mp = statistics.median(times[name])
        print(f"segmented_velocity {name:>10s}     median {mp * 1e3:7.1f} ms  "
              f"{n / mp / 1e6:6.1f} M samples/s  (min {min(times[name]) * 1e3:.1f} ms)  "
              f"time ratio to gradient {mp / mb:.2f}x  target >= 20 M samples/s: "
              f"{'met' if n / mp >= 20e6 else 'NOT met'}")


if __name__ == "__main__":
    main()
