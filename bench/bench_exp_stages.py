"""A knee parameter change stage by stage: what `dvc exp run -S fit.knee.rise_fraction=0.06`
reruns, timed per stage, for one or two commits alternating (issue 29.3).

    .venv/bin/python bench/bench_exp_stages.py [--base main] [--head HEAD] [--runs 3]
        [--set fit.knee.rise_fraction=0.06] [--keep DIR]

Both commits are cloned (``git clone --shared``) and run with this worktree's .venv
(``python -m pipeline``, PYTHONPATH = the clone); each clone first runs ``dvc repro`` on the
shipped data (untimed: the state before the exp run, its caches filled by its own code).
Each run starts from the clone's processed tables and caches copied into a fresh project
folder (ingest, kinematics and sim linked, caches copied), then runs the stages dvc.yaml
reruns after a knee parameter (those listing
``fit`` params or its outputs: fit, validate, trends, report), each its dvc.yaml command
with ``--set SETTING`` appended, in order. Printed per run: each stage's wall and CPU time
(the process tree), the total, and the md5 of every output file; at the end the medians per
commit and whether both commits wrote the same bytes (the report's HTML and PDF quote the
commit and are left out of that comparison). dvc's own work (its start and the checks of
the unchanged stages, a few seconds) is not included: bench_night_cost.py times the real
`dvc exp run`.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import resource
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_report import checkout  # noqa: E402  (one home of the commit checkout)

REPO = Path(__file__).resolve().parent.parent
STAGES = ("fit", "validate", "trends", "report")
LINKED = ("ingest", "kinematics", "sim")


def repro(code: Path) -> Path:
    """`dvc repro` in the clone (the shipped data); its processed/ folder."""
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
               PYTHONPATH=str(code))
    r = subprocess.run([str(Path(sys.executable).parent / "dvc"), "repro", "-q"], cwd=code,
                       env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"dvc repro failed in {code}:\n{(r.stdout + r.stderr)[-3000:]}")
    return code / "processed"


def project(code: Path, processed: Path, where: Path) -> Path:
    """A project folder: the clone's params.yaml, dvc.yaml and reference/, the processed
    inputs linked, the caches copied (each run starts from the same caches)."""
    where.mkdir(parents=True)
    for name in ("params.yaml", "dvc.yaml"):
        shutil.copy2(code / name, where / name)
    (where / "reference").symlink_to(code / "reference")
    (where / "processed").mkdir()
    (where / "reports").mkdir()
    for name in LINKED:
        if (processed / name).exists():
            (where / "processed" / name).symlink_to(processed / name)
    if (processed / "cache").is_dir():
        shutil.copytree(processed / "cache", where / "processed" / "cache", symlinks=True)
    return where


def md5s(proj: Path) -> dict[str, str]:
    out = {}
    for top in ("processed/fit", "processed/validation", "processed/trends", "reports"):
        for f in sorted((proj / top).rglob("*")):
            if f.is_file():
                out[str(f.relative_to(proj))] = hashlib.md5(f.read_bytes()).hexdigest()
    return out


def one_run(code: Path, processed: Path, work: Path, setting: str) -> dict:
    proj = project(code, processed, Path(tempfile.mkdtemp(dir=work, prefix="proj-")) / "p")
    stages = yaml.safe_load((proj / "dvc.yaml").read_text())["stages"]
    env = dict(os.environ, PYTHONPATH=str(code))
    times = {}
    for name in STAGES:
        argv = shlex.split(stages[name]["cmd"])
        if argv[0] != "aircap":
            raise SystemExit(f"dvc.yaml stage {name}: command does not start with aircap")
        argv = [sys.executable, "-m", "pipeline", *argv[1:], "--set", setting]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(argv, cwd=proj, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            raise SystemExit(f"{code} {name}: exit {proc.returncode}\n{proc.stderr[-3000:]}")
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        times[name] = (wall, cpu)
    return {"times": times, "md5": md5s(proj), "load": os.getloadavg()[0], "proj": proj}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="main", help="the old commit (default: %(default)s)")
    ap.add_argument("--head", default="HEAD", help="the new commit ('' for none)")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--set", dest="setting", default="fit.knee.rise_fraction=0.06")
    ap.add_argument("--keep", type=Path, default=None,
                    help="keep the run folders here (default: a temporary folder, removed)")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench-exp-stages-"))
    work.mkdir(parents=True, exist_ok=True)
    commits = [c for c in (args.base, args.head) if c]
    codes = {c: checkout(c, work / f"code-{i}") for i, c in enumerate(commits)}
    names = {c: subprocess.run(["git", "-C", str(v), "rev-parse", "--short", "HEAD"],
                               capture_output=True, text=True, check=True).stdout.strip()
             for c, v in codes.items()}
    print(f"aircap exp stages: -S {args.setting}, {', '.join(names.values())}; "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}", flush=True)
    processed = {}
    for c in commits:
        t0 = time.perf_counter()
        processed[c] = repro(codes[c])
        print(f"  dvc repro {names[c]}: {time.perf_counter() - t0:.0f} s (untimed), load "
              f"{os.getloadavg()[0]:.2f}", flush=True)
    res = {c: [] for c in commits}
    for i in range(args.runs):
        for c in commits if i % 2 == 0 else commits[::-1]:
            r = one_run(codes[c], processed[c], work, args.setting)
            res[c].append(r)
            total = sum(w for w, _ in r["times"].values())
            print(f"run {i + 1} {names[c]}: {total:6.1f} s wall | "
                  + ", ".join(f"{k} {w:.1f} s ({cpu:.1f} CPU)" for k, (w, cpu) in r["times"].items())
                  + f" | load {r['load']:.1f}", flush=True)
            if args.keep is None:
                shutil.rmtree(r["proj"].parent, ignore_errors=True)
    print()
    for c in commits:
        tot = statistics.median(sum(w for w, _ in r["times"].values()) for r in res[c])
        per = {k: statistics.median(r["times"][k][0] for r in res[c]) for k in STAGES}
        print(f"{names[c]}: median {tot:.1f} s over {args.runs} | "
              + ", ".join(f"{k} {v:.1f}" for k, v in per.items()))
    if len(commits) == 2:
        a, b = (res[c][0]["md5"] for c in commits)
        data = sorted(k for k in set(a) | set(b) if not k.startswith("reports/"))
        diff = [k for k in data if a.get(k) != b.get(k)]
        print(f"outputs under processed/ (fit, validation, trends): {len(data) - len(diff)} of "
              f"{len(data)} files byte-identical between {' and '.join(names.values())}"
              + (": differ " + ", ".join(diff) if diff else ""))
    for c in commits:
        runs = [r["md5"] for r in res[c]]
        same = all(m == runs[0] for m in runs)
        print(f"{names[c]}: the {len(runs)} runs wrote {'the same' if same else 'DIFFERENT'} bytes")
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
