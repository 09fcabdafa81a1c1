"""Small pieces every part of validation uses: finiteness, JSON-safe copies, verdict counts,
the Run record, the Tolerance of a comparison (here, below both params.py and paper.py)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from pipeline.analysis.agreement import finite  # noqa: F401  (its home; validate imports it from here)
from pipeline.errors import ParamsError
from pipeline.schema import first_seconds


def clean(value: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, NaN/inf to None, recursively."""
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def verdict_counts(rows: list[dict], key: str = "verdict") -> dict:
    """{"pass", "fail", "n/a"} counts of `rows` (any other verdict counts as n/a)."""
    out = {"pass": 0, "fail": 0, "n/a": 0}
    for r in rows:
        v = r.get(key)
        out[v if v in out else "n/a"] += 1
    return out


def records(df: pd.DataFrame | None, cols: list[str]) -> list[dict]:
    """The rows of `df` as dicts, only `cols` (those present)."""
    return [] if df is None or df.empty else df[[c for c in cols if c in df.columns]].to_dict("records")


@dataclass(frozen=True)
class Run:
    """One normalized run: metadata (strings) and its sample table."""

    meta: dict
    samples: pd.DataFrame

    def span_s(self) -> float:
        """t_s[-1] - t_s[0] (0 for an empty table)."""
        t = self.samples["t_s"].to_numpy(float)
        return float(t[-1] - t[0]) if t.size else 0.0

    def head(self, duration_s: float) -> pd.DataFrame:
        """The first duration_s of the samples (schema.first_seconds)."""
        return first_seconds(self.samples, duration_s)


@dataclass(frozen=True)
class Tolerance:
    """Pass if |simulation - experiment| <= abs + rel x |experiment| (units of the quantity)."""

    abs: float = 0.0
    rel: float = 0.0
    reason: str = ""         # why this tolerance (required for the paper's numbers)

    def check(self, where: str) -> None:
        for name in ("abs", "rel"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ParamsError(f"{where}.{name} = {v!r} must be zero or positive")

    def allowed(self, reference: float) -> float:
        return self.abs + self.rel * abs(reference)

    def verdict(self, reference: float, value: float) -> str:
        """'pass', 'fail' or 'n/a' (either side missing)."""
        if not (finite(reference) and finite(value)):
            return "n/a"
        return "pass" if abs(value - reference) <= self.allowed(reference) * (1 + 1e-12) else "fail"
