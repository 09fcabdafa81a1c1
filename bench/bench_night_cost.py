"""What a night costs, for three versions of the code in one run (issue 29): fixed cost,
marginal cost per log-hour, a parameter change by `dvc exp run`, and the floor beside them.

    .venv/bin/python bench/bench_night_cost.py [--old 286c700] [--previous COMMIT]
        [--logs 1,5,10] [--hours 1] [--rate-hz 1000] [--repeat 1] [--dir DIR] [--quick]
        [--exp-only] [--only old,previous,HEAD] [--seed PROJECT] [--nights cold,warm]

Codes: `--old` (286c700, main before issue 18), `--previous` (default: the merge base of HEAD
and main, the main commit this branch started from) and HEAD (committed code only). Each runs
in a fresh clone of this repository checked out at its commit (its own dvc.yaml, params.yaml
and pipeline/, imported through PYTHONPATH; the same virtual environment), the machinery of
bench/bench_nightly.py (make_logs, make_project, run_job: imported from it).

1. **Nights** (after the exp runs). SYNTHETIC one-hour (`--hours`) 1 kHz logs
   (bench_nightly.make_logs: the shipped emulated cyclic run tiled, quantized noise, each its own content) go into the drop folder
   of a clone without raw/emulated, and `aircap nightly` runs every stage of its dvc.yaml
   (simulate, ingest, kinematics, fit, validate, trends, report). Nights of each size in
   `--logs` (1, 5, 10), the three codes in alternating order per size. Fixed cost and marginal
   cost per log-hour: the least-squares line wall = fixed + marginal x log-hours over the
   nights (median of `--repeat` per size).
   **Warm nights** (`--nights warm`; default both kinds, cold first): the steady state of a
   lab's nightly job, which runs night after night in the same project. Per code one
   project runs a night before, untimed (a fresh clone without raw/emulated, one more
   generated log and the shipped step run, labelled 2026-12-13); it keeps what such a project
   keeps from night to night: raw/nightly/<that night>/, dvc.lock, DVC's cache and run cache
   (.dvc/cache), processed/ (the simulator's outputs processed/sim, every stage's outputs,
   the code's caches processed/cache/* and the history) and numba's compiled kernels. Each
   warm night is a copy of it (cp -a; `dvc status` run once in the copy, untimed, so that
   DVC's hash state knows the copy's files as it knew the template's: warm_project) with the
   night's N new logs in the drop folder; `aircap nightly` is timed. Printed per night: the
   stages dvc ran with their seconds (from each "Running stage" line to the next, dvc's own
   work after the command included), the stages it skipped, dvc's whole time and the job's
   time outside dvc.
2. **Parameter change.** A clone with the shipped data (raw/emulated) runs `dvc repro`
   (untimed; with `--seed PROJECT` instead the processed/ of that project, e.g. the lead's
   checkout after `make run`, and the code's own caches filled at the shipped parameters:
   bench_exp_stages.prepare, minutes faster), then `dvc exp run -S fit.knee.rise_fraction=0.06` is timed (a commit whose
   params.yaml has no rise_fraction: `fit.knee.confidence=0.9`, another knee parameter). The
   stages it ran are timed from dvc's output (each from its "Running stage" line to the
   next, dvc's own work between stages included; "dvc start" before the first) so the time
   without the report stage can be read off.
3. **Floor.** One generated log of one hour (with --quick the first night log): its bytes read from disk with O_DIRECT (page cache bypassed
   where the file system allows it, else a plain read, said so) and every zstd chunk
   decompressed (bench_ingest.floor_zstd), on one core, scaled to one log-hour: what any
   reader of the log must pay.

Printed: per kind of night and code the nights, fixed s, marginal s per log-hour, exp-run s (and without the
report stage), the ratios old/HEAD and previous/HEAD, and marginal / floor. The machine's
load is printed at the start, with every run and at the end: a loaded machine inflates every
figure (compare the codes within one run, not across runs). `--quick`: nights of 1 and 2
logs of 0.02 h (the figures then show that it runs, not what a night costs).
"""
from __future__ import annotations

import argparse
import mmap
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_exp_stages import md5s, prepare, run_dvc  # noqa: E402  (one home of the exp-run timing)
from bench_ingest import floor_zstd  # noqa: E402
from bench_nightly import BIN, OLD_COMMIT, ROOT, make_logs, make_project, run_job  # noqa: E402

# the knee parameter the exp run changes: the first one a commit's params.yaml has
EXP_SETTINGS = (("rise_fraction", "0.06"), ("confidence", "0.9"))
EARLIER_NIGHT = "2026-12-13"   # the warm template's night; the timed nights are bench_nightly.NIGHT


def _git(*args: str, cwd: Path = ROOT) -> str:
    return subprocess.run(["git", "-C", str(cwd), *args], check=True, capture_output=True,
                          text=True).stdout.strip()


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def line_fit(x: list[float], y: list[float]) -> tuple[float, float]:
    """(intercept, slope) of the least-squares line y = a + b x. Raises ValueError with fewer
    than two distinct x."""
    if len(set(x)) < 2:
        raise ValueError(f"a line needs two distinct sizes, got {sorted(set(x))}")
    b, a = np.polyfit(np.asarray(x, float), np.asarray(y, float), 1)
    return float(a), float(b)


def floor_per_log_hour(path: Path, hours: float, repeat: int = 3) -> dict:
    """Seconds per log-hour to read `path` from disk (O_DIRECT where possible) and to
    decompress every chunk; best of `repeat`."""
    size = path.stat().st_size
    direct = hasattr(os, "O_DIRECT")
    reads = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        try:
            fd = os.open(path, os.O_RDONLY | (os.O_DIRECT if direct else 0))
        except OSError:
            direct = False
            fd = os.open(path, os.O_RDONLY)
        try:
            buf = mmap.mmap(-1, 1 << 22)          # page-aligned, as O_DIRECT needs
            while True:
                try:
                    n = os.readv(fd, [buf])
                except OSError:                   # O_DIRECT refused here: a plain read
                    direct = False
                    os.close(fd)
                    fd = os.open(path, os.O_RDONLY)
                    continue
                if n <= 0:
                    break
        finally:
            os.close(fd)
        reads.append(time.perf_counter() - t0)
    zs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        floor_zstd(path)
        zs.append(time.perf_counter() - t0)
    read_s, zstd_s = min(reads) / hours, min(zs) / hours
    return {"read_s": read_s, "zstd_s": zstd_s, "total_s": read_s + zstd_s,
            "mb_per_log_hour": size / 2**20 / hours, "direct": direct}


def exp_run(base: Path, commit: str, seed: Path | None = None) -> dict:
    """The state `dvc repro` leaves (untimed: a `dvc repro`, or with `seed` the processed/ of
    that project and this commit's own caches, bench_exp_stages.prepare), then the timed
    `dvc exp run -S fit.knee.<p>=<v>` (bench_exp_stages.run_dvc) in a fresh clone at
    `commit` with the shipped data. Returns wall, the setting, seconds per stage."""
    if base.exists():
        shutil.rmtree(base)
    base.mkdir(parents=True)
    proj = base / "proj"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(proj)], check=True)
    subprocess.run(["git", "-C", str(proj), "checkout", "-q", "--detach", commit], check=True)
    prepare(proj, seed)
    params = (proj / "params.yaml").read_text()
    knee = params.split("\n  knee:", 1)[1] if "\n  knee:" in params else ""
    name, value = next(((n, v) for n, v in EXP_SETTINGS
                        if re.search(rf"^\s+{n}:", knee, re.M)), EXP_SETTINGS[-1])
    setting = f"fit.knee.{name}={value}"
    r = run_dvc(proj, setting)
    shutil.rmtree(base, ignore_errors=True)
    return {"wall_s": r["wall"], "setting": setting,
            "stages": {k: w for k, (w, _) in r["times"].items()}}


#: md5 of every file under processed/fit, processed/validation, processed/trends after each
#: night, per (kind, size) and code (bench_exp_stages.md5s; the report quotes the commit)
OUTPUTS: dict[tuple[str, int], dict[str, dict[str, str]]] = {}


def same_outputs() -> None:
    """Print, per night, whether every code wrote the same bytes as HEAD."""
    for (kind, size), per in sorted(OUTPUTS.items()):
        if "HEAD" not in per or len(per) < 2:
            continue
        for name, m in per.items():
            if name == "HEAD":
                continue
            h = per["HEAD"]
            diff = sorted(k for k in set(m) | set(h) if m.get(k) != h.get(k))
            print(f"outputs {kind} {size} log(s) {name} vs HEAD: {len(h) - len(diff)} of "
                  f"{len(set(m) | set(h))} files byte-identical"
                  + (": differ " + ", ".join(diff) if diff else ""))


def ratio(a: float, b: float) -> str:
    # a line whose slope is not positive says the load changed under the run, not the code
    return f"{a / b:.2f}x" if a > 0 and b > 0 else "n/a (a figure <= 0: the load changed)"


def night_line(kind: str, size: int, name: str, commit: str, res: dict) -> str:
    """One night: wall, the report stage, dvc's whole time and the job's time outside it,
    which stages ran (seconds each: from its "Running stage" line to the next) and which dvc
    skipped."""
    st = res.get("stages") or {}
    out = (f"  {kind} night {size:3d} log(s) {name:8s} {commit[:9]}: {res['wall_s']:6.1f} s"
           f" (report stage {res['report_s']:.1f} s, dvc {res['dvc_s']:.1f} s, outside dvc "
           f"{res['wall_s'] - res['dvc_s']:.1f} s), load {load()}")
    if st:
        out += " | ran " + ", ".join(f"{k} {st[k]:.1f}" for k in res.get("stages_run", st) if k in st)
    if res.get("stages_skipped"):
        out += " | skipped " + ", ".join(res["stages_skipped"])
    return out


def nights_cold(codes, sizes, logs, args, walls) -> None:
    """Cold nights: a fresh clone per night, every cache empty, so every stage runs
    (simulate included) and every calibration is computed."""
    for i, size in enumerate(sizes):
        for r in range(args.repeat):
            order = codes if (i + r) % 2 == 0 else codes[::-1]
            for name, commit in order:
                proj, drop = make_project(work_run(args), logs[:size], args.workers, False,
                                          True, commit)
                res = run_job(proj, drop, args.workers)
                walls[name][size].append(res["wall_s"])
                OUTPUTS.setdefault(("cold", size), {})[name] = md5s(proj)
                print(night_line("cold", size, name, commit, res), flush=True)


def work_run(args) -> Path:
    return args.work / "run"


def warm_template(base: Path, commit: str, earlier: list[Path], workers: int) -> dict:
    """The project as the night before left it (untimed): a fresh clone at `commit` whose
    first night (EARLIER_NIGHT) took in `earlier` and the shipped step run. It keeps
    everything a lab's project keeps from night to night: raw/nightly/<that night>/, dvc.lock,
    DVC's cache and run cache (.dvc/cache), processed/ (the simulator's outputs under
    processed/sim, every stage's outputs, the code's caches processed/cache/*, the history),
    reports/, and numba's compiled kernels (__pycache__ in the clone's pipeline/)."""
    proj, drop = make_project(base, earlier, workers, False, True, commit)
    return run_job(proj, drop, workers, night=EARLIER_NIGHT)


def warm_project(template: Path, run: Path, logs: list[Path]) -> tuple[Path, Path]:
    """A copy of the warm template (cp -a: hard links inside it kept, reflinks where the file
    system has them) with `logs` in a fresh drop folder; returns (project, drop).

    DVC keeps the hashes it computed in a state database keyed by absolute path, inode,
    mtime and size (site_cache_dir, /var/tmp/dvc/repo/<hash of the project path>): a copy has
    other paths and inodes, so its first `dvc repro` would hash every dependency and output
    again, which a lab's project that stays where it is never does. So `dvc status` runs in
    the copy first (untimed): it hashes them once into the state, as the night before left
    it for the template."""
    if run.exists():
        shutil.rmtree(run)
    run.mkdir(parents=True)
    subprocess.run(["cp", "-a", "--reflink=auto", str(template / "proj"), str(run)],
                   check=True)
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
               PYTHONPATH=str(run / "proj"))
    subprocess.run([str(BIN / "dvc"), "status", "-q"], cwd=run / "proj", env=env,
                   capture_output=True, check=False)
    drop = run / "drop"
    drop.mkdir()
    old = time.time() - 7200
    for p in logs:
        os.link(p, drop / p.name)
        os.utime(drop / p.name, (old, old))
    return run / "proj", drop


def nights_warm(codes, sizes, logs, earlier, args, work, walls) -> None:
    """Warm nights (the steady state of a lab's nightly job): per code one template that has
    run the night before (warm_template, untimed), copied for each night; the night's new
    logs dropped in, `aircap nightly` timed."""
    templates = {}
    for name, commit in codes:
        t0 = time.perf_counter()
        res = warm_template(work / f"warm-{name}", commit, earlier, args.workers)
        templates[name] = work / f"warm-{name}"
        print(f"  warm template {name:8s} {commit[:9]}: the night before ({len(earlier)} log(s)"
              f" + the step run) in {time.perf_counter() - t0:.1f} s (untimed), load {load()}",
              flush=True)
    for i, size in enumerate(sizes):
        for r in range(args.repeat):
            order = codes if (i + r) % 2 == 0 else codes[::-1]
            for name, commit in order:
                proj, drop = warm_project(templates[name], work_run(args), logs[:size])
                res = run_job(proj, drop, args.workers)
                walls[name][size].append(res["wall_s"])
                OUTPUTS.setdefault(("warm", size), {})[name] = md5s(proj)
                print(night_line("warm", size, name, commit, res), flush=True)
    for name in templates:
        shutil.rmtree(templates[name], ignore_errors=True)


def figures(kind, codes, sizes, walls, hours, floor, exps) -> dict:
    """Print the table of one kind of night; returns {code: (fixed, marginal, exp, exp-report)}."""
    print()
    print(f"{kind} nights")
    print(f"{'code':9s} {'commit':9s} " + " ".join(f"{f'{s} log(s)':>10s}" for s in sizes)
          + f" {'fixed s':>8s} {'s/log-h':>8s} {'x floor':>8s} {'exp s':>7s} {'exp-report':>10s}")
    fig = {}
    for name, commit in codes:
        med = {s: statistics.median(walls[name][s]) for s in sizes}
        if len(sizes) > 1:
            fixed, marginal = line_fit([s * hours for s in sizes], [med[s] for s in sizes])
        else:    # one night size: its wall time, no line to split it into fixed and marginal
            fixed, marginal = float("nan"), float("nan")
        e = exps.get(name)
        exp_s = e["wall_s"] if e else float("nan")
        exp_nr = exp_s - e["stages"].get("report", 0.0) if e else float("nan")
        fig[name] = (fixed, marginal, exp_s, exp_nr)
        print(f"{name:9s} {commit[:9]:9s} " + " ".join(f"{med[s]:10.1f}" for s in sizes)
              + f" {fixed:8.1f} {marginal:8.2f} {marginal / floor['total_s']:8.1f} "
                f"{exp_s:7.1f} {exp_nr:10.1f}")
    return fig


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", default=OLD_COMMIT)
    ap.add_argument("--previous", default=None,
                    help="default: git merge-base HEAD main (the main this branch started from)")
    ap.add_argument("--logs", default="1,5,10", help="night sizes in logs (default %(default)s)")
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--rate-hz", type=float, default=1000.0)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--workers", type=int, default=0,
                    help="nightly.prewarm_workers of the timed jobs (default %(default)s, the "
                         "shipped params.yaml's: the DVC ingest stage reads the new logs itself; "
                         "sessions 1-12 timed 2, which adds a worker pool's start to every night)")
    ap.add_argument("--no-exp", action="store_true", help="leave the dvc exp run out")
    ap.add_argument("--exp-only", action="store_true",
                    help="only the dvc exp runs (part 2): no nights, no floor")
    ap.add_argument("--only", default="old,previous,HEAD",
                    help="the codes to run, of old, previous, HEAD (default: %(default)s)")
    ap.add_argument("--seed", type=Path, default=None,
                    help="exp runs start from this project's processed/ (a dvc repro of the "
                         "shipped data, e.g. the lead's checkout) and each code's own caches "
                         "instead of a dvc repro per code (codes whose ingest and kinematics "
                         "outputs are the seed's)")
    ap.add_argument("--dir", type=Path, default=None,
                    help="work folder (default: a temporary folder under /tmp, removed)")
    ap.add_argument("--nights", default="cold,warm",
                    help="kinds of night, of cold (a fresh clone per night) and warm (a copy "
                         "of a project that ran the night before): default %(default)s")
    ap.add_argument("--quick", action="store_true",
                    help="nights of 1 and 2 logs of 0.02 h (shows that it runs)")
    args = ap.parse_args(argv)
    if args.quick:
        args.logs, args.hours = "1,2", 0.02
    sizes = sorted({int(s) for s in args.logs.split(",")})
    kinds = [k for k in ("cold", "warm") if k in args.nights.split(",")]
    if not kinds or set(args.nights.split(",")) - {"cold", "warm"}:
        raise SystemExit(f"--nights: kinds are cold, warm (got {args.nights})")
    previous = args.previous or _git("merge-base", "HEAD", "main")
    codes = [("old", _git("rev-parse", "--verify", f"{args.old}^{{commit}}")),
             ("previous", _git("rev-parse", "--verify", f"{previous}^{{commit}}")),
             ("HEAD", _git("rev-parse", "HEAD"))]
    wanted = set(args.only.split(","))
    if not wanted <= {"old", "previous", "HEAD"}:
        raise SystemExit(f"--only: codes are old, previous, HEAD (got {args.only})")
    codes = [c for c in codes if c[0] in wanted]
    work = args.dir or Path(tempfile.mkdtemp(prefix="aircap-bench-night-cost-"))
    args.work = work
    print(f"aircap night cost: nights of {sizes} SYNTHETIC logs x {args.hours:g} h at "
          f"{args.rate_hz:g} Hz, whole pipeline; "
          + ", ".join(f"{n} {c[:9]}" for n, c in codes)
          + f"; {os.cpu_count()} cores, load {load()}; work folder {work}", flush=True)
    if _git("status", "--porcelain", "--untracked-files=no"):
        print("  note: uncommitted changes in this checkout are not measured (HEAD is cloned)",
              flush=True)
    if args.exp_only:
        for name, commit in codes:
            e = exp_run(work / "exp", commit, args.seed)
            print(f"  exp run {name:8s} {commit[:9]}: {e['wall_s']:.1f} s "
                  f"(-S {e['setting']}), load {load()} | "
                  + ", ".join(f"{k} {v:.1f}" for k, v in e["stages"].items()), flush=True)
        if args.dir is None:
            shutil.rmtree(work, ignore_errors=True)
        return 0
    t0 = time.perf_counter()
    # the warm template's night before takes the last log; the timed nights the first ones
    logs = make_logs(work / "generated", max(sizes) + 1, args.hours, args.rate_hz)
    logs, earlier = logs[:max(sizes)], logs[max(sizes):]
    print(f"logs ready in {time.perf_counter() - t0:.0f} s (not part of the timings)", flush=True)
    # the floor on a whole log-hour (a short log's fixed costs would inflate it), unless quick
    floor_hours = args.hours if args.quick else 1.0
    floor_log = logs[0] if floor_hours == args.hours else make_logs(
        work / "floor", 1, floor_hours, args.rate_hz)[0]
    floor = floor_per_log_hour(floor_log, floor_hours)
    print(f"floor per log-hour: read {floor['read_s']:.3f} s "
          f"({'O_DIRECT' if floor['direct'] else 'page cache, O_DIRECT refused'}, "
          f"{floor['mb_per_log_hour']:.1f} MiB) + zstd {floor['zstd_s']:.3f} s = "
          f"{floor['total_s']:.3f} s", flush=True)

    exps = {}
    if not args.no_exp:
        for name, commit in codes:
            exps[name] = exp_run(work / "exp", commit, args.seed)
            e = exps[name]
            print(f"  exp run {name:8s} {commit[:9]}: {e['wall_s']:.1f} s "
                  f"(-S {e['setting']}), load {load()} | "
                  + ", ".join(f"{k} {v:.1f}" for k, v in e["stages"].items()), flush=True)

    walls: dict[str, dict[str, dict[int, list[float]]]] = {
        kind: {n: {s: [] for s in sizes} for n, _ in codes} for kind in kinds}
    if "cold" in kinds:
        nights_cold(codes, sizes, logs, args, walls["cold"])
    if "warm" in kinds:
        nights_warm(codes, sizes, logs, earlier, args, work, walls["warm"])
    shutil.rmtree(work / "run", ignore_errors=True)

    fig = {kind: figures(kind, codes, sizes, walls[kind], args.hours, floor, exps)
           for kind in kinds}
    print(f"floor     (read + zstd of a log-hour, one core)  {floor['total_s']:.3f} s per log-hour")
    for kind in kinds:
        for base in [b for b in ("old", "previous") if b in fig[kind] and "HEAD" in fig[kind]]:
            f, h = fig[kind][base], fig[kind]["HEAD"]
            print(f"{kind} {base}/HEAD: fixed {ratio(f[0], h[0])}, marginal "
                  f"{ratio(f[1], h[1])}, exp run {ratio(f[2], h[2])}")
    same_outputs()
    print(f"targets (issue 29): fixed <= 20 s, marginal <= 0.8 s per log-hour, exp run <= 15 s; "
          f"load at the end {load()}")
    if args.dir is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
