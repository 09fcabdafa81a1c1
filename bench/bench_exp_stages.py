"""A knee parameter change: `dvc exp run -S fit.knee.rise_fraction=0.06` on the shipped data,
timed whole and stage by stage, for one or two commits alternating (issue 29.3).

    .venv/bin/python bench/bench_exp_stages.py [--base main] [--head HEAD] [--runs 3]
        [--seed /work/main] [--mode dvc|stages] [--set fit.knee.rise_fraction=0.06]
        [--keep DIR]

Each commit is cloned (``git clone --shared``) and run with this worktree's .venv (PYTHONPATH =
the clone). Its starting state, untimed, is what `dvc repro` at the shipped parameters leaves:
with ``--seed DIR`` (a project whose processed/ is a `dvc repro` of the shipped data, e.g. the
lead's checkout) processed/ is copied from there and then every stage an exp run reruns (fit,
validate, trends, report) is run once at the shipped parameters by the clone's own code, so
its caches are its own (a commit that changed a cache key fills it here), and `simulate` and
`kinematics` are run into scratch folders, and `fit` with an empty knee cache, so that
numba's compiled kernels (the knee's too) are on disk, as after a `dvc repro`; then `dvc commit -f` and a commit of dvc.lock in the clone. Without
``--seed`` the clone runs `dvc repro` itself (minutes under load).

Each timed run starts from a copy of that state (``cp -a --reflink=auto``, DVC cache and git
included). ``--mode dvc`` (default): the real ``dvc exp run -S SETTING``, its wall time and
each stage's time from dvc's output (a stage from its "Running stage" line to the next, dvc's
own work between stages included; "dvc start": before the first stage). ``--mode stages``:
each stage's dvc.yaml command with ``--set SETTING``, wall and CPU time of the process tree
(dvc's own work not included). Printed per run, then medians per commit and stage, the
ratio, the load, and the md5 of every output under processed/fit, processed/validation and
processed/trends: whether both commits wrote the same bytes (the report quotes the commit:
left out).
"""
from __future__ import annotations

import argparse
import hashlib
import os
import re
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
BIN = Path(sys.executable).parent
STAGES = ("fit", "validate", "trends", "report")
COMPARED = ("processed/fit", "processed/validation", "processed/trends")


def _env(code: Path) -> dict:
    return dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
                PYTHONPATH=str(code))


def _run(argv: list[str], cwd: Path, what: str) -> subprocess.CompletedProcess:
    r = subprocess.run(argv, cwd=cwd, env=_env(cwd), capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{what} failed in {cwd}:\n{(r.stdout + r.stderr)[-3000:]}")
    return r


def stage_argv(proj: Path, name: str, setting: str | None) -> list[str]:
    argv = shlex.split(yaml.safe_load((proj / "dvc.yaml").read_text())["stages"][name]["cmd"])
    if argv[0] != "aircap":
        raise SystemExit(f"dvc.yaml stage {name}: command does not start with aircap")
    return [sys.executable, "-m", "pipeline", *argv[1:], *(["--set", setting] if setting else [])]


def prepare(code: Path, seed: Path | None) -> Path:
    """The clone in the state `dvc repro` leaves (module docstring); returns it."""
    if seed is None:
        _run([str(BIN / "dvc"), "repro", "-q"], code, "dvc repro")
    else:
        if (code / "processed").exists():
            shutil.rmtree(code / "processed")
        subprocess.run(["cp", "-a", "--reflink=auto", str(seed / "processed"), str(code)],
                       check=True)
        (code / "reports").mkdir(exist_ok=True)
        scratch = Path(tempfile.mkdtemp(prefix="scratch-", dir=code.parent))
        _run([sys.executable, "-m", "pipeline", "simulate", "--all", "--out",
              str(scratch / "sim")], code, "simulate (numba kernels)")
        _run([sys.executable, "-m", "pipeline", "kinematics", "processed/ingest", "--out",
              str(scratch / "kin"), "--exit-zero"], code, "kinematics (numba kernels)")
        # the knees computed once (an empty knee cache): a commit whose knee arithmetic is
        # compiled (kneecurve_kernels.py) has it on disk, as after any earlier knee change
        _run([sys.executable, "-m", "pipeline", "fit", "processed/ingest", "--out",
              str(scratch / "fit"), "--knee-cache", str(scratch / "knee"), "--exit-zero"],
             code, "fit (knee kernels)")
        shutil.rmtree(scratch, ignore_errors=True)
        for name in STAGES:
            _run(stage_argv(code, name, None), code, f"stage {name}")
        _run([str(BIN / "dvc"), "commit", "-f", "-q"], code, "dvc commit")
    git = ["git", "-C", str(code), "-c", "user.name=bench", "-c", "user.email=bench@localhost"]
    subprocess.run([*git, "add", "dvc.lock"], check=True)
    subprocess.run([*git, "commit", "-q", "--allow-empty", "-m", "dvc.lock after repro"],
                   check=True)
    status = _run([str(BIN / "dvc"), "status", "-q"], code, "dvc status")
    if status.stdout.strip():
        raise SystemExit(f"{code}: not up to date after the preparation:\n{status.stdout}")
    return code


def md5s(proj: Path) -> dict[str, str]:
    out = {}
    for top in COMPARED:
        for f in sorted((proj / top).rglob("*")):
            if f.is_file():
                out[str(f.relative_to(proj))] = hashlib.md5(f.read_bytes()).hexdigest()
    return out


def run_dvc(proj: Path, setting: str) -> dict:
    t0 = time.perf_counter()
    proc = subprocess.Popen([str(BIN / "dvc"), "exp", "run", "-S", setting], cwd=proj,
                            env=_env(proj), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    marks, tail = [("dvc start", 0.0)], []
    for ln in proc.stdout:
        m = re.match(r"Running stage '([^']+)'", ln)
        if m:
            marks.append((m.group(1), time.perf_counter() - t0))
        tail = (tail + [ln])[-40:]
    proc.wait()
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"dvc exp run failed in {proj}:\n{''.join(tail)}")
    times = {n: (t_next - t, float("nan")) for (n, t), (_, t_next) in    # no CPU figure
             zip(marks, marks[1:] + [("end", wall)])}
    return {"wall": wall, "times": times}


def run_stages(proj: Path, setting: str) -> dict:
    times = {}
    for name in STAGES:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        _run(stage_argv(proj, name, setting), proj, f"stage {name}")
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        times[name] = (wall, (after.ru_utime - before.ru_utime)
                       + (after.ru_stime - before.ru_stime))
    return {"wall": sum(w for w, _ in times.values()), "times": times}


def one_run(template: Path, work: Path, setting: str, mode: str) -> dict:
    proj = Path(tempfile.mkdtemp(dir=work, prefix="run-")) / "p"
    subprocess.run(["cp", "-a", "--reflink=auto", str(template), str(proj)], check=True)
    load = os.getloadavg()[0]
    r = (run_dvc if mode == "dvc" else run_stages)(proj, setting)
    return {**r, "md5": md5s(proj), "load": (load + os.getloadavg()[0]) / 2, "proj": proj}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="main", help="the old commit (default: %(default)s)")
    ap.add_argument("--head", default="HEAD", help="the new commit ('' for none)")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seed", type=Path, default=None,
                    help="a project whose processed/ is a dvc repro of the shipped data")
    ap.add_argument("--mode", choices=("dvc", "stages"), default="dvc")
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
    print(f"aircap exp run: -S {args.setting}, {' vs '.join(names.values())}, mode "
          f"{args.mode}; {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}", flush=True)
    templates = {}
    for c in commits:
        t0 = time.perf_counter()
        templates[c] = prepare(codes[c], args.seed)
        print(f"  prepared {names[c]} in {time.perf_counter() - t0:.0f} s (untimed), load "
              f"{os.getloadavg()[0]:.2f}", flush=True)
    res = {c: [] for c in commits}
    for i in range(args.runs):
        for c in commits if i % 2 == 0 else commits[::-1]:
            r = one_run(templates[c], work, args.setting, args.mode)
            res[c].append(r)
            print(f"run {i + 1} {names[c]}: {r['wall']:6.1f} s | "
                  + ", ".join(f"{k} {w:.1f}" + (f" ({cpu:.1f} CPU)" if cpu == cpu else "")
                              for k, (w, cpu) in r["times"].items())
                  + f" | load {r['load']:.1f}", flush=True)
            if args.keep is None:
                shutil.rmtree(r["proj"].parent, ignore_errors=True)
    print()
    med = {}
    for c in commits:
        med[c] = statistics.median(r["wall"] for r in res[c])
        keys = list(dict.fromkeys(k for r in res[c] for k in r["times"]))
        per = {k: statistics.median(r["times"].get(k, (0.0, 0.0))[0] for r in res[c])
               for k in keys}
        print(f"{names[c]}: median {med[c]:.1f} s over {args.runs} ("
              + ", ".join(f"{r['wall']:.1f}" for r in res[c]) + ") | "
              + ", ".join(f"{k} {v:.1f}" for k, v in per.items()))
    if len(commits) == 2:
        a, b = commits
        print(f"ratio {names[a]} / {names[b]}: {med[a] / med[b]:.2f}x")
        ma, mb = res[a][0]["md5"], res[b][0]["md5"]
        files = sorted(set(ma) | set(mb))
        diff = [k for k in files if ma.get(k) != mb.get(k)]
        print(f"outputs ({', '.join(COMPARED)}): {len(files) - len(diff)} of {len(files)} "
              f"files byte-identical between {names[a]} and {names[b]}"
              + (": differ " + ", ".join(diff) if diff else ""))
    for c in commits:
        runs = [r["md5"] for r in res[c]]
        print(f"{names[c]}: the {len(runs)} runs wrote "
              f"{'the same' if all(m == runs[0] for m in runs) else 'DIFFERENT'} bytes")
    print(f"load at the end {os.getloadavg()[0]:.2f}")
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
