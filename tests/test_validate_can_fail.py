"""Validation that can fail (issue 15, part 2): a rig whose structure differs from the model
family that is calibrated fails an out-of-sample comparison, with its reason, and the report
lists that row with its verdict and reason; the same procedure on the `emulated` set (inside
the family) passes.

The calibration sees only the cyclic run to atmosphere; the cyclic capture run is predicted
out of sample. The structural rig is params.yaml's `emulated-structural` set: what it has and
the calibrated family (paper-figures, isothermal, A_b = A, no cracking pressure) lacks is
STRUCTURE: chambers and reservoir with an energy balance (temperature states, wall heat
conductances), non-return valves that crack at 0.2 bar, and the rod-side annulus of a 12 mm
rod; none of them is a calibration knob.
"""
from __future__ import annotations

import dataclasses
import functools
import html
import json

import numpy as np
import pandas as pd

from pipeline.analysis.calibrate import calibrate, calibration_run
from pipeline.analysis.kinematics import KinematicsParams
from pipeline.analysis.validate import OnDemand, Run, ValidateParams, clean, compare_variant, spec_for_run
from pipeline.analysis.validate.insample import mark_in_sample
from pipeline.model.emulate import SensorParams, measure
from pipeline.model.params import model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.model.simulate import simulate
from pipeline.params import build, load_params
from pipeline.analysis.fitparams import FitParams

PARAMS = load_params("params.yaml")
VP = build(ValidateParams, PARAMS["validate"], "validate")
KIN, FIT = KinematicsParams(), FitParams()
STRUCTURE = {"energy_balance": True, "check_valve_cracking_pa": 0.2e5, "rod_diameter_m": 0.012}
KNOBS = ("Cf", "exhaust_asymmetry", "coulomb_extend_n", "coulomb_retract_n")


def _rig_run(model, exhaust: str, seed: int) -> Run:
    spec = dataclasses.replace(scenario_specs(PARAMS, f"cyclic-{exhaust}")[0], t_end_s=24.0,
                               sample_rate_hz=200.0)
    truth = simulate(model, spec)
    cols = measure(truth, SensorParams(), np.random.default_rng(seed))
    meta = dict(truth.meta, source="emulated", run_id=f"exp_{exhaust}", rig_id="emu-x")
    meta.pop("model_parameter_set", None)
    return Run(meta, pd.DataFrame({"t_s": truth.t_s, **cols}))


@functools.lru_cache(maxsize=None)
def _validate(parameter_set: str) -> tuple[dict, ...]:
    """Calibrate (KNOBS, from paper-figures) on the atmosphere run of a rig emulated with
    `parameter_set`; compare both runs with the calibrated model; rows as validation.json
    holds them (comparisons.after.traces + scalars)."""
    truth = model_params(PARAMS, parameter_set)
    atm, res = _rig_run(truth, "atmosphere", 1), _rig_run(truth, "reservoir", 2)
    cp = dataclasses.replace(VP.calibration, max_nfev=25, sample_rate_hz=50.0, max_duration_s=12.0,
                             parameters={k: VP.calibration.parameters[k] for k in KNOBS})
    cal = calibrate(model_params(PARAMS, "paper-figures"),
                    [calibration_run(atm.meta, atm.samples, spec_for_run(atm.meta, atm.samples),
                                     cp.sample_rate_hz, cp.max_duration_s)], cp)
    out = compare_variant([atm, res], [OnDemand(cal.model)] * 2, params=VP, kin=KIN, fit=FIT,
                          variant=cal.model.name)
    mark_in_sample(out, set(cal.runs), set(), VP.match_pressure_pa, "emu-x")
    rows = clean(out["traces"] + out["scalars"])
    json.dumps(rows, allow_nan=False)          # what validation.json carries
    assert {r["run_id"] for r in rows if r["in_sample"]} == {"exp_atmosphere"}
    return tuple(rows)


def test_the_structural_set_is_outside_the_calibrated_family():
    rig, family = model_params(PARAMS, "emulated-structural"), model_params(PARAMS, "paper-figures")
    for name, value in STRUCTURE.items():
        assert getattr(rig, name) == value != getattr(family, name)
        assert name not in VP.calibration.parameters


def test_a_rig_outside_the_model_family_fails_out_of_sample_with_its_reason():
    rows = _validate("emulated-structural")
    fails = [r for r in rows if not r["in_sample"] and r["verdict"] == "fail"]
    assert fails, [(r["quantity"], r.get("nrmse"), r.get("difference"), r["verdict"]) for r in rows]
    for r in fails:          # each fail says what, by how much and against which tolerance
        tol = VP.tolerances[r["tolerance"]]
        if "nrmse" in r:
            assert r["nrmse"] > tol.abs and "normalized RMSE" in r["reason"]
        else:
            assert abs(r["difference"]) > r["allowed"] and "beyond the allowed" in r["reason"]
        assert r["reason"].startswith(r["quantity"]) and f"({r['tolerance']})" in r["reason"]
    # the annulus makes extending and retracting differ beyond what the knobs reach: the
    # predicted capture run's peak speeds fail
    assert {"peak_v_extend_m_s", "peak_v_retract_m_s"} <= {r["quantity"] for r in fails}


def test_the_report_lists_the_failing_out_of_sample_row_with_its_reason():
    from pipeline.analysis.validate.insample import split_counts
    from pipeline.report.build import build_context
    from pipeline.report.data import Absent, Inputs
    from pipeline.report.params import ReportParams
    from pipeline.report.render import environment

    rows = [dict(r) for r in _validate("emulated-structural")]
    after = {"traces": [r for r in rows if "nrmse" in r],
             "scalars": [r for r in rows if "nrmse" not in r],
             "counts": split_counts(rows)["out_of_sample"]}
    a = Absent("not given")
    inputs = Inputs(inventory=a, kin_runs=a, strokes=a, stick_slip=a, steps=a, knee=a,
                    validation={"comparisons": {"after": after}}, metrics=a)
    tab = build_context(inputs, ReportParams(), {}, {})["tables"]["oos_fails"]
    fails = [r for r in rows if not r["in_sample"] and r["verdict"] == "fail"]
    assert len(tab.rows) == len(fails) and tab.number
    shown = environment().get_template("_table.html.j2").module.table(tab)
    shown = html.unescape(str(shown).replace("<wbr>", ""))
    for r in fails:
        assert r["reason"] in shown
    assert "exp_reservoir" in shown and ">fail<" in shown and 'class="bad"' in shown
    # in-sample rows (fit quality) are not listed, though they fail here too
    assert "exp_atmosphere" not in shown
    assert f"{len(fails)} of {sum(not r['in_sample'] for r in rows)} out-of-sample" in tab.note


def test_the_same_procedure_on_the_emulated_set_passes():
    rows = _validate("emulated")
    out = [r for r in rows if not r["in_sample"]]
    assert out and all(r["verdict"] in ("pass", "n/a") for r in out), \
        [(r["quantity"], r["reason"]) for r in out if r["verdict"] == "fail"]
    assert all(r["reason"] == "" for r in rows)
