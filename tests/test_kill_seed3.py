"""The seed-3 mutation draw's survivors (session 9, helper "mut11"; docs/mutation.md, "A fresh
draw after the seed-2 tests (seed 3)"): files written by the official mcap writer and PLC
exports as a lab's PC writes them (hand-written bytes)."""
from __future__ import annotations

import dataclasses
import io
import math
import struct

import numpy as np
import pytest
from mcap.writer import CompressionType

from pipeline.errors import InputFileError
from pipeline.formats import rigblock
from pipeline.formats.mcap_read import read_mcap
from test_ingest_support import official_block_writer, synthetic_run
from test_kill_mcap import GOOD, _sample_file


def _block_file(compression, n: int = 2000, per: int = 100, chunk_size: int = 2000,
                cols=None) -> tuple[bytes, dict]:
    """A block-layout file of the official writer, several chunks."""
    meta, c = synthetic_run(n, rng=np.random.default_rng(3))
    cols = c if cols is None else cols
    buf = io.BytesIO()
    w, cid = official_block_writer(buf, meta, compression=compression, chunk_size=chunk_size)
    for a in range(0, n, per):
        b = {k: cols[k][a:a + per] for k in rigblock.FIELD_NAMES}
        w.add_message(channel_id=cid, log_time=int(b["t_ns"][0]),
                      publish_time=int(b["t_ns"][0]), data=rigblock.encode_block(b))
    w.finish()
    return buf.getvalue(), cols


def _chunk_offsets(data: bytes) -> list[int]:
    """Offsets of the Chunk records (opcode 0x06), walking the records from the magic."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        op = data[pos]
        length = struct.unpack_from("<Q", data, pos + 1)[0]
        if op == 0x06:
            out.append(pos)
        if op == 0x0F:  # footer
            break
        pos += 9 + length
    return out


# --- mcap_read.py


def test_the_first_sample_messages_other_fields_are_noted():
    """A field the rig does not know, in the first (and only) batch, is noted by name
    (seed-3 survivor mcap_read.py:531, `self.k == 0` -> `!= 0`, checked no batch here)."""
    extra = GOOD.replace(b'"valve": 1', b'"valve": 1, "temp_c": 21.5')
    run = read_mcap(io.BytesIO(_sample_file([extra] * 5)), "s.mcap")
    assert run.n_samples == 5
    assert any("not rig fields, ignored: temp_c" in n for n in run.notes)


def test_a_foreign_schema_on_the_sample_topic_is_named_by_its_fields():
    """The same survivor: another logger's fields (no x_m) on the topic are named, with the
    profile keys to map them, not a null-valve or parse error."""
    foreign = b'{"position": 0.1, "pA": 2e5, "pB": 2e5, "pS": 6e5, "valve": 1}'
    with pytest.raises(InputFileError, match="holds the fields pA, pB, pS, position, valve: "
                                             "no x_m"):
        read_mcap(io.BytesIO(_sample_file([foreign] * 3)), "s.mcap")


def test_reading_resumes_at_the_next_zstd_chunk_after_a_broken_record():
    """A chunk whose record length is broken (runs past the end of the file) is skipped, and
    reading resumes at the next zstd chunk: its compression name is 4 bytes long, which the
    resync's plausibility test accepts (seed-3 survivor mcap_read.py:120, `n > 4` ->
    `n >= 4`, refused every zstd chunk: all after the damage was lost)."""
    data, cols = _block_file(CompressionType.ZSTD)
    chunks = _chunk_offsets(data)
    assert len(chunks) >= 4
    bad = bytearray(data)
    struct.pack_into("<Q", bad, chunks[1] + 1, len(data) * 10)
    run = read_mcap(io.BytesIO(bytes(bad)), "z.mcap")
    assert run.damage
    assert 0 < run.n_samples < 2000
    # every chunk after the broken one is read: the samples lost are those of chunk 1 only
    whole = read_mcap(io.BytesIO(data), "z.mcap")
    assert whole.n_samples == 2000
    kept = set(run.t_ns.tolist())
    assert set(cols["t_ns"][-100:].tolist()) <= kept      # the last block, after the damage
    assert 2000 - run.n_samples <= 2000 // (len(chunks) - 1)


def test_an_lz4_chunk_larger_than_declared_is_decompressed_one_byte_past_it():
    """The declared size bounds what is decompressed: one byte past it, enough to see the
    chunk is larger, never more (seed-3 survivor mcap_read.py:258, max_length usize + 1 ->
    usize + 2, said a byte more)."""
    data, _ = _block_file(CompressionType.LZ4)
    chunks = _chunk_offsets(data)
    bad = bytearray(data)
    at = chunks[1] + 9 + 16
    usize = struct.unpack_from("<Q", bad, at)[0]
    struct.pack_into("<Q", bad, at, usize - 100)
    run = read_mcap(io.BytesIO(bytes(bad)), "l.mcap")
    said = [d for d in run.damage if "decompresses to" in d]
    assert said, run.damage
    assert f"decompresses to {usize - 99} bytes; the chunk header says {usize - 100}" in said[0]


# --- plc_csv.py: text as a lab's PC writes it (hand-written)

from pipeline.formats.plc_csv import read_plc_csv  # noqa: E402
from test_kill_plc_csv import HEAD, ROWS  # noqa: E402


def test_a_metadata_line_without_a_space_after_the_hash_keeps_its_whole_key():
    """`#run_id=r1` (no space after '#') is the key run_id, not un_id (seed-3 survivor
    plc_csv.py:152, `line[1:]` -> `line[2:]`, cut the key's first letter)."""
    text = "#run_id=r1\n" + HEAD.replace("# run_id=r1\n", "") + ROWS
    run = read_plc_csv(io.BytesIO(text.encode()), "hand.csv")
    assert run.meta["run_id"] == "r1" and "un_id" not in run.meta


def test_a_blank_line_of_a_crlf_file_is_blank_and_a_one_character_line_is_not():
    """Windows line ends: an empty row between data rows is `\\r` alone, blank, skipped; a
    row of one character is a row, refused for its field count (seed-3 survivor
    plc_csv.py:505, a `> 0` -> `> 1`: either the CR-only line became a row or the
    one-character row was dropped as blank)."""
    text = (HEAD + "0;0.12;1.5;5.01;5.02;0\n\n2;0.13;1.5;5.01;5.02;0\n").replace("\n", "\r\n")
    run = read_plc_csv(io.BytesIO(text.encode()), "hand.csv")
    assert run.t_ns.tolist() == [0, 2_000_000]
    text = HEAD + "0;0.12;1.5;5.01;5.02;0\n5\n2;0.13;1.5;5.01;5.02;0\n"
    with pytest.raises(InputFileError, match=r"line 7 has 1 field\(s\); the header row has 6"):
        read_plc_csv(io.BytesIO(text.encode()), "hand.csv")


# --- stickslip.py

from pipeline.analysis.stickslip import StickSlipParams, rig_threshold, schmitt_slow  # noqa: E402


def test_a_speed_exactly_at_the_upper_band_edge_is_not_above_it():
    """'True from a sample below `low` until one *above* `high`': a speed equal to high (or
    to low) is not decisive and keeps the state (seed-3 survivor stickslip.py:123, `s > high`
    -> `>=`, released the stick at the edge)."""
    s = np.array([0.05, 0.09, 0.09, 0.07, 0.1, 0.07])
    assert schmitt_slow(s, 0.07, 0.09).tolist() == [True, True, True, True, False, False]


def test_a_tie_of_the_noise_floor_and_the_speed_ratio_is_said_as_the_speed_ratio():
    """Noise raises the slow rig's threshold only when it is above the paper's ratio: on a
    tie the basis names the ratio (seed-3 survivor stickslip.py:106, `by_noise > by_speed`
    -> `>=`, named the noise floor). noise_factor 4 and a floor of by_speed / 4 tie exactly
    (a power of two)."""
    p = dataclasses.replace(StickSlipParams(), noise_factor=4.0)
    by_speed = p.threshold_m_s * 0.085 / p.reference_speed_m_s
    tie = rig_threshold(p, 0.085, noise_floor_m_s=by_speed / 4)
    assert tie.threshold_m_s == by_speed
    assert "x stroke speed 85 mm/s" in tie.basis and "noise floor" not in tie.basis


def test_a_rig_threshold_cannot_be_changed_once_judged():
    """The threshold a run is judged with is a value (frozen, hashable): a later stage cannot
    move it under the events already counted (seed-3 survivor stickslip.py:75,
    `frozen=True` -> `False`)."""
    thr = rig_threshold(StickSlipParams(), 0.34)
    with pytest.raises(dataclasses.FrozenInstanceError):
        thr.threshold_m_s = 0.01
    assert hash(thr) == hash(rig_threshold(StickSlipParams(), 0.34))


def test_a_chunk_with_a_trusted_header_is_sized_by_its_declared_size_alone():
    """A chunk that fails its CRC check has a plausible header: its loss is its declared
    uncompressed size at the bytes per sample of the chunks read, with no other damaged bytes
    (seed-3 survivor mcap_read.py:101, `lost_bytes` starting at 1, not 0, added a sample
    here: constant signals compress well, so one unsized byte, scaled by the compression
    ratio, moves the rounding)."""
    _, c = synthetic_run(2000, rng=np.random.default_rng(3))
    cols = {k: (v if k == "t_ns" else np.full_like(v, v[0])) for k, v in c.items()}
    data, _ = _block_file(CompressionType.ZSTD, cols=cols, chunk_size=20000)
    chunks = _chunk_offsets(data)
    usize = [struct.unpack_from("<Q", data, at + 9 + 16)[0] for at in chunks]
    bad = bytearray(data)
    bad[chunks[1] + 9 + 24] ^= 0xFF                       # its uncompressed CRC
    run = read_mcap(io.BytesIO(bytes(bad)), "c.mcap")
    assert run.damage == [f"chunk at byte {chunks[1]} fails its CRC check; skipped"]
    n = run.n_samples
    good = sum(usize) - usize[1]
    assert run.samples_lost_estimate == round(usize[1] / (good / n))


# --- stepmeasure.py

from pipeline.analysis.stepmeasure import local_crossing  # noqa: E402


def test_a_crossing_before_a_logging_gap_is_found_with_the_window_grown_to_sample_0():
    """A ramp logged at t = 0, 1, 2 s, then (a gap) 10, 11, 12 s: the first estimate of the
    2.5 crossing is mid-gap (6 s), the window is grown to 3+ samples, down to sample 0, and
    the root lies before the window's second-last sample (seed-3 survivors stepmeasure.py:133,
    the bracket's end `s[-1]` -> `s[-2]`, found no crossing; stepmeasure.py:123, the grown
    window's floor 0 -> 1, left sample 0 out)."""
    t = np.array([0.0, 1, 2, 10, 11, 12])
    c = local_crossing(t, t.copy(), 2.5, 1.5, 1, 3)
    assert c is not None
    assert c.t_s == pytest.approx(2.5, abs=1e-9) and c.speed_m_s == pytest.approx(1.0)
    assert (c.i_lo, c.i_hi, c.n) == (0, 4, 4)


# --- airbalance.py

from pipeline.analysis.airbalance import cycle_balance  # noqa: E402
from test_kill_airbalance import BORE_M, R, STROKE_M, T, _strokes  # noqa: E402


def test_cycles_come_out_in_cycle_order_from_a_stroke_table_out_of_order():
    """A stroke table whose second cycle comes first (two parts joined): the cycles still
    come out 1, 2 (seed-3 survivor airbalance.py:55, groupby `sort=True` -> `False`, gave
    them in the order found)."""
    x = np.array([0.0, 0.1, 0.2, 0.1, 0.0])
    p = np.array([1e5, 2e5, 4e5, 2e5, 1e5])
    strokes = _strokes([
        [2, "extend", 0, 2, False, 1e-4, 1.4e5],
        [3, "retract", 2, 4, False, 1e-4, 1.5e5],
        [0, "extend", 0, 2, False, 1e-4, 1.2e5],
        [1, "retract", 2, 4, False, 1e-4, 1.3e5],
    ])
    cyc = cycle_balance(strokes, x, p, p, BORE_M, STROKE_M, R, T)
    assert [c.cycle for c in cyc] == [1, 2]
    assert [c.strokes for c in cyc] == [(0, 1), (2, 3)]
    assert [c.p_r_end_pa for c in cyc] == [1.3e5, 1.5e5]


# --- validate/paper.py:187, now pipeline/analysis/agreement.py (the one agreement rule)

from pipeline.analysis.agreement import SLACK, agrees_with_paper  # noqa: E402


def test_an_interval_touching_either_edge_of_the_widened_range_agrees():
    """Our interval meets the paper's widened range when it touches it at either edge (seed-3
    survivor validate/paper.py:187, `max(interval) >= lo_p` -> `>`, made the lower edge
    open while the upper one stays closed). The edges are computed as the rule does."""
    lo_p = min(0.4, 0.5) - 0.05 - SLACK
    hi_p = max(0.4, 0.5) + 0.05 + SLACK
    assert agrees_with_paper(math.nan, 0.4, 0.5, interval=(0.1, lo_p), allowed_lo=0.05) is True
    assert agrees_with_paper(math.nan, 0.4, 0.5, interval=(hi_p, 0.9), allowed_lo=0.05) is True
    assert agrees_with_paper(math.nan, 0.4, 0.5, interval=(0.1, 0.3), allowed_lo=0.05) is False


def test_the_slack_takes_round_off_at_an_edge_and_no_more():
    """0.1 + 0.2 is 0.30000000000000004: at the paper's 0.3 (no tolerance) it agrees, by the
    float slack; 2e-12 past the edge does not (seed-3 survivor validate/paper.py:169, the
    slack 1e-12 -> 1.1e-12, now agreement.SLACK: no test failed with SLACK = 0 either)."""
    assert 0.1 + 0.2 != 0.3
    assert agrees_with_paper(0.1 + 0.2, 0.3) is True
    assert agrees_with_paper(0.3 - (0.2 + 0.1 - 0.3), 0.3) is True
    assert agrees_with_paper(0.3 + 2e-12, 0.3) is False
    assert agrees_with_paper(0.3 - 2e-12, 0.3) is False


# --- dialects.py

from test_kill_dialects import _read as _read_profiled  # noqa: E402


@pytest.mark.parametrize("blank", ["", "   "])
def test_a_blank_line_among_a_profiled_files_rows_is_skipped(blank):
    """An empty (or spaces-only) line between data rows, as a lab's export leaves where a
    logger paused, is no row (seed-3 survivor dialects.py:140, `skip_blank_lines=True` ->
    `False`, read it as a row of empty cells and refused the file)."""
    run = _read_profiled(f"t,x,pa,pb,ps,v\n0,1,1,5,5,0\n{blank}\n0.01,2,1,5,5,1\n")
    assert run.valve.tolist() == [0, 1] and run.t_ns.tolist() == [0, 10_000_000]


# --- kneecurve.py, against scipy's PCHIP

from pipeline.analysis.kneecurve import curve_knee  # noqa: E402


def _knee(v, se=0.01, **kw):
    p = np.array([1e5, 2e5, 3e5, 4e5, 5e5])
    n = p.size
    args = dict(draws=200, confidence=0.95, se_scale=1.0, max_interp_c_re=1.0)
    args.update(kw)
    return p, curve_knee(p, np.asarray(v, float), np.full(n, se), np.zeros(n, bool),
                         np.zeros(n), np.array([True, True, False, False, False]), 5e5, 0.2,
                         **args)


def test_the_curve_knee_is_where_scipys_pchip_reaches_the_threshold():
    """Levels already monotone (the isotonic fit is the data) that rise before the crossing:
    the knee is the root of scipy's PchipInterpolator through them at tau_flat x 1.2 (seed-3
    survivor kneecurve.py:144, the start slope `d[j - 1]` -> `d[j - 2]`, took it from the
    level before)."""
    from scipy.interpolate import PchipInterpolator
    from scipy.optimize import brentq
    v = [1.0, 1.0, 1.1, 1.5, 2.0]
    p, ck = _knee(v, rng=None, deterministic=True)
    f = PchipInterpolator(p, v)
    want = brentq(lambda q: f(q) - 1.2, 3e5, 4e5, xtol=1e-6)
    assert ck.knee_pa == pytest.approx(want, abs=1e-3)


def test_levels_without_uncertainty_and_a_knee_at_a_level_give_the_point_as_interval():
    """se 0, p_se 0, and tau at level 4 equal to the threshold (1.0 x 1.2): curve and chord
    knee are both that level, every draw gives it, and the interval is the point itself
    (seed-3 survivor kneecurve.py:199, `min(lo, k - 0.0)` -> `k - 1.0`, put lo 1 Pa below)."""
    p, ck = _knee([1.0, 1.0, 1.1, 1.2, 2.0], se=0.0, rng=np.random.default_rng(5))
    assert ck.knee_pa == p[3] and ck.knee_design_pa == p[3]
    assert (ck.knee_lo_pa, ck.knee_hi_pa) == (p[3], p[3])


# --- profile.py

from pipeline.formats.profile import ProfileError, parse_profile  # noqa: E402
from test_kill_dialects import PROFILE  # noqa: E402


def test_a_csv_profiles_time_without_its_column_is_refused_by_the_key():
    """A CSV profile whose time section gives a unit but no header name or column number is
    refused naming time.name (seed-3 survivor profile.py:394, a `not` dropped from `not mcap`
    or `not csv.time_per_channel`, let it through)."""
    with pytest.raises(ProfileError, match="time.name: missing: the time column's header name"):
        parse_profile(PROFILE.replace("time: {name: t, unit: s}", "time: {unit: s}"), "hand.yaml")


# --- knee_methods.py

def test_the_wald_se_of_a_weighted_hinge_fit_matches_a_numerical_jacobian():
    """Unequal weights (se 1-3 x 4 ms): the knee's Wald se is rss / dof x (J'J)^-1[0, 0] with
    J the weighted residuals' Jacobian, here by central differences at the fitted hinge, in
    Pa (seed-3 survivor knee_methods.py:89, a slope column `* sw` -> `/ sw`: no test
    compared the Wald se with a computation of its own)."""
    from pipeline.analysis import knee_methods as km
    from pipeline.analysis.knee_params import KneeParams
    p = np.linspace(1e5, 5e5, 9)
    y = km.hinge(p, 3e5, 0.6, 1e-7, 2e-6) + 0.004 * np.array([1, -1, 0.5, -0.3, 0.8, -0.9,
                                                                0.2, 0.6, -0.4])
    se = np.array([1, 2, 1, 3, 1, 2, 1, 2, 1]) * 4e-3
    f = km.fit_knee(p, y, se, KneeParams(), np.random.default_rng(1))
    assert f.ok
    theta = np.array([f.knee_candidate_pa, f.tau_at_knee_s, f.slope_below_s_pa,
                      f.slope_above_s_pa])

    def r(t):
        return (km.hinge(p, *t) - y) / se

    step = np.abs(theta) * 1e-6
    jac = np.stack([(r(theta + np.eye(4)[i] * step[i]) - r(theta - np.eye(4)[i] * step[i]))
                    / (2 * step[i]) for i in range(4)], axis=1)
    cov = np.linalg.inv(jac.T @ jac) * float(r(theta) @ r(theta)) / (p.size - 4)
    assert f.knee_se_wald_pa == pytest.approx(math.sqrt(cov[0, 0]), rel=1e-4)
