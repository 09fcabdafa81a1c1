"""pipeline/analysis/validate/insample.py on small hand-made inputs (issue 28 item 5: the
mutation run's fast test set for the in-sample marks and the leave-one-supply-out folds)."""
from __future__ import annotations

import dataclasses
import math

import pandas as pd
import pytest

from pipeline.analysis.calibrate import CalibrationParams
from pipeline.analysis.validate import insample as ins
from pipeline.analysis.validate.common import Run
from pipeline.analysis.validate.params import ValidateParams
from pipeline.model.params import ModelParams


def run(rig="rig-a", experiment="step", exhaust="reservoir", ps=5e5, pr0=2e5, span_s=1.0,
        run_id="r"):
    meta = {"rig_id": rig, "run_id": run_id, "experiment": experiment, "exhaust": exhaust,
            "supply_gauge_pa": str(ps), "reservoir_initial_gauge_pa": str(pr0),
            "reservoir_volume_m3": "0.002"}
    if rig is None:
        del meta["rig_id"]
    return Run(meta, pd.DataFrame({"t_s": [0.0, span_s]}))


def test_rig_of_and_by_rig():
    a1, b, a2, u = run("rig-b"), run("rig-a"), run("rig-b", run_id="2"), run(None)
    assert ins.rig_of(a1) == "rig-b" and ins.rig_of(u) == "unknown-rig"
    assert ins.rig_of(run("")) == "unknown-rig"
    groups = ins.by_rig([a1, b, a2, u])
    assert list(groups) == ["rig-a", "rig-b", "unknown-rig"]
    assert groups["rig-b"] == [a1, a2] and groups["rig-a"] == [b]


def test_calibration_selection_by_experiment_p_r0_and_supply():
    cp = CalibrationParams(experiments=("cyclic",), step_p_r0_gauge_pa=(2e5,))
    cyc = run(experiment="cyclic", pr0=0.0, run_id="c")
    st_in = run(pr0=2e5 + 1500, run_id="s1")        # within 2 kPa of the preset
    st_out = run(pr0=2e5 + 2500, run_id="s2")
    other = run(experiment="drift", run_id="d")
    sel = ins.calibration_selection([cyc, st_in, st_out, other], cp, 2000.0)
    assert [r.meta["run_id"] for r in sel] == ["c", "s1"]
    # with supplies: only runs at those supplies (within match_pressure_pa)
    far = run(experiment="cyclic", ps=6e5, run_id="c6")
    sel = ins.calibration_selection([cyc, far, st_in], cp, 2000.0, supplies=(6e5 - 1000,))
    assert [r.meta["run_id"] for r in sel] == ["c6"]
    assert ins.calibration_selection([cyc, far], cp, 2000.0, supplies=(7e5,)) == []
    # one run per scenario: the longest
    long = run(experiment="cyclic", pr0=0.0, span_s=5.0, run_id="long")
    sel = ins.calibration_selection([cyc, long], cp, 2000.0)
    assert [r.meta["run_id"] for r in sel] == ["long"]
    cp_none = CalibrationParams(experiments=(), step_p_r0_gauge_pa=())
    assert ins.calibration_selection([cyc, st_in], cp_none, 2000.0) == []


def test_not_calibrated_stands_for_the_start_model():
    start = ModelParams("test")
    cp = CalibrationParams(experiments=("cyclic", "step"), step_p_r0_gauge_pa=(0.0, 2e5))
    res = ins.not_calibrated(start, cp, "no calibration runs")
    assert res.model is start and res.start_model is start
    assert res.success is False and res.n_points == 0 and res.nfev == 0
    assert math.isnan(res.rms_before) and math.isnan(res.rms_after)
    assert res.message == ("not calibrated: no calibration runs (experiments ['cyclic', 'step'], "
                           "step presets [0.0, 200000.0] Pa); the start model is compared instead")
    assert res.runs == () and res.synthetic is False


def test_mark_in_sample_by_run_id_and_knee_supply():
    res = {"traces": [{"run_id": "a"}, {"run_id": "b"}], "scalars": [{"run_id": "a"}, {}],
           "steps": [{"run_id": "s"}],
           "knees": [{"p_s_gauge_pa": 5e5 + 1999}, {"p_s_gauge_pa": 5e5 + 2001}, {},
                     {"p_s_gauge_pa": 5e5 - 2000}]}
    ins.mark_in_sample(res, {"a", "s"}, {5e5}, 2000.0, "rig-a")
    assert [r["in_sample"] for r in res["traces"]] == [True, False]
    assert [r["in_sample"] for r in res["scalars"]] == [True, False]
    assert res["steps"][0]["in_sample"] is True
    assert [r["in_sample"] for r in res["knees"]] == [True, False, False, True]
    assert all(r["calibration_rig"] == "rig-a" for p in res.values() for r in p)
    ins.mark_in_sample(res, set(), set(), 2000.0, "rig-b")
    assert not any(r["in_sample"] for p in res.values() for r in p)


def test_split_counts_headline_is_out_of_sample():
    rows = [{"verdict": "pass", "in_sample": True}, {"verdict": "fail", "in_sample": False},
            {"verdict": "pass"}, {"verdict": "n/a", "in_sample": False},
            {"verdict": "odd", "in_sample": True}]
    assert ins.split_counts(rows) == {"out_of_sample": {"pass": 1, "fail": 1, "n/a": 1},
                                      "in_sample": {"pass": 1, "fail": 0, "n/a": 1}}


def test_merge_results_lists_dicts_frames_and_scalars():
    f1 = pd.DataFrame({"a": [1]})
    f2 = pd.DataFrame({"a": [2, 3]})
    empty = pd.DataFrame({"a": []})
    out = ins.merge_results([{"rows": [1], "d": {"x": 1}, "t": f1, "e": empty, "s": 1},
                             {"rows": [2, 3], "d": {"y": 2}, "t": f2, "e": f1, "s": 2},
                             {"t": empty, "e": empty}])
    assert out["rows"] == [1, 2, 3] and out["d"] == {"x": 1, "y": 2} and out["s"] == 2
    assert out["t"]["a"].tolist() == [1, 2, 3] and out["t"].index.tolist() == [0, 1, 2]
    assert out["e"]["a"].tolist() == [1]           # an empty first part gives way
    assert ins.merge_results([]) == {}


def test_step_supplies_distinct_sorted_reservoir_steps_only():
    runs = [run(ps=6e5), run(ps=5e5), run(ps=5e5 + 0.5), run(ps=5e5 + 1.5), run(ps=6e5 + 1.05),
            run(ps=4e5, exhaust="atmosphere"), run(ps=3e5, experiment="cyclic")]
    assert ins.step_supplies(runs) == [5e5, 5e5 + 1.5, 6e5, 6e5 + 1.05]   # apart by >= 1 Pa
    assert ins.step_supplies([]) == []


def test_loso_tasks_hold_out_each_supply_of_rigs_with_three(monkeypatch):
    seen = []

    def fake_task(start, sel, cp):
        seen.append([r.meta["run_id"] for r in sel])
        return ("task", tuple(r.meta["run_id"] for r in sel))
    monkeypatch.setattr(ins, "calibration_task", fake_task)
    vp = ValidateParams()
    vp = dataclasses.replace(vp, loso=dataclasses.replace(
        vp.loso, experiments=(), step_p_r0_gauge_pa=(2e5,)))
    three = [run("r3", ps=p, run_id=f"p{int(p / 1e5)}") for p in (4e5, 5e5, 6e5)]
    two = [run("r2", ps=p, run_id=f"q{int(p / 1e5)}") for p in (4e5, 5e5)]
    tasks = ins.loso_tasks(ins.by_rig(three + two), ModelParams("test"), vp)
    assert sorted(tasks) == [("r3", 4e5), ("r3", 5e5), ("r3", 6e5)]
    assert tasks[("r3", 5e5)] == ("task", ("p4", "p6"))
    assert tasks[("r3", 4e5)] == ("task", ("p5", "p6"))
    # a fold with nothing to train on is left out
    other_pr0 = [run("r4", ps=p, pr0=1e5, run_id=f"x{int(p / 1e5)}") for p in (4e5, 5e5, 6e5)]
    assert ins.loso_tasks({"r4": other_pr0}, ModelParams("test"), vp) == {}


def test_loso_section_and_fold_record():
    assert ins.loso_section([])["note"] == "no rig has step sweeps at three or more supplies"
    assert ins.loso_section([])["counts"] == {"pass": 0, "fail": 0, "n/a": 0}
    cal = ins.not_calibrated(ModelParams("test"), CalibrationParams(), "x")
    cal = dataclasses.replace(cal, estimates=[{"name": "A_s", "value": 1.5}], runs=("a", "b"),
                              nfev=7, rms_after=0.25, success=True)
    res = {"steps": [{"verdict": "pass", "in_sample": True}, {"verdict": "fail"}],
           "knees": [{"verdict": "n/a"}]}
    f = ins.fold_record("rig-a", 5e5, (4e5, 6e5), cal, res)
    assert f["rig_id"] == "rig-a" and f["held_out_supply_gauge_pa"] == 5e5
    assert f["trained_on_supply_gauge_pa"] == [4e5, 6e5] and f["calibration_runs"] == ["a", "b"]
    assert f["calibration_success"] is True and f["nfev"] == 7 and f["rms_scaled_after"] == 0.25
    assert f["estimates"] == {"A_s": 1.5}
    assert f["counts"] == {"pass": 1, "fail": 1, "n/a": 1}
    rows = f["tau_c"] + f["knee"]
    assert all(r["in_sample"] is False and r["calibration_rig"] == "rig-a"
               and r["held_out_supply_gauge_pa"] == 5e5 for r in rows)
    sec = ins.loso_section([f, f])
    assert sec["counts"] == {"pass": 2, "fail": 2, "n/a": 2} and sec["folds"] == [f, f]
    assert sec["note"].startswith("per rig with step sweeps at >= 3 supplies")


def test_calibrate_tasks_maps_each_task_and_adds_the_memo_counts(monkeypatch):
    calls = []

    def fake_calibrate(start, runs, cp):
        calls.append(runs)
        return f"result of {runs}"
    monkeypatch.setattr(ins, "calibrate", fake_calibrate)

    class Counting:
        def __init__(self):
            self.hits, self.misses = {}, {}

        def __call__(self, name, key, compute):
            self.misses[name] = self.misses.get(name, 0) + 1
            return compute()

        def worker_copy(self):
            return Counting()
    memo = Counting()
    out = ins.calibrate_tasks({"a": ("s", "runs-a", "cp"), "b": ("s", "runs-b", "cp")},
                              memo=memo, mapper=map)
    assert out == {"a": "result of runs-a", "b": "result of runs-b"}
    assert calls == ["runs-a", "runs-b"] and memo.misses == {"calibrate": 2}
    assert ins.calibration_work(("s", "r", "cp"))["result"] == "result of r"


def test_calibration_selection_bounds_are_inclusive():
    """match_pressure_pa is a closed bound (as for supplies and the knee's supply): a step
    run exactly 2 kPa off the preset is taken (seed-2 survivor insample.py:49, <= -> <)."""
    cp = CalibrationParams(experiments=(), step_p_r0_gauge_pa=(2e5,))
    at = run(pr0=2e5 + 2000.0, run_id="edge")
    below = run(pr0=2e5 - 2000.0, ps=6e5, run_id="edge-")
    sel = ins.calibration_selection([at, below], cp, 2000.0)
    assert sorted(r.meta["run_id"] for r in sel) == ["edge", "edge-"]


def test_calibration_selection_supply_bound_is_inclusive_too():
    """A run whose supply is exactly match_pressure_pa from a selected supply is taken, one
    just beyond it is not (seed-5 survivor insample.py:43, <= -> < on the supply)."""
    cp = CalibrationParams(experiments=("cyclic",), step_p_r0_gauge_pa=())
    at = run(experiment="cyclic", pr0=0.0, ps=5e5 + 2000.0, run_id="at")
    beyond = run(experiment="cyclic", exhaust="atmosphere", pr0=0.0, ps=5e5 - 2000.5,
                 run_id="beyond")
    sel = ins.calibration_selection([at, beyond], cp, 2000.0, supplies=(5e5,))
    assert [r.meta["run_id"] for r in sel] == ["at"]


def test_calibration_task_is_the_rigs_start_model_its_resampled_runs_and_plain_params():
    """calibration_task: the start model with the first run's reservoir volume and stroke
    (model_for_run), each run resampled onto the calibration grid (calibration_run), and the
    params with their bounds as a plain dict, so a worker can unpickle it (seed-5 survivor
    insample.py:75, the return -> None)."""
    import pickle

    import numpy as np

    from pipeline.analysis.validate.matching import model_for_run
    from pipeline.params import build, load_params
    vp = build(ValidateParams, load_params("params.yaml")["validate"], "validate")
    cp = dataclasses.replace(vp.calibration, max_duration_s=2.0, sample_rate_hz=50.0)
    t = np.arange(0.0, 3.0, 0.005)
    samples = pd.DataFrame({"t_s": t, "x_m": 0.1 * t, "p_a_pa": 2e5 + 0 * t,
                            "p_b_pa": 1e5 + 0 * t, "p_r_pa": 1.5e5 + 0 * t,
                            "p_s_pa": 6e5 + 0 * t, "valve": (t >= 0.2).astype(int)})
    meta = {"rig_id": "rig-a", "run_id": "c1", "experiment": "cyclic", "exhaust": "reservoir",
            "supply_gauge_pa": "5e5", "reservoir_initial_gauge_pa": "0",
            "reservoir_volume_m3": "0.003", "stroke_m": "0.3", "period_s": "6",
            "sample_rate_hz": "200"}
    start = ModelParams(name="start")
    model, cal_runs, plain = ins.calibration_task(start, [Run(meta, samples)], cp)
    assert model == model_for_run(start, meta) and model != start
    assert model.stroke_m == 0.3
    assert len(cal_runs) == 1 and cal_runs[0].run_id == "c1"
    assert cal_runs[0].sample_rate_hz == 50.0 and cal_runs[0].t_s[-1] == pytest.approx(2.0)
    assert cal_runs[0].channels["x_m"][10] == pytest.approx(0.1 * 0.2)
    assert type(plain.parameters) is dict and plain.parameters == dict(cp.parameters)
    assert pickle.loads(pickle.dumps(plain)) == plain
