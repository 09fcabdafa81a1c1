"""Drop-folder intake: readiness rules, atomic no-clobber moves, duplicates, disk full,
unreadable files, and the lock (pipeline.nightly.intake, pipeline.nightly.lock)."""
from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.errors import ParamsError
from pipeline.nightly import intake as ik
from pipeline.nightly.lock import JobLock, LockHeldError, _processes_in_group
from pipeline.nightly.params import NightlyParams
from pipeline.params import build

ROOT = Path(__file__).resolve().parents[1]
EMU = ROOT / "raw" / "emulated"
MCAP = EMU / "emu-01_20261212T0304_step_ps4_pr0.mcap"
CSV = EMU / "emu-01_20261212T0322_step_ps5_pr0.csv"
NOW = 2_000_000_000.0          # a fixed clock, seconds since the epoch
OLD = NOW - 3600.0             # an hour before it


def _put(src: Path, dst: Path, mtime: float = OLD, data: bytes | None = None) -> Path:
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(src.read_bytes() if data is None else data)
    os.utime(dst, (mtime, mtime))
    return dst


def _take(drop: Path, dest: Path, **kw):
    args = dict(suffixes=(".mcap", ".csv"), min_age_s=600.0, footer_grace_s=86400.0,
                now_s=NOW)
    args.update(kw)
    return {Path(r.drop_path).name: r for r in ik.take_in(drop, dest, **args)}


def test_footer_detection_on_shipped_and_cut_files(tmp_path):
    assert ik.has_mcap_footer(MCAP)
    data = MCAP.read_bytes()
    for cut in (1, 8, 29, 37, 1000, len(data) - 8):
        p = _put(MCAP, tmp_path / f"cut{cut}.mcap", data=data[:-cut])
        assert not ik.has_mcap_footer(p), cut
    assert not ik.has_mcap_footer(_put(CSV, tmp_path / "x.mcap"))


def test_ready_files_move_and_still_written_ones_wait(tmp_path):
    drop, dest = tmp_path / "drop", tmp_path / "raw" / "nightly" / "2026-12-12"
    data = MCAP.read_bytes()
    _put(MCAP, drop / "a.mcap")
    _put(CSV, drop / "rig2" / "b.csv")
    _put(MCAP, drop / "young.mcap", mtime=NOW - 30.0)
    _put(MCAP, drop / "growing.mcap", data=data[:len(data) // 2])
    _put(MCAP, drop / "crashed.mcap", mtime=NOW - 2 * 86400.0, data=data[:len(data) // 2])
    _put(CSV, drop / "notes.txt")
    _put(CSV, drop / ".hidden.csv")
    res = _take(drop, dest)
    assert res["a.mcap"].action == ik.TAKEN_IN
    assert (dest / "a.mcap").read_bytes() == data and not (drop / "a.mcap").exists()
    assert res["b.csv"].action == ik.TAKEN_IN and (dest / "rig2" / "b.csv").is_file()
    assert res["young.mcap"].action == ik.WAITING
    assert res["young.mcap"].reason.startswith("modified 30 s ago")
    assert res["growing.mcap"].action == ik.WAITING
    assert res["growing.mcap"].reason == "no MCAP footer yet: still being written"
    assert res["crashed.mcap"].action == ik.TAKEN_IN      # past the grace: ingest recovers it
    assert res["notes.txt"].action == ik.IGNORED and res[".hidden.csv"].action == ik.IGNORED
    for name in ("young.mcap", "growing.mcap", "notes.txt", ".hidden.csv"):
        assert (drop / name).is_file(), name
    assert res["a.mcap"].sha256 == ik.file_sha256(dest / "a.mcap")


def test_identical_file_is_removed_from_drop_and_a_clash_is_left(tmp_path):
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    _put(MCAP, dest / "same.mcap")
    _put(MCAP, drop / "same.mcap")           # e.g. a job killed between link and unlink
    _put(CSV, dest / "clash.csv")
    _put(CSV, drop / "clash.csv", data=CSV.read_bytes() + b"0;0;0;0;0;0;0\n")
    before = (dest / "clash.csv").read_bytes()
    res = _take(drop, dest)
    assert res["same.mcap"].action == ik.DUPLICATE and not (drop / "same.mcap").exists()
    assert (dest / "same.mcap").read_bytes() == MCAP.read_bytes()
    assert res["clash.csv"].action == ik.REJECTED
    assert "already exists with different content" in res["clash.csv"].reason
    assert (drop / "clash.csv").is_file() and (dest / "clash.csv").read_bytes() == before


def test_every_intake_is_a_verified_copy_linked_under_its_final_name(tmp_path, monkeypatch):
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    _put(MCAP, drop / "a.mcap")
    real_link = os.link
    calls = []

    def link(src, dst, *a, **k):
        calls.append(Path(src).name)
        return real_link(src, dst, *a, **k)

    monkeypatch.setattr(os, "link", link)
    res = _take(drop, dest)
    assert res["a.mcap"].action == ik.TAKEN_IN
    assert len(calls) == 1 and calls[0].startswith(ik.TMP_PREFIX)  # never the drop inode
    assert (dest / "a.mcap").read_bytes() == MCAP.read_bytes()
    assert sorted(p.name for p in dest.iterdir()) == ["a.mcap"]
    assert not (drop / "a.mcap").exists()


def test_disk_full_raises_and_loses_nothing(tmp_path, monkeypatch):
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    _put(MCAP, drop / "a.mcap")
    _put(CSV, drop / "b.csv")
    monkeypatch.setattr(os, "link", lambda *a, **k: (_ for _ in ()).throw(
        OSError(errno.EXDEV, "Invalid cross-device link")))

    def full(fin, fout, length=0):
        fout.write(fin.read(100))
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(shutil, "copyfileobj", full)
    with pytest.raises(ik.DiskFullError, match="no space left copying .*a.mcap"):
        _take(drop, dest)
    assert (drop / "a.mcap").read_bytes() == MCAP.read_bytes()
    assert (drop / "b.csv").read_bytes() == CSV.read_bytes()
    assert not dest.exists() or list(dest.rglob("*")) == []


def test_unreadable_file_is_reported_and_left(tmp_path, monkeypatch):
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    _put(MCAP, drop / "locked.mcap")
    _put(CSV, drop / "b.csv")
    real = ik.file_sha256

    def sha(path):
        if Path(path).name == "locked.mcap":
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real(path)

    monkeypatch.setattr(ik, "file_sha256", sha)
    res = _take(drop, dest)
    assert res["locked.mcap"].action == ik.UNREADABLE
    assert res["locked.mcap"].reason == "cannot read or move: Permission denied"
    assert (drop / "locked.mcap").is_file() and res["b.csv"].action == ik.TAKEN_IN


def test_missing_drop_folder_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="drop folder does not exist"):
        _take(tmp_path / "nope", tmp_path / "raw")


def test_clean_partials_removes_only_temporary_copies(tmp_path):
    (tmp_path / "n").mkdir()
    part = tmp_path / "n" / f"{ik.TMP_PREFIX}123-a.mcap{ik.TMP_SUFFIX}"
    part.write_bytes(b"half")
    keep = tmp_path / "n" / "a.mcap"
    keep.write_bytes(b"whole")
    assert ik.clean_partials(tmp_path) == [str(part)]
    assert keep.is_file() and not part.exists()


def test_params_are_checked():
    with pytest.raises(ParamsError, match=r"nightly.min_age_minutes = -1.0 must be >= 0"):
        build(NightlyParams, {"min_age_minutes": -1.0}, "nightly")
    with pytest.raises(ParamsError, match=r"nightly.raw_subdir = 'data/x' must lie under raw/"):
        build(NightlyParams, {"raw_subdir": "data/x"}, "nightly")
    with pytest.raises(ParamsError, match=r"drift_limits_rel: unknown quantity leak"):
        build(NightlyParams, {"drift_limits_rel": {"leak": 0.1}}, "nightly")
    with pytest.raises(ParamsError, match=r"unknown parameter\(s\) min_age"):
        build(NightlyParams, {"min_age": 1.0}, "nightly")
    p = build(NightlyParams, {"drift_limits_rel": {"c_re": 0.05}}, "nightly")
    assert p.drift_limit("c_re") == 0.05 and p.drift_limit("knee_gauge_pa") == 0.15


def test_lock_is_exclusive_and_released(tmp_path):
    path = tmp_path / "job.lock"
    with JobLock(path) as held:
        assert json.loads(path.read_text())["pid"] == os.getpid()
        with pytest.raises(LockHeldError, match=rf"another aircap nightly is running \(pid "
                                                rf"{os.getpid()}, .*nothing was touched"):
            JobLock(path).acquire()
        held.set_child(12345)
        assert json.loads(path.read_text())["child_pgid"] == 12345
    with JobLock(path):
        pass


def test_lock_held_by_another_process_and_freed_by_kill_9(tmp_path):
    path = tmp_path / "job.lock"
    code = ("import sys, time; from pipeline.nightly.lock import JobLock; "
            f"JobLock({str(path)!r}).acquire(); print('held', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            cwd=ROOT)
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(LockHeldError, match=rf"pid {proc.pid}"):
            JobLock(path).acquire()
    finally:
        proc.kill()
        proc.wait()
    with JobLock(path) as lock:                  # the kernel released the flock
        assert lock.previous["pid"] == proc.pid


def test_leftover_child_group_of_a_killed_job_is_stopped(tmp_path):
    path = tmp_path / "job.lock"
    # a stand-in for a stage command orphaned by kill -9: its own session, 'aircap' in argv
    orphan = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)", "aircap"],
                              start_new_session=True)
    try:
        path.write_text(json.dumps({"pid": 999999999, "child_pgid": orphan.pid}))
        assert _processes_in_group(orphan.pid) == [orphan.pid]
        t0 = time.monotonic()
        with JobLock(path) as lock:
            assert lock.leftover_processes == 1
        assert orphan.wait(timeout=5) == -15 and time.monotonic() - t0 < 5
    finally:
        if orphan.poll() is None:
            orphan.kill()
            orphan.wait()


def test_stale_dvc_rwlock_of_dead_processes_is_removed_and_a_live_one_kept(tmp_path):
    import json
    import os
    import subprocess

    from pipeline.nightly.job import clear_stale_dvc_rwlock

    lock = tmp_path / ".dvc" / "tmp" / "rwlock"
    lock.parent.mkdir(parents=True)
    dead = subprocess.Popen(["true"])
    dead.wait()
    lock.write_text(json.dumps({"read": {"raw": [{"pid": dead.pid, "cmd": "dvc repro"}]},
                                "write": {"processed/ingest": {"pid": dead.pid}}}))
    assert clear_stale_dvc_rwlock(tmp_path) and not lock.exists()
    lock.write_text(json.dumps({"read": {"raw": [{"pid": os.getpid(), "cmd": "dvc repro"}]},
                                "write": {}}))
    assert not clear_stale_dvc_rwlock(tmp_path) and lock.exists()
    assert not clear_stale_dvc_rwlock(tmp_path / "nowhere")
