"""The quantiles of the normal, t and F distributions, as scipy.stats gives them, without
importing scipy.stats.

scipy.stats costs 1.2-1.5 s of CPU to import (its distributions' docstrings are parsed at
import), more than the knee, the hinge test or a calibration's interval that need one quantile
each (issue 29: the fit, validate and trends processes of a `dvc exp run`). scipy.stats'
`ppf` of these three is the scipy.special function times scale 1 plus loc 0 inside the
support (scipy/stats/_continuous_distns.py: norm `ndtri`, t `stdtrit`, f `fdtri`), so the
same bits; the ends q = 0 and q = 1 and invalid arguments are answered as scipy.stats answers
them (tests/test_quantiles.py compares the two on a grid). Pure: no files.

scipy.special itself is imported at the first quantile (~0.27 s of CPU): the stages import
the knee, the hinge test and the calibration with this module, and most of their runs (a
knee or a calibration found in its cache) compute no quantile at all.
"""
from __future__ import annotations

import math


def _special():
    """scipy.special, imported where a quantile is first computed."""
    from scipy import special

    return special


def _ppf(q: float, ok: bool, lower: float, value) -> float:
    """scipy.stats' rv_continuous.ppf for one q: NaN for invalid arguments or q outside
    [0, 1], the support's ends at q = 0 and 1, else the special function's value."""
    q = float(q)
    if not ok or not 0.0 <= q <= 1.0:      # also NaN
        return math.nan
    if q == 0.0:
        return lower
    if q == 1.0:
        return math.inf
    return float(value(q))


def norm_ppf(q: float) -> float:
    """scipy.stats.norm.ppf(q)."""
    return _ppf(q, True, -math.inf, _special().ndtri)


def t_ppf(q: float, df: float) -> float:
    """scipy.stats.t.ppf(q, df)."""
    return _ppf(q, float(df) > 0, -math.inf, lambda x: _special().stdtrit(float(df), x))


def f_ppf(q: float, dfn: float, dfd: float) -> float:
    """scipy.stats.f.ppf(q, dfn, dfd)."""
    return _ppf(q, float(dfn) > 0 and float(dfd) > 0, 0.0,
                lambda x: _special().fdtri(float(dfn), float(dfd), x))
