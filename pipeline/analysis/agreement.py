"""Whether a value agrees with the paper: the one rule (issue 28), here below the validate
package so the report's page 1 can use it without importing the validation (calibration,
model). `validate.paper.judge` and `report.summary.verdict` both decide by it."""
from __future__ import annotations

import math
from typing import Any


def finite(v: Any) -> bool:
    """Whether `v` is (or reads as, e.g. YAML's "5.0e5") a finite number."""
    try:
        return v is not None and math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


SLACK = 1e-12      # float round-off at the edge of an allowed range, in the value's units


def agrees_with_paper(value: float, paper_lo: float, paper_hi: float | None = None, *,
                      interval: tuple | None = None, allowed_lo: float = 0.0,
                      allowed_hi: float | None = None) -> bool | None:
    """THE rule for "agrees with the paper" (issue 28: validation's paper table and the
    report's page 1 decided it two ways). The paper's value, or its range [paper_lo, paper_hi],
    is widened by the allowed difference below and above (the tolerance of the quoted digits,
    validate.paper.tolerances); ours agrees when our interval meets that, or, without an
    interval, when our value lies in it. None: no verdict (a value or the paper's is missing)."""
    paper_hi = paper_lo if paper_hi is None else paper_hi
    allowed_hi = allowed_lo if allowed_hi is None else allowed_hi
    if not (finite(paper_lo) and finite(paper_hi)):
        return None
    lo_p = min(paper_lo, paper_hi) - allowed_lo - SLACK
    hi_p = max(paper_lo, paper_hi) + allowed_hi + SLACK
    if interval is not None and all(finite(x) for x in interval):
        return min(interval) <= hi_p and max(interval) >= lo_p
    if not finite(value):
        return None
    return lo_p <= float(value) <= hi_p
