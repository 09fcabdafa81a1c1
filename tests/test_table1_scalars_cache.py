"""The paper table's table1 scalars cached across nights (issue 29): validate's memo keeps the
scalars of the table1 cyclic runs (validate.report.table1_scalars, memo "t1_scalars") under
a key of exactly what they read: the model, the scenario, the kinematics parameters and the
speed-drop fraction. A hit is the scalars computed afresh; a change of any one of the four
misses and gives the scalars of the new input (so a key without it would return the old)."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from pipeline.analysis.kinematics import kinematics_params
from pipeline.analysis.validate.report import table1_scalars
from pipeline.cache.memo import no_memo
from pipeline.model.params import model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.params import load_params
from pipeline.stages.validate import validation_memo

ROOT = Path(__file__).resolve().parent.parent
PARAMS = load_params(ROOT / "params.yaml")
TABLE1 = model_params(PARAMS, "table1")
KIN = kinematics_params(PARAMS)
# a short run of the paper table's scenario: a few strokes, fast to simulate
SPEC = dataclasses.replace(scenario_specs(PARAMS, "cyclic-reservoir")[0], t_end_s=8.0,
                           sample_rate_hz=500.0)
DROP = 0.05


def _same(a: dict, b: dict) -> bool:
    """Equal dicts, NaN equal to NaN."""
    def eq(x, y):
        return (isinstance(x, float) and isinstance(y, float) and math.isnan(x)
                and math.isnan(y)) or x == y
    return a.keys() == b.keys() and all(eq(a[k], b[k]) for k in a)


CHANGES = {
    "model": dict(table1=dataclasses.replace(TABLE1, Vr_m3=TABLE1.Vr_m3 * 0.5)),
    "scenario": dict(spec=dataclasses.replace(SPEC, t_end_s=5.0)),
    "kinematics": dict(kin=dataclasses.replace(KIN, stick_slip=dataclasses.replace(
        KIN.stick_slip, threshold_m_s=KIN.stick_slip.threshold_m_s * 1.5))),
    "drop fraction": dict(drop=0.5),
}


@pytest.fixture(scope="module")
def warm(tmp_path_factory):
    """A validate memo holding the scalars at the base inputs, and those scalars."""
    memo = validation_memo(tmp_path_factory.mktemp("validate"))
    first = table1_scalars(TABLE1, SPEC, KIN, DROP, memo)
    assert memo.misses.get("t1_scalars") == 1
    return memo, first


def test_a_hit_is_the_scalars_computed_afresh(warm):
    memo, first = warm
    again = table1_scalars(TABLE1, SPEC, KIN, DROP, memo)
    assert memo.hits.get("t1_scalars", 0) >= 1
    assert _same(again, first)
    assert _same(first, table1_scalars(TABLE1, SPEC, KIN, DROP, no_memo))


@pytest.mark.parametrize("what", sorted(CHANGES))
def test_every_input_of_the_key_counts(warm, what):
    memo, first = warm
    args = {**dict(table1=TABLE1, spec=SPEC, kin=KIN, drop=DROP), **CHANGES[what]}
    fresh = table1_scalars(args["table1"], args["spec"], args["kin"], args["drop"], no_memo)
    assert not _same(fresh, first), f"changing the {what} must change the scalars"
    got = table1_scalars(args["table1"], args["spec"], args["kin"], args["drop"], memo)
    assert _same(got, fresh)
