"""Sensor emulation: what the rig's instruments would log for a simulated truth.

Position: the potentiometer's noise (Gaussian, `position_noise_m` rms) and the analog module's
quantization (CP1W-MAD11: 1/6000 of full scale). Pressures: transducer noise and the same
1/6000 quantization of their gauge range. Randomness only through the `rng` passed in.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.errors import ParamsError


@dataclass(frozen=True)
class SensorParams:
    position_noise_m: float = 0.2e-3
    position_full_scale_m: float = 0.35
    pressure_noise_pa: float = 300.0
    pressure_full_scale_gauge_pa: float = 10.0e5
    adc_counts: int = 6000

    def check(self, where: str) -> None:
        for name in ("position_noise_m", "pressure_noise_pa"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ParamsError(f"{where}.{name} must be zero or positive")
        for name in ("position_full_scale_m", "pressure_full_scale_gauge_pa"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ParamsError(f"{where}.{name} must be positive")
        if self.adc_counts < 2:
            raise ParamsError(f"{where}.adc_counts must be at least 2")

    @property
    def position_step_m(self) -> float:
        return self.position_full_scale_m / self.adc_counts

    @property
    def pressure_step_pa(self) -> float:
        return self.pressure_full_scale_gauge_pa / self.adc_counts


def quantize(values: np.ndarray, step: float, lo: float, hi: float) -> np.ndarray:
    """Round to the nearest multiple of `step` above `lo`, clipped to [lo, hi] (the ADC range)."""
    return np.clip(lo + np.round((values - lo) / step) * step, lo, hi)


def measure(sim, sensor: SensorParams, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Noisy, quantized columns (x_m, p_a_pa, p_b_pa, p_r_pa, p_s_pa, valve) for `sim`.

    sim: a SimResult (pressures absolute). Pressure sensors measure gauge; the result is
    converted back to absolute with the model's p_atm. NaN stays NaN (no reservoir fitted).
    """
    n = sim.t_s.size
    p_atm = sim.model.p_atm_pa
    x = sim.x_m + rng.normal(0.0, sensor.position_noise_m, n) if sensor.position_noise_m else sim.x_m
    out = {"x_m": quantize(x, sensor.position_step_m, 0.0, sensor.position_full_scale_m)}
    for name in ("p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa"):
        p = getattr(sim, name) - p_atm
        if sensor.pressure_noise_pa:
            p = p + rng.normal(0.0, sensor.pressure_noise_pa, n)
        q = quantize(p, sensor.pressure_step_pa, -p_atm, sensor.pressure_full_scale_gauge_pa)
        out[name] = np.where(np.isnan(p), np.nan, q) + p_atm
    out["valve"] = sim.valve.copy()
    return out
