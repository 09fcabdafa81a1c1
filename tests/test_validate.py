"""Validation (pipeline/analysis/validate.py): the simulator against itself (exactly zero
error), an emulated rig against the simulator (deviations equal to ones computed here
independently), alignment at command edges, matching, on-demand simulation, tolerances, the
paper table."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis.kinematics import KinematicsParams
from pipeline.analysis.validate import (Run, Tolerance, ValidateParams, align_at_edges,
                                        command_edges, compare_variant, deviation, match_runs,
                                        paper_table, sim_run, spec_for_run, trace_comparison,
                                        verdict_counts)
from pipeline.analysis.velocity import segmented_velocity
from pipeline.errors import AnalysisError, ParamsError
from pipeline.model.emulate import SensorParams, measure
from pipeline.model.params import model_params
from pipeline.model.scenarios import RunSpec, scenario_specs
from pipeline.model.simulate import simulate
from pipeline.params import build, load_params
from pipeline.analysis.fitparams import FitParams

PARAMS = load_params("params.yaml")
KIN = KinematicsParams()
FIT = FitParams()


def vparams(**changes) -> ValidateParams:
    block = dict(PARAMS["validate"])
    block.update(changes)
    return build(ValidateParams, block, "validate")


VP = vparams()


def cyclic_spec(exhaust: str, t_end_s: float, fs: float) -> RunSpec:
    spec = scenario_specs(PARAMS, f"cyclic-{exhaust}")[0]
    return dataclasses.replace(spec, t_end_s=t_end_s, sample_rate_hz=fs)


def as_experiment(meta: dict, source: str = "rig") -> dict:
    out = dict(meta)
    out["source"] = source
    out["run_id"] = f"exp_{meta['run_id']}"
    out.pop("model_parameter_set", None)
    return out


@pytest.fixture(scope="module")
def reservoir_pair():
    """Truth (emulated set) at 500 Hz, its noisy measurement, and paper-figures at 1000 Hz."""
    spec = cyclic_spec("reservoir", 15.0, 500.0)
    truth = simulate(model_params(PARAMS, "emulated"), spec)
    cols = measure(truth, SensorParams(), np.random.default_rng(20261213))
    exp = pd.DataFrame({"t_s": truth.t_s, **cols})
    meta_e = as_experiment(truth.meta, "emulated")
    meta_s, sim = sim_run(model_params(PARAMS, "paper-figures"),
                          dataclasses.replace(spec, sample_rate_hz=1000.0))
    return truth, meta_e, exp, meta_s, sim


def test_simulator_against_its_own_output_is_exactly_zero():
    model = model_params(PARAMS, "paper-figures")
    runs = []
    for ex in ("reservoir", "atmosphere"):
        meta, samples = sim_run(model, cyclic_spec(ex, 15.0, 500.0))
        runs.append((meta, samples))
    for pr0 in (0.0, 1e5, 2e5, 3e5, 4e5):
        spec = RunSpec(run_id=f"s{pr0:g}", scenario="step-sweep", experiment="step",
                       exhaust="reservoir", supply_gauge_pa=5e5, reservoir_initial_gauge_pa=pr0,
                       t_end_s=3.0, sample_rate_hz=500.0)
        runs.append(sim_run(model, spec))
    exps = [Run(as_experiment(m), s.copy()) for m, s in runs]
    sims = [Run(m, s) for m, s in runs]
    res = compare_variant(exps, sims, params=VP, kin=KIN, fit=FIT, variant="self")
    assert len(res["traces"]) == 3 + 2 + 5 * 3   # x, v (and p_r with a reservoir) per run
    for r in res["traces"]:
        assert r["rmse"] == 0.0 and r["max_abs_dev"] == 0.0 and r["verdict"] == "pass", r
    assert len(res["scalars"]) == 5 + 2
    for r in res["scalars"] + res["steps"]:
        assert r["difference"] == 0.0 and r["verdict"] == "pass", r
    assert len(res["steps"]) == 5
    for r in res["knees"]:
        assert r["verdict"] in ("pass", "n/a")
        if r["verdict"] == "pass":
            assert r["difference"] == 0.0
    assert verdict_counts(res["traces"] + res["scalars"] + res["steps"])["fail"] == 0


def test_emulated_deviations_match_independent_computation(reservoir_pair):
    truth, meta_e, exp, meta_s, sim = reservoir_pair
    rows, table = trace_comparison(meta_e, exp, sim, KIN)
    by = {r["quantity"]: r for r in rows}
    # independent: both runs' edges sit at the same times, so alignment is plain interpolation
    t_e, t_s = exp["t_s"].to_numpy(), sim["t_s"].to_numpy()
    np.testing.assert_allclose(command_edges(t_e, exp["valve"]), command_edges(t_s, sim["valve"]))
    v_e = segmented_velocity(t_e, exp["x_m"].to_numpy(), KIN.velocity).v_m_s
    v_s = segmented_velocity(t_s, sim["x_m"].to_numpy(), KIN.velocity).v_m_s
    for q, ye, ys in (("x_m", exp["x_m"].to_numpy(), sim["x_m"].to_numpy()),
                      ("v_m_s", v_e, v_s),
                      ("p_r_pa", exp["p_r_pa"].to_numpy(), sim["p_r_pa"].to_numpy())):
        d = np.interp(t_e, t_s, ys) - ye
        rmse = math.sqrt(np.mean(d ** 2))
        i = int(np.argmax(np.abs(d)))
        assert by[q]["rmse"] == pytest.approx(rmse, rel=1e-9)
        assert by[q]["nrmse"] == pytest.approx(rmse / (ye.max() - ye.min()), rel=1e-9)
        assert by[q]["max_abs_dev"] == pytest.approx(abs(d[i]), rel=1e-9)
        assert by[q]["t_max_dev_s"] == pytest.approx(t_e[i], abs=1e-12)
        assert by[q]["stroke_at_max_dev"] == int(np.searchsorted(command_edges(t_e, exp["valve"]),
                                                                 t_e[i], side="right")) - 1
    # friction and asymmetry make the model differ by far more than the sensor noise
    assert by["x_m"]["nrmse"] > 0.02
    assert by["v_m_s"]["max_abs_dev"] > 0.05
    np.testing.assert_allclose(table["x_sim_m"], np.interp(t_e, t_s, sim["x_m"]), rtol=0, atol=1e-15)


def test_measurement_against_its_own_truth_is_the_sensor_noise(reservoir_pair):
    truth, meta_e, exp, _, _ = reservoir_pair
    truth_df = pd.DataFrame({"t_s": truth.t_s, "x_m": truth.x_m, "p_a_pa": truth.p_a_pa,
                             "p_b_pa": truth.p_b_pa, "p_r_pa": truth.p_r_pa,
                             "p_s_pa": truth.p_s_pa, "valve": truth.valve})
    rows, _ = trace_comparison(meta_e, exp, truth_df, KIN)
    by = {r["quantity"]: r for r in rows}
    q = SensorParams().position_step_m
    expected_x = math.sqrt(0.2e-3 ** 2 + q ** 2 / 12)          # noise + quantization, rms
    assert 0.8 * expected_x < by["x_m"]["rmse"] < 1.2 * expected_x
    expected_p = math.sqrt(300.0 ** 2 + SensorParams().pressure_step_pa ** 2 / 12)
    assert 0.8 * expected_p < by["p_r_pa"]["rmse"] < 1.2 * expected_p


def test_alignment_at_edges_undoes_a_shift_per_edge():
    t_ref = np.arange(0, 10.0, 0.01)
    edges_ref = np.array([1.0, 4.0, 7.0])
    shifts = np.array([0.05, -0.02, 0.10])   # the other run's edges come at other times
    edges_other = edges_ref + shifts
    t_other = np.arange(0, 12.0, 0.001)
    # a piecewise-linear signal: slope 1 after every edge, measured from the edge
    def signal(t, edges):
        k = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, len(edges) - 1)
        return 10 * k + (t - edges[k])
    y = align_at_edges(t_ref, edges_ref, t_other, signal(t_other, edges_other), edges_other)
    want = signal(t_ref, edges_ref)
    # interval 0 of the other run is 0.07 s shorter: those reference samples have no partner
    gap = (t_ref >= 4.0 - 0.07 - 1e-9) & (t_ref < 4.0)
    assert np.isnan(y[gap]).all() and gap.sum() == 7
    np.testing.assert_allclose(y[~gap], want[~gap], atol=1e-12)
    with pytest.raises(AnalysisError, match="at least one command edge"):
        align_at_edges(t_ref, [], t_other, t_other, edges_other)


def test_deviation_exact_and_empty():
    t = np.arange(5.0)
    r = deviation(t, [0, 1, 2, 3, 4], [0, 1, 5, 3, 4], name="x_m", unit="m")
    assert r["rmse"] == pytest.approx(math.sqrt(9 / 5)) and r["max_abs_dev"] == 3.0
    assert r["t_max_dev_s"] == 2.0 and r["nrmse"] == pytest.approx(math.sqrt(9 / 5) / 4)
    r = deviation(t, [np.nan] * 5, [0] * 5, name="x_m", unit="m")
    assert r["n"] == 0 and math.isnan(r["rmse"])


def _meta(**kw):
    base = {"run_id": "r", "experiment": "step", "exhaust": "reservoir",
            "supply_gauge_pa": "500000", "reservoir_initial_gauge_pa": "100000",
            "reservoir_volume_m3": "0.0022", "source": "emulated"}
    base.update(kw)
    return base


def test_matching_on_scenario_and_model_set():
    exps = [_meta(run_id="a"), _meta(run_id="b", reservoir_initial_gauge_pa="150000"),
            _meta(run_id="c", reservoir_volume_m3="0.004"),
            _meta(run_id="d", experiment="cyclic", exhaust="atmosphere", source="rig")]
    sims = [_meta(run_id="s1", source="sim", model_parameter_set="paper-figures",
                  reservoir_initial_gauge_pa="101000"),
            _meta(run_id="s2", source="sim", model_parameter_set="table1",
                  reservoir_initial_gauge_pa="150000"),
            _meta(run_id="s3", source="sim", model_parameter_set="paper-figures",
                  experiment="cyclic", exhaust="atmosphere", reservoir_volume_m3="0.002")]
    m = {r["run_id"]: r for r in match_runs(exps, sims, VP)}
    assert m["a"]["sim_run_id"] == "s1"            # 1 kPa apart: within match_pressure_pa
    assert m["b"]["sim_run_id"] is None            # only table1 has 1.5 bar
    assert m["c"]["sim_run_id"] is None            # other reservoir volume
    assert m["d"]["sim_run_id"] == "s3"            # atmosphere: the volume does not matter
    assert m["a"]["synthetic"] is True and m["d"]["synthetic"] is False
    m1 = {r["run_id"]: r for r in match_runs(exps, sims, VP, model_set="table1")}
    assert m1["b"]["sim_run_id"] == "s2" and m1["a"]["sim_run_id"] is None


def test_on_demand_spec_reproduces_the_simulated_run():
    model = model_params(PARAMS, "paper-figures")
    spec = cyclic_spec("reservoir", 9.0, 200.0)
    meta, samples = sim_run(model, spec)
    spec2 = spec_for_run(meta, samples)
    assert spec2.t_first_edge_s == pytest.approx(0.2) and spec2.period_s == pytest.approx(6.0)
    assert spec2.t_end_s == pytest.approx(9.0) and spec2.sample_rate_hz == 200.0
    _, again = sim_run(model, spec2)
    assert np.max(np.abs(again["x_m"].to_numpy() - samples["x_m"].to_numpy())) < 1e-9
    flat = samples.assign(valve=np.zeros(len(samples), dtype=np.int8))
    with pytest.raises(AnalysisError, match="valve never changes"):
        spec_for_run(meta, flat)


def test_tolerance_verdicts_and_parameter_errors():
    tol = Tolerance(abs=0.02, rel=0.1)
    assert tol.verdict(0.3, 0.35) == "pass"        # allowed 0.02 + 0.03 = 0.05
    assert tol.verdict(0.3, 0.351) == "fail"
    assert tol.verdict(math.nan, 0.3) == "n/a"
    with pytest.raises(ParamsError, match=r"validate.tolerances: missing \['c_re'\]"):
        tols = dict(PARAMS["validate"]["tolerances"])
        tols.pop("c_re")
        vparams(tolerances=tols)
    with pytest.raises(ParamsError, match=r"tolerances.x_nrmse.abs = -1"):
        vparams(tolerances={**PARAMS["validate"]["tolerances"], "x_nrmse": {"abs": -1}})
    with pytest.raises(ParamsError, match="speed_drop_fraction"):
        vparams(speed_drop_fraction=1.5)


def test_paper_table_verdicts_with_numbers():
    """Inputs listed, not counted; duplicates not counted; a simulation claim judged against
    the uncalibrated model, an experiment claim against the experiment; one tolerance per
    claim from params.yaml (0.8 bar rise per stroke fails against 'approximately 0.5')."""
    from pipeline.analysis.validate import paper_summary

    ref = {"simulation": {"table1": {"Cf": 0.65}, "reservoir": {"strokes_before_stop": 8,
                                                                "full_cycles_before_stop": 4,
                                                                "peak_speed_m_s": 0.4}},
           "experiment": {"reservoir": {"strokes_before_stop": [7, 8],
                                        "tank_rise_per_stroke_bar": 0.5},
                          "step": {"c_re": 0.5, "tau_c_flat_until_ratio": 0.5}}}
    sim = {"reservoir": {"full_strokes_before_stop": 8, "peak_v_extend_m_s": 0.403,
                         "peak_v_retract_m_s": 0.401, "rise_per_stroke_pa": 0.82e5}}
    cal = {"reservoir": {"full_strokes_before_stop": 5, "peak_v_extend_m_s": 0.3,
                         "peak_v_retract_m_s": 0.3, "rise_per_stroke_pa": 0.5e5}}
    exp = {"reservoir": {"full_strokes_before_stop": 7, "rise_per_stroke_pa": 0.795e5}}
    knee = pd.DataFrame({"p_s_gauge_pa": [5e5], "status": ["ok"], "c_re": [0.55],
                         "c_re_lo": [0.46], "c_re_hi": [0.60]})
    rows = paper_table(ref, sides={"simulation": sim, "calibrated": cal, "experiment": exp},
                       knees={"experiment": knee}, steps_levels={},
                       table1=model_params(PARAMS, "table1"), tolerances=VP.paper,
                       sim_variant="paper-figures", exp_synthetic=True)
    by = {r["key"]: r for r in rows}
    assert by["simulation.table1.Cf"]["kind"] == "input" and by["simulation.table1.Cf"]["verdict"] == "input"
    r = by["simulation.reservoir.strokes_before_stop"]
    # judged against the uncalibrated model (8: pass), not the calibrated one (5: fail)
    assert (r["verdict"], r["verdict_simulation"], r["verdict_calibrated"]) == ("pass", "pass", "fail")
    assert r["experiment"] is None
    assert by["simulation.reservoir.full_cycles_before_stop"]["kind"] == "duplicate"
    r = by["experiment.reservoir.tank_rise_per_stroke_bar"]
    assert r["experiment"] == pytest.approx(0.795) and r["verdict"] == "fail"   # 0.5 +- 0.05
    assert r["verdict_calibrated"] == "pass" and r["tolerance_reason"]
    assert by["experiment.reservoir.strokes_before_stop"]["verdict"] == "pass"   # 7 in [7, 8]
    # C_re 0.55 [0.46, 0.60] holds 0.50: pass; the flat-until ratio is the same number
    assert by["experiment.step.c_re.ps5bar"]["verdict"] == "pass"
    assert by["experiment.step.tau_c_flat_until_ratio"]["kind"] == "duplicate"
    s = paper_summary(rows)
    assert s["claims"] == 5 and (s["pass"], s["fail"]) == (4, 1)
    assert s["not_counted"] == {"input": 1, "definition": 0, "duplicate": 2}
    with pytest.raises(ParamsError, match="without a reason"):
        vparams(paper={**PARAMS["validate"]["paper"], "experiment.step.c_re": {"abs": 0.01}})


def test_validate_command_end_to_end(tmp_path):
    """aircap validate on shipped synthetic logs (no simulated runs: every partner simulated on
    demand), with a short calibration; outputs written, labelled synthetic, exit 0."""
    import json
    from pathlib import Path

    from pipeline.cli import main
    from pipeline.stages.ingest import ingest

    raw = Path("raw/emulated")
    files = [raw / "emu-01_20261212T0302_cyclic_reservoir.mcap"] + sorted(raw.glob("*_step_ps6_*.mcap"))
    ingest(files, tmp_path / "ingest", PARAMS)
    rc = main(["validate", str(tmp_path / "ingest"), "--out", str(tmp_path / "val"),
               "--set", "validate.calibration.max_nfev=3",
               "--set", "validate.calibration.max_duration_s=6.0",
               "--set", "validate.decision.whatif_volumes_m3=[]",
               "--set", "validate.decision.whatif_supply_area_factors=[]"])
    assert rc == 0
    v = json.loads((tmp_path / "val" / "validation.json").read_text())
    assert v["synthetic"] is True and "SYNTHETIC" in v["synthetic_note"]
    assert len(v["matches"]) == 10 and all(m["on_demand"] for m in v["matches"])
    before = v["comparisons"]["before"]
    assert all(r["synthetic"] for r in before["traces"] + before["scalars"] + before["tau_c"])
    assert {r["model_variant"] for r in before["traces"]} == {"paper-figures"}
    assert {r["model_variant"] for r in v["comparisons"]["after"]["traces"]} == {"calibrated(paper-figures)"}
    assert len(before["tau_c"]) == 9 and before["knee"][0]["quantity"] == "knee_gauge_pa"
    keys = {r["key"] for r in v["paper"]["rows"]}
    assert "experiment.step.c_re.ps6bar" in keys and "simulation.table1.Cf" in keys
    # in / out of sample: the cyclic run is the calibration's, the step runs are not
    after = v["comparisons"]["after"]
    rows = after["traces"] + after["scalars"] + after["tau_c"] + after["knee"]
    assert all(isinstance(r["in_sample"], bool) for r in rows + before["traces"])
    assert not any(r["in_sample"] for r in before["traces"] + before["tau_c"])
    cyc = "emu-01_20261212T0302_cyclic_reservoir"
    assert {r["in_sample"] for r in after["traces"] if r["run_id"] == cyc} == {True}
    assert {r["in_sample"] for r in after["traces"] + after["tau_c"] if r["run_id"] != cyc} == {False}
    out = [r for r in rows if not r["in_sample"]]
    assert after["counts"]["pass"] == sum(r["verdict"] == "pass" for r in out)
    assert after["counts_in_sample"]["pass"] + after["counts_in_sample"]["fail"] + \
        after["counts_in_sample"]["n/a"] == len(rows) - len(out) > 0
    assert v["calibrations"]["emu-01"]["runs"] == [cyc]
    assert v["leave_one_supply_out"]["folds"] == []       # one supply only
    assert v["calibration"]["nfev"] <= 3 + 1 and not v["calibration"]["success"]
    assert all(not e["identifiable"] for e in v["calibration"]["estimates"])   # did not converge
    m = json.loads((tmp_path / "val" / "metrics.json").read_text())
    assert m["synthetic"] is True and m["before"]["pass"] == before["counts"]["pass"]
    assert m["paper_summary"] == v["paper_summary"] and v["paper_summary"]["claims"] > 0
    tau = pd.read_csv(tmp_path / "val" / "plots" / "tau_c.csv")
    assert set(tau["source"]) == {"experiment (SYNTHETIC)", "sim paper-figures",
                                  "sim calibrated(paper-figures)"}
    tr = pd.read_csv(tmp_path / "val" / "plots" / "traces_reservoir.csv")
    assert tr["run"].str.contains("SYNTHETIC").all() and len(tr) <= VP.trace_max_points + 1


def test_a_folder_without_calibration_runs_is_validated_not_failed(tmp_path):
    """A night of step runs only: no cyclic run to calibrate on; the stage still runs."""
    import json
    from pathlib import Path

    from pipeline.cli import main

    root = Path(__file__).resolve().parents[1]
    logs = [root / "raw" / "emulated" / n for n in (
        "emu-01_20261212T0340_step_ps6_pr0.mcap", "emu-01_20261212T0346_step_ps6_pr1.5.mcap")]
    params = ["--params", str(root / "params.yaml")]
    assert main(["ingest", *map(str, logs), "--out", str(tmp_path / "ing"), *params]) == 0
    assert main(["validate", str(tmp_path / "ing"), "--out", str(tmp_path / "val"),
                 "--reference", str(root / "reference" / "paper-reference.yaml"), *params]) == 0
    v = json.loads((tmp_path / "val" / "validation.json").read_text())
    assert v["calibration"]["message"].startswith("not calibrated")
    assert v["calibration"]["estimates"] == []


def test_validate_cache_same_result_and_only_new_runs_worked(tmp_path, capsys):
    """--cache: the second validation of the same runs is all hits and byte-identical; a new
    run costs misses for that run only; a damaged entry is recomputed, not trusted."""
    import json
    from pathlib import Path

    from pipeline.cli import main

    root = Path(__file__).resolve().parents[1]
    emu = root / "raw" / "emulated"
    names = ["emu-01_20261212T0340_step_ps6_pr0.mcap", "emu-01_20261212T0346_step_ps6_pr1.5.mcap",
             "emu-01_20261212T0350_step_ps6_pr2.5.mcap"]
    params = ["--params", str(root / "params.yaml")]
    ref = ["--reference", str(root / "reference" / "paper-reference.yaml")]
    cache = tmp_path / "cache"

    def validate(n_logs: int, out: str, use_cache: bool = True) -> tuple[str, str]:
        ing = tmp_path / f"ing{n_logs}"
        if not ing.exists():
            assert main(["ingest", *(str(emu / n) for n in names[:n_logs]), "--out", str(ing),
                         *params]) == 0
        capsys.readouterr()
        extra = ["--cache", str(cache)] if use_cache else []
        assert main(["validate", str(ing), "--out", str(tmp_path / out), *ref, *params,
                     *extra]) == 0
        return (tmp_path / out / "validation.json").read_text(), capsys.readouterr().err

    def counts(log: str) -> dict[str, tuple[int, int]]:
        """{name: (hits, calls)} from the stage's cache line."""
        inner = log.rsplit("(", 1)[1].split(")")[0]
        return {n: tuple(int(x) for x in hc.split("/"))
                for n, hc in (item.split() for item in inner.split(", "))}

    first, log1 = validate(2, "v1")
    # one entry per (experiment run, partner) pair; within one validation the calibrated model
    # is the start model here (nothing to calibrate), so the second variant's pairs are hits;
    # sim_run: the two table1 runs of the paper table, t1_scalars: their scalars;
    # knee_curve: the knee of each curve
    # (each distinct one fitted once), knee_hinge: its hinge cross-check (a curve of one
    # level has none); sweep_steps: each what-if sweep, step_fit: its step runs
    assert counts(log1) == {"pair": (2, 4), "sim_run": (0, 2), "t1_scalars": (0, 2),
                            "whatif": (0, 1), "knee_curve": (2, 11), "knee_hinge": (0, 9),
                            "sweep_steps": (0, 7), "step_fit": (0, 84)}
    again, log2 = validate(2, "v2")
    assert again == first and all(h == n for h, n in counts(log2).values())
    plain, _ = validate(2, "v3", use_cache=False)
    assert plain == first
    grown, log3 = validate(3, "v4")
    # the new run only: its pair (simulated on demand once); the what-if table (same supply
    # and volume) and the table1 runs' scalars are reused (the runs themselves not even read)
    c3 = counts(log3)
    assert {n: c - h for n, (h, c) in c3.items()
            if n not in ("knee_curve", "knee_hinge", "step_fit")} == {
        "pair": 1, "t1_scalars": 0, "whatif": 0}
    assert "step_fit" not in c3 and "sweep_steps" not in c3 and "sim_run" not in c3
    assert c3["knee_curve"][0] < c3["knee_curve"][1]
    assert json.loads(grown)["matches"][2]["run_id"] == names[2][:-5]
    for entry in (cache / "pair").rglob("*.pkl"):
        entry.write_bytes(b"not a pickle")
    damaged, log4 = validate(3, "v5")
    assert damaged == grown
    # the three damaged pairs are recomputed, the second variant's lookups of them then hit
    assert counts(log4)["pair"] == (3, 6)
    # the cache holds results, not samples: a few kB per pair
    assert sum(f.stat().st_size for f in (cache / "pair").rglob("*.pkl")) < 3 * 200_000


def test_content_key_is_exact_and_refuses_what_it_cannot_hash():
    from pipeline.cache.memo import content_key
    from pipeline.model.scenarios import RunSpec

    df = pd.DataFrame({"t_s": [0.0, 0.001], "x_m": [0.0, 1e-5]})
    assert content_key(df, {"a": 1}) == content_key(df.copy(), {"a": 1})
    bumped = df.copy()
    bumped.loc[1, "x_m"] = np.nextafter(1e-5, 1.0)
    assert content_key(bumped) != content_key(df)
    assert content_key([1, 2]) != content_key([[1], 2]) and content_key(1) != content_key(1.0)
    spec = RunSpec(run_id="r", scenario="s", experiment="step", exhaust="reservoir",
                   supply_gauge_pa=5e5)
    assert content_key(spec) != content_key(dataclasses.replace(spec, t_end_s=35.0))
    with pytest.raises(TypeError, match="cannot hash a object"):
        content_key(object())


def test_cyclic_extras_speed_fall_time_is_the_end_of_the_last_full_stroke_before_the_stop():
    """Strokes full, full, short, full, short (constant speed): the speed was constant up to
    the first short stroke, so the time is the end of stroke 2 (6.0 s), not the start of the
    next full stroke after the short one (9.0 s, the former strokes.iloc[len(full)])."""
    from pipeline.analysis.validate import cyclic_extras

    full = [True, True, False, True, False]
    strokes = pd.DataFrame({
        "direction": ["extend", "retract"] * 2 + ["extend"], "full": full,
        "t_start_s": [0.0, 3.0, 6.0, 9.0, 12.0], "t_end_s": [3.0, 6.0, 9.0, 12.0, 15.0],
        "peak_v_m_s": [0.4, 0.38, 0.1, 0.4, 0.05]})
    out = cyclic_extras({"exhaust": "reservoir"}, strokes, 0.05, 0.07)
    assert out["speed_fall_time_s"] == 6.0
    # a stroke 5 % slower than the first of its direction: its start, whatever follows
    slow = strokes.assign(peak_v_m_s=[0.4, 0.38, 0.1, 0.35, 0.05])
    assert cyclic_extras({"exhaust": "reservoir"}, slow, 0.05, 0.07)["speed_fall_time_s"] == 9.0
    # to atmosphere there is no reservoir to stop at
    assert math.isnan(cyclic_extras({"exhaust": "atmosphere"}, strokes, 0.05, 0.07)["speed_fall_time_s"])


def test_leave_one_supply_out_never_trains_on_the_held_out_supply():
    """Step sweeps at 4, 5 and 6 bar (simulated, emulated set): each fold's calibration runs
    are of the other two supplies only; a rig with two supplies gets no fold."""
    from pipeline.analysis.validate.insample import by_rig, calibrate_tasks, loso_tasks

    model = model_params(PARAMS, "emulated")
    runs = []
    for ps in (4e5, 5e5, 6e5):
        for pr0 in (0.0, 1e5, 2e5):
            spec = RunSpec(run_id=f"s{ps:g}_{pr0:g}", scenario="step-sweep", experiment="step",
                           exhaust="reservoir", supply_gauge_pa=ps,
                           reservoir_initial_gauge_pa=pr0, t_end_s=1.5, sample_rate_hz=200.0)
            meta, samples = sim_run(model, spec)
            meta = as_experiment(meta, "emulated")
            meta["rig_id"] = "emu-x"
            runs.append(Run(meta, samples))
    vp = vparams(loso={**PARAMS["validate"]["loso"], "max_nfev": 2})
    tasks = loso_tasks(by_rig(runs), model_params(PARAMS, "paper-figures"), vp)
    assert sorted(tasks) == [("emu-x", 4e5), ("emu-x", 5e5), ("emu-x", 6e5)]
    for (_, held), (_, cal_runs, cp) in tasks.items():
        assert all(abs(r.spec.supply_gauge_pa - held) > 1.0 for r in cal_runs)
        assert {r.spec.supply_gauge_pa for r in cal_runs} == {4e5, 5e5, 6e5} - {held}
        assert {r.spec.reservoir_initial_gauge_pa for r in cal_runs} == {0.0, 1e5, 2e5}
    two = [r for r in runs if float(r.meta["supply_gauge_pa"]) != 6e5]
    assert len(two) == 6 and loso_tasks(by_rig(two), model, vp) == {}
    res = calibrate_tasks({k: tasks[k] for k in [("emu-x", 5e5)]}, memo=lambda n, k, f: f(),
                          mapper=map)
    assert len(res[("emu-x", 5e5)].runs) == 6
    assert not any(r.startswith("exp_s500000") for r in res[("emu-x", 5e5)].runs)


def test_capture_stopped_at_the_knee_keeps_every_stroke_s_speed():
    """The decision: the knee of a simulated step sweep (emulated set, 5 bar) is where to stop
    capturing; a cyclic run stopped there keeps every stroke's peak within 5 % of the first,
    stores a share of the supplied exergy in (0, 1) and keeps the mass balance; capturing on
    to 90 % of the supply fails the speed check (the check can fail)."""
    from pipeline.analysis.validate import c_re_sweep, capture_stop_run, closed_exergy_j, stop_pressure

    model = model_params(PARAMS, "emulated")
    dp = VP.decision
    sweep = c_re_sweep(model, 5e5, dp, FIT, "t")
    assert sweep["status"] == "ok" and 0.3 < sweep["c_re"] < 0.7
    # a noise-free sweep has no sampling interval (docs/fits.md): stand in +-0.1 bar for the
    # interval a measured knee carries, so the interval path is exercised too
    knee_row = {"status": "ok", "knee_gauge_pa": sweep["knee_gauge_pa"],
                "knee_lo_gauge_pa": sweep["knee_gauge_pa"] - 0.1e5,
                "knee_hi_gauge_pa": sweep["knee_gauge_pa"] + 0.1e5}
    stop = stop_pressure(knee_row, None)
    assert stop["stop_source"].startswith("knee")
    spec = cyclic_spec("reservoir", 24.0, 200.0)
    out = capture_stop_run(model, spec, stop["stop_gauge_pa"], KIN, dp,
                           (stop["stop_lo_gauge_pa"], stop["stop_hi_gauge_pa"]))
    assert out["stop_reached"] and out["strokes_captured"] >= 2 and out["strokes"] >= 7
    assert out["peak_speed_check"] == "pass" and out["peak_speed_worst_drop"] <= 0.05
    assert 0 < out["exergy_stored_share_lo"] <= out["exergy_stored_share"] <= out["exergy_stored_share_hi"] < 1
    assert out["mass_balance_check"] == "pass"
    late = capture_stop_run(model, spec, 0.9 * 5e5, KIN, dp)
    assert late["peak_speed_check"] == "fail" and late["peak_speed_worst_drop"] > 0.05
    assert closed_exergy_j(101325.0, 1e-3, 101325.0) == 0.0
    # 2 L at 3 bar gauge: p V (ln(p/p0) + p0/p - 1)
    p = 401325.0
    assert closed_exergy_j(p, 2e-3, 101325.0) == pytest.approx(p * 2e-3 * (math.log(p / 101325.0) + 101325.0 / p - 1))


def test_a_long_run_is_compared_and_simulated_over_its_first_window_only():
    """compare_max_duration_s: a 60 s cyclic run is compared over its first 12 s; the
    on-demand partner is simulated for those 12 s, not for the whole run."""
    from pipeline.analysis.validate import OnDemand

    model = model_params(PARAMS, "paper-figures")
    meta, samples = sim_run(model, cyclic_spec("atmosphere", 60.0, 100.0))
    exp = Run(as_experiment(meta), samples)
    res = compare_variant([exp], [OnDemand(model)], params=vparams(compare_max_duration_s=12.0),
                          kin=KIN, fit=FIT, variant="w")
    x = next(r for r in res["traces"] if r["quantity"] == "x_m")
    assert x["n"] == 1201 and x["rmse"] == 0.0
    assert res["exp_scalars"][exp.meta["run_id"]]["strokes"] == 4
    from pipeline.schema import first_seconds
    window = first_seconds(samples, 12.0)
    assert spec_for_run(exp.meta, window).t_end_s == pytest.approx(12.0)   # what is simulated
    assert first_seconds(samples, 100.0) is samples


def test_calibration_started_beside_the_comparison_is_the_one_after_it(tmp_path, monkeypatch):
    """validation_report starts the calibrations with every run, beside the before pairs; the
    result equals the calibration started after the comparison, and a run the comparison
    skips is not calibrated on (then the calibration runs again, on the runs used)."""
    import json
    from pathlib import Path

    import pipeline.analysis.validate.pairs as pairs
    import pipeline.analysis.validate.report as report
    from pipeline.cli import main
    from pipeline.errors import AnalysisError
    from pipeline.stages.ingest import ingest

    raw = Path("raw/emulated")
    cyc = "emu-01_20261212T0302_cyclic_reservoir"
    ingest([raw / f"{cyc}.mcap", raw / "emu-01_20261212T0340_step_ps6_pr0.mcap"],
           tmp_path / "ingest", PARAMS)

    def validate(out: str, status: int = 0) -> dict:
        assert main(["validate", str(tmp_path / "ingest"), "--out", str(tmp_path / out),
                     "--set", "validate.calibration.max_nfev=3",
                     "--set", "validate.calibration.max_duration_s=6.0",
                     "--set", "validate.decision.whatif_volumes_m3=[]",
                     "--set", "validate.decision.whatif_supply_area_factors=[]",
                     "--set", "parallel.workers=1"]) == status
        return json.loads((tmp_path / out / "validation.json").read_text())

    beside = validate("beside")
    assert beside["calibrations"]["emu-01"]["runs"] == [cyc]
    real_tasks, calls = report._calibration_tasks, []

    def after_only(*a, **k):                  # the first call (beside the pairs) fails
        calls.append(1)
        if len(calls) == 1:
            raise AnalysisError("not now")
        return real_tasks(*a, **k)
    monkeypatch.setattr(report, "_calibration_tasks", after_only)
    assert validate("after") == beside and len(calls) == 2
    monkeypatch.setattr(report, "_calibration_tasks", real_tasks)

    real_pair = pairs.pair_work

    def skip_cyclic(item, **kw):
        if item[0].meta.get("run_id") == cyc:
            return {"error": "cannot be compared (test)", "memo": ({}, {})}
        return real_pair(item, **kw)
    monkeypatch.setattr(pairs, "pair_work", skip_cyclic)
    skipped = validate("skipped", status=1)             # 1: a run was not compared
    assert [s["run_id"] for s in skipped["skipped"]] == [cyc]
    assert skipped["calibration"]["message"].startswith("not calibrated")
    assert skipped["calibrations"]["emu-01"]["runs"] == []


def test_runs_of_one_scenario_share_one_on_demand_simulation(monkeypatch):
    """Specs that differ only in their run name are simulated once per process; each pair
    gets its own partner name and the same samples as its own simulation."""
    import pipeline.analysis.validate.pairs as pairs

    model = model_params(PARAMS, "paper-figures")
    spec = dataclasses.replace(cyclic_spec("atmosphere", 3.0, 200.0), run_id="ondemand_a")
    other = dataclasses.replace(spec, run_id="ondemand_b")
    longer = dataclasses.replace(spec, run_id="ondemand_c", t_end_s=4.0)
    calls = []
    real = pairs.sim_run
    monkeypatch.setattr(pairs, "sim_run", lambda m, s: calls.append(s.run_id) or real(m, s))
    monkeypatch.setattr(pairs, "_ON_DEMAND", type(pairs._ON_DEMAND)())
    (ma, sa), (mb, sb), (mc, sc) = (pairs.simulated_on_demand(model, s)
                                    for s in (spec, other, longer))
    assert calls == ["ondemand_a", "ondemand_c"]          # b shares a's simulation
    assert (ma["run_id"], mb["run_id"], mc["run_id"]) == ("ondemand_a", "ondemand_b", "ondemand_c")
    direct_meta, direct = real(model, other)
    assert mb == direct_meta and sb.equals(direct)
    assert len(sc) > len(sa)
