"""Kill loop (issue 24): real nights killed with SIGKILL at seeded random moments, then one
clean night that must find every log exactly once, with dvc.lock whole and dvc up to date.

    .venv/bin/python bench/kill_loop.py [--kills 12] [--seed 24] [--max-delay 60]
                                        [--dir /tmp/aircap-kill-loop]

A clone of this repository at HEAD (its own dvc.yaml, params.yaml and pipeline/, imported
through PYTHONPATH; this checkout's virtual environment) is the project: every stage runs,
simulator, validate and report included. Before each night two new SYNTHETIC logs (emulated
PLC CSVs relabelled as rig emu-kl with their own run_ids) are put in the drop folder; the
job (`aircap nightly`) is started and sent SIGKILL after a delay drawn from
U(1, max_delay) s (a job that ends first is simply not killed). After each kill the script
records whether dvc.lock was left in a form DVC cannot load (pipeline.nightly.guard). Then a
last night runs without a kill and is checked:

- exit status 0 (1 if only the shipped raw/emulated rejects are new); every dropped log is in raw/nightly/ and in the inventory exactly once
  (by sha256), each `ok`; the drop folder is empty; the ledger lists each log once;
- dvc.lock loads (guard.lock_problem) and `dvc status` reports nothing to run;
- every repair a job made (history/repairs.json) is listed; no visible partial file.

Prints one line per kill and a summary; writes DIR/result.json. Labelled SYNTHETIC: the logs
are emulated.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
EMU = ROOT / "raw" / "emulated"
LEVELS = ("0", "0.5", "1", "1.5", "2", "2.5", "3", "3.5", "4")
NIGHT = "2026-12-21"


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def relabel(src: Path, dst: Path, n: int) -> Path:
    """An emulated PLC CSV as a new run of rig emu-kl (header rewritten), mtime an hour ago."""
    out = []
    for line in src.read_text(encoding="utf-8").splitlines(keepends=True):
        if line.startswith("# rig_id="):
            line = "# rig_id=emu-kl\n"
        elif line.startswith("# run_id="):
            line = f"# run_id=emu-kl_{n:04d}_{line.split('_', 2)[2].strip()}\n"
        out.append(line)
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text("".join(out), encoding="utf-8")
    old = time.time() - 3600
    os.utime(dst, (old, old))
    return dst


def drop_logs(drop: Path, start: int, count: int) -> dict[str, str]:
    """`count` new logs into the drop folder; returns {sha256: name}."""
    made = {}
    for n in range(start, start + count):
        lv = LEVELS[n % len(LEVELS)]
        src = EMU / f"emu-01_20261212T{322 + 2 * LEVELS.index(lv):04d}_step_ps5_pr{lv}.csv"
        p = relabel(src, drop / f"kl{n:04d}_step_ps5_pr{lv}.csv", n)
        made[sha256(p)] = p.name
    return made


def env_for(proj: Path) -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(proj),
                PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")


def start_job(proj: Path, drop: Path, log) -> subprocess.Popen:
    cmd = [str(BIN / "python"), "-m", "pipeline", "nightly", "--drop", str(drop),
           "--project", str(proj), "--night", NIGHT, "--progress", "lines"]
    return subprocess.Popen(cmd, cwd=proj, env=env_for(proj), stdout=log,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=12)
    ap.add_argument("--seed", type=int, default=24)
    ap.add_argument("--max-delay", type=float, default=60.0)
    ap.add_argument("--per-night", type=int, default=2, help="new logs before each night")
    ap.add_argument("--cut-lock", type=int, default=0, metavar="N",
                    help="after N of the kills (seeded choice) also cut dvc.lock where DVC "
                         "cannot load it, as a dvc killed in its in-place write does "
                         "(issue 24 saw it once in 15 kills): the repair is then exercised")
    ap.add_argument("--dir", default="/tmp/aircap-kill-loop")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from pipeline.nightly.guard import lock_problem

    base = Path(args.dir)
    if base.exists():
        shutil.rmtree(base)
    base.mkdir(parents=True)
    proj, drop = base / "proj", base / "drop"
    drop.mkdir()
    subprocess.run(["git", "clone", "-q", str(ROOT), str(proj)], check=True)
    head = subprocess.run(["git", "-C", str(proj), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True, check=True).stdout.strip()
    rng = random.Random(args.seed)
    cut_after = set(rng.sample(range(args.kills), min(args.cut_lock, args.kills)))
    dropped: dict[str, str] = {}
    kills = []
    n_logs = 0
    t_all = time.monotonic()
    print(f"kill loop at {head}: {args.kills} kills, seed {args.seed}, delays U(1, "
          f"{args.max_delay:g}) s, project {proj}", flush=True)
    for i in range(args.kills):
        dropped.update(drop_logs(drop, n_logs, args.per_night))
        n_logs += args.per_night
        delay = rng.uniform(1.0, args.max_delay)
        with open(base / f"night-{i:02d}.log", "w") as log:
            t0 = time.monotonic()
            proc = start_job(proj, drop, log)
            try:
                proc.wait(timeout=delay)
                killed = False
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                killed = True
        took = time.monotonic() - t0
        time.sleep(0.5)   # dvc got SIGTERM from the kernel (pdeathsig): let it die
        lock = proj / "dvc.lock"
        problem = lock_problem(lock.read_bytes()) if lock.exists() else "absent"
        cut = None
        if i in cut_after and lock.exists() and not problem:
            data = lock.read_bytes()
            cut = rng.randrange(len(data))
            while not lock_problem(data[:cut]):      # a few tries: most cuts are refused
                cut = rng.randrange(len(data))
            lock.write_bytes(data[:cut])
        kills.append({"i": i, "delay_s": round(delay, 2), "killed": killed,
                      "exit": proc.returncode, "seconds": round(took, 1),
                      "dvc_lock_after": problem or "ok",
                      "dvc_lock_bytes": lock.stat().st_size if lock.exists() else 0,
                      "cut_to_bytes": cut})
        print(f"night {i:2d}: {'SIGKILL at' if killed else 'ended before'} {delay:5.1f} s "
              f"(exit {proc.returncode}); dvc.lock after: {problem or 'loads'}"
              + (f"; then cut to {cut} bytes" if cut is not None else ""), flush=True)

    # the clean night
    with open(base / "night-clean.log", "w") as log:
        t0 = time.monotonic()
        proc = start_job(proj, drop, log)
        rc = proc.wait(timeout=3600)
        clean_s = time.monotonic() - t0
    import pandas as pd

    summary = json.loads((proj / "reports/nightly.json").read_text())
    inv = pd.read_csv(proj / "processed/ingest/inventory.csv", dtype=str,
                      keep_default_na=False)
    ledger = json.loads((proj / "processed/history/ledger.json").read_text())
    raw_shas = [sha256(p) for p in (proj / "raw/nightly").rglob("*.csv")]
    checks = {
        # 0, or 1 when no earlier night finished: the shipped raw/emulated holds a rejected
        # and a recovered log on purpose, reported as new by the first night that finishes
        "exit_status_ok": rc == 0 or (rc == 1 and all(
            f["file"].startswith("raw/emulated/") for f in summary["files"]
            if f["status"] != "ok")),
        "drop_folder_empty": not any(drop.rglob("*")),
        "each_log_once_in_raw": sorted(raw_shas) == sorted(dropped),
        "each_log_once_in_inventory": all(int((inv["sha256"] == s).sum()) == 1
                                          for s in dropped),
        "each_log_ok": all(set(inv.loc[inv["sha256"] == s, "status"]) == {"ok"}
                           for s in dropped),
        "each_log_once_in_ledger": all(s in ledger for s in dropped)
        and len({ledger[s]["file"] for s in dropped}) == len(dropped),
        "dvc_lock_loads": not lock_problem((proj / "dvc.lock").read_bytes()),
    }
    status = subprocess.run([str(BIN / "dvc"), "status"], cwd=proj, env=env_for(proj),
                            capture_output=True, text=True)
    checks["dvc_status_up_to_date"] = (status.returncode == 0
                                       and "up to date" in status.stdout)
    partial = [str(p) for top in ("processed", "reports") for p in (proj / top).rglob(".*.tmp")]
    checks["no_temporary_files_left"] = not partial
    n_broken = sum(k["dvc_lock_after"] != "ok" or k["cut_to_bytes"] is not None for k in kills)
    rep_path = proj / "processed/history/repairs.json"
    all_repairs = json.loads(rep_path.read_text()) if rep_path.exists() else []
    lock_repairs = [r for r in all_repairs if r["file"] == "dvc.lock"]
    # each broken lock is repaired by the next job that gets as far as the check (a job
    # killed before it leaves it to the one after), and every repair is in a finished
    # night's nightly.json (all marked reported once the clean night finished)
    checks["broken_locks_repaired_and_reported"] = (
        (len(lock_repairs) >= 1 if n_broken else not lock_repairs)
        and len(lock_repairs) <= n_broken and all(r.get("reported") for r in all_repairs))
    repairs = json.loads((proj / "processed/history/repairs.json").read_text()) \
        if (proj / "processed/history/repairs.json").exists() else []
    result = {"head": head, "seed": args.seed, "kills": kills, "n_lock_broken": n_broken,
              "n_killed": sum(k["killed"] for k in kills), "logs": len(dropped),
              "dvc_lock_left_broken": sum(k["dvc_lock_after"] != "ok" for k in kills),
              "repairs": repairs, "clean_night": {"exit": rc, "seconds": round(clean_s, 1),
                                                 "status": summary["status"],
                                                 "counts": summary["counts"],
                                                 "repaired": summary.get("repaired", [])},
              "checks": checks, "all_passed": all(checks.values()),
              "wall_s": round(time.monotonic() - t_all, 1),
              "load_avg": os.getloadavg()}
    (base / "result.json").write_text(json.dumps(result, indent=1))
    print(f"\n{result['n_killed']} of {args.kills} nights killed; dvc.lock left in a form dvc "
          f"cannot load after {result['dvc_lock_left_broken']} kill(s), cut on purpose after "
          f"{sum(k['cut_to_bytes'] is not None for k in kills)} (a lock already broken is not "
          f"cut again); {len(repairs)} repair(s) by the next jobs")
    print(f"clean night: exit {rc} in {clean_s:.0f} s, {summary['counts']}")
    for name, ok in checks.items():
        print(f"  {'PASS' if ok else 'FAIL'} {name}")
    print(f"wall {result['wall_s']:.0f} s; result: {base / 'result.json'}")
    return 0 if result["all_passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
