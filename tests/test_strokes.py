"""Strokes: segmentation by command edges and the per-stroke table, against known truth."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.analysis.kinematics import KinematicsParams, kinematics_for_run
from pipeline.analysis.kinematics_synth import Stick, measure_position, synthetic_run
from pipeline.analysis.strokes import StrokeParams, stroke_bounds, stroke_table
from pipeline.analysis.velocity import VelocityParams, segmented_velocity
from pipeline.errors import AnalysisError, ParamsError
from pipeline.params import build
from pipeline.schema import samples_frame

SP = StrokeParams()
L = 0.35


def _table(t, x, v, valve, p_r=None, v_r=0.002):
    p_r = np.full(t.size, np.nan) if p_r is None else p_r
    return stroke_table(t, x, v, valve, p_r, stroke_m=L, reservoir_volume_m3=v_r, params=SP,
                        run_id="r")


def test_stroke_bounds_rules():
    valve = np.array([0, 0, 1, 1, 0, 0, 1], dtype=np.int8)
    x = np.zeros(7)
    # resting retracted under a retract command: the first samples are not a stroke
    assert stroke_bounds(valve, x, L, 0.03) == [(2, 4), (4, 6), (6, 7)]
    # extend commanded from the first sample with the piston retracted: it is a stroke
    valve1 = np.array([1, 1, 0, 0], dtype=np.int8)
    assert stroke_bounds(valve1, x[:4], L, 0.03) == [(0, 2), (2, 4)]
    # extend commanded, piston already extended: not a stroke
    assert stroke_bounds(valve1, np.full(4, L), L, 0.03) == [(2, 4)]
    assert stroke_bounds(np.zeros(5, dtype=np.int8), x[:5], L, 0.03) == []


@pytest.mark.parametrize("fs", [100.0, 1000.0])
def test_synthetic_strokes_match_truth(fs):
    sticks = (Stick(2, 0.5, 0.08), Stick(5, 0.4, np.inf))         # a stick-slip and a stall
    run = synthetic_run(fs, n_strokes=8, sticks=sticks)
    x = measure_position(run.x_m, np.random.default_rng(21))
    vel = segmented_velocity(run.t_s, x, VelocityParams())
    st = _table(run.t_s, vel.x_hat_m, vel.v_m_s, run.valve)
    truth = _table(run.t_s, run.x_m, run.v_m_s, run.valve)
    assert len(st) == len(truth) == 8
    assert st["direction"].tolist() == ["extend", "retract"] * 4
    # run.full: reached the end stop; after the stall, stroke 6 reaches it from mid-stroke
    assert st["reached_end"].tolist() == list(run.full)
    assert st["stalled"].tolist() == [not f for f in run.full]
    assert st["full"].tolist() == truth["full"].tolist() == [True] * 5 + [False] * 2 + [True]
    np.testing.assert_allclose(st["t_start_s"], run.edges_s, atol=1e-9)
    np.testing.assert_allclose(st["travel_m"], truth["travel_m"], atol=1e-3)
    np.testing.assert_allclose(st["t90_s"], truth["t90_s"], atol=2.5 / fs, equal_nan=True)
    np.testing.assert_allclose(st["peak_v_m_s"], truth["peak_v_m_s"], rtol=0.03)
    np.testing.assert_allclose(st["mean_v_m_s"], truth["mean_v_m_s"], rtol=0.02)
    # the analytic cruise speeds (+-5 % wobble) bound the peaks
    ext = st[st["direction"] == "extend"]["peak_v_m_s"]
    assert ((ext > 0.34 * 0.97) & (ext < 0.34 * 1.08)).all()


def test_pressure_rise_and_captured_mass_are_exact():
    fs = 100.0
    run = synthetic_run(fs, n_strokes=4)
    # reservoir pressure: a staircase that steps by 0.4 bar in the middle of each stroke
    p_r = np.full(run.t_s.size, 2.0e5)
    for k, te in enumerate(run.edges_s):
        p_r[run.t_s >= te + 0.5] = 2.0e5 + 0.4e5 * (k + 1)
    st = _table(run.t_s, run.x_m, run.v_m_s, run.valve, p_r=p_r, v_r=0.002)
    np.testing.assert_array_equal(st["p_r_rise_pa"], 0.4e5)
    np.testing.assert_allclose(st["p_r_start_pa"], 2.0e5 + 0.4e5 * np.arange(4))
    np.testing.assert_allclose(st["m_captured_kg"], 0.002 * 0.4e5 / (287.0 * 293.0), rtol=1e-12)
    no_res = _table(run.t_s, run.x_m, run.v_m_s, run.valve, v_r=float("nan"))
    assert no_res["m_captured_kg"].isna().all() and no_res["p_r_rise_pa"].isna().all()


def _params():
    return yaml.safe_load((Path(__file__).resolve().parents[1] / "params.yaml").read_text())


@pytest.mark.parametrize("fs", [100.0, 1000.0])
def test_emulated_capture_run_strokes_match_simulator_truth(fs):
    from pipeline.model.emulate import SensorParams, measure
    from pipeline.model.params import model_params
    from pipeline.model.scenarios import scenario_specs
    from pipeline.model.simulate import simulate
    params = _params()
    spec = scenario_specs(params, "cyclic-reservoir")[0]
    sim = simulate(model_params(params, "emulated"), spec, sample_rate_hz=fs)
    meas = measure(sim, SensorParams(), np.random.default_rng(4))
    n = sim.t_s.size
    samples = samples_frame(sim.t_s, meas["x_m"], meas["p_a_pa"], meas["p_b_pa"],
                            meas["p_r_pa"], meas["p_s_pa"], meas["valve"])
    meta = {"run_id": "emu", "stroke_m": "0.35", "reservoir_volume_m3": "0.002",
            "experiment": "cyclic", "exhaust": "reservoir"}
    rk = kinematics_for_run(meta, samples, KinematicsParams())
    truth = _table(sim.t_s, sim.x_m, sim.v_m_s, sim.valve, p_r=sim.p_r_pa)
    edges = [t for t, _ in spec.command_edges()]
    st = rk.strokes
    assert len(st) == len(truth) == len(edges)
    np.testing.assert_allclose(st["t_start_s"], edges, atol=1.0 / fs + 1e-9)
    assert st["direction"].tolist() == truth["direction"].tolist()
    assert st["full"].tolist() == truth["full"].tolist()
    assert st["stalled"].tolist() == truth["stalled"].tolist()
    # truth by its own definition: travel of the exact position
    travel = [abs(sim.x_m[min(b, n) - 1] - sim.x_m[a]) for a, b in
              zip(st["i_start"], st["i_end"])]
    assert st["full"].tolist() == [d >= 0.9 * 0.35 for d in travel]
    assert 3 <= int(st["full"].sum()) < len(st)           # the reservoir fills: it stops
    np.testing.assert_allclose(st["p_r_rise_pa"], truth["p_r_rise_pa"], atol=1500.0)
    assert n == len(rk.velocity)


def test_errors_name_the_problem():
    t = np.arange(0, 1, 0.01)
    z = np.zeros(t.size)
    with pytest.raises(AnalysisError, match=r"stroke_m = 0 must be positive"):
        stroke_table(t, z, z, z.astype(np.int8), z, stroke_m=0, reservoir_volume_m3=0.002,
                     params=SP)
    with pytest.raises(ParamsError, match=r"kinematics.strokes.full_fraction = 1.5"):
        build(StrokeParams, {"full_fraction": 1.5}, "kinematics.strokes")
    with pytest.raises(ParamsError, match=r"kinematics.strokes.band = \[0.5, 0.2\]"):
        build(StrokeParams, {"band": [0.5, 0.2]}, "kinematics.strokes")
    samples = samples_frame(t, z, z, z, z, z, z.astype(np.int8))
    with pytest.raises(AnalysisError, match=r"run r9: metadata stroke_m is missing"):
        kinematics_for_run({"run_id": "r9"}, samples, KinematicsParams())
