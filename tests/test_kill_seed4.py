"""Tests for the survivors of the fresh seed-4 mutation draw (issue 28 item 5, docs/mutation.md
"A fresh draw after the seed-3 tests (seed 4)"), written after its rate was recorded. Each
names the survivor it kills; each was seen failing with that mutant applied by hand."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis import knee
from pipeline.analysis import knee_params as kp
from pipeline.analysis import knee_threshold as kt
from pipeline.analysis import kneecurve as kc
from pipeline.analysis.knee_params import KneeParams

P_ATM = 101325.0


# --- the frozen result and parameter classes of the item-5 modules

def _frozen_classes():
    from pipeline.analysis import airbalance, knee_methods, stepmeasure, stickslip
    from pipeline.analysis.validate import paper
    from pipeline.formats import mcap_read, profile
    return [mcap_read.McapLimits, profile.ColumnSpec, profile.CsvDialect, profile.Profile,
            stepmeasure.Crossing, stickslip.StickSlipParams, stickslip.RigThreshold,
            airbalance.CycleBalance, knee.CRe, kp.KneeParams, knee_methods.KneeFit, kt.Levels,
            kt.ThresholdKnee, kc.CurveKnee, paper.PaperSpec]


@pytest.mark.parametrize("cls", _frozen_classes(), ids=lambda c: c.__name__)
def test_results_and_parameters_cannot_be_changed_once_made(cls):
    """Every dataclass these modules return or take as parameters is frozen: a field cannot
    be set on an instance (params are parts of memo keys and lru_cache keys, results are
    shared between tables; seed-4 survivors knee_methods.py:39, knee_params.py:52 and
    airbalance.py:39, `frozen=True` -> False)."""
    obj = object.__new__(cls)
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(obj, dataclasses.fields(cls)[0].name, None)


def test_knee_params_are_hashable_as_a_memo_key_part():
    p = KneeParams()
    assert hash(p) == hash(dataclasses.replace(p))


# --- knee.py's curve for the figure (knee_curve)

def _group(tau_by_pa: dict, censored_at: dict | None = None):
    rows = [{"p_r0_gauge_pa": q, "tau_c_s": tau, "se_tau_c_s": 0.01, "status": "ok",
             "knee_role": "measured", "tau_c_lower_bound_s": math.nan}
            for q, tau in tau_by_pa.items()]
    rows += [{"p_r0_gauge_pa": q, "tau_c_s": math.nan, "se_tau_c_s": math.nan,
              "status": "censored", "knee_role": "censored", "tau_c_lower_bound_s": lb}
             for q, lb in (censored_at or {}).items()]
    return pd.DataFrame(rows)


def test_the_figures_knee_curve_is_scipys_pchip_through_the_levels_and_nan_outside():
    """Levels already monotone with equal se (the isotonic fit is the data), a censored top
    level at its lower bound: knee_curve is scipy's PchipInterpolator through them on
    [first level, last level], ends included, and NaN outside (seed-4 survivors knee.py:327,
    the lower bound column read only when absent; :336, the first level itself left out;
    :338, None returned)."""
    from scipy.interpolate import PchipInterpolator
    p = np.arange(5) * 1e5
    v = [0.60, 0.60, 0.62, 0.70, 0.90]
    g = _group(dict(zip(p, v)), censored_at={5e5: 1.2})
    grid = np.array([-1.0, 0.0, 0.3e5, 2.5e5, 4.9e5, 5e5, 5.1e5])
    out = knee.knee_curve(g, grid)
    want = PchipInterpolator(np.append(p, 5e5), v + [1.2])(grid[1:-1])
    assert np.isnan(out[0]) and np.isnan(out[-1])
    np.testing.assert_allclose(out[1:-1], want, rtol=1e-12)


def test_the_knee_curve_of_two_levels_is_the_straight_line():
    """Two levels: the monotone cubic is the chord (seed-4 survivor kneecurve.py:83, the slopes
    of two points returned None)."""
    out = knee.knee_curve(_group({1e5: 0.6, 3e5: 0.8}), np.array([1e5, 2e5, 2.5e5, 3e5]))
    np.testing.assert_allclose(out, [0.6, 0.7, 0.75, 0.8], rtol=1e-12)
    np.testing.assert_allclose(kc.pchip_slopes(np.array([1e5, 3e5]), np.array([0.6, 0.8])),
                               [1e-6, 1e-6], rtol=1e-12)


def test_the_monotone_fit_pools_violators_by_inverse_variance():
    """Levels 0.70 (se 0.01) then 0.64 (se 0.03) violate the order: they pool to their mean
    weighted by 1 / se^2, not the plain mean (seed-4 survivor kneecurve.py:108, `se > 0` ->
    `se > 1`, weighted only errors above a second)."""
    y, _ = kc.monotone_curve(np.array([1e5, 2e5, 3e5]), np.array([0.60, 0.70, 0.64]),
                             np.array([0.01, 0.01, 0.03]))
    pooled = (0.70 / 0.01 ** 2 + 0.64 / 0.03 ** 2) / (1 / 0.01 ** 2 + 1 / 0.03 ** 2)
    np.testing.assert_allclose(y, [0.60, pooled, pooled], rtol=1e-12)


# --- knee_threshold.py

def _levels(top: float, top_se: float):
    p = np.arange(9) * 0.5e5
    v = np.array([0.60, 0.60, 0.60, 0.60, 0.60, 0.61, 0.62, 0.625, top])
    se = np.array([0.01] * 3 + [0.005] * 5 + [top_se])
    return kt.Levels(p, v, se, np.zeros(9, bool), np.ones(9, int))


def test_a_rise_within_the_flat_means_interval_is_within_noise():
    """Three flat levels 0.60 s, se 0.01 each: the flat mean's se is sqrt(3 x 0.01^2) / 3 and
    thr_hi = (0.60 + z se) x 1.05 = 0.6419 s; the top level's lower end (value - z x 0.001)
    must clear it: 0.640 s does not (within noise), 0.646 s does (seed-4 survivor
    knee_threshold.py:135, `se ** 2` -> `se ** 3`, shrank the flat interval)."""
    z = 1.959963984540054
    thr_hi = (0.60 + z * math.sqrt(3 * 0.01 ** 2) / 3) * 1.05
    assert 0.640 - z * 0.001 < thr_hi < 0.646 - z * 0.001
    tk = kt.threshold_knee(_levels(0.640, 0.001), 4e5, KneeParams(), np.random.default_rng(0))
    assert tk.status == kp.STATUS_WITHIN_NOISE
    tk = kt.threshold_knee(_levels(0.646, 0.001), 4e5, KneeParams(), np.random.default_rng(0))
    assert tk.status == kp.STATUS_OK


def test_a_deterministic_design_knee_has_no_open_interval():
    """deterministic: no draws, no interval, so nothing open (seed-4 survivor
    knee_threshold.py:142, `interval_open = False` -> True)."""
    tk = kt.threshold_knee(_levels(0.70, 0.0), 4e5, KneeParams(), np.random.default_rng(0),
                           deterministic=True)
    assert tk.status == kp.STATUS_OK and tk.interval_open is False
    assert math.isnan(tk.knee_lo_pa) and math.isnan(tk.knee_hi_pa)


# --- knee_methods.py

def test_kneedle_moves_with_the_pressure_reference():
    """Kneedle scales both axes to [0, 1]: the same curve in gauge and absolute pressure gives
    the same level, offset by p_atm (seed-4 survivor knee_methods.py:270, the x range
    `levels[-1] - levels[0]` -> `+`, depended on the reference)."""
    from pipeline.analysis import knee_methods as km
    p = np.arange(9) * 0.5e5
    y = 0.6 + 0.05 * np.exp(p / 1e5)
    k_gauge = km.kneedle(p, y)
    assert 0.0 < k_gauge < 4e5
    assert km.kneedle(p + P_ATM, y) == k_gauge + P_ATM


# --- stickslip.py: a run's strokes by their table

def test_a_run_reads_each_strokes_direction_as_plus_or_minus_one():
    """A stroke table of an extending stroke at 0.06 m/s (never above threshold + hysteresis
    = 0.09: never armed) and a retracting one at 0.3 m/s, each with a 30 ms dip to 0.01 m/s:
    stick_slip_events gives what stroke_events gives with direction +1 and -1, the
    retracting stroke's stick-slip alone (seed-4 survivor stickslip.py:180, `d = 1` -> 2 for
    extend, armed the slow stroke at half the speed; after main's compiled pass, both its
    `np.where(... == "extend", 1, -1)` and the per-stroke loop's line)."""
    from pipeline.analysis.stickslip import StickSlipParams, stick_slip_events, stroke_events
    P = StickSlipParams()
    dt = 0.001

    def leg(speed):
        v = np.r_[np.full(100, speed), np.full(30, 0.01), np.full(100, speed)]
        return v, np.concatenate([[0.0], np.cumsum(v[:-1]) * dt])
    v_out, dx_out = leg(0.06)
    v_back, dx_back = leg(0.3)
    n = v_out.size
    x = np.r_[0.02 + dx_out, 0.18 - dx_back]
    vel = np.r_[v_out, -v_back]
    t = np.arange(2 * n) * dt
    strokes = pd.DataFrame({"stroke": [0, 1], "direction": ["extend", "retract"],
                            "i_start": [0, n], "i_end": [n, 2 * n]})
    ev = stick_slip_events(t, x, vel, strokes, stroke_m=0.2, params=P, run_id="r")
    want = (stroke_events(t, x, vel, 0, n, 1, stroke_m=0.2, params=P, stroke=0, run_id="r")
            + stroke_events(t, x, vel, n, 2 * n, -1, stroke_m=0.2, params=P, stroke=1,
                            run_id="r"))
    assert [(r[1], r[2]) for r in want] == [(1, "stick-slip")]
    assert [tuple(r) for r in ev.itertuples(index=False)] == [tuple(r) for r in want]
    # starts counted from the end (a slice): the per-stroke loop, not the compiled pass
    from_end = strokes.assign(i_start=[-2 * n, -n])
    ev = stick_slip_events(t, x, vel, from_end, stroke_m=0.2, params=P, run_id="r")
    assert [tuple(r) for r in ev.itertuples(index=False)] == [tuple(r) for r in want]


# --- knee_params.py: lmfit without matplotlib, and a process that has matplotlib

def test_lmfit_in_a_process_with_matplotlib_leaves_that_matplotlib_in_place():
    """A process that imported matplotlib (the report) and then fits a knee: lmfit_module
    imports lmfit as it is, and sys.modules keeps the same matplotlib module (seed-4 survivor
    knee_params.py:39, `or` -> `and`, hid matplotlib while importing lmfit and then removed
    the real one from sys.modules)."""
    import subprocess
    import sys
    code = ("import sys, matplotlib\n"
            "m = sys.modules['matplotlib']\n"
            "from pipeline.analysis.knee_params import lmfit_module\n"
            "lmfit_module()\n"
            "assert sys.modules.get('matplotlib') is m, 'matplotlib module replaced or removed'\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]


# --- ingest checks: the supply's gauge / absolute confusion at a tie

def test_a_supply_median_halfway_to_twice_p_atm_is_not_called_absolute_labelled_gauge():
    """The supply sensor's median exactly halfway between the expected absolute value and
    that + p_atm: it is no nearer the second, so no 'absolute values labelled gauge' (seed-4
    survivor checks.py:331, `<` -> `<=`, said it on a tie)."""
    from test_kill_checks import P_ATM as P_ATM_CHECKS, N, check, good_run
    half = 5e5 + P_ATM_CHECKS + P_ATM_CHECKS / 2
    r = check(good_run(p_s_pa=np.full(N, half)))
    assert not any("absolute values labelled gauge" in m for m in r.reasons + r.notes)
    r = check(good_run(p_s_pa=np.full(N, half + 1.0)))
    assert any("absolute values labelled gauge" in m for m in r.reasons + r.notes)


# --- profile.py and dialects.py: what a reader is told

from pipeline.formats.profile import ProfileError, parse_profile  # noqa: E402
from test_kill_dialects import PROFILE, _read  # noqa: E402


def test_profile_metadata_numbers_are_text_as_written_whole_floats_without_point():
    """metadata given as YAML numbers and booleans is text: 500000.0 -> '500000', 2.5 ->
    '2.5', true -> 'true' (seed-4 survivor profile.py:434, a whole float's text -> None)."""
    prof = parse_profile(PROFILE.replace('supply_gauge_pa: "500000"',
                                         "supply_gauge_pa: 500000.0, stroke_m: 2.5, x: true"),
                         "hand.yaml")
    assert prof.metadata["supply_gauge_pa"] == "500000"
    assert prof.metadata["stroke_m"] == "2.5" and prof.metadata["x"] == "true"


def test_an_unknown_unit_names_the_choices_iso_only_for_time():
    """An unknown time unit lists the units and iso (date-time text); an unknown pressure unit
    lists the pressure units without iso (seed-4 survivor profile.py:294, `==` -> `!=`)."""
    with pytest.raises(ProfileError, match=r"time.unit: unknown unit 'fortnight'; expected one "
                                           r"of .*, iso \(date-time text\)$"):
        parse_profile(PROFILE.replace("time: {name: t, unit: s}",
                                      "time: {name: t, unit: fortnight}"), "hand.yaml")
    with pytest.raises(ProfileError, match=r"p_a_pa.unit: unknown unit 'furlong'") as e:
        parse_profile(PROFILE.replace("{name: pa, unit: bar", "{name: pa, unit: furlong"),
                      "hand.yaml")
    assert "iso" not in str(e.value)


def test_unmapped_columns_are_named_twelve_at_most():
    """Fourteen columns the profile does not map: the note counts 14 and names the first 12,
    then '...' (seed-4 survivor dialects.py:206, `[:12]` -> `[:13]`)."""
    extra = [f"c{i}" for i in range(1, 15)]
    head = "t,x,pa,pb,ps,v," + ",".join(extra)
    rows = "".join(f"{t},1,1,5,5,{v}," + ",".join("0" * 14) + "\n"
                   for t, v in (("0", 0), ("0.01", 1)))
    run = _read(head + "\n" + rows)
    want = ("14 column(s) not mapped by the profile ignored: " + ", ".join(extra[:12]) + " ...")
    assert want in run.notes


def test_a_repeated_metadata_key_is_named_by_its_file_line():
    """'# run_id=r2' on line 2 after '# run_id=r1' on line 1: the note names line 2 (seed-4
    survivor dialects.py:276, `i + 1` -> `i + 2`)."""
    run = _read("# run_id=r1\n# run_id=r2\nt,x,pa,pb,ps,v\n0,1,1,5,5,0\n0.01,2,1,5,5,1\n",
                PROFILE.replace("header_row: 0", "header_row: 2"))
    assert "metadata key 'run_id' repeated on line 2; the first is used" in run.notes


# --- stepmeasure.py

from pipeline.analysis import stepmeasure as sm  # noqa: E402


def test_the_envelope_is_the_running_max_and_the_running_min_from_the_end():
    """By hand (seed-4 survivor stepmeasure.py:52, `x[::-1]` -> `x[::-2]`)."""
    hi, lo = sm.envelope(np.array([3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0]))
    np.testing.assert_array_equal(hi, [3, 3, 4, 4, 5, 9, 9, 9])
    np.testing.assert_array_equal(lo, [1, 1, 1, 1, 2, 2, 2, 6])


def test_the_first_estimate_brackets_a_noisy_crossing_by_the_samples_around_it():
    """x at or above 0.5 first at sample 2, last below it at sample 4: the midpoint of t[1]
    (the sample before the first) and t[5] (the sample after the last) (seed-4 survivor
    stepmeasure.py:65, `i_last + 1` -> `i_last + 2`)."""
    t = np.arange(10) * 0.1
    x = np.array([0.0, 0.2, 0.6, 0.4, 0.45, 0.7, 0.8, 0.9, 1.0, 1.0])
    assert sm._first_estimate(t, sm.envelope(x), 0.5) == pytest.approx(0.5 * (0.1 + 0.5))


def test_median_draws_of_correlated_noise_spread_as_the_effective_count_says():
    """99 values, phi 0.5: they are worth n (1 - phi) / (1 + phi) = 33 independent ones, so the
    bootstrap median is the quantile at Beta(17, 17), sd 1 / sqrt(4 x 35) of the range (seed-4
    survivor stepmeasure.py:452, `n * (1 - phi)` -> `n / (1 - phi)`, drew as from 132)."""
    v = np.arange(99.0)
    d = sm.median_draws(v, 20000, np.random.default_rng(0), phi=0.5) / 99.0
    assert float(np.std(d)) == pytest.approx(1.0 / math.sqrt(4 * 35), rel=0.05)
    d0 = sm.median_draws(v, 20000, np.random.default_rng(0)) / 99.0
    assert float(np.std(d0)) == pytest.approx(1.0 / math.sqrt(4 * 101), rel=0.05)


# --- validate/insample.py

def test_supplies_one_pascal_apart_are_two():
    """step_supplies keeps supplies apart by >= 1 Pa (tests/test_kill_insample.py): exactly
    1 Pa apart are two, 0.99 Pa one (seed-4 survivor insample.py:143, `< 1.0` -> `<= 1.0`)."""
    from pipeline.analysis.validate import insample as ins
    from test_kill_insample import run
    assert ins.step_supplies([run(ps=5e5), run(ps=5e5 + 1.0)]) == [5e5, 5e5 + 1.0]
    assert ins.step_supplies([run(ps=5e5), run(ps=5e5 + 0.99)]) == [5e5]


# --- mcap_read.py: the resync after damage

def test_reading_resumes_at_an_empty_chunk_of_the_smallest_size_after_damage():
    """A Chunk record of 40 bytes (no compression name, no records: the smallest the spec
    allows) right after a chunk whose length is broken: the resync resumes at it, and the
    damage names the bytes up to it (seed-4 survivor mcap_read.py:116, `length < 40` ->
    `<= 40`, refused it and resumed one record later)."""
    import io
    import struct

    from mcap.writer import CompressionType

    from pipeline.formats.mcap_read import read_mcap
    from test_kill_seed3 import _block_file, _chunk_offsets
    data, _ = _block_file(CompressionType.NONE)
    chunks = _chunk_offsets(data)
    empty = b"\x06" + struct.pack("<Q", 40) + struct.pack("<QQQI", 0, 0, 0, 0) + \
        struct.pack("<I", 0) + struct.pack("<Q", 0)
    assert len(empty) == 49
    bad = bytearray(data[:chunks[2]] + empty + data[chunks[2]:])
    struct.pack_into("<Q", bad, chunks[1] + 1, len(bad) * 10)
    run = read_mcap(io.BytesIO(bytes(bad)), "e.mcap")
    assert (f"unreadable data at bytes {chunks[1]}..{chunks[2]} (Chunk); resumed at the next "
            "chunk") in run.damage
