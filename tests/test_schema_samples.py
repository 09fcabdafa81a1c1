"""schema.validate_samples: its one-pass check of t_s and its range check of valve give the
verdicts (and messages) of the full checks they stand in for."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import SchemaError
from pipeline.schema import samples_frame, validate_samples


def _frame(t, valve=None):
    t = np.asarray(t, dtype=float)
    n = t.size
    valve = np.zeros(n, np.int8) if valve is None else np.asarray(valve, np.int8)
    x = np.linspace(0.0, 0.1, n)
    return samples_frame(t, x, x + 2e5, x + 3e5, np.full(n, np.nan), x + 6e5, valve)


def test_a_clean_table_passes_and_comes_back_unchanged():
    df = _frame(np.arange(1000) * 1e-3, valve=np.arange(1000) % 2)
    assert validate_samples(df) is df


@pytest.mark.parametrize("t, problem", [
    ([0.0, 1.0, 2.0, np.inf], "non-finite"),        # increasing to an infinite end
    ([-np.inf, 0.0, 1.0, 2.0], "non-finite"),       # from an infinite start
    ([0.0, 1.0, np.inf, 3.0], "non-finite"),        # inside: the order breaks there too
    ([np.inf], "non-finite"),                       # one sample: no order to check
    ([0.0, 1.0, 1.0, 2.0], "not strictly increasing"),
    ([0.0, 2.0, 1.0, 3.0], "not strictly increasing"),
    ([0.0, 1.0, np.nan, 3.0], "missing values"),    # NaN is a missing value, said first
])
def test_times_that_are_not_finite_or_not_increasing_are_rejected(t, problem):
    with pytest.raises(SchemaError, match=f"column t_s (has|is) .*{problem}|{problem}"):
        validate_samples(_frame(t), where="here")


@pytest.mark.parametrize("bad", [2, -1, 127, -128])
def test_a_valve_value_other_than_0_and_1_is_rejected_at_either_side(bad):
    valve = np.array([0, 1, bad, 0])
    with pytest.raises(SchemaError, match="valve has values other than 0 and 1"):
        validate_samples(_frame([0.0, 1.0, 2.0, 3.0], valve=valve))
