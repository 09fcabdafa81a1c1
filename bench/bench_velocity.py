"""Benchmark: velocity of 3.6 M samples (one hour at 1 kHz) with the pipeline's method.

Run: .venv/bin/python bench/bench_velocity.py [--repeats 7] [--samples 3600000] [--profile]

Baseline (numpy.gradient) and project (segmented_velocity with 1 thread, the default, and with
2 threads) run in the same process on the same data, alternating, `--repeats` times (>= 5);
medians of wall time and of the process's CPU time, the ratio to numpy.gradient and the
machine's load average before and after are printed. Targets: issue 29, at least 40 M
samples/s per thread (one thread's CPU rate; its wall rate when the machine is quiet) and 2
threads faster than 1 (wall); issue 4, 20 M samples/s. The data are whole cycles of the analytic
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
    segmented_velocity(t, x, params)                    # warm-up (and numba's cache load)
    segmented_velocity(t, x, params, workers=nw)
    names = ("numpy.gradient", "1 thread", f"{nw} threads")
    wall: dict[str, list[float]] = {k: [] for k in names}
    cpu: dict[str, list[float]] = {k: [] for k in names}
    calls = (lambda: np.gradient(x, t), lambda: segmented_velocity(t, x, params, workers=1),
             lambda: segmented_velocity(t, x, params, workers=nw))
    for _ in range(args.repeats):
        for name, call in zip(names, calls):
            c0, t0 = time.process_time(), time.perf_counter()
            call()
            t1, c1 = time.perf_counter(), time.process_time()
            wall[name].append(t1 - t0)
            cpu[name].append(c1 - c0)
    res = segmented_velocity(t, x, params)
    n = args.samples
    print(f"samples: {n}  repeats: {args.repeats}  breaks found: {res.breaks.size}  "
          f"cores: {os.cpu_count()}  load average (1/5/15 min) before: {load0}  "
          f"after: {load()}")
    print("wall = elapsed time; CPU = the process's CPU time (all its threads): on a loaded "
          "machine the CPU rate is the per-thread speed, the wall time shows the threads' gain")
    mb = statistics.median(wall["numpy.gradient"])
    for name in names:
        mw, mc = statistics.median(wall[name]), statistics.median(cpu[name])
        line = (f"{name:>15s}  wall median {mw * 1e3:7.1f} ms {n / mw / 1e6:6.1f} M samples/s "
                f"(min {min(wall[name]) * 1e3:6.1f} ms)  CPU median {mc * 1e3:7.1f} ms "
                f"{n / mc / 1e6:6.1f} M samples/s")
        if name != "numpy.gradient":
            line += f"  wall ratio to gradient {mw / mb:.2f}x"
        print(line)
    m1 = statistics.median(wall["1 thread"])
    m2 = statistics.median(wall[f"{nw} threads"])
    c1 = statistics.median(cpu["1 thread"])
    print(f"2 threads / 1 thread wall time: {m2 / m1:.2f}x ({'faster' if m2 < m1 else 'NOT faster'})"
          f"; target >= 40 M samples/s per thread (1 thread, CPU): "
          f"{'met' if n / c1 >= 40e6 else 'NOT met'} ({n / c1 / 1e6:.1f}); wall: "
          f"{'met' if n / m1 >= 40e6 else 'NOT met'} ({n / m1 / 1e6:.1f})")


if __name__ == "__main__":
    main()
