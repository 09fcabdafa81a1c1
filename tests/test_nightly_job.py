"""`aircap nightly` end to end in a small DVC project: nights, only-what-changed, the lock,
and real runs killed (SIGTERM, SIGKILL) at several points, then completed by the next run.

The project is tiny on purpose (7 short SYNTHETIC CSV logs relabelled as rig emu-n1, an
ingest and a fit stage), so every run takes seconds.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest

from pipeline.nightly.lock import JobLock

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
EMU = ROOT / "raw" / "emulated"
NIGHT = "2026-12-20"
# each stage imports only its own module (`aircap` builds every command's parser first,
# which imports the whole package: seconds per stage on a busy 2-core machine)
STAGE = ("python -c 'import argparse, importlib, sys; m = importlib.import_module("
         "\"pipeline.stages.\" + sys.argv[1]); p = argparse.ArgumentParser(); "
         "m.add_arguments(p); sys.exit(m.run(p.parse_args(sys.argv[2:])))'")
DVC_YAML = f"""stages:
  ingest:
    cmd: {STAGE} ingest raw --out processed/ingest --cache processed/cache/ingest --exit-zero
    deps: [raw]
    params: [ingest]
    outs:
      - processed/ingest
      - processed/cache/ingest:
          persist: true
          cache: false
  fit:
    cmd: {STAGE} fit processed/ingest --out processed/fit --exit-zero
    deps: [processed/ingest]
    params: [fit]
    outs: [processed/fit]
"""
LEVELS = ("0", "0.5", "1", "1.5", "2", "2.5")


def relabel(src: Path, dst: Path, rig_id: str, stamp: str) -> Path:
    """Copy an emulated PLC CSV under a new rig and run_id (header lines rewritten)."""
    out = []
    for line in src.read_text(encoding="utf-8").splitlines(keepends=True):
        if line.startswith("# rig_id="):
            line = f"# rig_id={rig_id}\n"
        elif line.startswith("# run_id="):
            old = line.split("=", 1)[1].strip()
            line = f"# run_id={rig_id}_{stamp}_{old.split('_', 2)[2]}\n"
        elif line.startswith("# started_at="):
            line = f"# started_at={NIGHT}T22:00:00+00:00\n"
        out.append(line)
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text("".join(out), encoding="utf-8")
    old_s = time.time() - 3600
    os.utime(dst, (old_s, old_s))
    return dst


def make_project(base: Path, *, dvc: bool = True) -> tuple[Path, Path]:
    proj, drop = base / "proj", base / "drop"
    (proj / "raw").mkdir(parents=True)
    (proj / "raw" / ".gitkeep").write_text("")
    (proj / "dvc.yaml").write_text(DVC_YAML)
    text = (ROOT / "params.yaml").read_text()
    text = text.replace("prewarm_workers: 2 ", "prewarm_workers: 0 ")   # on where tested
    text = text.replace("null_draws: 999 ", "null_draws: 99 ")          # a faster knee test
    assert "prewarm_workers: 0 " in text and "null_draws: 99 " in text
    (proj / "params.yaml").write_text(text)
    if dvc:
        subprocess.run([str(BIN / "dvc"), "init", "--no-scm", "-q"], cwd=proj, check=True)
    for lv in LEVELS:
        relabel(EMU / f"emu-01_20261212T{322 + 2 * LEVELS.index(lv):04d}_step_ps5_pr{lv}.csv",
                drop / f"n1_step_ps5_pr{lv}.csv", "emu-n1", "20261220T2200")
    relabel(EMU / "emu-01_20261212T0400_cyclic_atmosphere_unknown-unit.csv",
            drop / "n1_bad_unit.csv", "emu-n1", "20261220T2300")
    return proj, drop


def nightly(proj: Path, drop: Path, *extra: str, wait: bool = True, cli: bool = False):
    """Run the job: through `aircap nightly` (cli=True) or the same module loaded alone."""
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    args = ["--drop", str(drop), "--project", str(proj), "--night", NIGHT,
            "--progress", "lines", *extra]
    if cli:
        cmd = [str(BIN / "aircap"), "nightly", *args]
    else:
        cmd = [sys.executable, "-c",
               "import argparse, sys; from pipeline.stages import nightly as m; "
               "p = argparse.ArgumentParser(); m.add_arguments(p); "
               "from pipeline.cli import EXIT_FAILED\n"
               "try:\n    sys.exit(m.run(p.parse_args(sys.argv[1:])))\n"
               "except KeyboardInterrupt:\n"
               "    print('aircap nightly: interrupted', file=sys.stderr); sys.exit(2)",
               *args]
    if not wait:
        return subprocess.Popen(cmd, cwd=proj, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
    return subprocess.run(cmd, cwd=proj, env=env, capture_output=True, text=True, timeout=120)


def results(proj: Path) -> dict:
    """What a night produced, without timings and without what this job itself moved."""
    out = {}
    for rel in ("processed/ingest/inventory.csv", "processed/fit/steps.csv",
                "processed/fit/knee.csv", "processed/history/trends.csv"):
        out[rel] = (proj / rel).read_text()
    out["runs"] = sorted(p.name for p in (proj / "processed/ingest/runs").iterdir())
    s = json.loads((proj / "reports/nightly.json").read_text())
    out["counts"] = {k: v for k, v in s["counts"].items() if k != "taken_in"}
    out["files"] = s["files"]
    out["exit_status"] = s["exit_status"]
    out["raw"] = sorted(str(p.relative_to(proj)) for p in (proj / "raw").rglob("*.csv"))
    return out


def assert_no_partial_files(proj: Path) -> None:
    """Every visible file under processed/ and reports/ is complete (parses whole)."""
    for top in ("processed", "reports"):
        for p in (proj / top).rglob("*"):
            if not p.is_file() or any(part.startswith(".") for part in p.relative_to(proj).parts):
                continue
            if p.suffix == ".csv":
                pd.read_csv(p)
            elif p.suffix == ".parquet":
                pq.read_table(p)
            elif p.suffix == ".json":
                json.loads(p.read_text())


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    proj, drop = make_project(tmp_path_factory.mktemp("ref"))
    done = nightly(proj, drop, cli=True)
    return proj, drop, done, results(proj)


def test_first_night_takes_in_analyses_and_reports(reference):
    proj, drop, done, _ = reference
    assert done.returncode == 1, done.stderr            # the bad-unit file is rejected
    s = json.loads((proj / "reports/nightly.json").read_text())
    assert s["counts"]["taken_in"] == 7 and s["counts"]["new"] == 7
    assert s["counts"]["analysed"] == 6 and s["counts"]["rejected"] == 1
    assert s["status"] == "partial" and s["exit_status"] == 1
    bad = [f for f in s["files"] if f["status"] == "rejected"]
    assert len(bad) == 1 and "unknown unit [psig]" in bad[0]["reason"]
    assert all(f["synthetic"] for f in s["files"] if f["status"] == "ok")
    assert s["dvc"]["stages_run"] == ["ingest", "fit"] and s["dvc"]["returncode"] == 0
    st = s["dvc"]["stage_seconds"]          # where the night went, stage by stage
    assert sorted(st) == ["fit", "ingest"] and all(0 < v <= s["dvc"]["seconds"] for v in st.values())
    assert list(drop.iterdir()) == []
    assert len(list((proj / "raw/nightly" / NIGHT).glob("*.csv"))) == 7
    trends = pd.read_csv(proj / "processed/history/trends.csv")
    tau = trends[(trends["quantity"] == "tau_c_p0_s") & (trends["rig_id"] == "emu-n1")]
    steps = pd.read_csv(proj / "processed/fit/steps.csv")
    p0 = steps[(steps["p_r0_gauge_pa"] == 0) & (steps["status"] == "ok")]
    assert len(tau) == 1 and tau["night"].item() == NIGHT
    assert tau["value"].item() == pytest.approx(p0["tau_c_s"].median(), rel=1e-12)
    assert "aircap nightly: intake: 7/7" in done.stderr and "dvc repro (stages): 2/2" in \
        done.stderr
    # the DVC-stage form computes the same trends from processed/ alone
    only = nightly(proj, drop, "--trends-only", "--out", str(proj / "processed/trends"))
    assert only.returncode == 0, only.stderr
    assert (proj / "processed/trends/trends.csv").read_bytes() == \
        (proj / "processed/history/trends.csv").read_bytes()
    # a second job while none runs and nothing is new: dvc skips every stage, exit 0
    again = nightly(proj, drop)
    assert again.returncode == 0, again.stderr
    s2 = json.loads((proj / "reports/nightly.json").read_text())
    assert s2["counts"]["new"] == 0 and s2["dvc"]["stages_run"] == []
    assert s2["dvc"]["stage_seconds"] == {}
    assert s2["counts"]["runs_total"] == 6


def _reference_plus_one_new_log(reference, tmp_path) -> tuple[Path, Path]:
    """A copy of the reference project after its first night, and a drop folder holding one
    new log."""
    proj = tmp_path / "proj"
    shutil.copytree(reference[0], proj, symlinks=True)
    drop = tmp_path / "drop"
    drop.mkdir()
    relabel(EMU / "emu-01_20261212T0334_step_ps5_pr3.csv", drop / "n1_step_ps5_pr3.csv",
            "emu-n1", "20261221T2200")
    return proj, drop


def test_the_nights_trends_read_the_knee_curves_the_stages_fitted(reference, tmp_path):
    """The job's own trend table (processed/history/trends.csv) asks the stages' knee folder
    (cache_root/knee) for its curves: once the trends stage has fitted them there, the job
    fits none again (it imports neither lmfit nor scipy.stats, ~2-4 s of a night outside
    dvc) and writes the same bytes as without the folder."""
    proj = tmp_path / "proj"
    shutil.copytree(reference[0], proj, symlinks=True)
    without = (proj / "processed/history/trends.csv").read_bytes()   # no knee folder: fitted
    assert not (proj / "processed/cache/knee").exists()
    only = nightly(proj, reference[1], "--trends-only", "--out", str(tmp_path / "t"),
                   "--knee-cache", str(proj / "processed/cache/knee"))
    assert only.returncode == 0, only.stderr
    assert any((proj / "processed/cache/knee").rglob("*.pkl"))
    probe = ("import json, sys\n"
             "from pipeline.nightly.job import run_night\n"
             "from pipeline.params import load_params\n"
             "res = run_night(sys.argv[1], sys.argv[2], load_params(sys.argv[1] + '/params.yaml'),"
             " night=sys.argv[3], run_dvc=False)\n"
             "print(json.dumps([res.exit_status, sorted(m for m in ('lmfit', 'scipy.stats')"
             " if m in sys.modules)]))\n")
    out = subprocess.run([sys.executable, "-c", probe, str(proj), str(reference[1]), NIGHT],
                         capture_output=True, text=True, check=True, cwd=proj).stdout
    assert json.loads(out.strip().splitlines()[-1]) == [0, []]
    assert (proj / "processed/history/trends.csv").read_bytes() == without


def test_one_new_file_is_read_once_in_the_warm_up(reference, tmp_path):
    proj, drop = _reference_plus_one_new_log(reference, tmp_path)
    done = nightly(proj, drop, "--set", "nightly.prewarm_workers=1")
    assert done.returncode == 0, done.stderr
    s = json.loads((proj / "reports/nightly.json").read_text())
    log = (proj / s["dvc"]["log"]).read_text()
    why = f"{done.stderr}\n--- dvc log ---\n{log}\n--- summary ---\n{s}"
    assert s["counts"]["new"] == 1 and s["files"][0]["run_id"].endswith("step_ps5_pr3"), why
    assert s["files"][0]["fitted"] is True, why
    assert "aircap ingest: 8 file(s): 7 ok, 0 recovered, 1 rejected; 8 from cache" in log, why
    assert "warm-up (ingest cache): 1/1 n1_step_ps5_pr3.csv ok" in done.stderr, why


def test_a_good_night_prunes_what_the_stages_that_ran_did_not_use(reference, tmp_path):
    proj, drop = _reference_plus_one_new_log(reference, tmp_path)
    long_ago = time.time() - 60 * 86400
    entries = proj / "processed/cache/ingest/entries"
    current = sorted(p.name for p in entries.iterdir())
    stale = [entries / ("0" * 64 + "-" + "f" * 24 + ext) for ext in (".json", ".parquet")]
    idle = proj / "processed/cache/kinematics" / "ab" / "ab-old.summary.json"
    idle.parent.mkdir(parents=True)
    for p in stale + [idle]:
        p.write_text("{}")
    for p in list(entries.iterdir()) + [idle]:   # everything looks 60 days unused
        os.utime(p, (long_ago, long_ago))
    done = nightly(proj, drop)
    assert done.returncode == 0, done.stderr
    s = json.loads((proj / "reports/nightly.json").read_text())
    assert s["dvc"]["stages_run"] == ["ingest", "fit"], s["dvc"]
    assert s["cache_pruned"]["entries"] == 1 and s["cache_pruned"]["files"] == 2, s
    left = sorted(p.name for p in entries.iterdir())
    assert not any(p.exists() for p in stale)
    assert set(current) <= set(left) and len(left) == len(current) + 2   # + the new file's
    assert idle.exists()            # no kinematics stage ran: its cache is left alone
    assert "cache: removed 1 entr(y/ies) not used for 30 days" in done.stderr


def test_second_job_exits_2_without_touching_anything(tmp_path):
    proj, drop = make_project(tmp_path, dvc=False)
    before = sorted(p.name for p in drop.iterdir())
    with JobLock(proj / ".aircap-nightly.lock"):
        done = nightly(proj, drop)
    assert done.returncode == 2
    assert "error: another aircap nightly is running (pid" in done.stderr
    assert sorted(p.name for p in drop.iterdir()) == before
    assert not (proj / "reports").exists() and not (proj / "processed").exists()
    assert not (proj / "raw" / "nightly").exists()


def test_missing_drop_folder_exits_2(tmp_path):
    proj, _ = make_project(tmp_path, dvc=False)
    done = nightly(proj, tmp_path / "nowhere", "--no-dvc")
    assert done.returncode == 2
    assert "cannot read the drop folder" in done.stderr
    assert json.loads((proj / "reports/nightly.json").read_text())["status"] == "failed"


def _wait_for(pred, timeout_s=60.0):
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError("kill point never reached")
        time.sleep(0.02)


def _child_running(proj: Path) -> bool:
    try:
        return json.loads((proj / ".aircap-nightly.lock").read_text()).get("child_pgid") \
            is not None
    except (OSError, ValueError):
        return False


def _kill_at(proj: Path, drop: Path, sig: int, point: str, *extra: str) -> str:
    proc = nightly(proj, drop, *extra, wait=False)
    if point == "warm-up":
        _wait_for(lambda: (proj / "raw/nightly" / NIGHT).is_dir() and not any(drop.iterdir()))
        time.sleep(0.3)
    elif point == "ingest":
        _wait_for(lambda: _child_running(proj))
        time.sleep(0.5)
    else:
        _wait_for(lambda: (proj / "processed/ingest/inventory.csv").exists())
    assert proc.poll() is None, f"the job ended before the kill point {point}"
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == (2 if sig == signal.SIGTERM else -9), out
    return out


def test_runs_killed_at_several_points_leave_no_partial_file_and_the_next_completes(
        tmp_path, reference):
    proj, drop = make_project(tmp_path)
    # SIGTERM while the new logs are read into the ingest cache: the job stops its workers
    out = _kill_at(proj, drop, signal.SIGTERM, "warm-up", "--set", "nightly.prewarm_workers=1")
    assert "aircap nightly: interrupted" in out
    assert_no_partial_files(proj)
    interrupted = json.loads((proj / "reports/nightly.json").read_text())
    assert interrupted["status"] == "interrupted" and interrupted["exit_status"] == 2
    assert not (proj / "processed/history/ledger.json").exists()
    # kill -9 just after dvc started the ingest stage (the lock names dvc's process group)
    _kill_at(proj, drop, signal.SIGKILL, "ingest")
    assert_no_partial_files(proj)
    # kill -9 once ingest is done, during the fit stage
    _kill_at(proj, drop, signal.SIGKILL, "fit")
    assert_no_partial_files(proj)
    done = nightly(proj, drop)
    assert done.returncode == 1, done.stderr
    assert_no_partial_files(proj)
    leftovers = [p for top in ("processed", "reports") for p in (proj / top).rglob(".*.tmp")]
    assert leftovers == []
    assert results(proj) == reference[3]
