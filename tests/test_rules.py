"""Rules that now have one home and no silent default (issue 28.1): the ambient pressure is
read from run metadata by one function for every layer, a metadata number by one function, and
the nightly trends refuse a params.yaml without fit.kappa instead of assuming 1.4."""
from __future__ import annotations

import pandas as pd
import pytest

from pipeline.analysis.stepfit import step_run_conditions
from pipeline.errors import AnalysisError, InputFileError, ParamsError, SchemaError
from pipeline.formats.logrun import p_atm_from_meta
from pipeline.nightly.job import compute_trends
from pipeline.nightly.params import NightlyParams
from pipeline.schema import P_ATM_DEFAULT_PA, meta_float, p_atm_pa


def test_one_ambient_reader_for_formats_and_analysis():
    assert p_atm_pa({}) == P_ATM_DEFAULT_PA == p_atm_pa({"p_atm_pa": ""})
    assert p_atm_pa({"p_atm_pa": "98000"}) == 98000.0
    with pytest.raises(SchemaError, match=r"run r1: metadata p_atm_pa=5000.0 Pa is not an ambient"):
        p_atm_pa({"run_id": "r1", "p_atm_pa": "5000"})
    # the formats name the file, the analysis raises its own error: the same rule
    with pytest.raises(InputFileError, match=r"f\.mcap.*p_atm_pa=5000.0 Pa is not an ambient"):
        p_atm_from_meta({"p_atm_pa": "5000"}, "f.mcap")
    with pytest.raises(AnalysisError, match="is not an ambient"):
        step_run_conditions({"p_atm_pa": "5000", "supply_gauge_pa": "5e5", "exhaust": "atmosphere"})


def test_meta_float_missing_required_and_non_finite():
    assert meta_float({"a": float("nan")}, "a", 1.0) == 1.0      # pandas' missing value
    with pytest.raises(AnalysisError, match=r"run r2: metadata a is missing"):
        meta_float({"run_id": "r2"}, "a", required=True, error=AnalysisError)
    with pytest.raises(SchemaError, match=r"metadata a='inf' is not finite"):
        meta_float({"a": "inf"}, "a", finite=True)
    with pytest.raises(SchemaError, match=r"metadata a='5 bar' is not a number"):
        meta_float({"a": "5 bar"}, "a")


def test_trends_without_kappa_is_an_error_not_1_4():
    inv = pd.DataFrame({c: pd.Series(dtype=str) for c in
                        ("run_id", "file", "source", "experiment", "exhaust")})
    tables = {"inventory": inv, "steps": None, "strokes": None}
    assert compute_trends(tables, {"fit": {"knee": {}, "kappa": 1.4}}, NightlyParams()).empty
    with pytest.raises(ParamsError, match=r"fit\.kappa is missing"):
        compute_trends(tables, {"fit": {"knee": {}}}, NightlyParams())


def test_time_findings_of_a_rejected_backward_run_use_sorted_times():
    """normalize decides by a flag, not by the text of its rejection, that the time column
    is not increasing; the interval statistics are then taken over the sorted times."""
    import numpy as np

    from pipeline.formats.logrun import SIGNALS, LogRun
    from pipeline.ingest import IngestParams
    from pipeline.ingest.checks import normalize
    from test_ingest_support import synthetic_run

    meta, cols = synthetic_run(1000, rng=np.random.default_rng(9))
    t_ns = np.array(cols["t_ns"], dtype=np.int64)
    t_ns[700] = t_ns[100]                            # one backward step
    run = LogRun(format="mcap-block", meta=dict(meta), t_ns=t_ns, t_absolute=True,
                 signals={k: np.asarray(cols[k], dtype=float) for k in SIGNALS},
                 valve=np.asarray(cols["valve"], dtype=np.int64))
    res = normalize(run, IngestParams(), "x.mcap")
    assert res.status == "rejected" and any("time not increasing" in r for r in res.reasons)
    assert res.findings["n_gaps"] == 0               # unsorted, t[701] - t[100] were a gap
