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
from test_ingest_hostile import _deep, deep_cleanup  # noqa: F401  (a fixture)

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


# ---------------------------------------------------------------- issue 24: nights that survive

def test_a_drop_tree_1100_levels_deep_is_scanned_without_recursion(tmp_path, deep_cleanup):
    """Item 2: 1 100 nested folders (a 2 200-character path) raised RecursionError; now the
    deep log is rejected with its reason and the shallow one taken in."""
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    deep_cleanup.append(drop)
    deep = _deep(drop, 1100)
    _put(CSV, deep / "deep.csv")
    _put(CSV, drop / "top.csv", CSV.read_bytes() + b"\n")
    got = _take(drop, dest)
    assert got["top.csv"].action == ik.TAKEN_IN
    deep_rows = [r for r in got.values() if r.action == ik.REJECTED]
    assert len(deep_rows) == 1 and f"more than {ik.MAX_DEPTH} levels" in deep_rows[0].reason
    assert (deep / "deep.csv").is_file()          # left where it is


def test_a_folder_named_like_a_log_is_searched_and_its_log_taken_in(tmp_path):
    """Item 3: dir.csv/inner.csv was moved into raw/ and then had no inventory row."""
    from pipeline.ingest import IngestParams, ingest_paths

    drop, dest = tmp_path / "drop", tmp_path / "raw"
    _put(CSV, drop / "dir.csv" / "inner.csv")
    got = _take(drop, dest)
    assert got["inner.csv"].action == ik.TAKEN_IN
    summary = ingest_paths([dest], tmp_path / "out", IngestParams())
    inv = summary.inventory
    assert [Path(f).name for f in inv["file"]] == ["inner.csv"]
    assert inv["status"].tolist() == ["ok"]


def test_a_244_byte_utf8_name_is_taken_in(tmp_path):
    """Item 4: 80 CJK characters + .csv (244 bytes) failed "File name too long" every night:
    the temporary name was cut to 100 characters (300 bytes), not bytes."""
    name = "\u6f22" * 80 + ".csv"
    assert len(name.encode()) == 244
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    _put(CSV, drop / name)
    got = _take(drop, dest)
    assert got[name].action == ik.TAKEN_IN, got[name].reason
    assert (dest / name).read_bytes() == CSV.read_bytes()
    longest = "\u6f22" * 83 + "xx.csv"          # 255 bytes, the most a name may hold
    assert len(longest.encode()) == 255
    _put(CSV, drop / longest, CSV.read_bytes() + b"\n")
    assert _take(drop, dest)[longest].action == ik.TAKEN_IN


def test_a_file_modified_in_the_future_is_rejected_not_waiting_silently(tmp_path):
    """Item 7: an mtime 30 days ahead waited "modified 0 s ago" and the night said all
    analysed; now it is rejected (left there) with the reason, so the night exits 1."""
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    p = _put(CSV, drop / "future.csv")
    os.utime(p, (NOW + 30 * 86400, NOW + 30 * 86400))
    got = _take(drop, dest)["future.csv"]
    assert got.action == ik.REJECTED and "30.0 days in the future" in got.reason
    assert p.is_file() and not (dest / "future.csv").exists()
    os.utime(p, (NOW + 60, NOW + 60))            # a minute of clock skew just waits
    assert _take(drop, dest)["future.csv"].action == ik.WAITING


@pytest.mark.parametrize("name", ["esc\x1b[2Jx.csv", "two\nlines.csv", b"bad\xff.csv"])
def test_names_with_control_characters_or_bad_bytes_are_rejected_and_printed_escaped(
        tmp_path, name):
    """Item 8: ESC and newlines in names were printed raw (forged log lines); a name that is
    not UTF-8 could not be written to the inventory. Each is rejected with its reason and
    every line printed about it is one line without control characters."""
    import io

    from pipeline.nightly.progress import Progress

    fs_name = os.fsdecode(name) if isinstance(name, bytes) else name
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    _put(CSV, drop / fs_name)
    got = _take(drop, dest)[fs_name]
    assert got.action == ik.REJECTED and "rename it" in got.reason
    out = io.StringIO()
    progress = Progress(out, bars=False)
    progress.step("intake", 1)
    progress.advance(f"{fs_name} {got.action}")
    progress.log(f"{got.action}: {got.drop_path}: {got.reason}")
    text = out.getvalue()
    assert text.count("\n") == 3 and "\x1b" not in text
    assert all(line.startswith("aircap nightly: ") for line in text.splitlines())
    json.dumps(got.as_dict())                   # nightly.json can hold it


def test_odd_but_legal_names_are_taken_in(tmp_path):
    """Any other name the file system allows goes in: spaces, quotes, a leading '-' or '='."""
    drop, dest = tmp_path / "drop", tmp_path / "raw"
    names = ["-rf x.csv", "=HYPERLINK(1).csv", "it's \"q\".csv", "a;b,c.csv", " lead.csv"]
    for i, n in enumerate(names):
        _put(CSV, drop / n, CSV.read_bytes() + b"\n" * (i + 1))
    got = _take(drop, dest)
    assert {n: got[n].action for n in names} == {n: ik.TAKEN_IN for n in names}


def test_a_crash_in_the_job_exits_2_with_one_line_and_the_traceback_in_a_log(tmp_path,
                                                                             monkeypatch):
    """Item 2: any unexpected exception exited 1 ("some files rejected") with a traceback and
    no nightly.json; now status 2, one line, the traceback in processed/history/logs."""
    proj, drop, params = _project(tmp_path)
    _put(CSV, drop / "a.csv")
    import pipeline.nightly.job as job

    def crash(*a, **k):
        raise RecursionError("maximum recursion depth exceeded")

    monkeypatch.setattr(job.ik, "take_in", crash)
    res = run_night(proj, drop, params, night="2026-12-20", run_dvc=False)
    assert res.exit_status == 2
    assert "\n" not in res.message and "internal error: RecursionError" in res.message
    summary = json.loads((proj / "reports" / "nightly.json").read_text())
    assert summary["status"] == "failed" and summary["exit_status"] == 2
    log = Path(summary["crash_log"])
    assert log.parent == proj / "processed" / "history" / "logs"
    assert "Traceback" in log.read_text() and "in crash" in log.read_text()


def test_cli_main_turns_any_exception_into_status_2_never_1(tmp_path, monkeypatch, capsys):
    from pipeline import cli
    from pipeline.stages import ingest as ingest_stage

    def crash(args):
        raise RecursionError("deep\x1b[2J tree")

    monkeypatch.setattr(ingest_stage, "run", crash)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    assert cli.main(["ingest", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "\x1b" not in err
    assert err.startswith("aircap ingest: internal error: RecursionError: deep\\x1b[2J tree")
    logs = list(tmp_path.glob("aircap-ingest-*-crash.log"))
    assert len(logs) == 1 and "Traceback" in logs[0].read_text()


def test_a_cut_ledger_is_kept_aside_and_the_night_runs(tmp_path):
    """A history file that does not parse (edited by hand, a disk fault) used to fail every
    night; it is kept aside, the night runs and says so."""
    proj, drop, params = _project(tmp_path)
    drop.mkdir()
    hist = proj / "processed" / "history"
    hist.mkdir(parents=True)
    (hist / "ledger.json").write_text('{"ab": {"night": "2026-')
    res = run_night(proj, drop, params, night="2026-12-20", run_dvc=False)
    assert "ledger.json" in json.dumps(res.summary["repaired"])
    assert list(hist.glob("ledger.json.broken-*"))
    assert "not JSON" not in res.message
