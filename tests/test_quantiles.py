"""pipeline.analysis.quantiles gives the bits scipy.stats gives (issue 29: the knee, the hinge
test and the calibration's intervals use them without importing scipy.stats), on a grid of
levels and degrees of freedom that includes the ends of the support and invalid arguments."""
from __future__ import annotations

import math
import subprocess
import sys

import pytest
from scipy import stats

from pipeline.analysis import quantiles as qn

QS = [0.0, 1e-300, 1e-12, 0.001, 0.025, 0.05, 0.3, 0.5, 0.7, 0.95, 0.975, 0.999,
      1 - 1e-12, 1.0, -0.1, 1.1, math.nan]
DFS = [0, -1, 0.5, 1, 2, 3, 7, 30, 1e6, math.inf, math.nan]


def _same(a: float, b) -> bool:
    b = float(b)
    return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a) == math.copysign(1, b))


@pytest.mark.parametrize("q", QS)
def test_norm_ppf_is_scipy_stats(q):
    assert _same(qn.norm_ppf(q), stats.norm.ppf(q)), q


@pytest.mark.parametrize("df", DFS)
def test_t_ppf_is_scipy_stats(df):
    bad = [q for q in QS if not _same(qn.t_ppf(q, df), stats.t.ppf(q, df))]
    assert not bad, (df, bad)


@pytest.mark.parametrize("dfn", [1, 2, 0, math.inf])
def test_f_ppf_is_scipy_stats(dfn):
    bad = [(q, dfd) for dfd in DFS for q in QS
           if not _same(qn.f_ppf(q, dfn, dfd), stats.f.ppf(q, dfn, dfd))]
    assert not bad, (dfn, bad)


def test_the_module_does_not_import_scipy_stats():
    code = ("import sys; import pipeline.analysis.quantiles as q; q.t_ppf(0.9, 3); "
            "q.f_ppf(0.9, 1, 3); q.norm_ppf(0.9); print('scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"
