"""Kinematics on real measured signals: the EvaZillen friction data (CC0, tests/data/evazillen).

Real measurements (not synthetic), from a rig the project did not build: a 3D-printed cylinder
moved back and forth by an external drive at ~10 mm/s (a triangle wave, 10 cycles), laser
position in mm with its zero at the start position (the retracted end lies ~3 mm below it),
sampling irregular (10 ms mostly, 13-21 ms often, gaps of 0.3 s and one of 2.66 s). The columns
are mapped here by hand into the normalized run table (the declarative profile is helper
"profiles"'s); there is no valve column, so the command is derived from the motion (below).

What a person reads from the plot (tests/data/evazillen/README.md; looked at as a PNG of x and
v per file): 20 strokes, alternating, the first an extend; every stroke goes end to end (none
stalled, no stick, no stall); extend at ~8 mm/s and retract at ~12 mm/s in O-ring_3bar; the
velocity is a flat plateau per stroke with a ripple of 1-2 mm/s and no spikes at the uneven
samples; the first extend stroke of O-ring_3bar spans the 2.66 s gap.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.analysis.kinematics import kinematics_for_run, kinematics_params
from pipeline.analysis.velocity import FLAG_IRREGULAR
from pipeline.errors import ParamsError
from pipeline.ingest.checks import time_findings
from pipeline.schema import P_ATM_DEFAULT_PA, PA_PER_BAR, samples_frame

DATA = Path(__file__).resolve().parent / "data" / "evazillen"
PARAMS = yaml.safe_load((Path(__file__).resolve().parents[1] / "params.yaml").read_text())
KP = kinematics_params(PARAMS)
STROKE_M = 0.040          # the drive's travel, ~40 mm (39.8 mm measured in O-ring_3bar)


def _valve_from_motion(x_m: np.ndarray, hysteresis_m: float = 0.001) -> np.ndarray:
    """1 from each lower turning point to the next upper one (position rising), else 0."""
    valve = np.zeros(x_m.size, dtype=np.int8)
    state, ext, turn = 1, x_m[0], 0
    for i, xi in enumerate(x_m):
        if (state == 1 and xi > ext) or (state == 0 and xi < ext):
            ext, turn = xi, i
        elif abs(xi - ext) > hysteresis_m:
            valve[turn:i] = 1 - state                   # the new state from the turning point
            state, ext, turn = 1 - state, xi, i
        valve[i] = state
    return valve


def _load(name: str, shift_m: float = 0.0):
    """(t_s, x_m, normalized sample table) of one file; columns per its README."""
    a = np.loadtxt(DATA / f"{name}.csv")
    t = a[:, 0] / 1000.0                                # ms -> s
    x = a[:, 4] / 1000.0 + shift_m                      # laser, mm -> m
    p = a[:, 5] * PA_PER_BAR + P_ATM_DEFAULT_PA         # gauge bar -> absolute Pa
    nan = np.full(t.size, np.nan)                       # no chamber B, reservoir or supply
    return t, x, samples_frame(t, x, p, nan, nan, nan, _valve_from_motion(x))


def _meta(name):
    return {"run_id": name, "source": "rig", "stroke_m": str(STROKE_M)}


def _slope_reference(t, x, half_s=0.1):
    """Least-squares slope of x over t +- half_s (0.2 s) at every sample (NaN near the ends)."""
    lo = np.searchsorted(t, t - half_s, side="left")
    hi = np.searchsorted(t, t + half_s, side="right")
    c = lambda a: np.concatenate([[0.0], np.cumsum(a)])       # noqa: E731
    n = hi - lo
    st, sx, stt, stx = (c(a)[hi] - c(a)[lo] for a in (t - t[0], x, (t - t[0]) ** 2,
                                                         (t - t[0]) * x))
    den = n * stt - st * st
    ref = (n * stx - st * sx) / np.where(den > 0, den, np.nan)
    ok = (n >= 8) & (t - t[0] > half_s) & (t[-1] - t > half_s)
    return np.where(ok, ref, np.nan)


def _away_from_turns(t, valve, margin_s=0.2):
    edges = t[np.flatnonzero(np.diff(valve)) + 1]
    return np.min(np.abs(t[:, None] - edges[None, :]), axis=1) > margin_s


@pytest.fixture(scope="module")
def oring():
    t, x, frame = _load("O-ring_3bar")
    return t, x, frame, kinematics_for_run(_meta("O-ring_3bar"), frame, KP)


def test_oring_strokes_speeds_and_flags_as_read_from_the_plot(oring):
    t, x, frame, rk = oring
    st, s = rk.strokes, rk.summary
    assert len(st) == 20
    assert st["direction"].tolist() == ["extend", "retract"] * 10
    assert st["full"].all() and not st["stalled"].any()
    assert s["stalled_strokes"] == 0 and s["stall_events"] == 0
    assert s["stick_slip_events"] == 0 and rk.events.empty
    ext = st[st["direction"] == "extend"]
    ret = st[st["direction"] == "retract"]
    assert ext["mean_v_m_s"].between(0.0070, 0.0085).all()      # ~8 mm/s out
    assert ret["mean_v_m_s"].between(0.0115, 0.0122).all()      # ~12 mm/s back
    assert ret["peak_v_m_s"].max() < 0.016


def test_oring_positions_from_the_rigs_retracted_end(oring):
    t, x, frame, rk = oring
    s = rk.summary
    # the laser's zero is the start position; the retracted end is 2.93 mm below it: reported
    assert s["x_rest_m"] == pytest.approx(-0.00293, abs=1e-4)
    assert "offset" in s["position_note"] and "-2.93 mm" in s["position_note"]
    assert "implausible" not in s["position_note"]
    # an offset cannot flip a flag: the same log shifted by -3 or +3 mm gives the same strokes
    for shift in (-0.003, 0.003):
        _, _, fr = _load("O-ring_3bar", shift)
        r2 = kinematics_for_run(_meta("O-ring_3bar"), fr, KP)
        for col in ("direction", "full", "reached_end", "stalled"):
            assert r2.strokes[col].tolist() == rk.strokes[col].tolist(), (shift, col)
        np.testing.assert_allclose(r2.strokes["travel_m"], rk.strokes["travel_m"], atol=1e-9)
        assert r2.summary["x_rest_m"] == pytest.approx(s["x_rest_m"] + shift, abs=1e-9)
    # an offset beyond max_offset_fraction x stroke_m is called implausible
    _, _, fr = _load("O-ring_3bar", 0.010)
    far = kinematics_for_run(_meta("O-ring_3bar"), fr, KP)
    assert "implausible offset" in far.summary["position_note"]


def test_oring_motion_threshold_scales_with_this_slow_rig(oring):
    t, x, frame, rk = oring
    s = rk.summary
    # the piston never rests (a triangle wave): no still time, no noise floor from motion
    # (with the paper's speeds: 39 s of 83 s "still", a "noise floor" of 9.5 mm/s)
    assert s["still_s"] < 1.0
    assert not (s["v_noise_floor_m_s"] > 0.002)
    # the paper's 0.07 m/s is far above this rig's ~10 mm/s strokes: scaled, and said so
    assert s["threshold_basis"].startswith("slow rig")
    assert s["stroke_speed_m_s"] == pytest.approx(0.0116, abs=0.001)
    assert s["threshold_m_s"] == pytest.approx(0.07 * s["stroke_speed_m_s"] / 0.34, rel=1e-9)


def test_oring_gaps_counted_as_ingest_counts_them_and_strokes_spanning_them(oring):
    t, x, frame, rk = oring
    s, st = rk.summary, rk.strokes
    ingest = time_findings(np.round(t * 1e9).astype(np.int64),
                           PARAMS["ingest"]["gap_factor"])
    assert s["gaps"] == ingest["n_gaps"] == 3
    assert ingest["longest_gap_s"] == pytest.approx(2.66)
    assert s["strokes_spanning_gaps"] == int((st["gaps"] > 0).sum()) == 3
    first = st.iloc[0]
    assert first["gaps"] == 1 and first["gap_s"] == pytest.approx(2.66)


def test_oring_velocity_on_uneven_samples_has_no_spikes(oring):
    t, x, frame, rk = oring
    v = rk.velocity["v_m_s"].to_numpy()
    flags = rk.velocity["flags"].to_numpy()
    irregular = (flags & FLAG_IRREGULAR) != 0
    assert rk.summary["irregular_steps"] > 100 and irregular.sum() > 200
    ref = _slope_reference(t, x)
    sel = np.isfinite(ref) & np.isfinite(v) & _away_from_turns(t, frame["valve"].to_numpy())
    err = v[sel] - ref[sel]
    # measured: rms 0.35 mm/s, worst 2.0 mm/s, worst at an uneven sample 1.4 mm/s (without the
    # even grid the filter took every step as 10 ms: spikes of -20 / +13 mm/s, issue 26)
    assert np.sqrt(np.mean(err ** 2)) < 0.0006
    assert np.abs(err).max() < 0.003
    assert np.abs(v[sel & irregular] - ref[sel & irregular]).max() < 0.002


@pytest.mark.parametrize("name, gaps", [("Kidney_lc_2bar", 0), ("Stadium_lc_2bar", 7),
                                        ("KDN_7bar", 3)])
def test_other_files_strokes_and_velocity(name, gaps):
    t, x, frame = _load(name)
    rk = kinematics_for_run(_meta(name), frame, KP)
    st, s = rk.strokes, rk.summary
    assert st["direction"].tolist() == ["extend", "retract"] * 10
    assert s["stick_slip_events"] == 0 and s["stall_events"] == 0
    ingest = time_findings(np.round(t * 1e9).astype(np.int64), PARAMS["ingest"]["gap_factor"])
    assert s["gaps"] == ingest["n_gaps"] == gaps
    assert s["threshold_basis"].startswith("slow rig")
    ref = _slope_reference(t, x)
    v = rk.velocity["v_m_s"].to_numpy()
    sel = np.isfinite(ref) & np.isfinite(v) & _away_from_turns(t, frame["valve"].to_numpy())
    err = v[sel] - ref[sel]
    assert np.sqrt(np.mean(err ** 2)) < 0.0012          # measured 0.6-0.9 mm/s (drive ripple)
    assert np.abs(err).max() < 0.005


def test_sixty_hertz_file_needs_windows_that_fit_and_says_which_key():
    t, x, frame = _load("Circle_2bar")                  # median step 17 ms: 59 Hz
    with pytest.raises(ParamsError, match=r"kinematics.velocity.break_window_s = 0.04 s is 2 "
                                          r"sample\(s\) at 58.82\d* Hz"):
        kinematics_for_run(_meta("Circle_2bar"), frame, KP)
    kp = dataclasses.replace(
        KP, velocity=dataclasses.replace(KP.velocity, break_window_s=0.06, edge_fit_s=0.1),
        stick_slip=dataclasses.replace(KP.stick_slip, min_duration_s=0.04))
    rk = kinematics_for_run(_meta("Circle_2bar"), frame, kp)
    assert rk.strokes["direction"].tolist() == ["extend", "retract"] * 10
    assert rk.summary["stick_slip_events"] == 0 and rk.summary["irregular_steps"] > 500


def test_one_gap_factor_for_ingest_and_kinematics():
    # kinematics has no gap factor of its own: ingest.gap_factor sets both counts
    t, x, frame = _load("O-ring_3bar")
    params = {**PARAMS, "ingest": {**PARAMS["ingest"], "gap_factor": 1.5}}
    kp = kinematics_params(params)
    assert kp.velocity.gap_factor == 1.5
    rk = kinematics_for_run(_meta("O-ring_3bar"), frame, kp)
    n = time_findings(np.round(t * 1e9).astype(np.int64), 1.5)["n_gaps"]
    assert rk.summary["gaps"] == n > 50            # 92 (15 ms steps at 1.5 x 10 ms are not)
