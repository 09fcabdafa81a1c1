"""stick_slip_events' compiled pass over all strokes (stickslip_kernels.stroke_runs) gives the
rows of stroke_events called stroke by stroke, to the bit, and the loop is kept for what the
pass does not take."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis import stickslip
from pipeline.analysis.stickslip import EVENT_COLUMNS, StickSlipParams, stick_slip_events

L = 0.5          # stroke (m): with positions on a 1/256 m grid, fractions land on band edges


def _table(bounds, rng) -> pd.DataFrame:
    return pd.DataFrame({"stroke": np.arange(len(bounds), dtype=np.int64),
                         "direction": rng.choice(["extend", "retract"], len(bounds)),
                         "i_start": [a for a, _ in bounds], "i_end": [b for _, b in bounds]})


def _run(seed: int, n: int = 40_000):
    """Quantized times (1/1024 s steps, some double), positions (1/256 m) and velocities
    (1/512 m/s) that dwell around the threshold, with NaN dropouts and a few infinities; strokes
    of 0 to ~900 samples, some samples in none."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.choice([1.0, 2.0], n, p=[0.9, 0.1])) / 1024
    x = np.round((L * (0.5 + 0.55 * np.sin(2 * np.pi * t / 3.0))
                  + rng.normal(0, 1e-3, n)) * 256) / 256
    v = np.round((0.09 + 0.07 * np.sin(2 * np.pi * t / 0.15) + rng.normal(0, 0.01, n))
                 * np.where(np.sin(2 * np.pi * t / 1.7) > -0.3, 1.0, -1.0) * 512) / 512
    v[rng.random(n) < 0.02] = np.nan
    x[rng.random(n) < 0.01] = np.nan
    v[rng.integers(0, n, 5)] = np.inf
    cuts = np.sort(rng.choice(np.arange(1, n), 120, replace=False))
    edges = np.concatenate([[0], cuts, [n]])
    bounds = [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if rng.random() > 0.1]
    return t, x, v, _table(bounds + [(n - 1, n), (n - 5, n - 5)], rng)


def _looped(t, x, v, strokes, params, run_id="r"):
    rows = stickslip._each_stroke_events(t, x, v, strokes, L, params, run_id)
    return pd.DataFrame(rows, columns=list(EVENT_COLUMNS)).astype({"stroke": "int64"})


PARAMS = [StickSlipParams(),
          # thresholds, band edges and the shortest event on the data's grids: ties decide
          StickSlipParams(threshold_m_s=0.0625, hysteresis_m_s=0.03125,
                          min_duration_s=20 / 1024, band=(0.25, 0.75)),
          # a band off the middle: extending and retracting strokes see different parts
          StickSlipParams(threshold_m_s=0.0625, hysteresis_m_s=0.0, min_duration_s=0.0,
                          band=(0.125, 0.625))]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("params", PARAMS)
def test_the_compiled_pass_gives_the_rows_of_the_per_stroke_loop(seed, params):
    t, x, v, strokes = _run(seed)
    want = _looped(t, x, v, strokes, params)
    got = stick_slip_events(t, x, v, strokes, stroke_m=L, params=params, run_id="r")
    assert len(want) > 20 and (want["kind"] == "stall").any()
    pd.testing.assert_frame_equal(got, want, check_exact=True)


def test_stick_slip_events_does_not_loop_over_a_stroke_table(monkeypatch):
    t, x, v, strokes = _run(3)
    want = stick_slip_events(t, x, v, strokes, stroke_m=L, params=PARAMS[1])

    def per_stroke(*args, **kwargs):
        raise AssertionError("stroke_events called per stroke")

    monkeypatch.setattr(stickslip, "stroke_events", per_stroke)
    got = stick_slip_events(t, x, v, strokes, stroke_m=L, params=PARAMS[1])
    pd.testing.assert_frame_equal(got, want, check_exact=True)


def test_strokes_in_any_order_overlapping_past_the_end_or_from_the_end_as_the_loop():
    t, x, v, strokes = _run(4)
    shuffled = strokes.sample(frac=1.0, random_state=1).reset_index(drop=True)
    overlapping = strokes.copy()
    overlapping["i_end"] = np.minimum(overlapping["i_end"] + 300, t.size)
    # a stroke to past the run's end (slicing stops there) that stalls at the end
    n = t.size
    v, x = v.copy(), x.copy()
    v[n - 900:n - 700], v[n - 700:], x[n - 900:] = 0.25, 0.01, 0.25
    last = _table([(n - 900, n + 50)], np.random.default_rng(0)).assign(direction="extend")
    past = pd.concat([strokes, last], ignore_index=True)
    negative = strokes.copy()
    negative.loc[0, "i_start"] = -700                        # a slice from the end: the loop
    for table in (shuffled, overlapping, past, negative):
        want = _looped(t, x, v, table, PARAMS[1])
        got = stick_slip_events(t, x, v, table, stroke_m=L, params=PARAMS[1], run_id="r")
        assert len(want) > 20 and (want["kind"] == "stall").any()
        pd.testing.assert_frame_equal(got, want, check_exact=True)
