"""Numbers printed to their uncertainty (issue 25, item 6): the one home of the rule.

A value with an interval [lo, hi] is printed with as many decimals as show the interval's
half-width to one significant digit, and never fewer than `min_decimals` (C_re: two decimals
unless its interval is narrower than 0.01). Without a finite interval the value gets
`min_decimals`. Pure formatting: no files.
"""
from __future__ import annotations

import math

MAX_DECIMALS = 6


def _finite(v) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def decimals_for(lo, hi, min_decimals: int = 2) -> int:
    """Decimals that show the half-width (hi - lo) / 2 to one significant digit, at least
    min_decimals, at most MAX_DECIMALS; min_decimals when the interval is missing or empty."""
    if not (_finite(lo) and _finite(hi)):
        return min_decimals
    half = abs(float(hi) - float(lo)) / 2.0
    if half <= 0:
        return min_decimals
    return int(min(MAX_DECIMALS, max(min_decimals, -math.floor(math.log10(half)))))


def format_value(x, lo=math.nan, hi=math.nan, min_decimals: int = 2) -> str:
    """x rounded to its uncertainty ("n/a" when x is not a finite number)."""
    if not _finite(x):
        return "n/a"
    return f"{float(x):.{decimals_for(lo, hi, min_decimals)}f}"


def format_interval(x, lo=math.nan, hi=math.nan, min_decimals: int = 2) -> str:
    """"x [lo, hi]" with one number of decimals for all three (decimals_for); "x" alone when
    the interval is missing."""
    if not _finite(x):
        return "n/a"
    d = decimals_for(lo, hi, min_decimals)
    if not (_finite(lo) and _finite(hi)):
        return f"{float(x):.{d}f}"
    return f"{float(x):.{d}f} [{float(lo):.{d}f}, {float(hi):.{d}f}]"
