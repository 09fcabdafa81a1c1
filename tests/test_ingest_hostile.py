"""Hostile or odd input to ingest (issue 13): every case is one rejected (or correctly read)
row with a reason, never a stopped ingest, a hang, or a silent skip."""
from __future__ import annotations

import io
import os
import signal
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import SchemaError
from pipeline.formats.atomic import atomic_write_text, place_file
from pipeline.formats.logrun import LogRun
from pipeline.formats.plc_csv import write_plc_csv
from pipeline.formats.sniff import read_log, sniff
from pipeline.ingest import IngestParams, ingest_paths
from pipeline.ingest.checks import normalize
from pipeline.schema import check_run_id
from pipeline.stages import ingest as stage
from test_ingest_support import synthetic_run

PARAMS = IngestParams()


class Hang(Exception):
    pass


@contextmanager
def time_limit(seconds: int):
    """Fail instead of hanging (a FIFO opened for reading blocks until a writer comes)."""
    def on_alarm(signum, frame):  # not TimeoutError: an OSError, which readers catch
        raise Hang(f"still running after {seconds} s")
    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _csv_text(meta=None, cols=None, n=1000, **kw) -> str:
    if meta is None:
        meta, cols = synthetic_run(n)
    s = io.StringIO()
    write_plc_csv(s, meta, cols, **kw)
    return s.getvalue()


def _by_file(summary) -> dict[str, dict]:
    return {Path(r["file"]).name: r for r in summary.inventory.to_dict("records")}


# ------------------------------------------------------------------ 1, 10: run ids

def test_an_overlong_run_id_is_one_rejected_row_and_the_others_are_read(tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    meta, cols = synthetic_run(1000, run_id="r" * 240)
    (raw / "a_long.csv").write_text(_csv_text(meta, cols))
    meta, cols = synthetic_run(1000, run_id="fine")
    (raw / "b_good.csv").write_text(_csv_text(meta, cols))
    summary = ingest_paths([raw], tmp_path / "out", PARAMS)
    rows = _by_file(summary)
    assert rows["b_good.csv"]["status"] == "ok"
    assert rows["a_long.csv"]["status"] == "rejected"
    assert "run_id has 240 characters" in rows["a_long.csv"]["reason"]
    assert "at most 128" in rows["a_long.csv"]["reason"]
    assert (tmp_path / "out" / "inventory.csv").is_file()


def test_a_run_file_that_cannot_be_written_is_a_rejected_row(tmp_path, monkeypatch):
    import pipeline.ingest.api as api

    real = api.write_run

    def too_long(path, meta, samples):
        if "victim" in str(path):
            raise OSError(36, "File name too long", str(path))
        return real(path, meta, samples)

    monkeypatch.setattr(api, "write_run", too_long)
    raw = tmp_path / "raw"
    raw.mkdir()
    for rid in ("victim", "other"):
        meta, cols = synthetic_run(1000, run_id=rid)
        (raw / f"{rid}.csv").write_text(_csv_text(meta, cols))
    rows = _by_file(ingest_paths([raw], tmp_path / "out", PARAMS))
    assert rows["other.csv"]["status"] == "ok"
    assert rows["victim.csv"]["status"] == "rejected"
    assert "cannot be written (File name too long)" in rows["victim.csv"]["reason"]


def test_atomic_writes_take_any_name_that_fits_the_filesystem(tmp_path):
    name = "x" * 240 + ".parquet"                      # 248 bytes: fits, its ".name.tmp" did not
    atomic_write_text(tmp_path / name, "data")
    place_file(tmp_path / name, tmp_path / ("y" * 240 + ".parquet"))
    assert (tmp_path / ("y" * 240 + ".parquet")).read_text() == "data"
    assert sorted(p.name[:1] for p in tmp_path.iterdir()) == ["x", "y"]  # no temporary left


@pytest.mark.parametrize("bad", ["runnl\n", "run\r", "a\tb", "run\x00", "é"])
def test_run_ids_with_control_characters_are_refused(bad):
    with pytest.raises(SchemaError, match="not a plain name"):
        check_run_id(bad)


def test_a_run_id_with_a_trailing_newline_is_rejected_by_ingest(tmp_path):
    meta, cols = synthetic_run(1000, run_id="runnl")
    run = LogRun(format="mcap-block", meta={**meta, "run_id": "runnl\n"}, t_ns=cols["t_ns"],
                 t_absolute=True, signals={k: cols[k] for k in
                                           ("x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")},
                 valve=cols["valve"])
    res = normalize(run, PARAMS, "f")
    assert res.status == "rejected" and "not a plain name" in res.reasons[0]


# ------------------------------------------------------------------ 2, 7: odd entries

def test_a_fifo_in_an_input_folder_is_rejected_without_blocking(tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    os.mkfifo(raw / "pipe.csv")
    os.mkfifo(raw / "pipe.mcap")
    (raw / "good.csv").write_text(_csv_text())
    with time_limit(20):
        rows = _by_file(ingest_paths([raw], tmp_path / "out", PARAMS,
                                     cache_dir=tmp_path / "cache"))
        given = _by_file(ingest_paths([raw / "pipe.csv"], tmp_path / "out2", PARAMS))
    assert rows["good.csv"]["status"] == "ok"
    for name in ("pipe.csv", "pipe.mcap"):
        assert rows[name]["status"] == "rejected"
        assert rows[name]["reason"] == "is not a regular file (a FIFO): not read"
    assert given["pipe.csv"]["reason"] == "is not a regular file (a FIFO): not read"


def test_symlinked_folders_are_followed_once_and_loops_end(tmp_path):
    data = tmp_path / "elsewhere"
    data.mkdir()
    (data / "linked.csv").write_text(_csv_text())
    raw = tmp_path / "raw"
    raw.mkdir()
    os.symlink(data, raw / "rig-02")
    os.symlink(raw, raw / "loop")                      # raw/loop -> raw
    with time_limit(20):
        summary = ingest_paths([raw], tmp_path / "out", PARAMS)
    files = summary.inventory["file"].tolist()
    assert files == [str(raw / "rig-02" / "linked.csv")]
    assert summary.inventory["status"].tolist() == ["ok"]
    assert any("already searched" in i for i in summary.ignored)


def test_an_unreadable_subfolder_is_a_rejected_row(tmp_path, monkeypatch):
    raw = tmp_path / "raw"
    (raw / "locked").mkdir(parents=True)
    (raw / "locked" / "hidden_from_us.csv").write_text(_csv_text())
    (raw / "good.csv").write_text(_csv_text())
    real = os.scandir

    def scandir(path):  # root reads any folder: the refusal is simulated
        if str(path).endswith("locked"):
            raise PermissionError(13, "Permission denied", str(path))
        return real(path)

    monkeypatch.setattr(os, "scandir", scandir)
    rows = _by_file(ingest_paths([raw], tmp_path / "out", PARAMS))
    assert rows["good.csv"]["status"] == "ok"
    assert rows["locked"]["status"] == "rejected"
    assert rows["locked"]["reason"] == ("folder cannot be listed (Permission denied): the logs "
                                        "in it are not read")


# ------------------------------------------------------------------ 9: implausible metadata

def _normalized(n=2000, **meta_changes):
    meta, cols = synthetic_run(n)
    meta.update(meta_changes)
    run = LogRun(format="mcap-block", meta=meta, t_ns=cols["t_ns"], t_absolute=True,
                 signals={k: cols[k] for k in ("x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")},
                 valve=cols["valve"])
    return normalize(run, PARAMS, "f")


@pytest.mark.parametrize("change, pattern", [
    ({"reservoir_initial_gauge_pa": "9e9"}, r"reservoir_initial_gauge_pa=9e\+09 Pa is outside"),
    ({"reservoir_initial_gauge_pa": "3.5"},
     r"reservoir_initial_gauge_pa=3\.5 Pa disagrees with the measured p_r_pa before the step "
     r"\(9\d{4}(\.\d+)? Pa gauge"),
    ({"supply_gauge_pa": "1e308"}, r"supply_gauge_pa=1e\+308 Pa is outside \[50000, 1\.2e\+06\]"),
    ({"supply_gauge_pa": "5"}, r"supply_gauge_pa=5 Pa is outside"),
    ({"supply_gauge_pa": "400000"}, r"p_s_pa: median 6\d{5} Pa"),  # the gauge/absolute check
])
def test_implausible_metadata_pressures_are_rejected_with_both_values(change, pattern):
    res = _normalized(**change)
    assert res.status == "rejected"
    assert any(re.search(pattern, r) for r in res.reasons), res.reasons


def test_metadata_within_tolerance_of_the_measurement_is_accepted():
    assert _normalized().status == "ok"                       # p_r0 1e5 vs ~0.99e5 measured
    assert _normalized(reservoir_initial_gauge_pa="110000").status == "ok"


# ------------------------------------------------------------------ 13: CSV detection

def _read_csv_bytes(tmp_path, data: bytes, name="x.csv"):
    p = tmp_path / name
    p.write_bytes(data)
    return read_log(p)


def test_a_metadata_block_over_64_kib_is_still_a_plc_export(tmp_path):
    text = _csv_text()
    notes = "# notes=" + "long free text " * 5000 + "\n"      # 75 kB
    run = _read_csv_bytes(tmp_path, (notes + text).encode())
    assert run.format == "plc-csv" and run.n_samples == 1000
    assert len(run.meta["notes"]) > 70_000


def test_time_header_without_a_space_is_a_plc_export(tmp_path):
    text = _csv_text().replace("Time [ms]", "Time[ms]")
    assert "Time[ms]" in text
    run = _read_csv_bytes(tmp_path, text.encode())
    assert run.format == "plc-csv" and run.n_samples == 1000


def test_a_decimal_comma_first_seen_after_64_kib_is_read(tmp_path):
    # integer values (a PLC writes "5" for 5,0) until row 5000, then one decimal comma
    head = ("# run_id=late-comma\n# experiment=cyclic\n# exhaust=atmosphere\n"
            "# supply_gauge_pa=500000\n# stroke_m=0.3\n"
            "Time [ms];Position [mm];pA [Pa];pB [Pa];pS [Pa];Valve\n")
    rows = [f"{k};{100 + k % 50};{400000 if k % 2000 < 1000 else 0};"
            f"{0 if k % 2000 < 1000 else 400000};500000;{int(k % 2000 < 1000)}\n"
            for k in range(6000)]
    rows[5000] = rows[5000].replace(";", ";", 1).replace(f"5000;{100 + 5000 % 50};",
                                                          "5000;100,5;")
    data = (head + "".join(rows)).encode()
    assert data.index(b",") > 65536 and data.count(b",") == 1
    run = _read_csv_bytes(tmp_path, data)
    assert run.signals["x_m"][5000] == pytest.approx(0.1005)
    assert run.signals["x_m"][4999] == pytest.approx((100 + 4999 % 50) / 1000)


def test_latin1_or_nul_in_the_header_reach_the_readers_own_message(tmp_path):
    text = _csv_text()
    latin1 = text.replace("# operator=", "# operator=Jos\xe9 ").encode("latin-1",
                                                                      errors="replace")
    with pytest.raises(Exception, match=r"line \d+ is not UTF-8 text"):
        _read_csv_bytes(tmp_path, latin1)
    nul = text.replace("Time [ms]", "Time [ms]\x00").encode()
    with pytest.raises(Exception, match=r"line \d+ holds a NUL byte"):
        _read_csv_bytes(tmp_path, nul, "nul.csv")
    assert sniff(b"\x00\x01binary garbage\n") is None
    assert sniff(b"hello,world\n1,2\n") is None
    assert sniff(b"\x89MCAP0\r\n") == "mcap"


# ------------------------------------------------------------------ 14: smaller points

def test_a_timestamp_of_int64_max_is_a_wrong_timestamp_not_a_gap():
    meta, cols = synthetic_run(1000)
    t = cols["t_ns"].copy()
    t[-1] = 2**63 - 1
    run = LogRun(format="mcap-block", meta=meta, t_ns=t, t_absolute=True,
                 signals={k: cols[k] for k in ("x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")},
                 valve=cols["valve"])
    res = normalize(run, PARAMS, "f")
    assert res.status == "rejected"
    assert any(r.startswith("time spans") and "max_duration_s=86400" in r
               and "sample 999" in r for r in res.reasons), res.reasons
    # an interval that overflows int64 (negative to huge) is named the same way, not as a
    # nonsense "backward step"
    t2 = cols["t_ns"].copy()
    t2[0] = -(2**62)
    t2[-1] = 2**63 - 1
    run2 = LogRun(format="mcap-block", meta=meta, t_ns=t2, t_absolute=True,
                  signals=run.signals, valve=cols["valve"])
    reasons = normalize(run2, PARAMS, "f").reasons
    assert any(r.startswith("time spans") for r in reasons)
    assert not any("backward" in r for r in reasons), reasons


def test_messages_show_plain_numbers():
    meta, cols = synthetic_run(1000)
    cols["p_a_pa"] = cols["p_a_pa"].copy()
    cols["p_a_pa"][10] = np.inf
    run = LogRun(format="mcap-block", meta=meta, t_ns=cols["t_ns"], t_absolute=True,
                 signals={k: cols[k] for k in ("x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")},
                 valve=cols["valve"])
    text = "; ".join(normalize(run, PARAMS, "f").reasons)
    assert "infinite value(s), first at sample 10 (inf)" in text and "np." not in text


@pytest.mark.parametrize("token", ["NA", "null", "#N/A", "NaN", "nan", "N/A", "None"])
def test_non_number_cells_are_rejected_not_dropouts(tmp_path, token):
    text = _csv_text(sep=";", decimal=",")
    lines = text.splitlines(keepends=True)
    k = next(i for i, line in enumerate(lines) if line.startswith("Time")) + 20
    cells = lines[k].split(";")
    cells[2] = token
    lines[k] = ";".join(cells)
    with pytest.raises(Exception, match=rf"do not parse as numbers.*line {k + 1}: '{re.escape(token)}'"):
        _read_csv_bytes(tmp_path, "".join(lines).encode())


def test_an_in_place_rewrite_keeping_size_mtime_and_inode_is_hashed_again(tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    f = raw / "run.csv"
    f.write_text(_csv_text())
    ingest_paths([raw], tmp_path / "o1", PARAMS, cache_dir=tmp_path / "cache")
    st = f.stat()
    data = bytearray(f.read_bytes())
    i = data.index(b"# operator=") + len(b"# operator=")
    data[i:i + 1] = b"Z" if data[i:i + 1] != b"Z" else b"Y"      # same size
    with open(f, "r+b") as fh:                                      # same inode
        fh.write(bytes(data))
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))                # same mtime
    assert (f.stat().st_size, f.stat().st_ino, f.stat().st_mtime_ns) == \
        (st.st_size, st.st_ino, st.st_mtime_ns)
    summary = ingest_paths([raw], tmp_path / "o2", PARAMS, cache_dir=tmp_path / "cache")
    import hashlib
    assert summary.inventory["sha256"].iloc[0] == hashlib.sha256(bytes(data)).hexdigest()
    assert summary.inventory["meta_operator"].iloc[0].startswith(chr(data[i]))


def test_a_nonexistent_input_path_exits_2(tmp_path, capsys):
    import argparse

    p = argparse.ArgumentParser()
    stage.add_arguments(p)
    args = p.parse_args([str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert stage.run(args) == 2
    assert "no such file or folder" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


import re  # noqa: E402  (used in the parametrized patterns above)


# ------------------------------------------------------------------ issue 24

@pytest.fixture
def deep_cleanup():
    """Remove the deep trees a test made, deepest first (pytest's rmtree recurses)."""
    made: list[Path] = []
    yield made
    for top in made:
        paths = []
        path = str(top)
        while os.path.isdir(path):
            paths.append(path)
            path += "/d"
        for path in reversed(paths):
            for name in os.listdir(path):
                if not os.path.isdir(os.path.join(path, name)):
                    os.unlink(os.path.join(path, name))
            if path != str(top):
                os.rmdir(path)


def _deep(top: Path, levels: int) -> Path:
    path = str(top)
    os.makedirs(path, exist_ok=True)
    for _ in range(levels):       # one level at a time: Path.mkdir(parents=True) recurses
        path += "/d"
        os.mkdir(path)
    return Path(path)


def test_a_tree_1100_levels_deep_is_walked_without_recursion(tmp_path, deep_cleanup):
    """Item 2: `aircap ingest` on a 1 100-level tree raised RecursionError (exit 1, no
    inventory); the walk is a loop now, and the deep log is read."""
    raw = tmp_path / "raw"
    deep_cleanup.append(raw)
    deep = _deep(raw, 1100)
    meta, cols = synthetic_run(1000, run_id="deep")
    (deep / "deep.csv").write_text(_csv_text(meta, cols))
    summary = ingest_paths([raw], tmp_path / "out", PARAMS)
    assert summary.inventory["status"].tolist() == ["ok"]
    assert summary.inventory["file"][0].endswith("/d/deep.csv")


def test_a_folder_named_like_a_log_is_searched(tmp_path):
    """Item 3: raw/dir.csv/inner.csv gave one rejected row for dir.csv ("is a directory")
    and none for inner.csv; an empty folder named like a log is still one rejected row."""
    raw = tmp_path / "raw"
    (raw / "dir.csv" / "deeper.mcap").mkdir(parents=True)
    meta, cols = synthetic_run(1000, run_id="inner")
    (raw / "dir.csv" / "deeper.mcap" / "inner.csv").write_text(_csv_text(meta, cols))
    (raw / "empty.mcap").mkdir()
    rows = _by_file(ingest_paths([raw], tmp_path / "out", PARAMS))
    assert set(rows) == {"inner.csv", "empty.mcap"}
    assert rows["inner.csv"]["status"] == "ok"
    assert rows["empty.mcap"]["reason"] == "is a directory, not a log file"


def _run_file_id(out: Path, run_id: str) -> str:
    from pipeline.formats.parquet import read_run_meta
    return read_run_meta(out / "runs" / f"{run_id}.parquet")["operator"]


@pytest.mark.parametrize("new_name", ["2026-12-20/a_first.csv", "2026-12-22/z_last.csv"])
def test_a_run_id_already_analysed_keeps_its_data_whatever_the_order(tmp_path, new_name):
    """Item 5: a new file reusing the run_id of an analysed one, sorting first, took over its
    fit and the old run turned rejected. Now the new one is rejected, whatever the order."""
    raw, out, cache = tmp_path / "raw", tmp_path / "out", tmp_path / "cache"
    meta, cols = synthetic_run(1000, run_id="shared")
    old = raw / "2026-12-20" / "m_old.csv"
    old.parent.mkdir(parents=True)
    old.write_text(_csv_text({**meta, "operator": "old"}, cols))
    assert _by_file(ingest_paths([raw], out, PARAMS, cache_dir=cache))["m_old.csv"][
        "status"] == "ok"
    new = raw / new_name
    new.parent.mkdir(parents=True, exist_ok=True)
    new.write_text(_csv_text({**meta, "operator": "new"}, cols))
    for _ in range(2):                 # and again: a later night does not flip it back
        rows = _by_file(ingest_paths([raw], out, PARAMS, cache_dir=cache))
        assert rows["m_old.csv"]["status"] == "ok"
        assert rows[new.name]["status"] == "rejected"
        assert rows[new.name]["reason"].startswith(
            f"run_id 'shared' already analysed from {old}")
        assert _run_file_id(out, "shared") == "old"
    old.unlink()                       # the first file is gone: the other one may take over
    rows = _by_file(ingest_paths([raw], out, PARAMS, cache_dir=cache))
    assert rows[new.name]["status"] == "ok" and _run_file_id(out, "shared") == "new"


def test_the_nightly_warm_up_does_not_claim_run_ids(tmp_path):
    """Two new files with one run_id: the first in input order wins, with or without the
    warm-up having read the other one alone beforehand (it records no claim)."""
    raw, cache = tmp_path / "raw", tmp_path / "cache"
    raw.mkdir()
    meta, cols = synthetic_run(1000, run_id="shared")
    (raw / "a_first.csv").write_text(_csv_text({**meta, "operator": "a"}, cols))
    (raw / "z_last.csv").write_text(_csv_text({**meta, "operator": "z"}, cols))
    ingest_paths([raw / "z_last.csv"], tmp_path / "warm", PARAMS, cache_dir=cache,
                 claim_run_ids=False)
    rows = _by_file(ingest_paths([raw], tmp_path / "out", PARAMS, cache_dir=cache))
    assert rows["a_first.csv"]["status"] == "ok" and rows["z_last.csv"]["status"] == "rejected"
    assert "is already used by" in rows["z_last.csv"]["reason"]


def test_non_finite_ingest_parameters_exit_2_like_every_other_bad_value():
    """Item 10: ingest.gap_factor: .inf was accepted."""
    from pipeline.errors import ParamsError
    from pipeline.params import build

    for key in ("gap_factor", "position_limit_m", "max_abs_pressure_pa", "min_duration_s"):
        for value in (float("inf"), float("nan")):
            with pytest.raises(ParamsError, match=f"ingest.{key}=.* must be"):
                build(IngestParams, {key: value}, "ingest")
