"""Nights that survive a kill (issue 24, item 1): dvc.lock and the files a night rewrites are
checked before a night and restored; a short kill loop over real nights of a tiny project
(the long one, >= 10 kills over the whole pipeline, is bench/kill_loop.py)."""
from __future__ import annotations

import hashlib
import json
import random
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest

from pipeline.nightly import guard
from test_nightly_job import EMU, assert_no_partial_files, make_project, nightly, relabel

ROOT = Path(__file__).resolve().parents[1]
LOCK = (ROOT / "dvc.lock").read_bytes()


def _cuts_dvc_cannot_load(n: int) -> list[int]:
    """n offsets, spread over the project's dvc.lock, that cut a `path:` key in two (a list
    entry without its path: refused)."""
    step = len(LOCK) // (n + 1)
    out = [LOCK.index(b"- path:", k) + 4 for k in range(step, step * (n + 1), step)]
    assert all(guard.lock_problem(LOCK[:k]) for k in out)
    return out


def test_the_shipped_lock_file_loads_and_cut_ones_mostly_do_not():
    assert guard.lock_problem(LOCK) == ""
    assert guard.lock_problem(b"") == "empty"
    assert guard.lock_problem(LOCK[:len(LOCK) // 2] + b"\n  bad: [") != ""
    assert len(_cuts_dvc_cannot_load(5)) == 5


def test_a_cut_dvc_lock_is_restored_from_the_last_good_copy(tmp_path):
    hist = tmp_path / "processed" / "history"
    (tmp_path / "dvc.lock").write_bytes(LOCK)
    assert guard.check_dvc_lock(tmp_path, hist) == []          # whole: nothing done
    assert guard.save_good_lock(tmp_path, hist)
    for k in _cuts_dvc_cannot_load(3):
        (tmp_path / "dvc.lock").write_bytes(LOCK[:k])
        (fix,) = guard.check_dvc_lock(tmp_path, hist)
        assert "restored from the last good copy" in fix["action"]
        assert (tmp_path / "dvc.lock").read_bytes() == LOCK
    assert len(list(hist.glob("dvc.lock.broken-*"))) >= 1
    (tmp_path / "dvc.lock").write_bytes(LOCK[:16])             # a cut is never saved as good
    assert not guard.save_good_lock(tmp_path, hist)
    assert (hist / guard.GOOD_NAME).read_bytes() == LOCK


def test_without_a_good_copy_it_comes_from_git_else_it_is_removed(tmp_path):
    hist = tmp_path / "history"
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "dvc.lock").write_bytes(LOCK)
    subprocess.run(["git", "-C", str(tmp_path), "add", "dvc.lock"], check=True)
    subprocess.run(["git", "-C", str(tmp_path), "-c", "user.email=t@t", "-c", "user.name=t",
                    "commit", "-qm", "lock"], check=True)
    (tmp_path / "dvc.lock").write_bytes(b"")
    (fix,) = guard.check_dvc_lock(tmp_path, hist)
    assert fix["action"].startswith("restored from git")
    assert (tmp_path / "dvc.lock").read_bytes() == LOCK
    plain = tmp_path / "nogit"
    plain.mkdir()
    (plain / "dvc.lock").write_bytes(LOCK[:_cuts_dvc_cannot_load(1)[0]])
    (fix,) = guard.check_dvc_lock(plain, plain / "history")
    assert fix["action"].startswith("removed") and not (plain / "dvc.lock").exists()


def test_repairs_of_a_killed_job_are_reported_by_the_next_finished_night(tmp_path):
    entry = {"file": "dvc.lock", "problem": "empty", "action": "restored"}
    assert guard.record_repairs(tmp_path, [entry], "2026-12-20")[0]["file"] == "dvc.lock"
    again = guard.record_repairs(tmp_path, [], "2026-12-21")    # the job was killed: again
    assert [e["night"] for e in again] == ["2026-12-20"]
    guard.mark_reported(tmp_path)
    assert guard.record_repairs(tmp_path, [], "2026-12-22") == []


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
def test_a_cut_dvc_lock_and_seeded_kills_then_a_clean_night_finds_every_log_once(tmp_path):
    """The suite's kill loop: a night, dvc.lock cut where DVC cannot load it (without the
    guard every later night exits 2), two SIGKILLs at seeded random moments of nights with
    new logs, then a clean night: dvc.lock repaired and said so, every log once."""
    proj, drop = make_project(tmp_path)
    logs = {_sha(p): p.name for p in drop.iterdir()}
    assert nightly(proj, drop).returncode == 1          # one log is rejected on purpose
    lock = proj / "dvc.lock"
    cut = next(k for k in range(len(lock.read_bytes()) // 2, 0, -1)
               if guard.lock_problem(lock.read_bytes()[:k]))
    lock.write_bytes(lock.read_bytes()[:cut])
    rng = random.Random(24)
    for i in range(2):
        src = EMU / f"emu-01_20261212T{324 + 2 * i:04d}_step_ps5_pr{0.5 * (i + 1):g}.csv"
        p = relabel(src, drop / f"k{i}.csv", "emu-n1", f"20261221T010{i}")
        logs[_sha(p)] = p.name
        proc = nightly(proj, drop, wait=False)
        try:
            proc.wait(timeout=rng.uniform(0.3, 3.0))
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        time.sleep(0.3)
    done = nightly(proj, drop)
    assert done.returncode in (0, 1), done.stdout + done.stderr
    summary = json.loads((proj / "reports/nightly.json").read_text())
    # the cut is repaired and said so; a kill can land in dvc's own rewrite of dvc.lock too,
    # so a second repair of it may be listed, but nothing else
    repaired = [r["file"] for r in summary["repaired"]]
    assert repaired and set(repaired) == {"dvc.lock"}, summary["repaired"]
    assert guard.lock_problem(lock.read_bytes()) == ""
    inv = pd.read_csv(proj / "processed/ingest/inventory.csv", dtype=str,
                      keep_default_na=False)
    assert sorted(inv["sha256"]) == sorted(logs)                # each log exactly once
    assert (inv["status"] == "ok").sum() == len(logs) - 1
    assert not any(drop.iterdir())
    assert_no_partial_files(proj)
