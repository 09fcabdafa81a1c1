"""The simulator's output grid: every sample it promises, for any rate and any log clock.

Issue 23: a rig logging at 100 Hz / 1 kHz whose clock starts off a whole second gave
"integration produced 349 of 350 samples": the rate read from the log was a few ulps below the
nominal one, so the last grid sample fell an ulp past t_end and no piece integrated to it.
"""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.model.params import ModelParams
from pipeline.model.scenarios import RunSpec
from pipeline.model.simulate import GRID_TOLERANCE_SAMPLES, output_grid, simulate

rates = st.floats(min_value=50.0, max_value=5000.0, allow_nan=False)
ulps = st.integers(min_value=-8, max_value=8)
# a start time off a whole second, ns since the epoch (2023 .. 2033)
starts = st.integers(min_value=1_700_000_000_000_000_000, max_value=2_000_000_000_000_000_000)


def log_clock(fs_hz: float, n: int, start_ns: int) -> np.ndarray:
    """t_s of a log of n samples at fs_hz whose first stamp is start_ns, as ingest makes it:
    integer ns stamps, (t_ns - t_ns[0]) / 1e9."""
    t_ns = start_ns + np.round(np.arange(n) / fs_hz * 1e9).astype(np.int64)
    return (t_ns - t_ns[0]) / 1e9


def nudged(x: float, n_ulps: int) -> float:
    for _ in range(abs(n_ulps)):
        x = math.nextafter(x, math.inf if n_ulps > 0 else -math.inf)
    return x


@settings(max_examples=400, deadline=None)
@given(fs=rates, n_ulps=ulps, n_log=st.integers(min_value=2, max_value=40_000), start_ns=starts)
def test_the_grid_holds_the_logs_samples_and_ends_within_the_integrated_span(fs, n_ulps, n_log,
                                                                               start_ns):
    t = log_clock(fs, n_log, start_ns)
    fs_read = nudged(fs, n_ulps)            # a rate a few ulps off, as a median interval gives
    t_out, t_stop = output_grid(float(t[-1]), fs_read)
    assert t_out.size == n_log              # the log's own sample count
    assert t_out[-1] <= t_stop              # the last piece integrates through every sample
    assert t_stop - t[-1] <= GRID_TOLERANCE_SAMPLES / fs_read  # past the log by a hair at most
    assert np.all(np.diff(t_out) > 0)


def short_spec(fs_hz: float, t_end_s: float, t_edge_s: float) -> RunSpec:
    return RunSpec(run_id="grid", scenario="grid", experiment="step", exhaust="reservoir",
                   supply_gauge_pa=5e5, t_end_s=t_end_s, t_first_edge_s=t_edge_s,
                   sample_rate_hz=fs_hz)


@pytest.mark.parametrize("solver", ["dopri5", "lsoda"])
@settings(max_examples=12, deadline=None)
@given(fs=rates, n_ulps=ulps, duration=st.floats(min_value=0.05, max_value=0.4),
       edge=st.floats(min_value=0.0, max_value=0.9), start_ns=starts)
def test_simulate_returns_every_sample_of_a_logs_grid(solver, fs, n_ulps, duration, edge,
                                                      start_ns):
    n_log = int(duration * fs) + 1
    t = log_clock(fs, n_log, start_ns)
    t_end = float(t[-1])
    if t_end <= 0.0:
        return
    spec = short_spec(nudged(fs, n_ulps), t_end, edge * t_end)  # the edge off the grid
    model = ModelParams(name="grid", solver=solver, valve_delay_s=0.002)
    sim = simulate(model, spec)
    assert sim.t_s.size == n_log
    assert np.all(np.isfinite(sim.x_m)) and np.all(np.isfinite(sim.p_r_pa))


@pytest.mark.parametrize("solver", ["dopri5", "lsoda"])
@pytest.mark.parametrize("fs, t_end", [(100.0, 3.49), (1000.0, 35.999)])
def test_the_issue_23_runs_simulate_whole(solver, fs, t_end):
    """The rig-07 shapes of issue 23, the rate 3 ulps below nominal: 350 and 36000 samples."""
    if t_end > 10 and solver == "lsoda":
        t_end = 5.999                           # the same off-by-one, a sixth of the cost
    spec = short_spec(nudged(fs, -3), t_end, 0.2)
    sim = simulate(ModelParams(name="grid", solver=solver), spec)
    assert sim.t_s.size == round(t_end * fs) + 1
    assert sim.t_s[-1] == pytest.approx(t_end, abs=1e-12)
