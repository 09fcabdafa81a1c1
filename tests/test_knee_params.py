"""The `fit.knee` parameters (knee_params.py): every bound KneeParams.check enforces, just past
it (refused, naming the key) and at or just inside it (accepted); the defaults are the shipped
params.yaml's; the status words the methods share."""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from pipeline.analysis import knee_params as kp
from pipeline.errors import ParamsError
from pipeline.params import build, load_params

# key: (refused values, accepted values)
BOUNDS = {
    "slowdowns": ([[], [0.0], [1.0], [0.05, 1.2], [-0.1]], [[0.5], [1e-6, 0.999]]),
    "max_interp_c_re": ([0.0, 1.0], [1e-9, 0.999]),
    "flat_fraction_of_supply": ([0.0, 1.0], [1e-6, 0.999]),
    "rise_fraction": ([0.0, 1.0], [1e-6, 0.999]),
    "interval_draws": ([99], [100]),
    "min_points": ([4], [5]),
    "grid_step_pa": ([0.0, -1.0, math.inf, math.nan], [1e-3]),
    "confidence": ([0.5, 1.0], [0.5001, 0.999]),
    "test_alpha": ([0.0, 0.5], [1e-6, 0.4999]),
    "null_draws": ([98], [99]),
    "seed": ([-1], [0]),
}


def test_every_field_has_its_bounds_tested():
    assert set(BOUNDS) == set(kp.KneeParams.__dataclass_fields__)


@pytest.mark.parametrize("key", sorted(BOUNDS))
def test_check_refuses_past_each_bound_and_accepts_inside(key):
    bad, good = BOUNDS[key]
    for value in bad:
        with pytest.raises(ParamsError, match=f"fit.knee.{key} = "):
            build(kp.KneeParams, {key: value}, "fit.knee")
    for value in good:
        p = build(kp.KneeParams, {key: value}, "fit.knee")
        got = getattr(p, key)
        assert (list(got) if key == "slowdowns" else got) == value


def test_defaults_are_the_shipped_params_block():
    block = load_params(Path(__file__).resolve().parents[1] / "params.yaml")["fit"]["knee"]
    assert set(block) == set(kp.KneeParams.__dataclass_fields__)
    assert kp.KneeParams() == build(kp.KneeParams, block, "fit.knee")


def test_status_words_are_distinct_and_stable():
    """Tables and reports filter on these words: one spelling each, no two alike."""
    words = {k: v for k, v in vars(kp).items() if k.startswith("STATUS_")}
    assert words == {"STATUS_OK": "ok", "STATUS_TOO_FEW": "too_few_points",
                     "STATUS_NO_RISE": "no_rise", "STATUS_NO_KNEE": "no_knee",
                     "STATUS_RISE_FROM_FIRST": "rise_from_first_point",
                     "STATUS_NO_FLAT": "no_flat_region",
                     "STATUS_WITHIN_NOISE": "rise_within_intervals"}

