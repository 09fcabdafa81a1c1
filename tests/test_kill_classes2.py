"""Class tests for the weak modules of the seed-5 draw (issue 28 item 5, session 12, helper
"mut14"; docs/mutation.md "Session 12"): plc_csv, mcap_read, profile, stepmeasure, stickslip.

Each test pins what a function or a line is for (both sides of a boundary, every branch,
an independent computation), not one drawn mutant. The seed-5 survivors left unjudged in
session 11 are among them (named in each docstring).
"""
from __future__ import annotations

import io
import math
import mmap
import re
import struct

import numpy as np
import pandas as pd
import pytest

import pipeline.formats.mcap_read as mr
import pipeline.formats.plc_csv as pc
from pipeline.errors import InputFileError
from pipeline.formats.profile import ProfileError, parse_profile
from test_ingest_support import official_block_writer, synthetic_run

P_ATM = 101325.0


# --------------------------------------------------------------------------- plc_csv

def _hand_csv(rows: list[list[str]], header: str, sep: str = ";", meta: str = "") -> bytes:
    head = meta or "# run_id=r1\n# experiment=step\n# exhaust=atmosphere\n# supply_gauge_pa=500000\n"
    return (head + header + "\n" + "".join(sep.join(r) + "\n" for r in rows)).encode()


def test_an_unknown_column_makes_every_row_count_checked_so_a_long_row_cannot_hide_a_short_one():
    """With a column that is not a rig column pandas reads only some columns (usecols) and would
    drop a row's extra field silently; a long row and a short row then make up the quick
    count's total, so the reader checks every row's field count (`exact`; seed-5 survivor
    plc_csv.py:223, `!=` -> `==`). With every column a rig column the same file is refused by
    pandas itself."""
    header = "Time [ms];Position [mm];pA [bar];pB [bar];pS [bar];Valve;Note"
    good = [["0", "1", "1", "5", "5", "0", "a"], ["1", "2", "1", "5", "5", "1", "b"]]
    long_row = ["2", "3", "1", "5", "5", "1", "c", "extra"]
    short_row = ["3", "4", "1", "5", "5", "1"]
    clean = pc.read_plc_csv(io.BytesIO(_hand_csv(good + [good[0]], header)), "n.csv")
    assert clean.n_samples == 3
    data = _hand_csv(good + [long_row, short_row], header)
    with pytest.raises(InputFileError, match=r"line 8 has 8 field\(s\); the header row has 7 "
                                             r"\(separator ';'\); 2 such line\(s\)"):
        pc.read_plc_csv(io.BytesIO(data), "n.csv")
    # the same rows without the unknown column: every column is parsed, pandas refuses
    header6 = header.rsplit(";", 1)[0]
    rows6 = [r[:6] for r in good] + [long_row[:7], short_row[:5]]
    with pytest.raises(InputFileError, match="n6.csv"):
        pc.read_plc_csv(io.BytesIO(_hand_csv(rows6, header6)), "n6.csv")


class _RecordingMap(mmap.mmap):
    """A real read-only memory map that records the ranges it is told to drop."""

    def __new__(cls, fileno):
        self = super().__new__(cls, fileno, 0, access=mmap.ACCESS_READ)
        self.released = []
        return self

    def madvise(self, option, start=0, length=None):
        self.released.append((option, start, length))
        return super().madvise(option, start, length)


@pytest.mark.skipif(not hasattr(mmap, "MADV_DONTNEED"), reason="no madvise on this system")
def test_released_pages_start_on_a_page_boundary_and_reach_the_end_of_what_was_read(tmp_path):
    """`_release` drops the pages read so far from memory: madvise needs a page-aligned start,
    so the start is moved down to its page (seed-5 survivor plc_csv.py:308, `lo % PAGESIZE`
    -> `lo // PAGESIZE`: the call then fails with EINVAL, swallowed, and nothing is released).
    The reader's slices, released one by one, cover the whole body."""
    page = mmap.PAGESIZE
    f = tmp_path / "big.csv"
    f.write_bytes(b"x" * (5 * page + 123))
    with open(f, "rb") as fh:
        m = _RecordingMap(fh.fileno())
        body = pc._Body(m, 0, sep=";", decimal=".", n_seps=5, usecols=list(range(6)),
                        first_line=2, path=str(f))
        for lo, hi in ((page + 7, 3 * page + 1), (3 * page, 4 * page), (2 * page - 1, 2 * page + 5)):
            m.released.clear()
            body._release(lo, hi)
            (option, start, length), = m.released
            assert option == mmap.MADV_DONTNEED
            assert start == lo - lo % page and start % page == 0
            assert start + length == hi
        m.close()
    # through the reader: a file of many small slices; every range released is aligned and
    # together they reach the last byte of the file
    rows = [[str(k), "1", "1", "5", "5", str(k % 2)] for k in range(3000)]
    data = _hand_csv(rows, "Time [ms];Position [mm];pA [bar];pB [bar];pS [bar];Valve")
    g = tmp_path / "slices.csv"
    g.write_bytes(data)
    made = []
    real = pc._contents

    def contents(stream):
        made.append(_RecordingMap(stream.fileno()))
        return made[-1]
    pc._contents = contents
    try:
        with open(g, "rb") as fh:
            run = pc.read_plc_csv(fh, str(g), threads=1, slice_bytes=4000)
    finally:
        pc._contents = real
    assert run.n_samples == 3000
    spans = made[0].released
    assert len(spans) >= 2 * (len(data) // 4000)       # each slice counted, then parsed
    assert all(s % page == 0 for _, s, _ in spans)
    assert max(s + n for _, s, n in spans) == len(data)


def test_time_in_ms_and_s_reads_alike_and_the_time_unit_never_divides():
    """Time is parsed on the integer path (np.rint(value * mul)): the time unit's `div` of the
    units table is never read (seed-5 survivor plc_csv.py:215 `1.0 -> 1.1` is equivalent, in
    bench/mutate.py's EQUIVALENT); ms and s give the same integer nanoseconds."""
    head_ms = "Time [ms];Position [mm];pA [bar];pB [bar];pS [bar];Valve"
    head_s = "Time [s];Position [mm];pA [bar];pB [bar];pS [bar];Valve"
    ms = [["0", "1", "1", "5", "5", "0"], ["1.5", "2", "1", "5", "5", "1"],
          ["1000.25", "2", "1", "5", "5", "1"]]
    s = [["0", "1", "1", "5", "5", "0"], ["0.0015", "2", "1", "5", "5", "1"],
         ["1.00025", "2", "1", "5", "5", "1"]]
    a = pc.read_plc_csv(io.BytesIO(_hand_csv(ms, head_ms)), "ms.csv")
    b = pc.read_plc_csv(io.BytesIO(_hand_csv(s, head_s)), "s.csv")
    assert a.t_ns.tolist() == b.t_ns.tolist() == [0, 1_500_000, 1_000_250_000]


@pytest.mark.parametrize("sep,decimal", [(";", "."), (";", ","), (",", ".")])
def test_a_hand_written_export_reads_alike_in_every_unit_separator_and_decimal_mark(sep, decimal):
    """rig-log-format.md section 3 written by hand (not by write_plc_csv): every pressure unit,
    mm and m, ms and s, the columns in another order, pR present or absent, p_atm_pa given or
    not. Each reads to the values computed here by hand: absolute Pa = gauge x unit + p_atm."""
    rng = np.random.default_rng(7)
    n = 40
    t_ms = np.cumsum(rng.integers(1, 4, n)) - 1
    x_mm = np.round(rng.uniform(0, 300, n), 3)
    g = {c: np.round(rng.uniform(-0.5, 6.0, n), 4) for c in ("pA", "pB", "pR", "pS")}  # bar
    valve = rng.integers(0, 2, n)
    fmt = (lambda v: repr(float(v)).replace(".", decimal)) if decimal == "," else (lambda v: repr(float(v)))
    for unit in ("bar", "kPa", "MPa", "Pa"):
        for p_atm, with_r, pos_unit, t_unit in ((None, True, "mm", "ms"), ("98000", False, "m", "s")):
            order = ["Valve", "pS", "Position", "Time", "pB", "pA"] + (["pR"] if with_r else [])
            scale = {"bar": 1.0, "kPa": 100.0, "MPa": 0.1, "Pa": 1e5}[unit]
            cols = {"Time": t_ms / (1000.0 if t_unit == "s" else 1.0),
                    "Position": x_mm / (1000.0 if pos_unit == "m" else 1.0),
                    **{k: v * scale for k, v in g.items()}, "Valve": valve}
            units = {"Time": t_unit, "Position": pos_unit, "Valve": None,
                     **{k: unit for k in g}}
            header = sep.join(c + (f" [{units[c]}]" if units[c] else "") for c in order)
            rows = [[str(int(cols[c][k])) if c == "Valve" else fmt(cols[c][k]) for c in order]
                    for k in range(n)]
            meta = ("# run_id=r1\n# experiment=step\n# exhaust=atmosphere\n"
                    "# supply_gauge_pa=500000\n" + (f"# p_atm_pa={p_atm}\n" if p_atm else ""))
            run = pc.read_plc_csv(io.BytesIO(_hand_csv(rows, header, sep, meta)), "h.csv")
            atm = float(p_atm) if p_atm else P_ATM
            assert run.t_ns.tolist() == [int(v) * 1_000_000 for v in t_ms]
            assert np.allclose(run.signals["x_m"], x_mm / 1000.0, rtol=1e-12, atol=0)
            for c, name in (("pA", "p_a_pa"), ("pB", "p_b_pa"), ("pS", "p_s_pa"), ("pR", "p_r_pa")):
                if c == "pR" and not with_r:
                    assert np.isnan(run.signals[name]).all()
                    continue
                assert np.allclose(run.signals[name], g[c] * 1e5 + atm, rtol=1e-12, atol=1e-9)
            assert run.valve.tolist() == valve.tolist()
            assert run.gauge_p_atm_pa == atm
            assert set(run.gauge_fields) == {"p_a_pa", "p_b_pa", "p_s_pa"} | ({"p_r_pa"} if with_r else set())
            assert run.damage == [] and run.notes == []


# --------------------------------------------------------------------------- mcap_read

def test_mcap_limits_defaults_are_the_packaged_params():
    """McapLimits() is what read_mcap uses without limits; its defaults must be params.yaml's
    `ingest.mcap_*` (seed-5 survivor mcap_read.py:81, `2**20` -> `2**21`)."""
    import yaml
    from importlib import resources
    packaged = yaml.safe_load(resources.files("pipeline.defaults").joinpath("params.yaml").read_text())
    ing = packaged["ingest"]
    lim = mr.McapLimits()
    assert lim.max_chunk_bytes == ing["mcap_max_chunk_bytes"]
    assert lim.max_decompressed_ratio == ing["mcap_max_decompressed_ratio"]


def _loose_file(n_blocks: int = 6, per: int = 200, seed: int = 3):
    from pipeline.formats import rigblock
    meta, cols = synthetic_run(n_blocks * per, rng=np.random.default_rng(seed))
    buf = io.BytesIO()
    w, cid = official_block_writer(buf, meta, use_chunking=False)
    for a in range(0, n_blocks * per, per):
        b = {k: cols[k][a:a + per] for k in rigblock.FIELD_NAMES}
        w.add_message(channel_id=cid, log_time=int(b["t_ns"][0]), publish_time=int(b["t_ns"][0]),
                      data=rigblock.encode_block(b))
    w.finish()
    return buf.getvalue(), cols


def _records(buf: bytes):
    """(offset, opcode, length) of every top-level record, by a loop over the bytes."""
    out, pos = [], 8
    while pos + 9 <= len(buf):
        op, length = struct.unpack_from("<BQ", buf, pos)
        out.append((pos, op, length))
        if op == 0x02 and pos > 8 and length == 0:
            break
        pos += 9 + length
        if op == 0x02 and pos >= len(buf) - 8:   # the footer, then the closing magic
            break
    return out


def test_a_malformed_message_record_is_damage_of_its_own_bytes_named_with_its_reason():
    """A Message record too short for its header: the walk names it with the parser's reason
    (seed-5 survivor mcap_read.py:197, `exc or ...` -> `exc and ...`: the note would say only
    'ValueError'), counts its record's bytes (9 + length) as lost (:198, `stop - pos` ->
    `stop + pos`), and reads on at the next record: the other blocks all come through."""
    data, cols = _loose_file()
    recs = [r for r in _records(data) if r[1] == 0x05]   # the loose messages
    assert len(recs) == 6
    for k in (0, 3, 5):
        pos, op, length = recs[k]
        # shrink the message's declared length to 10 (< its 16-byte header) and keep the
        # rest of its bytes as a private record (opcode 0x80, skipped by the spec)
        rest = 9 + length - (9 + 10) - 9
        bad = (data[:pos] + struct.pack("<BQ", 0x05, 10) + data[pos + 9:pos + 19]
               + struct.pack("<BQ", 0x80, rest) + data[pos + 28:pos + 9 + length] + data[pos + 9 + length:])
        assert len(bad) == len(data)
        w = mr._walk(bad, "m.mcap", mr.McapLimits())
        assert w.damage == [f"malformed Message record at byte {pos}: 10 bytes, shorter than a "
                            "message header"]
        assert w.lost_bytes == 19 and w.lost_uncompressed == 0
        run = mr.read_mcap(io.BytesIO(bad), "m.mcap")
        assert run.n_samples == 5 * 200
        keep = np.r_[0:k * 200, (k + 1) * 200:1200]
        assert np.array_equal(run.t_ns, cols["t_ns"][keep])
        assert run.samples_lost_estimate >= 1


# --------------------------------------------------------------------------- profile

@pytest.mark.parametrize("spec", ["{topic: /rig/x}", "{field: x}"])
def test_an_mcap_column_needs_both_topic_and_field(spec):
    """An MCAP dialect's column names its topic AND its field: either alone is refused
    (seed-5 survivor profile.py:282, `or` -> `and`, let a half spec through); the time needs
    neither."""
    with pytest.raises(ProfileError) as exc:
        parse_profile(f"dialect: ros2\ncolumns: {{x_m: {spec}}}\n", "lab.yaml")
    assert exc.value.key == "columns.x_m" and "needs 'topic' and 'field'" in str(exc.value)
    prof = parse_profile("dialect: ros2\ncolumns: {x_m: {topic: /rig/x, field: x}}\n", "lab.yaml")
    assert prof.columns["x_m"].topic == "/rig/x" and prof.columns["x_m"].field == "x"


@pytest.mark.parametrize("extra", ["units_row: 1", "time_per_channel: true"])
def test_no_header_row_refuses_a_units_row_and_a_channel_row_each_alone(extra):
    """Without a header row there is neither a units row nor a channel row: each alone is
    refused (seed-5 survivor profile.py:379, `or` -> `and`, refused only both together)."""
    with pytest.raises(ProfileError) as exc:
        parse_profile(f"csv: {{header: false, {extra}}}\n", "lab.yaml")
    assert exc.value.key == "csv.header" and "no units row or channel row" in str(exc.value)
    parse_profile("csv: {header: false}\n", "lab.yaml")   # neither: accepted


# --------------------------------------------------------------------------- stepmeasure

from pipeline.analysis import stepmeasure as sm  # noqa: E402


def _ref_local_crossing(t, x, level, hw, degree, min_samples):
    """local_crossing's docstring written again: the window of `_local_crossing` halved while
    its residual sd is above 6 x the noise (second differences' MAD / sqrt 6, floored at 1e-4
    of the level) and it holds more than min_samples; a smaller window without a rising fit
    keeps the last one. Returns (crossing, halvings)."""
    env = (np.maximum.accumulate(x), np.minimum.accumulate(x[::-1])[::-1])
    d2 = np.diff(x, 2)
    mad = 1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0) if d2.size >= 3 else 0.0
    noise = max(mad, 1e-4 * abs(level))
    c = sm._local_crossing(t, x, level, hw, degree, min_samples, env)
    halvings = 0
    while c is not None and c.resid_sd_m > 6.0 * noise and c.n > min_samples:
        hw = hw / 2
        halvings += 1
        if hw == 0.0:        # a window that never shrinks below min_samples + 1: the last one
            return c, -halvings
        smaller = sm._local_crossing(t, x, level, hw, degree, min_samples, env)
        if smaller is None:
            return c, halvings
        c = smaller
    return c, halvings


def test_local_crossing_halves_a_misfit_window_as_its_docstring_says():
    """local_crossing on 150 random rising responses (smooth, stick-slip staircases of 2-12
    steps, noise 0-2e-4 m, levels inside and outside the travel, degree 1-3, 6-30 samples at
    least) against the loop above: the same crossing, window and fit (seed-5 survivor
    stepmeasure.py:98, the halving factor 0.5 -> 0.55, moves the windows)."""
    rng = np.random.default_rng(12)
    n_halved = n_none = n_stuck = 0
    for _ in range(150):
        n = int(rng.integers(60, 400))
        t = np.sort(rng.uniform(0.0, 0.5, n))
        t[0] = 0.0
        rise = 0.1 * (1 - np.exp(-t / rng.uniform(0.03, 0.2)))
        steps = int(rng.integers(0, 13))
        if steps:
            rise = np.round(rise / (0.1 / steps)) * (0.1 / steps) * 0.7 + 0.3 * rise
        x = rise + rng.normal(0, float(rng.choice([0.0, 2e-5, 2e-4])), n)
        level = float(rng.uniform(-0.01, 0.11))
        hw = float(rng.uniform(0.002, 0.03))
        degree, min_samples = int(rng.integers(1, 4)), int(rng.integers(6, 31))
        got = sm.local_crossing(t, x, level, hw, degree, min_samples)
        want, halvings = _ref_local_crossing(t, x, level, hw, degree, min_samples)
        assert got == want
        n_halved += halvings > 0 and want is not None
        n_none += want is None
        n_stuck += halvings < 0
    assert n_halved > 20 and n_none > 5 and n_stuck > 0


# --------------------------------------------------------------------------- stickslip

from pipeline.analysis import stickslip as ss  # noqa: E402


def _random_strokes(rng, n_strokes: int):
    """(t, x, v, strokes table) of a run of alternating strokes with slow patches."""
    lens = rng.integers(5, 80, n_strokes)
    n = int(lens.sum())
    t = np.cumsum(rng.uniform(0.004, 0.012, n))
    x, v, rows, i = np.empty(n), np.empty(n), [], 0
    for k, m in enumerate(lens):
        d = 1 if k % 2 == 0 else -1
        x[i:i + m] = np.linspace(0.0, 0.2, m)[::d] + rng.normal(0, 0.002, m)
        v[i:i + m] = d * np.abs(rng.choice([0.3, 0.08, 0.05, 0.0, 0.2], m) + rng.normal(0, 0.01, m))
        rows.append((k + 1, "extend" if d > 0 else "retract", i, i + int(m)))
        i += int(m)
    v[rng.uniform(size=n) < 0.03] = np.nan
    strokes = pd.DataFrame(rows, columns=["stroke", "direction", "i_start", "i_end"])
    return t, x, v, strokes


def test_the_compiled_pass_is_the_per_stroke_loop_and_refuses_only_what_it_says():
    """`_all_stroke_events` (one compiled pass) gives the rows of `_each_stroke_events` (a loop
    of stroke_events) on 40 random runs, and returns None exactly where its docstring says:
    arrays of different lengths, not 1-D, or a stroke starting at a negative index (seed-5
    survivor stickslip.py:196, `x.shape != t.shape` -> `==`, sent every run to the loop)."""
    rng = np.random.default_rng(5)
    par = ss.StickSlipParams()
    n_rows = 0
    for _ in range(40):
        t, x, v, strokes = _random_strokes(rng, int(rng.integers(1, 12)))
        fast = ss._all_stroke_events(t, x, v, strokes, 0.2, par, "r")
        slow = ss._each_stroke_events(t, x, v, strokes, 0.2, par, "r")
        assert fast is not None and len(fast) == len(slow)
        for f, s in zip(fast, slow):
            assert f[:3] == s[:3]
            np.testing.assert_allclose(np.array(f[3:], float), np.array(s[3:], float),
                                       rtol=1e-12, atol=1e-15)
        n_rows += len(fast)
    assert n_rows > 50
    t, x, v, strokes = _random_strokes(rng, 3)
    assert ss._all_stroke_events(t, x[:-1], v, strokes, 0.2, par, "r") is None
    assert ss._all_stroke_events(t, x, v[:-1], strokes, 0.2, par, "r") is None
    assert ss._all_stroke_events(t[:, None], x[:, None], v[:, None], strokes, 0.2, par, "r") is None
    back = strokes.assign(i_start=strokes["i_start"] - t.size)
    assert ss._all_stroke_events(t, x, v, back, 0.2, par, "r") is None
    assert ss._all_stroke_events(t, x, v, strokes, 0.2, par, "r") is not None


# --------------------------------------------------------------------------- mcap_read: a class

def _chunked_file(chunk_size: int, compression, n: int = 3000, per: int = 100, seed: int = 9):
    from pipeline.formats import rigblock
    meta, cols = synthetic_run(n, rng=np.random.default_rng(seed))
    buf = io.BytesIO()
    w, cid = official_block_writer(buf, meta, chunk_size=chunk_size, compression=compression)
    for a in range(0, n, per):
        b = {k: cols[k][a:a + per] for k in rigblock.FIELD_NAMES}
        w.add_message(channel_id=cid, log_time=int(b["t_ns"][0]), publish_time=int(b["t_ns"][0]),
                      data=rigblock.encode_block(b))
    w.finish()
    return buf.getvalue(), cols


def _ref_truncation(buf: bytes, end: int):
    """A loop over the top-level records of buf[:end] as the spec lays them out: (damage note,
    lost bytes, lost declared uncompressed bytes, declared uncompressed and compressed sizes of
    the complete chunks)."""
    pos, good_u, good_c = 8, 0, 0
    while pos < end:
        if pos + 9 > end:
            return f"truncated at byte {end}: {end - pos} byte(s) of a record header", end - pos, 0, good_u, good_c
        op, length = struct.unpack_from("<BQ", buf, pos)
        if pos + 9 + length > end:
            name = {0x06: "Chunk", 0x01: "Header", 0x03: "Schema", 0x04: "Channel", 0x05: "Message",
                    0x07: "MessageIndex", 0x08: "ChunkIndex", 0x09: "Attachment",
                    0x0A: "AttachmentIndex", 0x0B: "Statistics", 0x0C: "Metadata",
                    0x0D: "MetadataIndex", 0x0E: "SummaryOffset", 0x0F: "DataEnd",
                    0x02: "Footer"}[op]
            note = (f"truncated at byte {end} inside a {name} record that starts at byte {pos} "
                    f"and needs {length} bytes")
            if op != 0x06:
                return note, 0, 0, good_u, good_c
            body = pos + 9
            n = struct.unpack_from("<I", buf, body + 28)[0] if body + 32 <= end else None
            if n is None or body + 40 + n > end:
                return note, end - pos, 0, good_u, good_c
            return note, 0, struct.unpack_from("<Q", buf, body + 16)[0], good_u, good_c
        if op == 0x06:
            body = pos + 9
            n = struct.unpack_from("<I", buf, body + 28)[0]
            good_u += struct.unpack_from("<Q", buf, body + 16)[0]
            good_c += struct.unpack_from("<Q", buf, body + 32 + n)[0]
        pos += 9 + length
    return None, 0, 0, good_u, good_c


@pytest.mark.parametrize("compression", ["NONE", "ZSTD", "LZ4"])
def test_official_files_of_any_chunk_size_read_whole_and_cut_anywhere_lose_what_a_byte_loop_counts(compression):
    """Files of the official mcap writer, chunks of 2-64 KiB, no compression, zstd, lz4: read
    whole, every sample and no damage or notes; cut at 12 random offsets (inside a chunk's
    header, its data, a summary record, a record header), the samples read are those of the
    complete chunks (a prefix), the damage note is the one a loop over the records names, and
    samples_lost_estimate is that loop's lost bytes (the chunk's declared size, or the bytes
    of a cut header at the chunks' compression ratio) over the bytes per sample read."""
    from mcap.writer import CompressionType
    rng = np.random.default_rng({"NONE": 1, "ZSTD": 2, "LZ4": 3}[compression])
    for chunk_size in (2048, 9000, 65536):
        data, cols = _chunked_file(chunk_size, getattr(CompressionType, compression))
        whole = mr.read_mcap(io.BytesIO(data), "w.mcap")
        assert whole.n_samples == 3000 and whole.damage == [] and whole.notes == []
        assert whole.samples_lost_estimate == 0
        assert np.array_equal(whole.t_ns, cols["t_ns"]) and np.array_equal(whole.valve, cols["valve"])
        chunks, pos = [], 8        # chunk offsets, by a loop over the records
        while pos + 9 <= len(data) - 8:
            op, length = struct.unpack_from("<BQ", data, pos)
            chunks += [pos] if op == 0x06 else []
            pos += 9 + length
        assert len(chunks) >= 3
        # and cuts inside the second and last chunk's record header and chunk header
        heads = [c + d for c in (chunks[1], chunks[-1]) for d in (3, 14, 39, 41, 45, 52)]
        for end in sorted(rng.integers(100, len(data) - 9, 12).tolist()) + heads:
            cut = data[:end]
            note, lost_b, lost_u, good_u, good_c = _ref_truncation(data, end)
            if not good_u:   # cut inside the first chunk, which holds the channel record
                with pytest.raises(InputFileError, match=re.escape(f"no readable channel records ({note})")):
                    mr.read_mcap(io.BytesIO(cut), "c.mcap")
                continue
            run = mr.read_mcap(io.BytesIO(cut), "c.mcap")
            assert np.array_equal(run.t_ns, cols["t_ns"][:run.n_samples])
            if note is None:
                assert run.damage == []
                continue
            assert run.damage == [note]
            if not run.n_samples or not good_u:
                assert run.samples_lost_estimate == 1
                continue
            per_sample = good_u / run.n_samples
            want = round((lost_u + lost_b * good_u / good_c) / per_sample)
            assert run.samples_lost_estimate == want, (end, note)


# --------------------------------------------------------------------------- after the seed-6 rate
# (written after the seed-6 rate was recorded: docs/mutation.md, "Its survivors judged")

def test_a_valve_value_is_range_checked_itself_up_to_two_to_the_62_inclusive():
    """The valve is read on the integer path with its own factor 1.0: the range check is on the
    value itself, |v| <= 2**62 accepted, above refused (seed-6 survivor plc_csv.py:217, the
    valve's factor 1.0 -> 1.1, refused values above 2**62 / 1.1)."""
    header = "Time [ms];Position [mm];pA [bar];pB [bar];pS [bar];Valve"
    for v in ("4611686018427387904", "4.5e18", "-4.6e18"):     # 2**62 and below
        run = pc.read_plc_csv(io.BytesIO(_hand_csv([["0", "1", "1", "5", "5", v]], header)), "v.csv")
        assert run.valve.tolist() == [int(float(v))]
    for v in ("4.62e18", "-4.62e18"):
        with pytest.raises(InputFileError, match=re.escape(f"column Valve: value {float(v)!r} on "
                                                           "data row 1 is out of range")):
            pc.read_plc_csv(io.BytesIO(_hand_csv([["0", "1", "1", "5", "5", v]], header)), "v.csv")


def test_a_profile_without_a_join_section_has_the_documented_one_millisecond_tolerance():
    """docs/ingest.md: the join tolerance defaults to 1 ms, as Profile's own default (seed-6
    survivor profile.py:417, the parser's default 1.0 -> 1.1)."""
    from pipeline.formats.profile import Profile
    prof = parse_profile("columns: {x_m: {name: a, unit: mm}}\n", "lab.yaml")
    assert prof.join_tolerance_ms == 1.0 == Profile.__dataclass_fields__["join_tolerance_ms"].default
    assert parse_profile("join: {tolerance_ms: 2.5}\n", "lab.yaml").join_tolerance_ms == 2.5
