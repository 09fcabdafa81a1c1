"""What every knee method of tau_c(p_r0) shares: the `fit.knee` parameters and the status words.

The knee C_re is read from is the curve knee (kneecurve.py) gated by the design's threshold knee
(knee_threshold.py); the hinge fit and Kneedle (knee_methods.py) are cross-checks; knee.py
combines them into the knee table. Each of them reports its outcome with one of the statuses
below, so a status means the same thing whichever method gives it. Pure: no files.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from pipeline.errors import ParamsError

STATUS_OK = "ok"
STATUS_TOO_FEW = "too_few_points"
STATUS_NO_RISE = "no_rise"
STATUS_NO_KNEE = "no_knee"
STATUS_RISE_FROM_FIRST = "rise_from_first_point"
STATUS_NO_FLAT = "no_flat_region"
STATUS_WITHIN_NOISE = "rise_within_intervals"


def lmfit_module():
    """lmfit, imported where it is used, without the matplotlib that lmfit imports only to
    offer plots (lmfit/model.py: `try: import matplotlib`; about 0.2 s of CPU in every fit,
    validate and trends process; aircap never plots with lmfit). A process that has imported
    either already (the report) is left as it is; matplotlib can be imported afterwards."""
    import sys

    if "lmfit" in sys.modules or "matplotlib" in sys.modules:
        import lmfit

        return lmfit
    sys.modules["matplotlib"] = None      # `import matplotlib` inside lmfit: ImportError
    try:
        import lmfit
    finally:
        if "matplotlib" in sys.modules and sys.modules["matplotlib"] is None:
            del sys.modules["matplotlib"]
    return lmfit


@dataclass(frozen=True)
class KneeParams:
    """The `fit.knee` block of params.yaml.

    flat_fraction_of_supply: levels with p_r0 (gauge) at most this times P_s form the flat
        region whose mean tau_c is the reference level.
    rise_fraction: the knee is where tau_c first exceeds the flat level by this fraction.
    interval_draws: Monte Carlo draws of the level values for the knee's interval.
    min_points: fewest distinct p_r0 values a curve needs (at least 5: four parameters + 1).
    grid_step_pa: resolution of the profile over the knee location (Pa).
    confidence: level of the knee interval.
    test_alpha: significance level of the knee-existence test.
    null_draws: Monte Carlo draws of the test's null distribution.
    seed: seed of the test's random generator (the stage makes the rng from it).
    slowdowns: the acceptable slowdowns s at which C_re(s) is reported (knee_slowdown.csv);
        rise_fraction (the primary one) is always added to them.
    max_interp_c_re: the interpolation part of the curve knee's interval (in C_re) above which
        the design is called too coarse and levels to add are named.
    """

    flat_fraction_of_supply: float = 0.3
    rise_fraction: float = 0.05
    interval_draws: int = 400
    min_points: int = 5
    grid_step_pa: float = 1000.0
    confidence: float = 0.95
    test_alpha: float = 0.05
    null_draws: int = 999
    seed: int = 20261213
    slowdowns: tuple[float, ...] = (0.02, 0.05, 0.10, 0.20)
    max_interp_c_re: float = 0.01

    def check(self, where: str) -> None:
        if not self.slowdowns or any(not 0 < x < 1 for x in self.slowdowns):
            raise ParamsError(f"{where}.slowdowns = {self.slowdowns} must be fractions in (0, 1)")
        if not 0 < self.max_interp_c_re < 1:
            raise ParamsError(f"{where}.max_interp_c_re = {self.max_interp_c_re} must lie in "
                              f"(0, 1)")
        if not 0 < self.flat_fraction_of_supply < 1:
            raise ParamsError(f"{where}.flat_fraction_of_supply = "
                              f"{self.flat_fraction_of_supply} must lie in (0, 1)")
        if not 0 < self.rise_fraction < 1:
            raise ParamsError(f"{where}.rise_fraction = {self.rise_fraction} must lie in (0, 1)")
        if self.interval_draws < 100:
            raise ParamsError(f"{where}.interval_draws = {self.interval_draws} must be at least "
                              f"100")
        if self.min_points < 5:
            raise ParamsError(f"{where}.min_points = {self.min_points} must be at least 5")
        if not (math.isfinite(self.grid_step_pa) and self.grid_step_pa > 0):
            raise ParamsError(f"{where}.grid_step_pa = {self.grid_step_pa} must be positive")
        if not 0.5 < self.confidence < 1:
            raise ParamsError(f"{where}.confidence = {self.confidence} must lie in (0.5, 1)")
        if not 0 < self.test_alpha < 0.5:
            raise ParamsError(f"{where}.test_alpha = {self.test_alpha} must lie in (0, 0.5)")
        if self.null_draws < 99:
            raise ParamsError(f"{where}.null_draws = {self.null_draws} must be at least 99")
        if self.seed < 0:
            raise ParamsError(f"{where}.seed = {self.seed} must be zero or positive")
