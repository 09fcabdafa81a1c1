"""Hostile or odd drop folders (issue 13): links, FIFOs, files still written to, unreadable
subfolders, re-dropped content, a drop folder inside the project, an interrupted job."""
from __future__ import annotations

import datetime as dt
import errno
import json
import os
import shutil
import signal
from contextlib import contextmanager
from pathlib import Path

import pytest

from pipeline.nightly import intake as ik
from pipeline.nightly.job import run_night
from pipeline.params import load_params

ROOT = Path(__file__).resolve().parents[1]
EMU = ROOT / "raw" / "emulated"
MCAP = EMU / "emu-01_20261212T0304_step_ps4_pr0.mcap"
CSV = EMU / "emu-01_20261212T0322_step_ps5_pr0.csv"
NOW = 2_000_000_000.0
OLD = NOW - 3600.0


class Hang(Exception):
    pass


@contextmanager
def time_limit(seconds: int):
    def on_alarm(signum, frame):
        raise Hang(f"still running after {seconds} s")
    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _put(src: Path, dst: Path, data: bytes | None = None) -> Path:
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(src.read_bytes() if data is None else data)
    os.utime(dst, (OLD, OLD))
    return dst


def _take(drop: Path, dest: Path, **kw):
    args = dict(suffixes=(".mcap", ".csv"), min_age_s=600.0, footer_grace_s=86400.0,
                now_s=NOW)
    args.update(kw)
    return {Path(r.drop_path).name: r for r in ik.take_in(drop, dest, **args)}


def test_a_file_still_written_with_an_old_mtime_is_copied_not_linked(tmp_path):
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    logger = open(_put(CSV, drop / "growing.csv"), "ab")      # the logger holds it open
    os.utime(drop / "growing.csv", (OLD, OLD))
    try:
        res = _take(drop, dest)
        assert res["growing.csv"].action == ik.TAKEN_IN
        logger.write(b"1;2;3;4;5;6;1\n")                          # and keeps appending
        logger.flush()
    finally:
        logger.close()
    kept = dest / "growing.csv"
    assert kept.read_bytes() == CSV.read_bytes()
    assert ik.file_sha256(kept) == res["growing.csv"].sha256
    assert os.stat(kept).st_nlink == 1


def test_a_file_that_changes_while_copied_waits(tmp_path, monkeypatch):
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    _put(CSV, drop / "a.csv")
    real = shutil.copyfileobj

    def append_meanwhile(fin, fout, length=0):
        real(fin, fout, length)
        fout.write(b"more\n")

    monkeypatch.setattr(shutil, "copyfileobj", append_meanwhile)
    res = _take(drop, dest)
    assert res["a.csv"].action == ik.WAITING
    assert res["a.csv"].reason == "changed while being copied: still being written"
    assert (drop / "a.csv").is_file() and not list(dest.rglob("*.csv"))
    assert not [p for p in dest.rglob("*") if p.is_file()]


def test_symbolic_links_are_rejected_and_left(tmp_path):
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    outside = _put(CSV, tmp_path / "outside" / "target.csv")
    drop.mkdir()
    os.symlink(outside, drop / "absolute.csv")
    os.symlink("../outside/target.csv", drop / "relative.csv")
    os.symlink(tmp_path / "nowhere.csv", drop / "dangling.csv")
    os.symlink(tmp_path / "outside", drop / "folder")
    res = _take(drop, dest)
    for name in ("absolute.csv", "relative.csv", "dangling.csv", "folder"):
        assert res[name].action == ik.REJECTED, name
        assert res[name].reason.startswith("is a symbolic link: not followed")
        assert os.path.islink(drop / name)
    assert not dest.exists() or not any(dest.rglob("*"))
    assert outside.read_bytes() == CSV.read_bytes()


def test_a_fifo_in_the_drop_folder_is_rejected_without_blocking(tmp_path):
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    _put(CSV, drop / "good.csv")
    os.mkfifo(drop / "pipe.mcap")
    os.mkfifo(drop / "pipe.csv")
    with time_limit(20):
        res = _take(drop, dest)
    assert res["pipe.mcap"].action == res["pipe.csv"].action == ik.REJECTED
    assert res["pipe.csv"].reason == "is not a regular file (a FIFO): left there"
    assert res["good.csv"].action == ik.TAKEN_IN


def test_an_unreadable_subfolder_is_reported_and_the_rest_taken_in(tmp_path, monkeypatch):
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    _put(CSV, drop / "locked" / "a.csv")
    _put(MCAP, drop / "b.mcap")
    real = os.scandir

    def scandir(path):  # root reads any folder: the refusal is simulated
        if str(path).endswith("locked"):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real(path)

    monkeypatch.setattr(os, "scandir", scandir)
    res = _take(drop, dest)
    assert res["locked"].action == ik.UNREADABLE
    assert res["locked"].reason == "folder cannot be listed: Permission denied"
    assert res["b.mcap"].action == ik.TAKEN_IN


def test_content_already_in_raw_under_another_name_is_a_duplicate(tmp_path):
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    _put(CSV, drop / "renamed.csv")
    _put(MCAP, drop / "a.mcap")
    _put(MCAP, drop / "b_same_as_a.mcap")
    sha = ik.file_sha256(CSV)
    res = _take(drop, dest, known={sha: "raw/emulated/x.csv"})
    assert res["renamed.csv"].action == ik.DUPLICATE
    assert res["renamed.csv"].reason == ("same content as raw/emulated/x.csv, already ingested; "
                                         "drop copy removed")
    assert res["a.mcap"].action == ik.TAKEN_IN
    assert res["b_same_as_a.mcap"].action == ik.DUPLICATE
    assert sorted(p.name for p in dest.rglob("*")) == ["a.mcap"]
    assert not any(drop.iterdir())


# ------------------------------------------------------------------ the job

def _project(base: Path) -> tuple[Path, Path, dict]:
    proj = base / "proj"
    (proj / "raw").mkdir(parents=True)
    (proj / "processed").mkdir()
    params = load_params(ROOT / "params.yaml")
    return proj, base / "drop", params


@pytest.mark.parametrize("where", ["project", "raw", "processed", "parent"])
def test_a_drop_folder_inside_or_around_the_project_is_refused(tmp_path, where):
    proj, _, params = _project(tmp_path)
    _put(CSV, proj / "raw" / "keep.csv")
    _put(CSV, proj / "processed" / "keep.csv")
    drop = {"project": proj, "raw": proj / "raw", "processed": proj / "processed",
            "parent": tmp_path}[where]
    res = run_night(proj, drop, params, night="2026-12-20", run_dvc=False)
    assert res.exit_status == 2
    assert "must be outside the project" in res.message
    assert (proj / "raw" / "keep.csv").is_file() and (proj / "processed" / "keep.csv").is_file()
    assert not (proj / "raw" / "nightly").exists()


def test_an_interrupted_job_writes_nightly_json(tmp_path, monkeypatch):
    proj, drop, params = _project(tmp_path)
    _put(CSV, drop / "a.csv")
    import pipeline.nightly.job as job

    def interrupted(*a, **k):
        raise job.JobInterrupted("signal 15")

    monkeypatch.setattr(job, "_report", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_night(proj, drop, params, night="2026-12-20", run_dvc=False)
    summary = json.loads((proj / "reports" / "nightly.json").read_text())
    assert summary["status"] == "interrupted" and summary["exit_status"] == 2
    assert "interrupted (signal 15)" in summary["message"]
    assert not (proj / "processed" / "history" / "ledger.json").exists()


def test_known_content_dropped_under_a_new_name_is_a_duplicate_of_the_night(tmp_path):
    from pipeline.ingest import IngestParams, ingest_paths

    proj, drop, params = _project(tmp_path)
    _put(CSV, proj / "raw" / "rig" / "first.csv")
    cwd = os.getcwd()
    os.chdir(proj)  # the DVC stage ingests "raw" from the project folder
    try:
        ingest_paths(["raw"], "processed/ingest", IngestParams())
    finally:
        os.chdir(cwd)
    _put(CSV, drop / "renamed_again.csv")
    res = run_night(proj, drop, params, night="2026-12-20", run_dvc=False,
                    now=dt.datetime.fromtimestamp(NOW, dt.timezone.utc))
    s = res.summary
    assert res.exit_status == 0, res.message
    assert s["counts"]["duplicates"] == 1 and s["counts"]["rejected"] == 0
    dup = s["intake_problems"][0]
    assert dup["action"] == "duplicate" and "raw/rig/first.csv" in dup["reason"]
    assert not (proj / "raw" / "nightly").exists() and not any(drop.iterdir())


def test_a_fifo_put_into_raw_by_hand_fails_the_night_before_dvc_blocks_on_it(tmp_path):
    proj, drop, params = _project(tmp_path)
    drop.mkdir()
    os.mkfifo(proj / "raw" / "stuck.csv")
    with time_limit(60):
        res = run_night(proj, drop, params, night="2026-12-20", run_dvc=True)
    assert res.exit_status == 2
    assert "dvc would block hashing them" in res.message and "raw/stuck.csv" in res.message
