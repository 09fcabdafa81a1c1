"""Stick-slip and stalls: hysteresis, minimum duration, recall against known sticks."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.analysis.kinematics import KinematicsParams, kinematics_for_run
from pipeline.analysis.kinematics_synth import Stick, measure_position, synthetic_run
from pipeline.analysis.stickslip import (StickSlipParams, per_stroke_totals, schmitt_slow,
                                         stick_slip_events, stroke_events)
from pipeline.errors import AnalysisError, ParamsError
from pipeline.params import build
from pipeline.schema import samples_frame

SSP = StickSlipParams()
META = {"run_id": "r", "stroke_m": "0.35", "reservoir_volume_m3": "0.002",
        "experiment": "cyclic", "exhaust": "reservoir"}


def _frame(t, x, valve, p_r=None):
    n = t.size
    p = np.full(n, 2e5) if p_r is None else p_r
    return samples_frame(t, x, p, p, p, np.full(n, 6e5), valve)


def test_schmitt_trigger_exact():
    s = np.array([0.1, 0.06, 0.08, 0.069, np.nan, 0.085, 0.095, 0.05, 0.2])
    got = schmitt_slow(s, 0.07, 0.09)
    assert got.tolist() == [False, True, True, True, True, True, False, True, False]


def _straight_stroke(v_profile, fs=1000.0):
    """One extend stroke from x = 0 with the given velocity samples (m/s)."""
    t = np.arange(v_profile.size) / fs
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v_profile[1:] + v_profile[:-1]) / fs)])
    return t, x


def test_noise_at_the_threshold_is_one_event_not_fifty():
    fs = 1000.0
    rng = np.random.default_rng(0)
    v = np.full(1500, 0.3)
    v[400:900] = 0.07 + rng.normal(0, 0.006, 500)      # hovers at the threshold for 0.5 s
    t, x = _straight_stroke(v, fs)
    ev = stroke_events(t, x, v, 0, t.size, +1, stroke_m=0.35, params=SSP)
    assert len(ev) == 1
    assert ev[0][2] == "stick-slip"
    assert 0.3 < ev[0][5] < 0.55
    # without hysteresis the same signal gives many events
    many = stroke_events(t, x, v, 0, t.size, +1, stroke_m=0.35,
                         params=StickSlipParams(hysteresis_m_s=0.0, min_duration_s=0.002))
    assert len(many) > 5


def test_minimum_duration_acceleration_and_braking():
    fs = 1000.0
    v = np.full(1400, 0.22)
    v[:60] = np.linspace(0, 0.22, 60)                  # acceleration from rest
    v[500:510] = 0.03                                  # 10 ms dip: shorter than 20 ms
    v[800:840] = 0.03                                  # 40 ms: an event
    v[1300:] = np.linspace(0.22, 0.0, 100)             # braking to rest before the end
    t, x = _straight_stroke(v, fs)
    assert x[-1] < 0.35
    ev = stroke_events(t, x, v, 0, t.size, +1, stroke_m=0.35, params=SSP)
    kinds = [(e[2], round(e[3], 3)) for e in ev]
    # the 40 ms dip is stick-slip; the final slow-down inside the band with no edge after it
    # is a stall (the piston stops short of the end); the start and the 10 ms dip are nothing
    assert kinds[0] == ("stick-slip", 0.8)
    assert all(k != "stick-slip" or t0 == 0.8 for k, t0 in kinds)
    assert ev[0][5] == pytest.approx(0.04, abs=0.002)
    assert ev[0][6] == pytest.approx(0.03)


@pytest.mark.parametrize("fs", [100.0, 1000.0])
def test_stick_slip_recall_on_synthetic_sticks(fs):
    rng = np.random.default_rng(7)
    # one stick in each of 19 strokes, 30-200 ms at 20-80 % of the stroke; a stall in the last
    sticks = tuple(Stick(k, float(rng.uniform(0.2, 0.8)), float(rng.uniform(0.03, 0.2)))
                   for k in range(19))
    sticks += (Stick(19, 0.5, np.inf),)
    run = synthetic_run(fs, n_strokes=20, sticks=sticks)
    x = measure_position(run.x_m, np.random.default_rng(8))
    rk = kinematics_for_run(META, _frame(run.t_s, x, run.valve), KinematicsParams())
    ev = rk.events
    ss = ev[ev["kind"] == "stick-slip"]
    holds = run.sticks[:-1]
    assert len(holds) == 19
    found = [((ss["t_start_s"] <= h1) & (ss["t_end_s"] >= h0)).any() for h0, h1 in holds]
    # these analytic holds stop from cruise speed within one sample (a velocity jump no piston
    # makes mid-stroke); since mid-travel corners are no longer cut (issue 27: the velocity is
    # continuous there), the 8 Hz low-pass smooths the two holds shorter than 40 ms (31 and
    # 37-38 ms) above the threshold: every hold of 40 ms or more is found, 17 of 19 in all
    long_ = [f for f, (h0, h1) in zip(found, holds) if h1 - h0 >= 0.04]
    assert all(long_) and len(long_) >= 15
    assert sum(found) >= 17
    assert len(ss) <= len(holds)                        # no extra events
    stalls = ev[ev["kind"] == "stall"]
    assert stalls["stroke"].tolist() == [19]
    st = rk.strokes
    assert st.loc[19, "stalled"] and st.loc[19, "stall_event"]
    assert st["stalled"].sum() == 1
    assert st["stick_slip_n"].sum() == len(ss)
    np.testing.assert_allclose(st["stick_slip_s"].sum(), ss["duration_s"].sum())
    assert rk.summary["stick_slip_events"] == len(ss) and rk.summary["stall_events"] == 1
    # every event lies within the 5-95 % band
    assert ((ev["fraction"] >= 0.05) & (ev["fraction"] <= 0.95)).all()


def test_clean_run_has_no_events():
    run = synthetic_run(100.0, n_strokes=8)
    x = measure_position(run.x_m, np.random.default_rng(9))
    rk = kinematics_for_run(META, _frame(run.t_s, x, run.valve), KinematicsParams())
    assert rk.events.empty
    assert not rk.strokes["stalled"].any()
    assert (rk.strokes["stick_slip_s"] == 0).all()


def _emulated(scenario, fs):
    from pipeline.model.emulate import SensorParams, measure
    from pipeline.model.params import model_params
    from pipeline.model.scenarios import scenario_specs
    from pipeline.model.simulate import simulate
    params = yaml.safe_load((Path(__file__).resolve().parents[1] / "params.yaml").read_text())
    sim = simulate(model_params(params, "emulated"), scenario_specs(params, scenario)[0],
                   sample_rate_hz=fs)
    meas = measure(sim, SensorParams(), np.random.default_rng(12))
    frame = samples_frame(sim.t_s, meas["x_m"], meas["p_a_pa"], meas["p_b_pa"], meas["p_r_pa"],
                          meas["p_s_pa"], meas["valve"])
    return sim, kinematics_for_run(META, frame, KinematicsParams())


@pytest.mark.parametrize("fs", [200.0, 1000.0])
def test_emulated_runs_atmosphere_clean_reservoir_stalls(fs):
    sim, rk = _emulated("cyclic-atmosphere", fs)
    assert not sim.stuck.any()
    assert rk.events.empty
    sim, rk = _emulated("cyclic-reservoir", fs)
    # truth: the piston sticks where it stops for good (no resumed sticks in this model run)
    st = sim.stuck.astype(np.int8)
    starts = np.flatnonzero(np.diff(st) == 1) + 1
    assert starts.size >= 1
    ev = rk.events
    assert (ev["kind"] == "stick-slip").sum() == 0
    strokes = rk.strokes
    for i in starts:
        k = int(strokes.index[(strokes["i_start"] <= i) & (strokes["i_end"] > i)][0])
        frac = sim.x_m[i] / 0.35
        frac = frac if strokes.loc[k, "direction"] == "extend" else 1 - frac
        assert strokes.loc[k, "stalled"]
        if 0.05 <= frac <= 0.95:
            assert k in ev.loc[ev["kind"] == "stall", "stroke"].tolist()


def test_per_stroke_totals_and_errors():
    import pandas as pd
    ev = pd.DataFrame({"stroke": [0, 0, 2], "kind": ["stick-slip", "stick-slip", "stall"],
                       "duration_s": [0.1, 0.05, 1.0]})
    tot = per_stroke_totals(ev, 3)
    assert tot["stick_slip_n"].tolist() == [2, 0, 0]
    np.testing.assert_allclose(tot["stick_slip_s"], [0.15, 0.0, 0.0])
    assert tot["stall_event"].tolist() == [False, False, True]
    with pytest.raises(ParamsError, match=r"kinematics.stick_slip.threshold_m_s = 0.0 must be"):
        build(StickSlipParams, {"threshold_m_s": 0}, "kinematics.stick_slip")
    with pytest.raises(ParamsError, match=r"min_duration_s = 0.01 s is shorter than 2 samples "
                                          r"at 100 Hz"):
        StickSlipParams(min_duration_s=0.01).check_for(0.01, 10.0)
    StickSlipParams(min_duration_s=0.02).check_for(0.010000000000000009, 10.0)   # 2 samples
    with pytest.raises(AnalysisError, match=r"stroke_m = nan"):
        stick_slip_events(np.zeros(3), np.zeros(3), np.zeros(3), ev, stroke_m=float("nan"),
                          params=SSP)


def test_emulated_capture_run_with_stick_slip_recall_and_precision():
    """The `emulated-stickslip` set (docs/model.md): the piston sticks mid-stroke and breaks
    away again as the reservoir fills, before the final stall. Emulated with the rig's sensor
    noise, analysed with the params.yaml settings, against the simulator's true velocity judged
    by the same definition (5-95 % of stroke, |v| < 0.07 m/s for >= 20 ms, motion resumes)."""
    from pipeline.analysis.kinematics import kinematics_params
    from pipeline.analysis.kinematics_synth import match_events, truth_events
    from pipeline.model.emulate import SensorParams, measure
    from pipeline.model.params import model_params
    from pipeline.model.scenarios import scenario_specs
    from pipeline.model.simulate import simulate
    params = yaml.safe_load((Path(__file__).resolve().parents[1] / "params.yaml").read_text())
    kp = kinematics_params(params)
    model = model_params(params, "emulated-stickslip")
    results = {}
    for scenario in ("cyclic-reservoir", "cyclic-atmosphere"):
        sim = simulate(model, scenario_specs(params, scenario)[0], sample_rate_hz=1000.0)
        meas = measure(sim, SensorParams(), np.random.default_rng(31))
        frame = samples_frame(sim.t_s, meas["x_m"], meas["p_a_pa"], meas["p_b_pa"],
                              meas["p_r_pa"], meas["p_s_pa"], meas["valve"])
        rk = kinematics_for_run({**META, "exhaust": scenario.split("-")[1]}, frame, kp)
        truth = truth_events(sim.t_s, sim.x_m, sim.v_m_s, sim.spec.command_edges(),
                             sim.spec.t_end_s, stroke_m=model.stroke_m, params=kp.stick_slip)
        results[scenario] = (sim, rk, truth)
    sim, rk, truth = results["cyclic-reservoir"]
    t_ss = [(r[3], r[4]) for r in truth if r[2] == "stick-slip"]
    t_stall = [(r[3], r[4]) for r in truth if r[2] == "stall"]
    # the truth really has resumed sticks: the simulator's piston is stuck mid-stroke and
    # moves again within the same stroke, several times, before it stalls
    assert len(t_ss) >= 5 and len(t_stall) >= 1
    st = sim.stuck.astype(np.int8)
    resumed = np.flatnonzero(np.diff(st) == -1) + 1
    edges = np.array([t for t, _ in sim.spec.command_edges()])
    mid = [i for i in resumed if sim.t_s[i] - edges[edges <= sim.t_s[i]][-1] > 0.05]
    assert len(mid) >= len(t_ss)
    ev = rk.events
    f_ss = list(zip(ev.loc[ev["kind"] == "stick-slip", "t_start_s"],
                    ev.loc[ev["kind"] == "stick-slip", "t_end_s"]))
    f_stall = list(zip(ev.loc[ev["kind"] == "stall", "t_start_s"],
                       ev.loc[ev["kind"] == "stall", "t_end_s"]))
    hits = match_events(t_ss, f_ss)
    recall, precision = hits / len(t_ss), hits / max(len(f_ss), 1)
    # measured (seed 31, 1 kHz): 7 of 7 truth events found, 7 found, all true
    assert recall >= 0.95, (hits, len(t_ss), len(f_ss))
    assert precision >= 0.9, (hits, len(t_ss), len(f_ss))
    # stalls are reported as stalls (and the stalled strokes as stalled)
    assert match_events(t_stall, f_stall) == len(t_stall)
    stall_strokes = {r[1] for r in truth if r[2] == "stall"}
    assert set(ev.loc[ev["kind"] == "stall", "stroke"]) == stall_strokes
    assert rk.strokes.set_index("stroke").loc[sorted(stall_strokes), "stalled"].all()
    # the same cylinder venting to the atmosphere: clean, no event in truth or analysis
    sim, rk, truth = results["cyclic-atmosphere"]
    assert truth == [] and rk.events.empty and not sim.stuck.any()
