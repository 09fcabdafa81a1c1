"""Validation that can fail (issue 15, part 2): a rig whose structure differs from the model
family that is calibrated fails an out-of-sample comparison, with its reason; the same
procedure on the `emulated` set (inside the family) passes.

The calibration sees only the cyclic run to atmosphere; the cyclic capture run is predicted
out of sample. STRUCTURE lists what the emulated rig has and the calibrated family lacks:
polytropic chambers (n = 1.3, not a calibration knob) and a 0.2 bar cracking pressure of the
non-return valves (the model's `check_valve_cracking_pa`, also not a knob). When the model
gains the rod-side annulus area and an energy-balance chamber option, add them here (e.g.
"rod_diameter_m": 0.012) to test those structures the same way.
"""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis.calibrate import calibrate, calibration_run
from pipeline.analysis.kinematics import KinematicsParams
from pipeline.analysis.validate import OnDemand, Run, ValidateParams, clean, compare_variant, spec_for_run
from pipeline.analysis.validate.insample import mark_in_sample
from pipeline.model.emulate import SensorParams, measure
from pipeline.model.params import model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.model.simulate import simulate
from pipeline.params import build, load_params
from pipeline.stages.fit import FitParams

PARAMS = load_params("params.yaml")
VP = build(ValidateParams, PARAMS["validate"], "validate")
KIN, FIT = KinematicsParams(), FitParams()
STRUCTURE = {"polytropic_n": 1.3, "check_valve_cracking_pa": 0.2e5}
KNOBS = ("Cf", "exhaust_asymmetry", "coulomb_extend_n", "coulomb_retract_n")


def _rig_run(model, exhaust: str, seed: int) -> Run:
    spec = dataclasses.replace(scenario_specs(PARAMS, f"cyclic-{exhaust}")[0], t_end_s=24.0,
                               sample_rate_hz=200.0)
    truth = simulate(model, spec)
    cols = measure(truth, SensorParams(), np.random.default_rng(seed))
    meta = dict(truth.meta, source="emulated", run_id=f"exp_{exhaust}", rig_id="emu-x")
    meta.pop("model_parameter_set", None)
    return Run(meta, pd.DataFrame({"t_s": truth.t_s, **cols}))


def _validate(truth) -> list[dict]:
    """Calibrate (KNOBS, from paper-figures) on the atmosphere run; compare both runs with the
    calibrated model; rows as validation.json holds them (comparisons.after)."""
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
    return rows


def test_a_rig_outside_the_model_family_fails_out_of_sample_with_its_reason():
    rows = _validate(model_params(PARAMS, "emulated").replace(**STRUCTURE))
    fails = [r for r in rows if not r["in_sample"] and r["verdict"] == "fail"]
    assert fails, [(r["quantity"], r.get("nrmse"), r["verdict"]) for r in rows]
    x = next(r for r in fails if r["quantity"] == "x_m")
    assert x["nrmse"] > VP.tolerances["x_nrmse"].abs
    assert "normalized RMSE" in x["reason"] and "largest deviation" in x["reason"]
    # the fit itself looks fine: in sample, everything passes
    assert all(r["verdict"] == "pass" for r in rows if r["in_sample"])


def test_the_same_procedure_on_the_emulated_set_passes():
    rows = _validate(model_params(PARAMS, "emulated"))
    out = [r for r in rows if not r["in_sample"]]
    assert out and all(r["verdict"] in ("pass", "n/a") for r in out), \
        [(r["quantity"], r["reason"]) for r in out if r["verdict"] == "fail"]
    assert all(r["reason"] == "" for r in rows)
