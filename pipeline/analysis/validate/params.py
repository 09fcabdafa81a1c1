"""params.yaml `validate:` as frozen objects, checked on construction (ParamsError)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from pipeline.analysis.calibrate import CalibrationParams
from pipeline.analysis.validate.common import Tolerance
from pipeline.analysis.validate.paper import NUMERIC_CLAIM_KEYS
from pipeline.errors import ParamsError

@dataclass(frozen=True)
class DecisionParams:
    """params.yaml `validate.decision`."""

    sample_rate_hz: float = 200.0            # grid of the decision's cyclic simulations
    peak_speed_tolerance: float = 0.05       # every stroke's peak within this of the first
    mass_balance_tolerance: float = 1e-6     # |supplied - held| / supplied of the simulation
    whatif_volumes_m3: tuple[float, ...] = ()          # effective reservoir volumes
    whatif_supply_area_factors: tuple[float, ...] = ()  # x the calibrated supply path area
    p_r0_step_gauge_pa: float = 0.5e5        # what-if step sweeps: p_r0 = 0, step, ... < P_s
    t_end_s: float = 3.0
    step_sample_rate_hz: float = 500.0
    c_re_draws: int = 200                    # calibration draws propagated to C_re
    c_re_rel_step: float = 1e-2              # tau_c linearization step / knob bound range
    whatif_jacobian: str = "shared"          # or "per_point": the what-if rows' linearization
    predict_max_rms_scaled: float = 3.0      # predicted C_re withheld above this rms (x the
                                             #   calibration's residual scales, 1 mm / 5 kPa)
    predict_max_misfit_over_noise: float = 3.0  # or a channel's residual rms above this x its
                                             #   sample-to-sample noise (out of the family)
    predict_max_phi: float = 0.95            #   or residual lag-1 correlation (systematic misfit)
    predict_min_identifiable: int = 1        #   or fewer identifiable knobs than this
    predict_omitted_alpha: float = 0.01      #   or a direction the knobs cannot express is in
                                             #   the residuals (score test, family-wise level)

    def check(self, where: str) -> None:
        if self.c_re_draws < 200:
            raise ParamsError(f"{where}.c_re_draws = {self.c_re_draws} must be at least 200")
        if not (math.isfinite(self.predict_max_misfit_over_noise)
                and self.predict_max_misfit_over_noise >= 1):
            raise ParamsError(f"{where}.predict_max_misfit_over_noise = "
                              f"{self.predict_max_misfit_over_noise!r} must be at least 1 (white "
                              f"noise on a model that fits gives 1)")
        if not (math.isfinite(self.predict_omitted_alpha) and 0 < self.predict_omitted_alpha < 1):
            raise ParamsError(f"{where}.predict_omitted_alpha = {self.predict_omitted_alpha!r} "
                              f"must lie in (0, 1) (a test level)")
        for name in ("sample_rate_hz", "peak_speed_tolerance", "mass_balance_tolerance",
                     "p_r0_step_gauge_pa", "t_end_s", "step_sample_rate_hz", "c_re_rel_step"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParamsError(f"{where}.{name} = {v!r} must be positive")
        if self.whatif_jacobian not in ("shared", "per_point"):
            raise ParamsError(f"{where}.whatif_jacobian = {self.whatif_jacobian!r}: expected "
                              f"shared or per_point")
        for name in ("whatif_volumes_m3", "whatif_supply_area_factors"):
            for v in getattr(self, name):
                if not (math.isfinite(v) and v > 0):
                    raise ParamsError(f"{where}.{name}: {v!r} must be positive")


TOLERANCE_KEYS = ("x_nrmse", "v_nrmse", "p_r_nrmse", "peak_v_m_s", "full_strokes",
                  "rise_per_stroke_pa", "speed_fall_ratio", "tau_c_s", "c_re", "knee_gauge_pa")


@dataclass(frozen=True)
class ValidateParams:
    """params.yaml `validate:`. Tolerances per comparison (TOLERANCE_KEYS) and one per numeric
    claim of the paper (paper.NUMERIC_CLAIM_KEYS, each with its reason)."""

    model_set: str = "paper-figures"          # model variant of processed/sim, compared "before"
    match_pressure_pa: float = 2000.0         # supply and p_r0 agree within this (Pa)
    match_volume_rel: float = 0.02            # reservoir volumes agree within this fraction
    speed_drop_fraction: float = 0.05         # the speed "starts to fall" 5 % below the first strokes
    trace_max_points: int = 2000              # points per run in plots/traces.csv
    compare_max_duration_s: float = 120.0     # runs are compared over their first this long
    tolerances: dict[str, Tolerance] = field(default_factory=dict)
    paper: dict[str, Tolerance] = field(default_factory=dict)
    calibration: CalibrationParams = field(default_factory=CalibrationParams)
    loso: CalibrationParams = field(default_factory=CalibrationParams)   # leave-one-supply-out
    decision: DecisionParams = field(default_factory=DecisionParams)

    def check(self, where: str) -> None:
        for name, keys in (("tolerances", TOLERANCE_KEYS), ("paper", NUMERIC_CLAIM_KEYS)):
            given = getattr(self, name)
            missing = [k for k in keys if k not in given]
            unknown = [k for k in given if k not in keys]
            if missing or unknown:
                raise ParamsError(f"{where}.{name}: missing {missing or 'none'}, unknown "
                                  f"{unknown or 'none'} (expected {', '.join(keys)})")
        no_reason = [k for k, t in self.paper.items() if not t.reason.strip()]
        if no_reason:
            raise ParamsError(f"{where}.paper: {', '.join(no_reason)} without a reason (each "
                              f"tolerance against the paper says why it is what it is)")
        if not 0 < self.speed_drop_fraction < 1:
            raise ParamsError(f"{where}.speed_drop_fraction = {self.speed_drop_fraction} must "
                              f"lie in (0, 1)")
        if not (self.match_pressure_pa > 0 and self.match_volume_rel > 0):
            raise ParamsError(f"{where}: match_pressure_pa and match_volume_rel must be positive")
        if not (math.isfinite(self.compare_max_duration_s) and self.compare_max_duration_s > 0):
            raise ParamsError(f"{where}.compare_max_duration_s = {self.compare_max_duration_s!r} "
                              f"must be positive")
        if self.trace_max_points < 10:
            raise ParamsError(f"{where}.trace_max_points = {self.trace_max_points} must be >= 10")

