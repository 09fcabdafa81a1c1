"""Scaling of the per-run work from 1 to 2 workers (issue 18): the kinematics stage on long logs,
in the local process pool, on a LocalCluster the stage starts, and on a dask cluster reached
by its tcp:// address as a remote one is (`dask scheduler`, `dask worker --nworkers N`).

    .venv/bin/python bench/bench_scaling.py [--files 4] [--hours 1] [--repeat 3] [--dir DIR]

`--files` SYNTHETIC one-hour 1 kHz logs (bench_nightly.make_logs: the emulated cyclic run
tiled, quantized noise; seconds of analysis each, so the task is large against the dask round
trip) are written and ingested once (not timed). Then, for each round, every configuration
in turn (the order rotates per round) runs `aircap kinematics INGEST --out OUT` in a child
process, a fresh OUT each time, no cache: wall time of the whole command, imports included.
Every configuration must write the same bytes (one digest over the tables; checked).
Printed: per configuration the median and the runs, and the 1 -> 2 worker speed-up.
The machine is shared: the load average is printed with each round.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
sys.path.insert(0, str(ROOT))

from bench.bench_nightly import make_logs  # noqa: E402


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(folder)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


class Cluster:
    """A dask scheduler and `workers` one-thread workers as separate processes (tcp://)."""

    def __init__(self, workers: int, env: dict):
        port = _free_port()
        self.address = f"tcp://127.0.0.1:{port}"
        self.procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--port", str(port),
                                        "--dashboard-address", ":0"], env=env,
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
        time.sleep(3)
        self.procs.append(subprocess.Popen(
            [str(BIN / "dask"), "worker", self.address, "--nworkers", str(workers),
             "--nthreads", "1", "--no-dashboard"], env=env, cwd=ROOT,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(self.address, timeout=60) as c:
            c.wait_for_workers(workers, timeout=120)

    def close(self) -> None:
        for p in reversed(self.procs):
            p.terminate()
        for p in self.procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--files", type=int, default=4)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dir", type=Path, default=None)
    args = ap.parse_args()
    work = args.dir or Path(tempfile.mkdtemp(prefix="aircap-bench-scaling-"))
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
               PYTHONPATH=str(ROOT))
    logs = make_logs(work / "generated", args.files, args.hours, 1000.0)
    ingest = work / "ingest"
    if not (ingest / "inventory.csv").exists():
        subprocess.run([str(BIN / "aircap"), "ingest", *map(str, logs), "--out", str(ingest),
                        "--params", str(ROOT / "params.yaml")], check=True, env=env, cwd=ROOT)
    print(f"kinematics stage on {args.files} x {args.hours:g} h SYNTHETIC logs at 1 kHz; "
          f"{os.cpu_count()} cores; work folder {work}", flush=True)
    clusters = {n: Cluster(n, env) for n in (1, 2)}
    configs = [("processes", 1, ["--set", "parallel.workers=1"]),
               ("processes", 2, ["--set", "parallel.workers=2"]),
               ("local-cluster", 1, ["--scheduler", "local-cluster", "--set", "parallel.workers=1"]),
               ("local-cluster", 2, ["--scheduler", "local-cluster", "--set", "parallel.workers=2"]),
               ("dask tcp://", 1, ["--scheduler", clusters[1].address]),
               ("dask tcp://", 2, ["--scheduler", clusters[2].address])]
    times: dict[tuple, list[float]] = {(c, n): [] for c, n, _ in configs}
    digests = set()
    try:
        for r in range(args.repeat):
            order = configs[r % len(configs):] + configs[:r % len(configs)]
            for conf, n, extra in order:
                out = work / "out"
                shutil.rmtree(out, ignore_errors=True)
                t0 = time.perf_counter()
                subprocess.run([str(BIN / "aircap"), "kinematics", str(ingest), "--out", str(out),
                                "--params", str(ROOT / "params.yaml"), "--exit-zero", *extra],
                               check=True, env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
                times[(conf, n)].append(time.perf_counter() - t0)
                digests.add(_digest(out))
            print(f"  round {r + 1}: " + ", ".join(f"{c} x{n} {times[(c, n)][-1]:.1f} s"
                                                  for c, n, _ in configs)
                  + f"; load {os.getloadavg()[0]:.2f}", flush=True)
    finally:
        for c in clusters.values():
            c.close()
    if len(digests) != 1:
        print(f"OUTPUTS DIFFER between configurations: {sorted(digests)}")
        return 1
    print(f"\nsame bytes in every configuration (digest {digests.pop()})")
    print(f"{'per-run work on':16s} {'1 worker (median; runs)':>30s} {'2 workers (median; runs)':>30s} "
          f"{'speed-up':>9s}")
    for conf in ("processes", "local-cluster", "dask tcp://"):
        one, two = times[(conf, 1)], times[(conf, 2)]
        m1, m2 = statistics.median(one), statistics.median(two)
        print(f"{conf:16s} {m1:8.1f} s ({', '.join(f'{x:.1f}' for x in one)}) "
              f"{m2:8.1f} s ({', '.join(f'{x:.1f}' for x in two)}) {m1 / m2:8.2f}x")
    print(f"load now {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if args.dir is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
