"""pipeline/ingest/checks.py on runs built in memory (issue 28 item 5: the mutation run's fast
test set for ingest's checks). Each case changes one thing of a good run and reads the
verdict and the message (column, count, first sample, value)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.formats.logrun import LogRun
from pipeline.ingest.checks import OK, RECOVERED, REJECTED, normalize, time_findings
from pipeline.ingest.params import IngestParams
from pipeline.schema import P_ATM_DEFAULT_PA

P_ATM = P_ATM_DEFAULT_PA
N = 1000
T0_NS = 1_765_000_000_000_000_000


def good_meta(**kw) -> dict[str, str]:
    meta = {"run_id": "rig-01_r1", "experiment": "step", "exhaust": "reservoir",
            "supply_gauge_pa": "500000", "reservoir_initial_gauge_pa": "250000",
            "stroke_m": "0.2", "started_at": "2026-12-12T03:12:00+00:00", "source": "rig"}
    meta.update(kw)
    return {k: v for k, v in meta.items() if v is not None}


def good_run(meta=None, n=N, **signals) -> LogRun:
    """1 kHz, 1 s, valve steps at sample 100; pressures absolute Pa, plausible for the meta."""
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * 1_000_000
    valve = np.where(np.arange(n) < 100, 0, 1).astype(np.uint8)
    sig = {"x_m": np.linspace(0.0, 0.2, n),
           "p_a_pa": np.full(n, 3.0e5 + P_ATM), "p_b_pa": np.full(n, 0.2e5 + P_ATM),
           "p_r_pa": np.full(n, 2.5e5 + P_ATM), "p_s_pa": np.full(n, 5.0e5 + P_ATM)}
    sig.update(signals)
    return LogRun("mcap-block", meta if meta is not None else good_meta(), t_ns, True, sig,
                  valve)


def check(run: LogRun, **params):
    return normalize(run, IngestParams(**params), "run.mcap")


def test_a_good_run_passes_with_its_findings_and_table():
    r = check(good_run())
    assert (r.status, r.reasons, r.notes) == (OK, [], [])
    f = r.findings
    assert f["n_samples"] == f["n_samples_read"] == N and f["n_dropouts"] == 0
    assert f["sample_rate_hz"] == pytest.approx(1000.0) and f["n_gaps"] == 0
    assert f["duration_s"] == pytest.approx(0.999) and f["longest_gap_s"] == 0.0
    assert f["t0_ns"] == T0_NS and f["recovered_fraction"] == 1.0
    s = r.samples
    assert s["t_s"].iloc[0] == 0.0 and s["t_s"].iloc[-1] == pytest.approx(0.999, abs=1e-12)
    np.testing.assert_allclose(s["p_s_pa"], 5e5 + P_ATM)
    assert s["valve"].dtype == np.int8 and s["valve"].iloc[100] == 1
    assert r.meta["run_id"] == "rig-01_r1"


def test_relative_times_keep_no_t0():
    run = good_run()
    run.t_absolute = False
    run.t_ns = run.t_ns - T0_NS
    r = check(run)
    assert r.status == OK and r.findings["t0_ns"] is None


def test_metadata_notes_for_source_and_started_at():
    r = check(good_run(good_meta(source=None, started_at=None)))
    assert r.status == OK and r.meta["source"] == "rig"
    assert r.notes == ["metadata has no source; assumed 'rig'", "metadata has no started_at"]
    r = check(good_run(good_meta(started_at="2026-12-12T03:12:00")))
    assert r.notes == ["started_at='2026-12-12T03:12:00' has no UTC offset"]
    r = check(good_run(good_meta(started_at="yesterday")))
    assert r.notes == ["started_at='yesterday' is not ISO 8601"]


def test_missing_metadata_rejects():
    r = check(good_run(good_meta(supply_gauge_pa=None)))
    assert r.status == REJECTED and r.samples is None and r.meta is None
    assert r.reasons[0].startswith("metadata: missing required run metadata: supply_gauge_pa")


def test_metadata_pressures_out_of_range():
    r = check(good_run(good_meta(supply_gauge_pa="5")))      # bar written as Pa
    assert r.status == REJECTED
    assert any("supply_gauge_pa=5 Pa is outside [50000, 1.2e+06] Pa" in m for m in r.reasons)
    r = check(good_run(good_meta(supply_gauge_pa="1300000")))
    assert any("supply_gauge_pa=1.3e+06 Pa is outside" in m for m in r.reasons)
    r = check(good_run(good_meta(reservoir_initial_gauge_pa="530000")))  # > 5e5 + 0.2e5
    assert any("reservoir_initial_gauge_pa=530000 Pa is outside [-20000, 520000]" in m
               for m in r.reasons)
    assert not any("disagrees" in m for m in r.reasons)       # no second message for it
    r = check(good_run(good_meta(reservoir_initial_gauge_pa="-25000")))
    assert any("reservoir_initial_gauge_pa=-25000 Pa is outside" in m for m in r.reasons)
    # inside by less than the tolerance: fine (the sensor agrees too)
    r = check(good_run(good_meta(reservoir_initial_gauge_pa="515000"),
                       p_r_pa=np.full(N, 5.15e5 + P_ATM)))
    assert r.status == OK, r.reasons
    # without a supply the top is max_supply_gauge_pa + tol
    from pipeline.ingest.checks import _metadata_ranges
    p = IngestParams()
    assert _metadata_ranges({"reservoir_initial_gauge_pa": "1210000"}, p) == []
    assert len(_metadata_ranges({"reservoir_initial_gauge_pa": "1230000"}, p)) == 1
    assert _metadata_ranges({"supply_gauge_pa": "x"}, p) == []          # not a number: schema's
    assert _metadata_ranges({"supply_gauge_pa": "50000"}, p) == []      # bounds are inside
    assert _metadata_ranges({"supply_gauge_pa": "1200000"}, p) == []


def test_metadata_disagreeing_with_the_sensors_before_the_step():
    # reservoir measured 1 bar where the metadata says 2.5 (tolerance 0.2e5 + 10 %)
    p_r = np.full(N, 1.0e5 + P_ATM)
    p_r[100:] = 2.5e5 + P_ATM                   # after the step it does not matter
    r = check(good_run(p_r_pa=p_r))
    assert r.status == REJECTED
    (msg,) = [m for m in r.reasons if "disagrees" in m]
    assert msg.startswith("metadata reservoir_initial_gauge_pa=250000 Pa disagrees with the "
                          "measured p_r_pa before the step (100000 Pa gauge, median of samples "
                          "0-99) by more than 45000 Pa")
    # within the tolerance: 2.5e5 - 44 kPa
    r = check(good_run(p_r_pa=np.full(N, 2.5e5 - 44e3 + P_ATM)))
    assert r.status == OK, r.reasons
    r = check(good_run(p_r_pa=np.full(N, 2.5e5 + 46e3 + P_ATM)))
    assert r.status == REJECTED
    # the supply with a tight tolerance (1 kPa + 1 % = 6 kPa; the default is wider than the
    # gauge/absolute confusion, which is then the message)
    tight = dict(metadata_pressure_tolerance_pa=1000.0, metadata_pressure_tolerance_rel=0.01)
    r = check(good_run(p_s_pa=np.full(N, 5e5 - 5.5e3 + P_ATM),
                       p_r_pa=np.full(N, 2.5e5 + P_ATM)), **tight)
    assert r.status == OK, r.reasons
    r = check(good_run(p_s_pa=np.full(N, 5e5 + 6.5e3 + P_ATM)), **tight)
    assert r.reasons == ["metadata supply_gauge_pa=500000 Pa disagrees with the measured p_s_pa "
                         "before the step (506500 Pa gauge, median of samples 0-99) by more "
                         "than 6000 Pa (metadata_pressure_tolerance_pa/_rel)"]
    # a sensor already flagged (here: gauge values) is not compared a second time
    r = check(good_run(p_s_pa=np.full(N, 4.2e5 + P_ATM)))
    assert len(r.reasons) == 1 and "nominal supply as gauge" in r.reasons[0]


def test_before_step_window():
    from pipeline.ingest.checks import _before_step
    assert _before_step(np.array([0, 0, 1, 1])) == slice(0, 2)
    assert _before_step(np.array([1, 1, 1])) == slice(0, 3)
    assert _before_step(np.array([1, 0])) == slice(0, 1)
    assert _before_step(np.array([], dtype=int)) == slice(0, 0)
    assert _before_step(np.r_[np.zeros(250_000), 1]) == slice(150_000, 250_000)


def test_reservoir_sensor_only_dropouts_before_the_step_is_not_compared():
    p_r = np.full(N, 1.0e5 + P_ATM)
    p_r[:40] = np.nan                           # 4 % dropouts, all before the step...
    r = check(good_run(p_r_pa=p_r))
    assert any("disagrees" in m for m in r.reasons)     # ...the rest still compared
    p_r[:100] = np.nan                          # 10 %: too many, and none before the step
    r = check(good_run(p_r_pa=p_r))
    assert not any("disagrees" in m for m in r.reasons)
    assert any("column p_r_pa: 100 missing value(s) (10.00%), first at sample 0; more than "
               "max_dropout_fraction=0.05" in m for m in r.reasons)


def test_duplicates_are_removed_and_the_run_recovered():
    run = good_run()
    k = 10
    keep = np.r_[np.arange(k + 1), k, np.arange(k + 1, N)]      # sample 10 twice
    run.t_ns, run.valve = run.t_ns[keep], run.valve[keep]
    run.signals = {c: v[keep] for c, v in run.signals.items()}
    r = check(run)
    assert r.status == RECOVERED and r.findings["n_duplicates_removed"] == 1
    assert r.reasons == ["removed 1 duplicated sample(s) (same time and values), first at "
                         "sample 11"]
    assert r.findings["n_samples"] == N and r.findings["n_samples_read"] == N + 1
    assert len(r.samples) == N


def test_time_not_increasing_is_rejected_with_counts():
    run = good_run()
    run.t_ns = run.t_ns.copy()
    run.t_ns[20] = run.t_ns[19]                 # repeated time, other values
    run.t_ns[500] = run.t_ns[498]               # backward
    run.signals["x_m"] = run.signals["x_m"].copy()
    r = check(run)
    assert r.status == REJECTED
    (msg,) = [m for m in r.reasons if m.startswith("time not")]
    assert msg == (f"time not increasing: 1 repeated and 1 backward step(s), first at sample 20 "
                   f"(t_ns {T0_NS + 19_000_000} -> {T0_NS + 19_000_000})")
    assert r.findings["sample_rate_hz"] == pytest.approx(1000.0, rel=1e-2)   # of sorted times


def test_a_wrong_timestamp_beyond_the_longest_run():
    run = good_run()
    run.t_ns = run.t_ns.copy()
    run.t_ns[700] = T0_NS + 2 * 86400 * 10**9
    r = check(run)
    assert r.status == REJECTED
    assert r.reasons[0].startswith("time spans 172800 s, more than max_duration_s=86400: a "
                                   f"wrong timestamp (sample 700, t_ns {T0_NS + 2 * 86400 * 10**9})")
    run.t_ns[700] = T0_NS - 2 * 86400 * 10**9  # far before the first sample
    r = check(run)
    assert "(sample 700, " in r.reasons[0]
    assert check(good_run(), max_duration_s=1.0).status == OK        # 0.999 s fits
    assert check(good_run(), max_duration_s=0.998).status == REJECTED


def test_valve_other_than_0_1():
    run = good_run()
    run.valve = run.valve.astype(np.int64)
    run.valve[300] = 2
    run.valve[301] = 3
    r = check(run)
    assert r.reasons == ["column valve: 2 value(s) other than 0/1, first at sample 300 (value 2)"]
    run.valve[300:302] = 1
    run.valve[5] = -1
    assert check(run).reasons == ["column valve: 1 value(s) other than 0/1, first at sample 5 "
                                  "(value -1)"]


def test_infinite_and_missing_values():
    p_a = np.full(N, 3e5 + P_ATM)
    p_a[7] = np.inf
    p_a[9] = np.inf
    r = check(good_run(p_a_pa=p_a))
    assert r.reasons[:1] == ["column p_a_pa: 2 infinite value(s), first at sample 7 (inf)"]
    x = np.linspace(0.0, 0.2, N)
    x[[3, 4, 900]] = np.nan
    r = check(good_run(x_m=x))
    assert r.status == OK and r.findings["n_dropouts"] == 3
    assert r.notes == ["column x_m: 3 missing value(s) (0.30%), first at sample 3"]
    x[:50] = np.nan                              # 51 of 1000: above 5 %
    r = check(good_run(x_m=x))
    assert r.status == REJECTED and "more than max_dropout_fraction=0.05" in r.reasons[0]
    x = np.linspace(0.0, 0.2, N)
    x[:50] = np.nan                              # exactly 5 %: allowed
    assert check(good_run(x_m=x)).status == OK


def test_a_channel_without_any_value():
    r = check(good_run(x_m=np.full(N, np.nan)))
    assert r.reasons == ["column x_m: no position values at all"]
    r = check(good_run(p_r_pa=np.full(N, np.nan)))
    assert r.status == OK and r.notes == ["exhaust=reservoir but the file has no reservoir "
                                          "pressure"]
    r = check(good_run(good_meta(exhaust="atmosphere", reservoir_initial_gauge_pa=None),
                       p_r_pa=np.full(N, np.nan)))
    assert r.status == OK and r.notes == []
    r = check(good_run(p_b_pa=np.full(N, np.nan)))
    assert "column p_b_pa: no values at all" in r.notes
    assert r.findings["n_dropouts"] == 0


def test_impossible_pressures():
    p_b = np.full(N, 0.2e5 + P_ATM)
    p_b[[50, 60]] = -1000.0
    r = check(good_run(p_b_pa=p_b))
    assert r.reasons == ["column p_b_pa: 2 negative absolute pressure(s), first at sample 50 "
                         "(-1000 Pa): gauge values taken as absolute?"]
    p_b[[50, 60]] = 0.2e5 + P_ATM
    p_b[70] = 6e6
    r = check(good_run(p_b_pa=p_b))
    assert r.reasons == ["column p_b_pa: 1 value(s) above max_abs_pressure_pa=5e+06, first at "
                         "sample 70 (6e+06 Pa): wrong unit?"]
    p_b[70] = 5e6                               # at the limit: fine
    assert check(good_run(p_b_pa=p_b)).status == OK


def test_gauge_and_absolute_confusion_of_the_supply():
    gauge = {c: np.full(N, v) for c, v in (("p_s_pa", 5.0e5), ("p_a_pa", 3e5 + P_ATM),
                                            ("p_b_pa", 0.2e5 + P_ATM),
                                            ("p_r_pa", 2.5e5 + P_ATM))}
    r = check(good_run(**gauge))
    assert any(m.startswith("column p_s_pa: median 500000 Pa is the nominal supply as gauge "
                            "(500000 Pa), not absolute (601325 Pa)") for m in r.reasons)
    twice = dict(gauge, p_s_pa=np.full(N, 5e5 + 2 * P_ATM))
    r = check(good_run(**twice))
    assert any(m.startswith("column p_s_pa: median 702650 Pa is near nominal supply + 2 p_atm "
                            "(702650 Pa): absolute values labelled gauge") for m in r.reasons)
    # a supply below p_atm cannot be told apart from gauge: no message of the first kind
    low = good_run(good_meta(supply_gauge_pa="80000", reservoir_initial_gauge_pa="20000"),
                   p_s_pa=np.full(N, 8e4), p_r_pa=np.full(N, 2e4 + P_ATM))
    assert not any("nominal supply as gauge" in m for m in check(low).reasons)


def test_the_vented_chamber_near_vacuum_means_gauge_values():
    r = check(good_run(p_a_pa=np.full(N, 3e5 + P_ATM), p_b_pa=np.full(N, 0.4 * P_ATM)))
    assert r.reasons == [f"columns p_a_pa/p_b_pa: the vented chamber's median pressure is "
                         f"{0.4 * P_ATM:.6g} Pa, below 0.5 x p_atm: gauge values labelled "
                         "absolute"]
    assert check(good_run(p_b_pa=np.full(N, 0.6 * P_ATM))).status == OK
    meta = good_meta(p_atm_pa="90000")
    r = check(good_run(meta, p_a_pa=np.full(N, 3e5 + 9e4), p_b_pa=np.full(N, 0.48 * 9e4),
                       p_r_pa=np.full(N, 2.5e5 + 9e4), p_s_pa=np.full(N, 5e5 + 9e4)))
    assert len(r.reasons) == 1 and "below 0.5 x p_atm" in r.reasons[0]   # meta's p_atm used


def test_position_outside_the_stroke_or_the_limit():
    x = np.linspace(0.0, 0.2, N)
    x[400] = 0.209
    x[401] = 0.3
    r = check(good_run(x_m=x))
    assert r.reasons == ["column x_m: 1 value(s) outside [0, stroke_m=0.2] +- 0.01 m, first at "
                         "sample 401 (0.3 m): wrong unit or sensor fault?"]
    x[401] = 0.205
    x[2] = -0.02
    assert "first at sample 2 (-0.02 m)" in check(good_run(x_m=x)).reasons[0]
    x[2] = -0.005
    assert check(good_run(x_m=x)).status == OK
    x = np.linspace(0.0, 0.2, N) * 1000.0          # mm taken as m, no stroke_m
    r = check(good_run(good_meta(stroke_m=None), x_m=x))
    assert r.reasons[0].startswith("column x_m: 990 value(s) outside +-position_limit_m=2 m "
                                   "(no stroke_m), first at sample 10 (2.002 m)")
    x = np.linspace(-1.9, 1.9, N)
    assert check(good_run(good_meta(stroke_m=None), x_m=x)).status == OK


def test_too_short_runs():
    r = check(good_run(n=49))
    assert r.reasons == ["run too short: 49 sample(s) over 0.048 s; at least min_samples=50 over "
                         "min_duration_s=0.5 s needed"]
    assert check(good_run(n=501)).status == OK            # 0.5 s exactly
    assert check(good_run(n=500)).status == REJECTED
    assert check(good_run(n=60), min_duration_s=0.05).status == OK
    assert check(good_run(n=50), min_duration_s=0.0).status == OK
    r = check(good_run(n=0))
    assert r.status == REJECTED and r.reasons == ["no samples"]


def test_gaps_are_noted_with_the_longest():
    run = good_run()
    run.t_ns = run.t_ns.copy()
    run.t_ns[600:] += 9_000_000                   # one 10 ms interval at a 1 ms median
    r = check(run)
    assert r.status == OK and r.findings["n_gaps"] == 1
    assert r.notes == ["1 gap(s) longer than 3.0 x the median interval, longest 0.01 s"]
    assert r.findings["longest_gap_s"] == pytest.approx(0.01)


def test_time_findings_by_hand():
    t = np.array([0, 10, 20, 31, 41, 100, 110], dtype=np.int64) * 1_000_000
    f = time_findings(t, 3.0)
    assert f["sample_rate_hz"] == pytest.approx(100.0)
    assert f["n_gaps"] == 1 and f["longest_gap_s"] == pytest.approx(0.059)
    regular = np.array([10, 10, 11, 10, 10]) * 1e-3
    assert f["dt_jitter_s"] == pytest.approx(np.std(regular))
    assert f["duration_s"] == pytest.approx(0.110)
    assert time_findings(t, 3.0, dt=np.diff(t)) == f
    one = time_findings(t[:1], 3.0)
    assert one["n_gaps"] == 0 and math.isnan(one["sample_rate_hz"]) and one["duration_s"] == 0.0
    flat = time_findings(np.array([0, 10, 20]), 3.0)
    assert flat["dt_jitter_s"] == 0.0 and flat["n_gaps"] == 0 and flat["longest_gap_s"] == 0.0


def test_damage_found_by_the_reader_is_recovered_with_its_share():
    run = good_run()
    run.damage = ["chunk at byte 4096: bad CRC"]
    run.samples_lost_estimate = 250
    r = check(run)
    assert r.status == RECOVERED and r.findings["recovered_fraction"] == pytest.approx(0.8)
    assert r.reasons == ["damaged file, kept 1000 sample(s), about 80.0% of what it held: "
                         "chunk at byte 4096: bad CRC"]
    r = check(good_run(good_meta(run_id=None)) if False else _damaged_and_bad(run))
    assert r.status == REJECTED and r.reasons[-1].startswith("damaged file")


def _damaged_and_bad(run: LogRun) -> LogRun:
    run.valve = run.valve.astype(np.int64)
    run.valve[0] = 5
    return run


def test_boundaries_that_are_allowed():
    # the vented chamber at exactly gauge_check_fraction x p_atm is not flagged
    assert check(good_run(p_b_pa=np.full(N, 0.5 * P_ATM))).status == OK
    # a span of exactly max_duration_s is allowed (0.999 s)
    assert check(good_run(), max_duration_s=0.999).status == OK


def test_duplicates_removed_beside_a_one_nanosecond_step():
    """After the duplicates go the times must be strictly increasing, and 1 ns is increasing."""
    run = good_run()
    t = run.t_ns.copy()
    t[501:] -= 999_999                          # samples 500 and 501 are 1 ns apart
    keep = np.r_[np.arange(11), 10, np.arange(11, N)]
    run.t_ns, run.valve = t[keep], run.valve[keep]
    run.signals = {c: v[keep] for c, v in run.signals.items()}
    r = check(run)
    assert r.status == RECOVERED, r.reasons
    assert r.findings["n_duplicates_removed"] == 1


def test_a_wrong_timestamp_in_a_run_of_two_samples_is_named():
    """Two samples, the second at the int64 limit (a logger's stuck clock word): the span is
    checked with exact integers first, so the reason is the wrong timestamp (np.diff would
    overflow), beside the run being too short (seed-1 survivor checks.py:139, n > 1 -> n > 2)."""
    run = good_run(n=2)
    run.t_ns = np.array([T0_NS, np.iinfo(np.int64).max], dtype=np.int64)
    r = check(run)
    assert r.status == REJECTED
    assert r.reasons[0].startswith("time spans ") and "a wrong timestamp (sample 1, t_ns " \
        f"{np.iinfo(np.int64).max})" in r.reasons[0]
    assert not any(x.startswith("time not increasing") for x in r.reasons)


def test_a_single_valve_value_of_two_is_rejected():
    run = good_run()
    run.valve = run.valve.astype(np.int64)
    run.valve[300] = 2                                   # the largest value: 2
    assert check(run).reasons == ["column valve: 1 value(s) other than 0/1, first at sample "
                                  "300 (value 2)"]


def test_lenient_metadata_numbers_give_the_default_instead_of_an_error():
    """schema.meta_float(lenient=True), ingest's one reader of metadata numbers: a value that
    is not a number (or not finite) is None for the checks, reported once by check_metadata."""
    from pipeline.errors import SchemaError
    from pipeline.schema import meta_float
    meta = {"run_id": "r1", "a": " 5e5 ", "b": "5 bar", "c": "inf", "d": "", "e": None}
    assert meta_float(meta, "a", None, finite=True, lenient=True) == 5e5
    for key in "bcdef":
        assert meta_float(meta, key, None, finite=True, lenient=True) is None, key
    assert meta_float(meta, "c", None, lenient=True) == math.inf       # finite not asked
    with pytest.raises(SchemaError, match=r"run r1: metadata b='5 bar' is not a number"):
        meta_float(meta, "b", None, lenient=False)
    r = check(good_run(good_meta(supply_gauge_pa="5 bar", stroke_m="inf")))
    assert r.status == REJECTED
    assert r.reasons[0] == "metadata: supply_gauge_pa='5 bar' is not a number"
    # the samples are still checked, with no stroke: the position against position_limit_m
    run = good_run(good_meta(stroke_m="0.2 m"), x_m=np.full(N, 3.0))
    assert any("outside +-position_limit_m=" in x for x in check(run).reasons)


# --- the seed-2 draw's survivors (docs/mutation.md)


def test_time_going_back_in_a_run_of_two_samples_is_named():
    run = good_run(n=2)
    run.t_ns = np.array([T0_NS, T0_NS - 1_000_000], dtype=np.int64)
    reasons = check(run).reasons
    assert "time not increasing: 0 repeated and 1 backward step(s), first at sample 1 (t_ns " \
        f"{T0_NS} -> {T0_NS - 1_000_000})" in reasons


def test_a_position_exactly_at_the_stroke_plus_its_tolerance_is_allowed():
    """x_m reaching stroke_m + position_tolerance_m (and -tol, or +-position_limit_m without a
    stroke) is inside: no finding, and no crash on an empty mask of outside samples."""
    params = IngestParams()
    x = np.linspace(-params.position_tolerance_m, 0.2 + params.position_tolerance_m, N)
    assert check(good_run(x_m=x)).status == OK
    meta = good_meta(stroke_m=None)
    x = np.linspace(-params.position_limit_m, params.position_limit_m, N)
    assert check(good_run(meta, x_m=x)).status == OK
