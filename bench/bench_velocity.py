"""Benchmark: velocity of 3.6 M samples (one hour at 1 kHz) with the pipeline's method.

Run: .venv/bin/python bench/bench_velocity.py [--repeats 7] [--samples 3600000] [--profile]
                                              [--scaling]

Baseline (numpy.gradient) and project (segmented_velocity with 1 thread, the default, and with
2 threads) run in the same process on the same data, alternating, `--repeats` times (>= 5);
medians of wall time and of the process's CPU time, the ratio to numpy.gradient and the
machine's load average before and after are printed. Targets: issue 29, at least 40 M
samples/s per thread (one thread's CPU rate; its wall rate when the machine is quiet) and 2
threads faster than 1 (wall); issue 4, 20 M samples/s. The data are whole cycles of the analytic
synthetic run (full strokes with end-stop impacts), with the rig's sensor noise, tiled to the
requested length. `--profile` prints the cProfile of one call instead.

`--scaling` says why 2 threads do or do not beat 1 (issue 29), with numbers instead of the
table: (a) the share of one thread's wall time spent in the kernels the threads split (filter
passes, step scan, slow-run scan, exact sums), hence the best 2-thread time (Amdahl); (b) whether two copies of the same work run side by side: one thread's velocity
twice in a row, in 2 threads at once, and in 2 processes at once (fork), and the same for a
kernel on cache-resident data and one streaming through memory: threads as slow as processes
means no GIL held (numba's `nogil`), both 2x the serial time means no free core, a streaming
kernel slower side by side than a cache-resident one means memory bandwidth; (c) the pool's
round trip (submit + result of an empty task).
"""
from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import statistics
import struct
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
    ap.add_argument("--scaling", action="store_true")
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
    if args.scaling:
        scaling(t, x, params, args.repeats)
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


def scaling(t: np.ndarray, x: np.ndarray, params: VelocityParams, repeats: int) -> None:
    """(a) the split share, (b) side by side in threads and processes, (c) pool round trip."""
    from pipeline.analysis import velocity, velocity_kernels

    load0 = load()
    segmented_velocity(t, x, params, workers=2)          # warm-up, pool started
    # (a) wall time in the kernels that the threads split, with one thread
    split_kernels = ("filter_pieces", "scan_steps", "runs_of_slow", "still_bins")
    split = [0.0]

    class Timed:
        def __getattr__(self, name):
            fn = getattr(velocity_kernels, name)
            if name not in split_kernels:
                return fn

            def timed(*a):
                t0 = time.perf_counter()
                try:
                    return fn(*a)
                finally:
                    split[0] += time.perf_counter() - t0
            return timed

    shares, totals = [], []
    kernels = velocity._kernels
    velocity._kernels = lambda: Timed()
    try:
        for _ in range(repeats):
            split[0] = 0.0
            t0 = time.perf_counter()
            segmented_velocity(t, x, params, workers=1)
            totals.append(time.perf_counter() - t0)
            shares.append(split[0] / totals[-1])
    finally:
        velocity._kernels = kernels
    share = statistics.median(shares)
    print(f"samples {t.size}, repeats {repeats}, load before {load0}")
    print(f"(a) one thread {statistics.median(totals) * 1e3:.1f} ms wall, of which "
          f"{share * 100:.0f} % in the parts split over threads: best 2-thread time "
          f"{1 - share / 2:.2f}x of 1 thread (Amdahl)")
    # (b) the same work twice: in a row, in 2 threads, in 2 processes
    small_t, small_x = t[:50_000].copy(), x[:50_000].copy()        # 0.8 MB: in L2/L3
    reps = max(1, t.size // small_t.size)
    work = {
        "segmented_velocity, 1 thread": lambda: segmented_velocity(t, x, params, workers=1),
        f"scan_steps streaming ({2 * t.nbytes / 1e6:.0f} MB)": lambda: [
            velocity_kernels.scan_steps(t, x, 1e-3, 0.01) for _ in range(4)],
        "scan_steps on 0.8 MB in cache": lambda: [
            velocity_kernels.scan_steps(small_t, small_x, 1e-3, 0.01) for _ in range(4 * reps)],
    }
    pool = velocity._pool(2)

    def threads(fn):
        jobs = [pool.submit(fn) for _ in range(2)]
        for j in jobs:
            j.result()

    def processes(fn) -> float:
        """Two forked children released together; the longer of their own times of fn (the
        fork, the exit and a first call, which pays the copy-on-write of the parent's heap,
        are not counted)."""
        go_r, go_w = os.pipe()
        out_r, out_w = os.pipe()
        pids = []
        for _ in range(2):
            pid = os.fork()
            if pid == 0:
                try:
                    fn()
                    os.read(go_r, 1)
                    t0 = time.perf_counter()
                    fn()
                    os.write(out_w, struct.pack("d", time.perf_counter() - t0))
                finally:
                    os._exit(0)
            pids.append(pid)
        os.write(go_w, b"xx")
        got = [struct.unpack("d", os.read(out_r, 8))[0] for _ in pids]
        for pid in pids:
            os.waitpid(pid, 0)
        for fd in (go_r, go_w, out_r, out_w):
            os.close(fd)
        return max(got)

    print("(b) the same work twice (wall, medians): in a row / 2 threads at once / 2 processes "
          "at once; 1.00x = a free core, 2.00x = none")
    for name, fn in work.items():
        fn()
        r = {"row": [], "threads": [], "processes": []}
        for _ in range(repeats):
            for key, run in (("row", lambda: (fn(), fn())), ("threads", lambda: threads(fn))):
                t0 = time.perf_counter()
                run()
                r[key].append(time.perf_counter() - t0)
            r["processes"].append(processes(fn))
        one = statistics.median(r["row"]) / 2
        print(f"    {name:38s} one {one * 1e3:6.1f} ms; threads "
              f"{statistics.median(r['threads']) / one:.2f}x, processes "
              f"{statistics.median(r['processes']) / one:.2f}x of one")
    # (c) the pool's round trip
    trips = []
    for _ in range(200):
        t0 = time.perf_counter()
        pool.submit(lambda: None).result()
        trips.append(time.perf_counter() - t0)
    print(f"(c) pool round trip (submit + result, empty task): median "
          f"{statistics.median(trips) * 1e6:.0f} us; load after {load()}")


if __name__ == "__main__":
    main()
