"""The decision's capture-stop runs (validate.decision.capture_stop_run): their two simulations
and strokes come through the active memo ("capture_sims", issue 29), keyed by what they are
simulated from, not by the stop pressure a knee parameter moves: another stop pressure reads
them back without simulating, with the result a run without any cache gives; a change of the
model, the scenario, the kinematics or the decision's sample rate simulates again."""
from __future__ import annotations

import dataclasses

import pytest

from pipeline.analysis.kinematics import KinematicsParams
from pipeline.analysis.validate import decision
from pipeline.analysis.validate.params import DecisionParams
from pipeline.cache.memo import memo_scope
from pipeline.cache.runcache import DiskMemo
from pipeline.model.params import model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.params import load_params

PARAMS = load_params("params.yaml")
MODEL = model_params(PARAMS, "emulated")
SPEC = dataclasses.replace(scenario_specs(PARAMS, "cyclic-reservoir")[0], t_end_s=8.0)
KIN = KinematicsParams()
DP = DecisionParams(sample_rate_hz=200.0)


def _run(stop_pa, memo=None, model=MODEL, spec=SPEC, kin=KIN, dp=DP):
    iv = (stop_pa - 0.2e5, stop_pa + 0.2e5)
    if memo is None:
        return decision.capture_stop_run(model, spec, stop_pa, kin, dp, iv)
    with memo_scope(memo):
        return decision.capture_stop_run(model, spec, stop_pa, kin, dp, iv)


def _no_simulation(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("cached capture runs were simulated again")
    monkeypatch.setattr(decision, "simulate", boom)


def test_another_stop_pressure_reads_the_runs_back(tmp_path, monkeypatch):
    fresh_low, fresh_high = _run(1.5e5), _run(3.0e5)
    assert fresh_low != fresh_high        # the stop pressure matters to the result
    memo = DiskMemo(tmp_path, "fp")
    assert _run(1.5e5, memo) == fresh_low
    assert memo.misses == {"capture_sims": 1}
    _no_simulation(monkeypatch)
    memo = DiskMemo(tmp_path, "fp")
    assert _run(3.0e5, memo) == fresh_high
    assert _run(1.5e5, memo) == fresh_low
    assert memo.hits == {"capture_sims": 2} and memo.misses == {}


@pytest.mark.parametrize("change", ["model", "spec", "kin", "dp"])
def test_what_the_runs_are_simulated_from_is_in_the_key(tmp_path, change):
    other = {"model": {"model": MODEL.replace(B_kg_s=MODEL.B_kg_s * 1.5)},
             "spec": {"spec": dataclasses.replace(SPEC, supply_gauge_pa=4e5)},
             "kin": {"kin": dataclasses.replace(KIN, velocity=dataclasses.replace(
                 KIN.velocity, cutoff_hz=6.0))},
             "dp": {"dp": dataclasses.replace(DP, sample_rate_hz=100.0)}}[change]
    memo = DiskMemo(tmp_path, "fp")
    _run(2.0e5, memo)
    changed = _run(2.0e5, memo, **other)
    assert memo.misses == {"capture_sims": 2} and "capture_sims" not in memo.hits
    assert changed == _run(2.0e5, **other)
