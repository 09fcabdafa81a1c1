"""The sample-spacing rule's home, pipeline/analysis/sampling.py (issue 28 item 5: the
mutation run's fast test set for it)."""
from __future__ import annotations

import math

import numpy as np
import yaml

from pipeline.analysis import sampling
from pipeline.analysis.sampling import GAP_FACTOR, JITTER_FRACTION, gap_steps, median_step
from pipeline.params import defaults_path


def test_median_step_of_all_intervals_when_few():
    assert median_step(np.array([1, 5, 2, 6, 3])) == 3.0        # every one, not every other
    assert median_step(np.array([4.0, 1.0])) == 2.5
    assert median_step(np.array([7.0])) == 7.0
    assert math.isnan(median_step(np.array([])))


def test_median_step_subsamples_evenly_beyond_the_limit():
    """Twice MEDIAN_SUBSAMPLE intervals alternating 1, 10: the strided subsample (every other)
    holds only the 1s, so its median is 1 where the full median is 5.5."""
    assert sampling.MEDIAN_SUBSAMPLE == 200_000
    n = 400_000                                   # a literal: the test must not follow a change
    steps = np.tile([1, 10], n // 2)
    assert median_step(steps) == 1.0
    assert np.median(steps) == 5.5
    assert median_step(steps[:-2]) == 5.5                      # under twice: every interval


def test_gap_rule_default_factor_and_its_one_ppm_tolerance():
    med = 1.0
    steps = np.array([1.0, 2.9, 3.0, 3.0000029, 3.0000031, 3.2, 10.0])
    assert gap_steps(steps, med).tolist() == [False, False, False, False, True, True, True]
    assert gap_steps(steps, med, 1.5).tolist() == [False, True, True, True, True, True, True]
    # the rig's case in the docstring: 15 ms at a 10 ms median and factor 1.5 is no gap
    assert not gap_steps(np.array([0.015]), 0.010, 1.5).any()
    assert not gap_steps(np.array([15_000_000]), 10_000_000, 1.5).any()
    assert gap_steps([0.0151], 0.010, 1.5).tolist() == [True]   # a list works too
    edge = 3.0 * 1.0 * (1.0 + sampling.GAP_RTOL)     # exactly at the threshold: not a gap
    assert not gap_steps(np.array([edge]), 1.0).any()


def test_the_packaged_defaults_are_the_rules_constants():
    """One rule for ingest and kinematics: params.yaml's values are the module's constants."""
    d = yaml.safe_load(defaults_path().read_text())
    assert d["ingest"]["gap_factor"] == GAP_FACTOR == 3.0
    assert d["kinematics"]["velocity"]["jitter_fraction"] == JITTER_FRACTION == 0.25
