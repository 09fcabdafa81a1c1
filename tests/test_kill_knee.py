"""pipeline/analysis/knee.py's small rules (issue 28 item 5: survivors of the seed-2 mutation
draw, docs/mutation.md)."""
from __future__ import annotations

import dataclasses

from pipeline.analysis import knee
from pipeline.analysis.knee_params import KneeParams


def test_the_primary_rise_fraction_is_always_among_the_slowdowns():
    """docs: rise_fraction (the primary one) is always added to the slowdowns (seed-2 survivor
    knee.py:324, the `not` dropped: a missing primary was not added)."""
    p = dataclasses.replace(KneeParams(), rise_fraction=0.07, slowdowns=(0.02, 0.10))
    assert knee._slowdowns(p) == (0.02, 0.07, 0.10)
    assert knee._primary_index(p) == 1
    q = dataclasses.replace(KneeParams(), rise_fraction=0.05, slowdowns=(0.05, 0.02))
    assert knee._slowdowns(q) == (0.02, 0.05)
