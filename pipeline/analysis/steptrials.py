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

from pipeline.schema import P_ATM_DEFAULT_PA, p_atm_pa

FINE_HZ = 10000.0


@dataclass(frozen=True)
class Truth:
    t_s: np.ndarray          # fine grid, s from the step
    x_m: np.ndarray          # noise-free position
    t63_s: float             # NaN if the 63.2 % level is never reached
    stroke_m: float
    t_step_s: float
    meta: tuple
    p_r0_gauge_pa: float = math.nan   # the simulated reservoir pressure at the step (gauge)


def _params():
    from pipeline.params import load_params
    return load_params(Path(__file__).resolve().parents[2] / "params.yaml")


@lru_cache(maxsize=256)
def truth_run(parameter_set: str, supply_gauge_pa: float, p_r0_gauge_pa: float,
              t_end_s: float = 3.0, overrides: tuple = ()) -> Truth:
    """Noise-free step response of the `step-sweep` scenario at one level, at FINE_HZ.
    overrides: ((ModelParams field, value), ...) applied to the set (other rig families:
    valve delay, volumes, friction), e.g. (("valve_delay_s", 0.003),)."""
    from dataclasses import replace

    from pipeline.model.params import model_params
    from pipeline.model.scenarios import scenario_specs
    from pipeline.model.simulate import simulate

    params = _params()
    model = model_params(params, parameter_set)
    if overrides:
        model = replace(model, **dict(overrides))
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
    pr = np.asarray(sim.p_r_pa, float)
    p_atm = p_atm_pa(sim.meta)
    rest = (t < 0) & (t >= -0.2)
    pr0 = float(np.mean(pr[rest])) - p_atm if rest.any() else math.nan
    return Truth(t_s=t, x_m=x, t63_s=t63, stroke_m=float(model.stroke_m),
                 t_step_s=float(spec.t_step_s), meta=tuple(sorted(sim.meta.items())),
                 p_r0_gauge_pa=pr0)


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
                step_params, seed: int | None, p_atm_pa: float = P_ATM_DEFAULT_PA, t_end_s: float = 3.0,
                overrides: tuple = (), pressure_noise_pa: float = 300.0):
    """A steps table (rows as fit_step_run gives them) of one emulated sweep: seed None is
    noise-free (deterministic, source "sim": the truth of the same definition), else seeded
    rig noise and quantization per level (source "emulated")."""
    import pandas as pd

    from pipeline.analysis import stepfit as sf

    rows = []
    for j, p_r0 in enumerate(levels_pa):
        truth = truth_run(parameter_set, float(supply_gauge_pa), float(p_r0), t_end_s,
                          overrides)
        # the reservoir pressure measured over the 0.2 s before the step (transducer noise)
        n_rest = max(int(round(0.2 * fs_hz)), 2)
        pr_true = truth.p_r0_gauge_pa if math.isfinite(truth.p_r0_gauge_pa) else float(p_r0)
        pr_se = pressure_noise_pa / math.sqrt(n_rest) if seed is not None else 0.0
        pr_meas = pr_true + (float(np.random.default_rng([seed, j, 11]).normal(0.0, pr_se))
                             if seed is not None else 0.0)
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
                     "p_r0_gauge_pa": float(p_r0), "p_atm_pa": p_atm_pa,
                     "p_r0_measured_gauge_pa": pr_meas, "se_p_r0_pa": pr_se, **fit.as_row()})
    return pd.DataFrame(rows)


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) binomial interval of a coverage k / n."""
    from scipy.stats import beta

    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def coverage_text(k: int, n: int, confidence: float = 0.95) -> str:
    """"k/n = 0.950 [0.89, 0.98]" (Clopper-Pearson)."""
    lo, hi = clopper_pearson(k, n, confidence)
    return f"{k}/{n} = {k / n:.3f} [{lo:.3f}, {hi:.3f}]" if n else "0/0"


# rig families for the trials (docs/fits.md): (name, parameter set, ModelParams overrides);
# "emulated-structural" and "emulated-3ms-dv50-vr1.6" lie outside the emulator's family
FAMILIES = (
    ("emulated", "emulated", ()),
    ("paper-figures", "paper-figures", ()),
    ("emulated-structural", "emulated-structural", ()),
    ("emulated-3ms-dv50-vr1.6", "emulated", (("valve_delay_s", 0.003),
                                             ("dead_volume_a_m3", 5e-5),
                                             ("dead_volume_b_m3", 5e-5), ("Vr_m3", 1.6e-3))),
    # sticks and slips before the stop (issue 25): breakaway 80 N over a 20 N Coulomb force
    # extending; at 5 bar supply and p_r0 <= 3 bar it sticks 10-11 times mid-stroke and still
    # reaches the stop (3.25 bar: stalls short)
    ("emulated-stickslip-80n", "emulated-stickslip", (("static_extend_n", 80.0),
                                                      ("coulomb_extend_n", 20.0))),
)


def fine_grid_truth(parameter_set: str, supply_gauge_pa: float, knee_params,
                    step_params, overrides: tuple = (), step_pa: float = 0.05e5,
                    top_pa: float | None = None):
    """{slowdown: noise-free C_re} of the curve on a fine p_r0 grid (0.05 bar; the threshold
    knee, linearly interpolated on that grid), the truth the curve knee's interval must cover."""
    from pipeline.analysis import knee as kn

    top = 0.8 * supply_gauge_pa if top_pa is None else top_pa
    levels = np.arange(0.0, top + 1.0, step_pa)
    steps = sweep_steps(parameter_set, supply_gauge_pa, levels, FINE_HZ / 5, step_params, None,
                        overrides=overrides)
    _, sl = kn.knee_tables(steps, knee_params, 1)
    return {float(r["slowdown"]): float(r["c_re_design"]) if r["status"] == "ok" else math.nan
            for r in sl.to_dict("records")}


def real_sampling_trial(truth: Truth, fs_hz: float, rng: np.random.Generator, *,
                        random_phase: bool, ar_phi: float = 0.0, noise_m: float = 2e-4,
                        full_scale_m: float = 0.35, counts: int = 6000):
    """(t_s, x_m, t_step_s) like a rig whose sampling clock is not locked to the step
    (random_phase: the samples start at a random fine-grid offset, so the true step at t = 0
    falls anywhere between two samples; t_step_s is the first sample at or after it, where the
    logged valve reads 1) and whose position noise is AR(1) with lag-1 correlation ar_phi and
    marginal sd noise_m; quantized like the rig. The true tau_c is truth.t63_s."""
    from pipeline.model.emulate import quantize

    k = int(round(FINE_HZ / fs_hz))
    if not math.isclose(FINE_HZ / k, fs_hz):
        raise ValueError(f"fs_hz {fs_hz} must divide {FINE_HZ}")
    off = int(rng.integers(0, k)) if random_phase else 0
    t, x = truth.t_s[off::k], truth.x_m[off::k]
    w = rng.normal(0.0, noise_m, x.size)
    if ar_phi:
        e = np.empty(x.size)
        e[0] = w[0]
        c = math.sqrt(1.0 - ar_phi ** 2)
        for i in range(1, x.size):
            e[i] = ar_phi * e[i - 1] + c * w[i]
        w = e
    t_step = float(t[np.searchsorted(t, -1e-12)])
    return t, quantize(x + w, full_scale_m / counts, 0.0, full_scale_m), t_step
