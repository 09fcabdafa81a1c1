"""Marginal cost of one log-hour: each stage's per-run work on one SYNTHETIC 1 h 1 kHz log.

Run: .venv/bin/python bench/bench_marginal.py [--repeats 3] [--dir DIR] [--profile STAGE]

The log is bench_nightly.py's (the shipped emulated cyclic run tiled to one hour at 1 kHz with
quantized noise, MCAP block layout, zstd; SYNTHETIC, written once into DIR). One process, one
thread per stage function (ingest reads with params.yaml's `ingest.threads`; the CPU time
counts all its threads), each run `--repeats` times in alternation; printed per stage: the
median CPU time (the process's, all threads) and wall time, in seconds per log-hour, beside the
floor (reading the file's bytes plus zstd-decompressing every chunk on one thread: the least
any reader must do) and the ratio to it. Target (issue 29): the total at most 0.8 s per
log-hour. The per-run parts measured (what a night pays for each more log):

  ingest      pipeline.ingest.api.ingest_file (read, checks, normalize) + write_run (Parquet)
  kinematics  the stage's per-run work (stages/kinematics._cached_run without a cache):
              read the run's columns, kinematics_for_run (velocity, strokes, stick-slip), the
              velocity Parquet; shown split into velocity / strokes+events / Parquet / read
  fit         the fit stage's per-run work (_cached_fit without a cache): read the run, and a
              step fit for step runs only (a cyclic log: the read)
  validate    per experiment run: the head window (validate.compare_max_duration_s) read and
              compared with a partner of the same length (trace_comparison)

`--profile STAGE` prints the cProfile (CPU time) of one call of that stage instead.

`--against COMMIT [--rounds N]`: that commit's `pipeline/` (git archive into DIR) and this
tree's, each in a child process of this script (`--json`), alternating N rounds (the older
first in odd rounds, second in even ones); printed: every stage's median over the rounds of
the children's medians, for both, and the ratio, with the load average before and after each
child.
"""
from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(1, str(HERE))

from bench_nightly import make_logs  # noqa: E402

from pipeline.analysis.kinematics import (USED_SAMPLE_COLUMNS, kinematics_for_run,  # noqa: E402
                                          kinematics_params)
from pipeline.analysis.validate.traces import trace_comparison  # noqa: E402
from pipeline.analysis.velocity import segmented_velocity  # noqa: E402
from pipeline.formats.parquet import read_run, read_run_head, write_run  # noqa: E402
from pipeline.ingest.api import ingest_file  # noqa: E402
from pipeline.ingest.params import IngestParams  # noqa: E402
from pipeline.params import block, build  # noqa: E402
from pipeline.stages.fit import _cached_fit, fit_params  # noqa: E402
from pipeline.stages.kinematics import _cached_run, write_velocity  # noqa: E402
from pipeline.stages.validate import validate_params  # noqa: E402

TARGET_S = 0.8


def floor_s(path: Path) -> tuple[float, float]:
    """(read s, decompress s) of the file: its bytes, then every zstd chunk on one thread."""
    import zstandard
    from mcap.stream_reader import StreamReader       # the official reader's record walk
    from mcap.records import Chunk

    t0 = time.perf_counter()
    with open(path, "rb") as fh:
        buf = fh.read()
    t1 = time.perf_counter()
    import io
    chunks = [r for r in StreamReader(io.BytesIO(buf), emit_chunks=True).records
              if isinstance(r, Chunk)]
    dctx = zstandard.ZstdDecompressor()
    c0 = time.process_time()
    for c in chunks:
        dctx.decompress(c.data, max_output_size=c.uncompressed_size)
    c1 = time.process_time()
    return t1 - t0, c1 - c0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dir", type=Path, default=Path(tempfile.gettempdir()) / "aircap-marginal")
    ap.add_argument("--profile", choices=("ingest", "kinematics", "fit", "validate"))
    ap.add_argument("--json", action="store_true", help="print the medians as one JSON line")
    ap.add_argument("--against", metavar="COMMIT", help="compare with that commit's pipeline/")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    if args.against:
        return against(args)
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    ip = build(IngestParams, block(params, "ingest"), "ingest")
    kp = kinematics_params(params)
    fp = fit_params(params)
    vp = validate_params(params)
    log = make_logs(args.dir / "generated", 1, 1.0, 1000.0)[0]
    work = args.dir / "work"
    work.mkdir(parents=True, exist_ok=True)
    run_path = work / "run.parquet"
    vel_path = work / "velocity.parquet"
    row, meta, samples = ingest_file(log, ip)
    if meta is None:
        print(f"the synthetic log was rejected at ingest: {row.get('reason')}")
        return 2
    write_run(run_path, meta, samples)
    hours = samples["t_s"].iloc[-1] / 3600.0
    parts: dict[str, object] = {}

    def ingest():
        r, m, s = ingest_file(log, ip)
        write_run(work / "run-copy.parquet", m, s)

    def kinematics():
        _cached_run(None, run_path, vel_path, kp)

    def kin_read():
        parts["kin"] = read_run(run_path, columns=USED_SAMPLE_COLUMNS)

    def kin_velocity():
        m, s = parts["kin"]
        segmented_velocity(s["t_s"].to_numpy(float), s["x_m"].to_numpy(float), kp.velocity)

    def kin_all():
        m, s = parts["kin"]
        parts["rk"] = kinematics_for_run(m, s, kp)

    def kin_parquet():
        write_velocity(vel_path, parts["rk"])

    def fit():
        _cached_fit(None, run_path, fp)

    def validate():
        m, head = read_run_head(run_path, vp.compare_max_duration_s)
        trace_comparison(m, head, head, kp)

    stages = {"ingest": ingest, "kinematics": kinematics, "fit": fit, "validate": validate}
    if args.profile:
        stages[args.profile]()
        prof = cProfile.Profile(time.process_time)
        prof.runcall(stages[args.profile])
        pstats.Stats(prof).sort_stats("tottime").print_stats(25)
        return 0
    detail = {"  read columns": kin_read, "  velocity": kin_velocity,
              "  kinematics_for_run (velocity, strokes, events)": kin_all,
              "  velocity Parquet": kin_parquet}
    load0 = " ".join(f"{v:.2f}" for v in os.getloadavg())
    for f in list(stages.values()) + list(detail.values()):      # warm-up (numba's cache)
        f()
    cpu: dict[str, list[float]] = {k: [] for k in list(stages) + list(detail)}
    wall: dict[str, list[float]] = {k: [] for k in cpu}
    fl_read, fl_dec = [], []
    for _ in range(args.repeats):
        for name, f in list(stages.items()) + list(detail.items()):
            c0, t0 = time.process_time(), time.perf_counter()
            f()
            t1, c1 = time.perf_counter(), time.process_time()
            cpu[name].append(c1 - c0)
            wall[name].append(t1 - t0)
        r, d = floor_s(log)
        fl_read.append(r)
        fl_dec.append(d)
    floor = statistics.median(fl_read) + statistics.median(fl_dec)
    per_h = 1.0 / hours
    if args.json:
        print(json.dumps({"load_before": load0, "load_after": " ".join(
            f"{v:.2f}" for v in os.getloadavg()), "floor": floor * per_h,
            "cpu": {k: statistics.median(v) * per_h for k, v in cpu.items()},
            "wall": {k: statistics.median(v) * per_h for k, v in wall.items()},
            "stages": list(stages),
            "pipeline": str(Path(sys.modules["pipeline"].__file__).resolve().parent)}))
        return 0
    print(f"SYNTHETIC log {log.name}: {hours:.3f} h at 1 kHz, {log.stat().st_size / 1e6:.1f} MB; "
          f"repeats {args.repeats}; load average before {load0}, after "
          + " ".join(f"{v:.2f}" for v in os.getloadavg()))
    print(f"floor: read {statistics.median(fl_read) * per_h:.3f} s + zstd decompress "
          f"{statistics.median(fl_dec) * per_h:.3f} s (CPU, one thread) = {floor * per_h:.3f} s "
          f"per log-hour")
    print(f"{'stage (per run)':50s} {'CPU s/log-h':>12s} {'wall s/log-h':>13s} {'x floor':>8s}")
    total = 0.0
    for name in list(stages) + list(detail):
        c = statistics.median(cpu[name]) * per_h
        w = statistics.median(wall[name]) * per_h
        if name in stages:
            total += c
        print(f"{name:50s} {c:12.3f} {w:13.3f} {c / (floor * per_h):8.2f}")
    print(f"{'total (ingest + kinematics + fit + validate)':50s} {total:12.3f} {'':13s} "
          f"{total / (floor * per_h):8.2f}")
    print(f"target <= {TARGET_S} s per log-hour (CPU): {'met' if total <= TARGET_S else 'NOT met'}")
    return 0


def against(args) -> int:
    """Alternate child runs of this script with COMMIT's pipeline/ and with this tree's."""
    old_tree = args.dir / f"tree-{args.against}"
    if not (old_tree / "pipeline").is_dir():
        old_tree.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.against, "pipeline"],
                                 check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(old_tree)], input=archive, check=True)
    runs: dict[str, list[dict]] = {args.against: [], "HEAD": []}
    for r in range(args.rounds):
        order = [args.against, "HEAD"] if r % 2 == 0 else ["HEAD", args.against]
        for label in order:
            env = dict(os.environ)
            if label != "HEAD":
                env["PYTHONPATH"] = str(old_tree) + os.pathsep + env.get("PYTHONPATH", "")
            out = subprocess.run([sys.executable, __file__, "--repeats", str(args.repeats),
                                  "--dir", str(args.dir), "--json"], env=env, check=True,
                                 capture_output=True, text=True, cwd=args.dir).stdout
            res = json.loads(out.strip().splitlines()[-1])
            if (label == "HEAD") != (Path(res["pipeline"]).resolve() == ROOT / "pipeline"):
                raise SystemExit(f"{label}: the child imported {res['pipeline']}")
            runs[label].append(res)
            print(f"round {r + 1} {label:>10s}: total "
                  f"{sum(res['cpu'][k] for k in res['stages']):.3f} s CPU/log-h, load "
                  f"{res['load_before']} -> {res['load_after']}", flush=True)
    names = list(runs["HEAD"][0]["cpu"])
    print(f"medians over {args.rounds} rounds (each a child's median of {args.repeats}), CPU "
          f"seconds per log-hour; floor {statistics.median(r['floor'] for r in runs['HEAD']):.3f}")
    print(f"{'stage (per run)':50s} {args.against:>10s} {'HEAD':>10s} {'ratio':>7s}")
    total = {k: [] for k in runs}
    for k, rs in runs.items():
        total[k] = [sum(r["cpu"][s] for s in r["stages"]) for r in rs]
    for name in names + ["total"]:
        o = (statistics.median(total[args.against]) if name == "total" else
             statistics.median(r["cpu"][name] for r in runs[args.against]))
        n = (statistics.median(total["HEAD"]) if name == "total" else
             statistics.median(r["cpu"][name] for r in runs["HEAD"]))
        print(f"{name:50s} {o:10.3f} {n:10.3f} {o / n if n else float('nan'):6.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
