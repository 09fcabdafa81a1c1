"""The ingest, kinematics and fit stages of a warm night with one new log, and fit in the exp-run
case, stage by stage, for two commits alternating (issue 29; the dvc.yaml stage commands).

Run: .venv/bin/python bench/bench_stage_night.py --project DIR [--against COMMIT] [--rounds N]

DIR is a project that has run (processed/ with its caches, raw/, params.yaml, reference/:
e.g. a fresh `make run`'s copy). For each code (the commit's `pipeline/` by git archive, and
this tree's) a copy of DIR is warmed with that code first, untimed (ingest, kinematics, fit:
its run caches hold that code's entries; then a night with the log and an exp run on
throwaway copies, so that its numba kernels are compiled on disk), as a lab's project is
after a night. Then each round, per code (the order alternating): a copy of the warm
project with one SYNTHETIC 1 h 1 kHz log (bench_nightly.make_logs, 36 MB MCAP) in
raw/nightly/, and `aircap ingest`, `aircap kinematics`, `aircap fit` run one after the other
as dvc runs them (wall and CPU of each process, its children included); and a copy with
`fit.knee.rise_fraction: 0.06` in params.yaml and no new log (`dvc exp run -S ...`: fit
reruns, the knee recomputed, the step fits from the cache), `aircap fit` timed. Printed:
each round's times with the load, then the medians and the ratios; and whether the outputs
(processed/ingest, kinematics, fit) of the two codes are byte-identical in the last round.
Targets (issue 29, session 13): ingest <= 1.5 s, kinematics <= 2 s, fit <= 1.5 s, the
exp-run fit <= 1.5 s.
"""
from __future__ import annotations

import argparse
import filecmp
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(1, str(HERE))

STAGES = {
    "ingest": "ingest raw processed/sim --out processed/ingest --cache processed/cache/ingest "
              "--exit-zero",
    "kinematics": "kinematics processed/ingest --out processed/kinematics --cache "
                  "processed/cache/kinematics --exit-zero",
    "fit": "fit processed/ingest --out processed/fit --cache processed/cache/fit --knee-cache "
           "processed/cache/knee --exit-zero",
}
TARGETS_S = {"ingest": 1.5, "kinematics": 2.0, "fit": 1.5, "exp fit": 1.5}
LOG_NAME = "bench-01_000_cyclic_atmosphere.mcap"


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def stage(code: Path, proj: Path, name: str) -> tuple[float, float]:
    """(wall s, CPU s) of one `aircap NAME` in `proj` with `code` first on the path."""
    env = dict(os.environ, PYTHONPATH=str(code))
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c",
                        "import sys;from pipeline.cli import main;sys.exit(main())",
                        *STAGES[name].split()], cwd=proj, env=env, capture_output=True,
                       text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode:
        raise SystemExit(f"{name} failed in {proj} ({code}):\n{p.stderr[-3000:]}")
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def copy(src: Path, dst: Path) -> Path:
    if dst.exists():
        shutil.rmtree(dst)
    subprocess.run(["cp", "-a", str(src), str(dst)], check=True)
    return dst


def with_log(proj: Path, log: Path) -> Path:
    (proj / "raw" / "nightly").mkdir(parents=True, exist_ok=True)
    os.link(log, proj / "raw" / "nightly" / log.name)
    return proj


def with_rise_fraction(proj: Path, value: str = "0.06") -> Path:
    text = (proj / "params.yaml").read_text()
    new, n = re.subn(r"(\n    rise_fraction:\s*)[0-9.]+", rf"\g<1>{value}", text, count=1)
    if n != 1:
        raise SystemExit(f"{proj}/params.yaml: no fit.knee.rise_fraction line")
    (proj / "params.yaml").write_text(new)
    return proj


def same_tree(a: Path, b: Path) -> tuple[int, list[str]]:
    """(files compared, relative paths that differ or exist on one side only)."""
    differ, n = [], 0
    for base, _, files in os.walk(a):
        for f in files:
            p = Path(base) / f
            rel = p.relative_to(a)
            n += 1
            if not (b / rel).is_file() or not filecmp.cmp(p, b / rel, shallow=False):
                differ.append(str(rel))
    for base, _, files in os.walk(b):
        differ += [str((Path(base) / f).relative_to(b)) for f in files
                   if not (a / (Path(base) / f).relative_to(b)).exists()]
    return n, differ


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--project", type=Path, required=True)
    ap.add_argument("--against", default="main")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--dir", type=Path, default=None, help="work folder (default: a temp one)")
    ap.add_argument("--logs", type=Path, default=Path(tempfile.gettempdir()) / "aircap-marginal",
                    help="folder of the SYNTHETIC log (written once)")
    args = ap.parse_args(argv)
    from bench_nightly import make_logs

    log = make_logs(args.logs / "generated", 1, 1.0, 1000.0)[0]
    work = args.dir or Path(tempfile.mkdtemp(prefix="bench-stage-night-"))
    work.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", args.against], cwd=ROOT, check=True,
                            capture_output=True, text=True).stdout.strip()
    old = work / "code-old"
    if old.exists():
        shutil.rmtree(old)
    old.mkdir()
    archive = subprocess.run(["git", "archive", commit, "pipeline"], cwd=ROOT, check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(old)], input=archive, check=True)
    codes = {args.against: old, "HEAD": ROOT}
    print(f"bench_stage_night: {args.against} {commit[:9]} vs this tree, {args.rounds} rounds, "
          f"project {args.project}, log {log.name} ({log.stat().st_size / 1e6:.1f} MB), "
          f"load {load()}", flush=True)
    warm = {}
    for name, code in codes.items():
        proj = copy(args.project, work / f"warm-{name}")
        for s in STAGES:
            stage(code, proj, s)                # that code's caches (untimed)
        warm[name] = proj
        # and its numba kernels compiled on disk (a warm project's cache holds every run, so
        # nothing above ran them): a night and an exp run, untimed
        night = with_log(copy(proj, work / f"night-{name}"), log)
        for s in STAGES:
            stage(code, night, s)
        stage(code, with_rise_fraction(copy(proj, work / f"exp-{name}")), "fit")
    times = {n: {s: [] for s in (*STAGES, "exp fit")} for n in codes}
    for r in range(args.rounds):
        order = list(codes) if r % 2 == 0 else list(codes)[::-1]
        for name in order:
            proj = with_log(copy(warm[name], work / f"night-{name}"), log)
            line = []
            for s in STAGES:
                w, c = stage(codes[name], proj, s)
                times[name][s].append((w, c))
                line.append(f"{s} {w:.2f}/{c:.2f}")
            exp = with_rise_fraction(copy(warm[name], work / f"exp-{name}"))
            w, c = stage(codes[name], exp, "fit")
            times[name]["exp fit"].append((w, c))
            line.append(f"exp fit {w:.2f}/{c:.2f}")
            print(f"round {r + 1} {name:>8s} (wall/CPU s): {', '.join(line)}; load {load()}",
                  flush=True)
    print(f"\nmedians over {args.rounds} rounds, wall s (CPU s)")
    print(f"{'stage':12s} {args.against:>15s} {'HEAD':>15s} {'ratio':>7s} {'target':>7s}")
    a, b = codes
    for s in times[a]:
        wa = statistics.median(w for w, _ in times[a][s])
        wb = statistics.median(w for w, _ in times[b][s])
        ca = statistics.median(c for _, c in times[a][s])
        cb = statistics.median(c for _, c in times[b][s])
        print(f"{s:12s} {wa:7.2f} ({ca:5.2f}) {wb:7.2f} ({cb:5.2f}) {wa / wb:6.2f}x "
              f"{TARGETS_S[s]:6.1f}")
    for sub in ("processed/ingest", "processed/kinematics", "processed/fit"):
        n, differ = same_tree(work / f"night-{a}" / sub, work / f"night-{b}" / sub)
        print(f"outputs {sub}: {n - len(differ)} of {n} files byte-identical"
              + (f"; differ: {differ[:5]}" if differ else ""))
    n, differ = same_tree(work / f"exp-{a}" / "processed/fit", work / f"exp-{b}" / "processed/fit")
    print(f"outputs exp-run processed/fit: {n - len(differ)} of {n} files byte-identical"
          + (f"; differ: {differ[:5]}" if differ else ""))
    print(f"load {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
