"""velocity_design (issue 29: a night's kinematics stage without scipy.signal's import): the
Butterworth design, lfiltic and lfilter give scipy.signal's bits for the arguments the
velocity filter passes, and the velocity path runs without importing scipy.signal."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy import signal

from pipeline.analysis import velocity_design as vd
from pipeline.errors import ParamsError

ORDERS = (1, 2, 3, 4)
CUTOFFS_HZ = (0.37, 2.0, 5.0, 8.0, 10.0, 12.5, 31.0, 99.9)
RATES_HZ = (200.0, 500.0, 997.3, 1000.0, 2000.0, 10000.0)


def same_bits(mine: np.ndarray, theirs: np.ndarray) -> bool:
    mine, theirs = np.asarray(mine), np.asarray(theirs)
    return mine.dtype == theirs.dtype and mine.shape == theirs.shape \
        and mine.tobytes() == theirs.tobytes()


@pytest.mark.parametrize("order", ORDERS)
def test_butter_lowpass_is_scipys_to_the_bit(order):
    for fs in RATES_HZ:
        for fc in CUTOFFS_HZ:
            if fc >= fs / 2:
                continue
            b, a = vd.butter_lowpass(order, fc, fs)
            sb, sa = signal.butter(order, fc, fs=fs)
            assert same_bits(b, sb), (order, fc, fs, b, sb)
            assert same_bits(a, sa), (order, fc, fs, a, sa)


def test_butter_lowpass_refuses_a_cutoff_outside_the_band():
    with pytest.raises(ParamsError, match="cut-off"):
        vd.butter_lowpass(2, 600.0, 1000.0)
    with pytest.raises(ParamsError, match="order"):
        vd.butter_lowpass(0, 8.0, 1000.0)


@pytest.mark.parametrize("order", ORDERS)
def test_lfiltic_and_lfilter_are_scipys_to_the_bit(order):
    rng = np.random.default_rng(order)
    for fc in (2.0, 8.0, 31.0):
        b, a = signal.butter(order, fc, fs=1000.0)
        for scale in (1.0, 1e-3, 123.456):
            u = rng.normal(size=order + 1) * scale
            y = rng.normal(size=order + 1) * scale
            assert same_bits(vd.lfiltic(b, a, y, u), signal.lfiltic(b, a, y, u))
            x = np.cumsum(rng.normal(size=1500)) * scale
            zi = signal.lfiltic(b, a, y, u)
            mine, theirs = vd.lfilter(b, a, x, zi), signal.lfilter(b, a, x, zi=zi)
            assert same_bits(mine[0], theirs[0]) and same_bits(mine[1], theirs[1])
    # a denominator not normalised (a[0] != 1): both divide by it once
    b, a = np.array([0.2, 0.3, 0.1]), np.array([2.0, -0.5, 0.25])
    x, zi = rng.normal(size=200), rng.normal(size=2)
    mine, theirs = vd.lfilter(b, a, x, zi), signal.lfilter(b, a, x, zi=zi)
    assert same_bits(mine[0], theirs[0]) and same_bits(mine[1], theirs[1])
    assert same_bits(vd.lfiltic(b, a, x[:2], x[2:4]), signal.lfiltic(b, a, x[:2], x[2:4]))


PROBE = """
import sys
import numpy as np
from pipeline.analysis.velocity import VelocityParams, segmented_velocity
rng = np.random.default_rng(3)
t = np.arange(20000) / 1000.0
x = 0.1 + 0.05 * np.sin(2 * np.pi * 0.5 * t) + rng.normal(0, 1e-4, t.size)
v = segmented_velocity(t, x, VelocityParams())
assert np.isfinite(np.asarray(v.v_m_s)[100:-100]).any()
print("scipy.signal" in sys.modules)
"""


def test_the_velocity_path_does_not_import_scipy_signal():
    out = subprocess.run([sys.executable, "-c", PROBE], check=True, capture_output=True,
                         text=True).stdout.split()
    assert out[-1] == "False"
