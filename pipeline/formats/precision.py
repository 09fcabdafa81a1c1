"""The precision at which numeric outputs are written: one home for the rule (docs/model.md,
"Same bytes on every machine").

Floats in the project's CSV tables (`to_csv(..., float_format=FLOAT_FORMAT)`) and JSON outputs
(`round_json`) carry SIGNIFICANT_DIGITS significant digits. The last bits of a float computed
through a BLAS / LAPACK call or a SIMD-dispatched numpy loop differ between machines (some
1e-16 relative, more behind an ill-conditioned solve); 9 digits sit far above that and far
below anything measured (a 16-bit ADC resolves 1.5e-5 of its range, the sensors' noise is
coarser still). Rounding does not make two machines agree where a value lies within those last
bits of a rounding boundary; bench/check_blas.py compares the written bytes.
"""
from __future__ import annotations

import math
from typing import Any

SIGNIFICANT_DIGITS = 9
FLOAT_FORMAT = f"%.{SIGNIFICANT_DIGITS}g"     # pandas to_csv float_format


def round_float(v: float) -> float:
    """v rounded to SIGNIFICANT_DIGITS significant digits (non-finite values unchanged)."""
    if not math.isfinite(v) or v == 0.0:
        return v
    return float(f"{v:.{SIGNIFICANT_DIGITS}g}")


def round_json(value: Any) -> Any:
    """A JSON-able structure with every float rounded by `round_float` (ints, bools, strings,
    None as they are; tuples become lists, as json.dumps writes them)."""
    if isinstance(value, bool) or value is None or isinstance(value, (int, str)):
        return value
    if isinstance(value, float):
        return round_float(value)
    if isinstance(value, dict):
        return {k: round_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [round_json(v) for v in value]
    if hasattr(value, "item") and hasattr(value, "dtype"):   # a numpy scalar
        return round_json(value.item())
    return value


def csv_ready(frame):
    """`frame` with the floats held in object columns (a column of floats and None / text)
    rounded by `round_float`: pandas' float_format reaches float columns only."""
    obj = [c for c in frame.columns if frame[c].dtype == object]
    if not obj:
        return frame
    out = frame.copy()
    for c in obj:
        out[c] = out[c].map(lambda v: round_float(v) if isinstance(v, float) else v)
    return out
