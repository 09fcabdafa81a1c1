"""Benchmark of one nightly job on many long logs: total time, peak memory, parallel speed-up.

    .venv/bin/python bench/bench_nightly.py [--files 100] [--hours 1] [--rate-hz 1000]
        [--repeat 1] [--workers 2] [--kinematics | --full] [--no-baseline] [--dir DIR]
    .venv/bin/python bench/bench_nightly.py --against [COMMIT] --files 20 --hours 1 [--repeat 1]

`--files` one-hour (`--hours`) logs at `--rate-hz` (default 100 x 1 h x 1 kHz, 3.6 M samples
each, MCAP block layout, zstd) are written once into DIR/generated. They are SYNTHETIC: the
shipped emulated cyclic run (raw/emulated, source=emulated) resampled to the rate and tiled,
with quantized sensor noise from numpy.random.default_rng([seed, i]) so that every file has
its own content (and content hash). For each repeat, in alternation, a fresh scratch project
(dvc.yaml with the real ingest and fit stage commands, and the kinematics stage with
--kinematics; params.yaml of this checkout; with --full instead a clone of this repository
without raw/emulated, so every stage of its dvc.yaml runs, validate and report included)
gets the logs in its drop folder and runs `aircap nightly` in a child process:

  baseline  nightly.prewarm_workers=0: the DVC ingest stage reads the files one at a time
  project   nightly.prewarm_workers=W (--workers): the job's warm-up reads them in W worker
            processes into the ingest cache first; the stage then only links cached results

Printed per configuration: median wall time of the whole job, seconds per file, peak memory
(largest single process, and the sum over the job's process tree sampled every 0.2 s), and the
baseline/project ratio. A last run of the project configuration on half the files shows
whether peak memory grows with the number of files. The machine is shared: look at the
spread (min..max), not only the medians.

`--against COMMIT` (default 286c700, the code before issue 18) compares code, not
configurations: the same night (the same generated logs, --full: every stage of dvc.yaml) runs
once with the code of COMMIT and once with this checkout's HEAD (committed code only), each
in a fresh clone of this repository checked out at that commit (its own dvc.yaml, params.yaml
and pipeline/, imported through PYTHONPATH; the same virtual environment), alternating the
order over --repeat, in the same session on the same machine. Printed: seconds per log-hour
(wall / (files x hours)) of both and their ratio, and peak memory of both at --files and at
half of it (memory flat in the number of logs: about the same peak at both sizes).
"""
from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
OLD_COMMIT = "286c700"      # main before issue 18 (numba simulator, validate caching, dask)
TEMPLATE = ROOT / "raw" / "emulated" / "emu-01_20261212T0300_cyclic_atmosphere.mcap"
STEP_RUN = ROOT / "raw" / "emulated" / "emu-01_20261212T0304_step_ps4_pr0.mcap"
NIGHT = "2026-12-14"
SEED = 20261214
DVC_YAML = """stages:
  ingest:
    cmd: aircap ingest raw --out processed/ingest --cache processed/cache/ingest --exit-zero
    deps: [raw]
    params: [ingest]
    outs:
      - processed/ingest
      - processed/cache/ingest:
          persist: true
          cache: false
  fit:
    cmd: aircap fit processed/ingest --out processed/fit --exit-zero
    deps: [processed/ingest]
    params: [fit]
    outs: [processed/fit]
"""
KINEMATICS = """  kinematics:
    cmd: aircap kinematics processed/ingest --out processed/kinematics || test $? -eq 1
    deps: [processed/ingest]
    params: [kinematics]
    outs: [processed/kinematics]
"""


def make_logs(out: Path, n_files: int, hours: float, rate_hz: float) -> list[Path]:
    """Write the synthetic logs (once; existing files of the same name are kept)."""
    from pipeline.formats.mcap_block import write_block_mcap
    from pipeline.formats.sniff import read_log

    out.mkdir(parents=True, exist_ok=True)
    run = read_log(TEMPLATE)
    period_s = float(run.meta["period_s"])
    t_s = (run.t_ns - run.t_ns[0]) / 1e9
    n_period = int(round(period_s * rate_hz))
    n_total = int(round(hours * 3600.0 * rate_hz))
    t_one = np.arange(n_period) / rate_hz + float(run.meta["first_edge_s"])   # one cycle
    base = {k: np.interp(t_one, t_s, v) for k, v in run.signals.items()}
    valve = np.interp(t_one, t_s, run.valve.astype(float)).round().astype(np.int64)
    reps = -(-n_total // n_period)
    tiled = {k: np.tile(v, reps)[:n_total] for k, v in base.items()}
    tiled_valve = np.tile(valve, reps)[:n_total]
    steps = {"x_m": 0.35 / 6000}          # ADC steps as the emulated rig (1/6000 of full scale)
    paths = []
    for i in range(n_files):
        path = out / f"bench-01_{i:03d}_cyclic_atmosphere.mcap"
        paths.append(path)
        if path.exists():
            continue
        rng = np.random.default_rng([SEED, i])
        cols = {}
        for k, v in tiled.items():
            step = steps.get(k, 1.0e6 / 6000)
            noise = rng.normal(0.0, 0.2e-3 if k == "x_m" else 300.0, v.size)
            cols[k] = np.round((v + noise) / step) * step
        cols["valve"] = tiled_valve
        t0_ns = 1_797_300_000_000_000_000 + i * int(2 * 3600e9)
        cols["t_ns"] = t0_ns + (np.arange(n_total, dtype=np.int64) * int(round(1e9 / rate_hz)))
        meta = dict(run.meta)
        meta.update(rig_id="bench-01", run_id=path.stem, sample_rate_hz=f"{rate_hz:g}",
                    started_at=time.strftime("%Y-%m-%dT%H:%M:%S+00:00",
                                             time.gmtime(t0_ns / 1e9)),
                    notes="SYNTHETIC benchmark log: emulated cyclic run tiled to "
                          f"{hours:g} h, quantized noise; not a measurement")
        tmp = path.with_name(f".{path.name}.tmp")
        with open(tmp, "wb") as fh:
            write_block_mcap(fh, meta, cols, samples_per_block=1000)
        os.replace(tmp, path)
        print(f"  wrote {path.name}: {path.stat().st_size / 2**20:.1f} MiB", flush=True)
    return paths


def make_project(base: Path, logs: list[Path], workers: int, kinematics: bool,
                 full: bool = False, commit: str | None = None) -> tuple:
    if base.exists():
        shutil.rmtree(base)
    proj, drop = base / "proj", base / "drop"
    if full:
        # a clone of this repository (its dvc.yaml: every stage, simulator included) without
        # the shipped logs; the job runs the clone's own code (PYTHONPATH in run_job)
        base.mkdir(parents=True)
        subprocess.run(["git", "clone", "-q", str(ROOT), str(proj)], check=True)
        if commit is not None:
            subprocess.run(["git", "-C", str(proj), "checkout", "-q", "--detach", commit],
                           check=True)
        shutil.rmtree(proj / "raw" / "emulated")
        drop.mkdir()
    else:
        (proj / "raw").mkdir(parents=True)
        drop.mkdir()
        (proj / "dvc.yaml").write_text(DVC_YAML + (KINEMATICS if kinematics else ""))
        text = (ROOT / "params.yaml").read_text()
        (proj / "params.yaml").write_text(text)
        subprocess.run([str(BIN / "dvc"), "init", "--no-scm", "-q"], cwd=proj, check=True)
    old = time.time() - 7200
    # one shipped step run too: `aircap fit` stops with status 2 when there is no step run
    for p in list(logs) + [STEP_RUN]:
        os.link(p, drop / p.name)
        os.utime(drop / p.name, (old, old))
    return proj, drop


def _tree_rss(pid: int) -> int:
    import psutil

    try:
        proc = psutil.Process(pid)
        procs = [proc] + proc.children(recursive=True)
    except psutil.NoSuchProcess:
        return 0
    total = 0
    for p in procs:
        try:
            total += p.memory_info().rss
        except psutil.NoSuchProcess:
            pass
    return total


def run_job(proj: Path, drop: Path, workers: int, night: str = NIGHT) -> dict:
    """Run aircap nightly once (labelled `night`); wall time, peak RSS (largest process, and
    tree sum), the stages dvc ran and skipped, seconds per stage and of dvc as a whole."""
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
               PYTHONPATH=str(proj))
    code = ("import resource, subprocess, sys; "
            "r = subprocess.run(sys.argv[1:]).returncode; "
            "print('MAXRSS_KB', resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, r)")
    cmd = [sys.executable, "-c", code, str(BIN / "aircap"), "nightly", "--drop", str(drop),
           "--project", str(proj), "--night", night, "--progress", "lines",
           "--set", f"nightly.prewarm_workers={workers}"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=proj, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    peak = [0]
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            peak[0] = max(peak[0], _tree_rss(proc.pid))
            stop.wait(0.2)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    out, err = proc.communicate()
    wall = time.perf_counter() - t0
    stop.set()
    th.join()
    line = [ln for ln in out.splitlines() if ln.startswith("MAXRSS_KB")][-1].split()
    code_rc = int(line[2])
    if code_rc not in (0, 1):
        raise SystemExit(f"aircap nightly failed ({code_rc}):\n{err[-3000:]}")
    report_s = math.nan
    for log in sorted((proj / "processed" / "history" / "logs").glob("*-dvc.log")):
        for ln in log.read_text(errors="replace").splitlines():
            m = re.match(r"aircap report: .* in ([0-9.]+) s;", ln)
            if m:
                report_s = float(m.group(1))
    dvc = {}
    try:      # nightly.json's dvc entry (stage_seconds: not written by older code)
        import json
        dvc = json.loads((proj / "reports" / "nightly.json").read_text())["dvc"]
    except (OSError, ValueError, KeyError):
        pass
    return {"wall_s": wall, "max_process_mb": int(line[1]) / 1024, "tree_peak_mb": peak[0] / 2**20,
            "status": code_rc, "last": err.strip().splitlines()[-2], "report_s": report_s,
            "stages": dvc.get("stage_seconds", {}), "stages_run": dvc.get("stages_run", []),
            "stages_skipped": dvc.get("stages_skipped", []),
            "dvc_s": dvc.get("seconds", math.nan)}


def stage_text(res: dict) -> str:
    """"stages: ingest 12.1, kinematics 9.8, ..." in dvc's order of the night ("" if unknown)."""
    st = res.get("stages") or {}
    return ("; stages (s): " + ", ".join(f"{k} {v:.1f}" for k, v in st.items())) if st else ""


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True,
                          text=True).stdout.strip()


def compare_commits(args, work: Path) -> int:
    """--against: the same night with the code of args.against and of HEAD (module doc)."""
    old = _git("rev-parse", "--verify", f"{args.against}^{{commit}}")
    head = _git("rev-parse", "HEAD")
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    log_hours = args.files * args.hours
    print(f"aircap nightly, old code vs current: {args.files} x {args.hours:g} h at "
          f"{args.rate_hz:g} Hz (SYNTHETIC logs, {log_hours:g} log-hours), whole pipeline; "
          f"old {old[:9]}, current HEAD {head[:9]}; {os.cpu_count()} cores, load "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; work folder {work}", flush=True)
    if dirty:
        print("  note: uncommitted changes in this checkout are not measured (HEAD is cloned)",
              flush=True)
    t0 = time.perf_counter()
    logs = make_logs(work / "generated", args.files, args.hours, args.rate_hz)
    print(f"logs ready: {sum(p.stat().st_size for p in logs) / 2**30:.2f} GiB in "
          f"{time.perf_counter() - t0:.0f} s (not part of the timings)", flush=True)
    codes = [("old", old), ("current", head)]
    results: dict[str, list[dict]] = {name: [] for name, _ in codes}
    for r in range(args.repeat):
        for name, commit in (codes if r % 2 == 0 else codes[::-1]):
            proj, drop = make_project(work / "run", logs, args.workers, False, True, commit)
            res = run_job(proj, drop, args.workers)
            results[name].append(res)
            print(f"  repeat {r + 1} {name:7s} {commit[:9]}: {res['wall_s']:.1f} s = "
                  f"{res['wall_s'] / log_hours:.1f} s per log-hour (report stage "
                  f"{res['report_s']:.1f} s), largest process {res['max_process_mb']:.0f} MB, "
                  f"job tree peak {res['tree_peak_mb']:.0f} MB, load "
                  f"{os.getloadavg()[0]:.2f} | {res['last']}{stage_text(res)}", flush=True)
    half = max(args.files // 2, 1)
    halves = {}
    for name, commit in codes:
        proj, drop = make_project(work / "run", logs[:half], args.workers, False, True, commit)
        halves[name] = run_job(proj, drop, args.workers)
        print(f"  {half} files {name:7s}: {halves[name]['wall_s']:.1f} s, job tree peak "
              f"{halves[name]['tree_peak_mb']:.0f} MB", flush=True)
    print()
    print(f"{'code':8s} {'commit':9s} {'median s':>9s} {'min..max s':>14s} {'s/log-h':>8s} "
          f"{'largest MB':>10s} {f'tree MB ({args.files})':>14s} {f'tree MB ({half})':>13s}")
    per_h = {}
    for name, commit in codes:
        rs = results[name]
        walls = [x["wall_s"] for x in rs]
        med = statistics.median(walls)
        per_h[name] = med / log_hours
        print(f"{name:8s} {commit[:9]:9s} {med:9.1f} {min(walls):6.1f}..{max(walls):<7.1f} "
              f"{per_h[name]:8.2f} {max(x['max_process_mb'] for x in rs):10.0f} "
              f"{max(x['tree_peak_mb'] for x in rs):14.0f} {halves[name]['tree_peak_mb']:13.0f}")
    print(f"old / current = {per_h['old'] / per_h['current']:.2f}x per log-hour "
          f"({per_h['old']:.2f} s vs {per_h['current']:.2f} s; target >= 4x); load now "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if args.dir is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--files", type=int, default=100)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--rate-hz", type=float, default=1000.0)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--kinematics", action="store_true",
                    help="add the kinematics stage (not in dvc.yaml yet)")
    ap.add_argument("--full", action="store_true",
                    help="the whole pipeline of this repository's dvc.yaml (simulate, ingest, "
                         "kinematics, fit, validate, trends, report) in a clone of it")
    ap.add_argument("--no-baseline", action="store_true", help="skip the sequential baseline")
    ap.add_argument("--dir", type=Path, default=None,
                    help="work folder (default: a temporary folder under /tmp, removed)")
    ap.add_argument("--against", nargs="?", const=OLD_COMMIT, default=None, metavar="COMMIT",
                    help="compare the code of COMMIT (default %(const)s) with HEAD on the same "
                         "night (implies --full)")
    args = ap.parse_args(argv)
    work = args.dir or Path(tempfile.mkdtemp(prefix="aircap-bench-nightly-"))
    if args.against:
        return compare_commits(args, work)
    print(f"aircap nightly benchmark: {args.files} x {args.hours:g} h at {args.rate_hz:g} Hz "
          f"(SYNTHETIC logs), {os.cpu_count()} cores, work folder {work}", flush=True)
    t0 = time.perf_counter()
    logs = make_logs(work / "generated", args.files, args.hours, args.rate_hz)
    size_gib = sum(p.stat().st_size for p in logs) / 2**30
    print(f"logs ready: {size_gib:.2f} GiB in {time.perf_counter() - t0:.0f} s "
          f"(not part of the timings)", flush=True)
    configs = [("project", args.workers)] + ([] if args.no_baseline else [("baseline", 0)])
    results: dict[str, list[dict]] = {name: [] for name, _ in configs}
    for r in range(args.repeat):
        order = configs if r % 2 == 0 else configs[::-1]
        for name, workers in order:
            proj, drop = make_project(work / "run", logs, workers, args.kinematics, args.full)
            res = run_job(proj, drop, workers)
            results[name].append(res)
            print(f"  repeat {r + 1} {name:8s} (workers {workers}): {res['wall_s']:.1f} s "
                  f"(report stage {res['report_s']:.1f} s), "
                  f"largest process {res['max_process_mb']:.0f} MB, job tree peak "
                  f"{res['tree_peak_mb']:.0f} MB | {res['last']}", flush=True)
    half = max(args.files // 2, 1)
    proj, drop = make_project(work / "run", logs[:half], args.workers, args.kinematics,
                              args.full)
    res_half = run_job(proj, drop, args.workers)
    print()
    print(f"{'config':10s} {'median s':>9s} {'min..max s':>14s} {'s/file':>7s} "
          f"{'largest MB':>10s} {'tree MB':>8s}")
    med = {}
    for name, rs in results.items():
        walls = [x["wall_s"] for x in rs]
        med[name] = statistics.median(walls)
        print(f"{name:10s} {med[name]:9.1f} {min(walls):6.1f}..{max(walls):<7.1f} "
              f"{med[name] / args.files:7.2f} {max(x['max_process_mb'] for x in rs):10.0f} "
              f"{max(x['tree_peak_mb'] for x in rs):8.0f}")
    if "baseline" in med:
        print(f"baseline / project = {med['baseline'] / med['project']:.2f}x "
              f"(warm-up with {args.workers} workers vs the ingest stage alone)")
    tree_full = max(x["tree_peak_mb"] for x in results["project"])
    print(f"memory vs number of files (project): {half} files -> tree peak "
          f"{res_half['tree_peak_mb']:.0f} MB, {args.files} files -> {tree_full:.0f} MB; "
          f"wall {res_half['wall_s']:.1f} s vs {med['project']:.1f} s")
    if args.dir is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
