"""Seeded emulated step runs for checking the step and knee estimators against truth.

The simulator (pipeline.model, read only) gives one noise-free response per level, at a fine
rate; a trial decimates it to the rig's rate and adds the rig's position noise and
quantization (pipeline.model.emulate.quantize) with its own seed, so hundreds of trials cost
one simulation per level. The truth is the same definition on the noise-free response: the
63.2 % crossing between rest and end stop, linearly interpolated on the fine grid.
Used by tests/test_stepfit.py, tests/test_knee.py and bench/trials_fit.py.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

FINE_HZ = 10000.0


@dataclass(frozen=True)
class Truth:
    t_s: np.ndarray          # fine grid, s from the step
    x_m: np.ndarray          # noise-free position
    t63_s: float             # NaN if the 63.2 % level is never reached
    stroke_m: float
    t_step_s: float
    meta: tuple


def _params():
    from pipeline.params import load_params
    return load_params(Path(__file__).resolve().parents[2] / "params.yaml")


@lru_cache(maxsize=256)
def truth_run(parameter_set: str, supply_gauge_pa: float, p_r0_gauge_pa: float,
              t_end_s: float = 3.0) -> Truth:
    """Noise-free step response of the `step-sweep` scenario at one level, at FINE_HZ."""
    from dataclasses import replace

    from pipeline.model.params import model_params
    from pipeline.model.scenarios import scenario_specs
    from pipeline.model.simulate import simulate

    params = _params()
    model = model_params(params, parameter_set)
    spec = scenario_specs(params, "step-sweep")[0]
    spec = replace(spec, supply_gauge_pa=float(supply_gauge_pa),
                   reservoir_initial_gauge_pa=float(p_r0_gauge_pa), t_end_s=float(t_end_s),
                   run_id=f"trial_{supply_gauge_pa:g}_{p_r0_gauge_pa:g}")
    sim = simulate(model, spec, sample_rate_hz=FINE_HZ)
    t = sim.t_s - spec.t_step_s
    x = sim.x_m
    x0 = float(x[t < 0][-1]) if (t < 0).any() else float(x[0])
    stop = x0 + model.stroke_m
    level = x0 + (1 - math.exp(-1)) * (stop - x0)
    above = np.flatnonzero(x >= level)
    if above.size and above[0] > 0:
        i = int(above[0])
        t63 = float(t[i - 1] + (level - x[i - 1]) / (x[i] - x[i - 1]) * (t[i] - t[i - 1]))
    else:
        t63 = math.nan
    return Truth(t_s=t, x_m=x, t63_s=t63, stroke_m=float(model.stroke_m),
                 t_step_s=float(spec.t_step_s), meta=tuple(sorted(sim.meta.items())))


def noisy_trial(truth: Truth, fs_hz: float, rng: np.random.Generator, noise_m: float = 2e-4,
                full_scale_m: float = 0.35, counts: int = 6000) -> tuple[np.ndarray, np.ndarray]:
    """(t_s from the step, x_m) at fs_hz: decimated, noisy and quantized like the rig."""
    from pipeline.model.emulate import quantize

    k = int(round(FINE_HZ / fs_hz))
    if not math.isclose(FINE_HZ / k, fs_hz):
        raise ValueError(f"fs_hz {fs_hz} must divide {FINE_HZ}")
    # the fine grid starts at t = 0 of the record; keep samples on the coarse grid
    t, x = truth.t_s[::k], truth.x_m[::k]
    x = x + rng.normal(0.0, noise_m, x.size) if noise_m else x
    return t, quantize(x, full_scale_m / counts, 0.0, full_scale_m)


def sweep_steps(parameter_set: str, supply_gauge_pa: float, levels_pa, fs_hz: float,
                step_params, seed: int | None, p_atm_pa: float = 101325.0, t_end_s: float = 3.0):
    """A steps table (rows as fit_step_run gives them) of one emulated sweep: seed None is
    noise-free (deterministic, source "sim": the truth of the same definition), else seeded
    rig noise and quantization per level (source "emulated")."""
    import pandas as pd

    from pipeline.analysis import stepfit as sf

    rows = []
    for j, p_r0 in enumerate(levels_pa):
        truth = truth_run(parameter_set, float(supply_gauge_pa), float(p_r0), t_end_s)
        if seed is None:
            k = int(round(FINE_HZ / fs_hz))
            t, x = truth.t_s[::k], truth.x_m[::k]
        else:
            t, x = noisy_trial(truth, fs_hz, np.random.default_rng([seed, j]))
        fit = sf.fit_step(t, x, 0.0, step_params, stroke_m=truth.stroke_m,
                          deterministic=seed is None,
                          rng=None if seed is None else np.random.default_rng([seed, j, 7]))
        rows.append({"run_id": f"trial_{p_r0:g}", "source": "sim" if seed is None else
                     "emulated", "rig_id": "trial", "p_s_gauge_pa": float(supply_gauge_pa),
                     "p_r0_gauge_pa": float(p_r0), "p_atm_pa": p_atm_pa, **fit.as_row()})
    return pd.DataFrame(rows)
