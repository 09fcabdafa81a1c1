"""Calibration of the model's uncertain parameters on experiment runs, with uncertainty,
correlations and identifiability; what-if predictions of C_re.

    from pipeline.analysis.calibrate import CalibrationParams, calibration_run, calibrate
    runs = [calibration_run(meta, samples, spec, p.sample_rate_hz) for ...]   # resampled once
    result = calibrate(start_model, runs, p)        # -> CalibrationResult
    model = result.model                            # the calibrated ModelParams

Pure: takes run metadata, sample tables, RunSpecs and frozen parameter objects; never opens a
file or reads params.yaml. Definitions and measured behaviour: docs/validation.md.

What is fitted ("knobs"): any float field of ModelParams by its name (Cf, hose_volume_r_m3,
B_kg_s, coulomb_extend_n, ...), plus two derived knobs:
- dead_volume_m3: both chambers' dead volumes (dead_volume_a_m3 = dead_volume_b_m3);
- exhaust_asymmetry: exhaust_Av_a_m2 / exhaust_Av_b_m2 (chamber A's exhaust path, used while
  retracting, relative to B's; B's stays at the start model's value).
With `static_over_coulomb` > 0 the static (breakaway) friction of each direction follows its
Coulomb friction: static = static_over_coulomb x coulomb.

Residuals: simulated minus measured position (scaled by x_scale_m) and chamber / reservoir
pressures (scaled by p_scale_pa), on the simulation grid of `sample_rate_hz`. Uncertainty, from
a central-difference Jacobian J at the optimum (`interval_method`; docs/validation.md):
- sandwich: the heteroscedasticity-consistent covariance (J'J)^-1 (sum r_i^2 J_i J_i') (J'J)^-1:
  each channel keeps its own noise level (a pooled s^2 made the intervals 20-40 % too narrow
  in the coverage bench);
- covariance: s^2 (J'J)^-1, s^2 = RSS / dof (one noise level for every point);
- block_bootstrap: the linearized bootstrap over strokes (`block_bootstrap`);
- auto: block_bootstrap when every run and direction has at least `bootstrap_min_blocks`
  strokes, else sandwich (`choose_interval_method`).
A parameter with a component along a (numerically) singular direction of J'J gets an infinite
standard error. Residuals that are correlated in time (model error rather than sensor noise)
carry less information than their number says: the covariances are multiplied by
(1 + phi) / (1 - phi), phi the pooled lag-1 autocorrelation of the residuals (ar1_inflation).
Every method returns `draws` (bootstrap replicates, or the normal of the covariance), which
pipeline.analysis.validate.decision propagates to C_re. "identifiable" = finite interval whose
half-width is at most `identifiable_rel_halfwidth` of the estimate and the estimate is not at a
bound; any other knob is reported with its bounds as the interval.

Out of the family (issue 25 item 4): `misfit_over_noise` per run channel, and the score test of
each OMITTED_DIRECTIONS change no knob expresses (valve delay, breakaway over Coulomb friction,
chamber B's dead volume against A's, the supply path against the exhaust paths;
`omitted_direction_test`: the residuals' component along what the knobs cannot mimic, with its
stroke-block standard error), in `omitted`; the decision withholds a predicted C_re on either
(decision.prediction_withheld_reason). A direction tested alone takes on what it shares with
the others; `omitted_joint_estimate` estimates them together (what the reason says differs).
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.analysis.quantiles import t_ppf
from pipeline.analysis.lm import LMResult, cholesky_solve, fixed_order_lm, fsum_dot  # noqa: F401
from pipeline.errors import AnalysisError, ModelError, ParamsError
from pipeline.model.params import ModelParams
from pipeline.model.scenarios import RunSpec
from pipeline.model.simulate import simulate
from pipeline.schema import is_synthetic

DERIVED_KNOBS = ("dead_volume_m3", "exhaust_asymmetry")
INTERVAL_METHODS = ("sandwich", "block_bootstrap", "covariance")
FIT_FAILED_RESIDUAL = 100.0   # residual of every point when the simulator fails for a trial set
_MODEL_FLOATS = {f.name for f in dataclasses.fields(ModelParams) if f.type in (float, "float")}


@dataclass(frozen=True)
class Bound:
    """One fitted knob: start value (None: the start model's value), lower and upper bound."""

    min: float
    max: float
    initial: float | None = None

    def check(self, where: str) -> None:
        if not (math.isfinite(self.min) and math.isfinite(self.max) and self.min < self.max):
            raise ParamsError(f"{where}: bounds [{self.min}, {self.max}] must be finite with "
                              f"min < max")
        if self.initial is not None and not self.min <= self.initial <= self.max:
            raise ParamsError(f"{where}.initial = {self.initial} lies outside "
                              f"[{self.min}, {self.max}]")


@dataclass(frozen=True)
class CalibrationParams:
    """params.yaml `validate.calibration`."""

    parameters: dict[str, Bound] = field(default_factory=dict)
    static_over_coulomb: float = 0.0     # > 0: static friction = this x Coulomb friction
    sample_rate_hz: float = 100.0        # simulation grid of the fit (reduced for speed; the
                                         # caller passes it to calibration_run)
    max_nfev: int = 60                   # bound on least-squares iterations (function evals)
    diff_step: float = 1e-3              # finite-difference step of the optimizer, fraction of
                                         # each knob's bound range (knobs are fitted scaled to [0, 1])
    tolerance: float = 1e-6              # ftol = xtol of the optimizer (xtol: of the bound range)
    solver_rtol: float = 1e-8            # the simulator's rtol inside the fit: its error must lie
                                         # far below what a diff_step moves (docs/validation.md)
    jacobian_rel_step: float = 1e-3      # central-difference step / bound range, for the covariance
    x_scale_m: float = 1.0e-3            # residual scale of position
    p_scale_pa: float = 5.0e3            # residual scale of pressures
    channels: tuple[str, ...] = ("x_m", "p_a_pa", "p_b_pa", "p_r_pa")
    ar1_inflation: bool = True           # inflate the covariance by (1 + phi) / (1 - phi) for
                                         # residuals correlated in time (lag-1 phi, model error)
    phi_max: float = 0.999
    confidence: float = 0.95
    identifiable_rel_halfwidth: float = 0.10
    high_correlation: float = 0.95       # |r| above this is reported as a high correlation
    max_duration_s: float = 0.0          # > 0: fit only the first max_duration_s of each run
    interval_method: str = "auto"        # "auto": block_bootstrap with enough strokes per
                                         # stratum, else sandwich; or one of INTERVAL_METHODS
    bootstrap_min_blocks: int = 10       # auto: fewest strokes per stratum for the bootstrap
    bootstrap_draws: int = 1000          # bootstrap replicates / normal draws (kept for C_re)
    bootstrap_seed: int = 20261216
    experiments: tuple[str, ...] = ("cyclic",)   # which experiment types enter the fit
    step_p_r0_gauge_pa: tuple[float, ...] = ()   # and which step runs (p_r0 levels), if any

    def check(self, where: str) -> None:
        for name in self.parameters:
            if name not in _MODEL_FLOATS and name not in DERIVED_KNOBS:
                raise ParamsError(f"{where}.parameters.{name}: not a model parameter (known: "
                                  f"{', '.join(sorted(_MODEL_FLOATS | set(DERIVED_KNOBS)))})")
        for name in ("sample_rate_hz", "diff_step", "tolerance", "solver_rtol",
                     "jacobian_rel_step", "x_scale_m",
                     "p_scale_pa", "identifiable_rel_halfwidth"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParamsError(f"{where}.{name} = {v!r} must be positive")
        if not (math.isfinite(self.max_duration_s) and self.max_duration_s >= 0):
            raise ParamsError(f"{where}.max_duration_s = {self.max_duration_s!r} must be >= 0")
        if self.static_over_coulomb and self.static_over_coulomb < 1:
            raise ParamsError(f"{where}.static_over_coulomb = {self.static_over_coulomb} must be "
                              f"0 (off) or at least 1")
        if self.max_nfev < 1:
            raise ParamsError(f"{where}.max_nfev = {self.max_nfev} must be at least 1")
        if not 0 <= self.phi_max < 1:
            raise ParamsError(f"{where}.phi_max = {self.phi_max} must lie in [0, 1)")
        if not 0 < self.confidence < 1:
            raise ParamsError(f"{where}.confidence = {self.confidence} must lie in (0, 1)")
        if not 0 < self.high_correlation < 1:
            raise ParamsError(f"{where}.high_correlation = {self.high_correlation} must lie "
                              f"in (0, 1)")
        if self.interval_method not in ("auto",) + INTERVAL_METHODS:
            raise ParamsError(f"{where}.interval_method = {self.interval_method!r}: expected "
                              f"auto, {', '.join(INTERVAL_METHODS)}")
        if self.bootstrap_min_blocks < 2:
            raise ParamsError(f"{where}.bootstrap_min_blocks = {self.bootstrap_min_blocks} must "
                              f"be at least 2")
        if self.bootstrap_draws < 200:
            raise ParamsError(f"{where}.bootstrap_draws = {self.bootstrap_draws} must be at "
                              f"least 200")
        bad = [c for c in self.channels if c not in ("x_m", "p_a_pa", "p_b_pa", "p_r_pa")]
        if bad or not self.channels:
            raise ParamsError(f"{where}.channels = {list(self.channels)}: choose from x_m, "
                              f"p_a_pa, p_b_pa, p_r_pa")


@dataclass(frozen=True)
class CalRun:
    """One experiment run prepared for calibration: its RunSpec and the measured channels
    resampled onto the simulation grid t_s = k / sample_rate_hz (NaN where not measured)."""

    run_id: str
    spec: RunSpec
    sample_rate_hz: float
    t_s: np.ndarray
    channels: dict
    synthetic: bool


def calibration_run(meta: dict, samples, spec: RunSpec, sample_rate_hz: float,
                    max_duration_s: float = 0.0) -> CalRun:
    """Resample one experiment run onto the simulation grid of `spec` at `sample_rate_hz`
    (with max_duration_s > 0: only its first max_duration_s; the spec is shortened to match).

    Times outside the measured range are NaN (excluded). Raises AnalysisError if the run has
    fewer than two finite samples.
    """
    t = samples["t_s"].to_numpy(float)
    if t.size < 2:
        raise AnalysisError(f"run {meta.get('run_id', '?')}: fewer than two samples")
    if max_duration_s and spec.t_end_s > max_duration_s:
        spec = dataclasses.replace(spec, t_end_s=float(max_duration_s))
    n = int(math.floor(spec.t_end_s * sample_rate_hz + 1e-9)) + 1
    grid = np.arange(n) / sample_rate_hz
    inside = (grid >= t[0]) & (grid <= t[-1])
    chans = {}
    for name in ("x_m", "p_a_pa", "p_b_pa", "p_r_pa"):
        y = samples[name].to_numpy(float)
        ok = np.isfinite(y)
        if ok.sum() < 2:
            chans[name] = np.full(n, np.nan)
            continue
        chans[name] = np.where(inside, np.interp(grid, t[ok], y[ok]), np.nan)
    return CalRun(run_id=str(meta.get("run_id", spec.run_id)), spec=spec,
                  sample_rate_hz=float(sample_rate_hz), t_s=grid,
                  channels=chans, synthetic=is_synthetic(meta))


def apply_knobs(model: ModelParams, values: dict[str, float], static_over_coulomb: float = 0.0,
                base: ModelParams | None = None) -> ModelParams:
    """`model` with the knob values set (derived knobs expanded; see the module docstring).

    base: the model whose exhaust_Av_b_m2 the exhaust_asymmetry multiplies (default `model`).
    Raises ParamsError for a value the model rejects.
    """
    base = base or model
    changes: dict[str, Any] = {}
    for name, v in values.items():
        if name == "dead_volume_m3":
            changes["dead_volume_a_m3"] = changes["dead_volume_b_m3"] = float(v)
        elif name == "exhaust_asymmetry":
            b = base.exhaust_area_m2("b")
            changes["exhaust_Av_b_m2"] = b
            changes["exhaust_Av_a_m2"] = float(v) * b
        else:
            changes[name] = float(v)
    if static_over_coulomb:
        for side in ("extend", "retract"):
            c = changes.get(f"coulomb_{side}_n", getattr(model, f"coulomb_{side}_n"))
            changes[f"static_{side}_n"] = static_over_coulomb * c
    return model.replace(**changes)


def knob_value(model: ModelParams, name: str) -> float:
    """The current value of knob `name` in `model`."""
    if name == "dead_volume_m3":
        return 0.5 * (model.dead_volume_a_m3 + model.dead_volume_b_m3)
    if name == "exhaust_asymmetry":
        return model.exhaust_area_m2("a") / model.exhaust_area_m2("b")
    return float(getattr(model, name))


def lag1_phi(pieces: list[np.ndarray]) -> float:
    """Pooled lag-1 autocorrelation of residual pieces (each a contiguous time series)."""
    num = den = 0.0
    for r in pieces:
        if r.size > 1:
            c = r - math.fsum(r.tolist()) / r.size
            num += fsum_dot(c[1:], c[:-1])
            den += fsum_dot(c, c)
    return num / den if den > 0 else 0.0


def misfit_over_noise(pieces: list[np.ndarray]) -> float:
    """rms of a residual series over its sample-to-sample noise, sqrt(mean r^2) /
    sqrt(mean (r[t+1] - r[t])^2 / 2), pooled over `pieces` (each a contiguous series of one
    run and channel, units equal within the pool); NaN with fewer than 3 points.

    The differences keep the sensor noise and drop a misfit that is smooth at the sampling
    rate, so the ratio is 1 for white noise on a model that fits, 1 / sqrt(1 - phi) for AR(1)
    sensor noise (1.58 at phi 0.6) and large where the model misses what the data do (a rig
    outside the calibrated family: issue 25, 3-19 on the trials' channels against 1.0-2.0
    inside the family, bench/trials_predicted_cre.py). Model-free: it needs no noise level."""
    num = den = 0.0
    n = m = 0
    for r in pieces:
        r = np.asarray(r, float)
        if r.size >= 3:
            num, n = num + fsum_dot(r, r), n + r.size
            d = np.diff(r)
            den, m = den + fsum_dot(d, d), m + d.size
    if n == 0 or not den > 0:
        return math.nan
    return math.sqrt((num / n) / (den / m / 2.0))


def residual_pieces(model: ModelParams, runs: list[CalRun], params: CalibrationParams) -> list[np.ndarray]:
    """The scaled residuals of `residuals`, one array per run and channel."""
    out = []
    for run in runs:
        sim = simulate(model, run.spec, sample_rate_hz=run.sample_rate_hz)
        for name in params.channels:
            scale = params.x_scale_m if name == "x_m" else params.p_scale_pa
            r = (getattr(sim, name) - run.channels[name]) / scale
            out.append(r[np.isfinite(r)])
    return out


# Directions the calibrated family cannot express (issue 25 item 4): model changes no knob
# reaches, each tested on the calibration's residuals by `omitted_direction_test`. name ->
# (what it is, its unit, the finite-difference step in that unit).
OMITTED_DIRECTIONS = {
    "valve_delay_s": ("valve delay (command edge to valve switch)", "s", 1.0e-3),
    "static_over_coulomb": ("breakaway friction over Coulomb friction", "x Coulomb", 0.1),
    "dead_volume_split": ("dead volume of chamber B against A, (V_B - V_A) / mean", "", 0.1),
    # Cf scales every flow path alike: a rig whose supply path is wider or narrower against its
    # exhaust paths than the start model's (raw/'s emulated set: the exhaust narrowed, the
    # supply kept) is outside the family; alone it looks like a valve delay of -3.3 ms there
    "supply_area_ratio": ("supply path area against the exhaust paths', relative change", "",
                          0.05),
}


def omitted_direction(model: ModelParams, name: str, step: float) -> ModelParams | None:
    """`model` moved by `step` along the omitted direction `name` (OMITTED_DIRECTIONS); None
    where the direction does not apply (no friction for the breakaway ratio)."""
    if name == "valve_delay_s":
        return model.replace(valve_delay_s=model.valve_delay_s + step)
    if name == "static_over_coulomb":
        if not (model.coulomb_extend_n or model.coulomb_retract_n):
            return None
        return model.replace(
            static_extend_n=max(model.static_extend_n, model.coulomb_extend_n)
            + step * model.coulomb_extend_n,
            static_retract_n=max(model.static_retract_n, model.coulomb_retract_n)
            + step * model.coulomb_retract_n)
    if name == "supply_area_ratio":
        supply = model.supply_Av_m2 if model.supply_Av_m2 > 0 else model.Av_m2
        return model.replace(supply_Av_m2=supply * (1.0 + step))
    if name == "dead_volume_split":
        mean = 0.5 * (model.dead_volume_a_m3 + model.dead_volume_b_m3)
        return model.replace(dead_volume_a_m3=model.dead_volume_a_m3 - 0.5 * step * mean,
                             dead_volume_b_m3=model.dead_volume_b_m3 + 0.5 * step * mean)
    raise AnalysisError(f"omitted direction {name!r}: not one of {', '.join(OMITTED_DIRECTIONS)}")


def omitted_directions_for(knobs) -> list[str]:
    """The OMITTED_DIRECTIONS that the knobs do not already fit."""
    fitted = set(knobs)
    covers = {"valve_delay_s": {"valve_delay_s"},
              "static_over_coulomb": {"static_extend_n", "static_retract_n"},
              "dead_volume_split": {"dead_volume_a_m3", "dead_volume_b_m3"},
              "supply_area_ratio": {"supply_Av_m2", "exhaust_Av_a_m2", "exhaust_Av_b_m2"}}
    return [n for n in OMITTED_DIRECTIONS if not covers[n] & fitted]


def omitted_direction_test(jac: np.ndarray, r: np.ndarray, g: np.ndarray, blocks: np.ndarray,
                           rcond: float = 1e-10) -> dict:
    """Score test of one direction the knobs cannot express, on a converged least-squares fit
    (residuals r, Jacobian jac in the knobs, both at the estimate; g = d r / d theta, theta
    the omitted coordinate, 0 at the model as calibrated).

    The part of g that the knobs can mimic is removed (g~ = g minus its projection on the
    column space of jac: the calibration has already moved the knobs along it); what is left
    cannot be absorbed. theta = -(g~' r) / (g~' g~), the one Gauss-Newton step along g~ (the
    change of theta that the residuals ask for, in the direction's unit); its standard error
    by the stroke-block sandwich, sqrt(sum_b (sum_{i in b} g~_i e_i)^2) / (g~' g~), e = r + g~
    theta, with the small-sample correction blocks / (blocks - strata) and dof = blocks -
    strata (the residuals' model error is correlated within a stroke; white-noise errors were
    3-8x too small inside the family). z = theta / se. Inside the family z is a t with dof
    degrees of freedom; a rig with this change has |z| far beyond it. Returns theta, se, z,
    dof, mimicked (the share of g's norm^2 the knobs mimic), mimic (per knob: the drift of the
    estimate per unit of the direction, (J'J)^+ J' g: a rig with the change delta calibrates
    to x_true + mimic x delta); NaN z when dof < 1 or g~ = 0."""
    out = {"theta": math.nan, "se": math.nan, "z": math.nan, "dof": 0, "mimicked": math.nan}
    if g.shape != r.shape or r.size == 0 or not np.all(np.isfinite(g)):
        return out
    u = _knob_basis(jac, rcond)
    gt = g - u @ (u.T @ g) if u.shape[1] else g.copy()
    gg, g0 = fsum_dot(gt, gt), fsum_dot(g, g)
    if not gg > 0:
        return out
    theta = -fsum_dot(gt, r) / gg
    e = r + gt * theta
    ub, inv = np.unique(blocks, return_inverse=True)
    n_strata = int(np.unique(block_strata(ub)).size)
    dof = int(ub.size - n_strata)
    score = np.zeros(ub.size)
    np.add.at(score, inv, gt * e)
    # the knobs' drift that mimics a unit of the direction: a rig with the change delta is
    # calibrated to knobs x_true + mimic delta (least squares of g on jac)
    mimic = np.linalg.lstsq(jac, g, rcond=None)[0] if jac.size else np.zeros(0)
    out.update(theta=float(theta), dof=dof, mimicked=float(1.0 - gg / g0),
               mimic=[float(v) for v in mimic])
    if dof >= 1:
        se = math.sqrt(fsum_dot(score, score) * ub.size / dof) / gg
        out.update(se=float(se), z=float(theta / se) if se > 0 else math.nan)
    return out


def _knob_basis(jac: np.ndarray, rcond: float) -> np.ndarray:
    """An orthonormal basis (columns) of the span of jac's non-zero columns: what the knobs
    can mimic (columns below rcond x the largest singular value left out)."""
    norms = np.linalg.norm(jac, axis=0)
    cols = jac[:, norms > 0] / norms[norms > 0]
    if not cols.size:
        return np.zeros((jac.shape[0], 0))
    u, s, _ = np.linalg.svd(cols, full_matrices=False)
    return u[:, s > rcond * s[0]] if s.size and s[0] > 0 else u[:, :0]


def omitted_joint_estimate(jac: np.ndarray, r: np.ndarray, gs: np.ndarray, blocks: np.ndarray,
                           rcond: float = 1e-10) -> dict:
    """The omitted directions' changes estimated together: gs holds one column d r / d theta_k
    per direction (as `omitted_direction_test`'s g). Each direction tested alone takes on
    whatever of the others' effect it correlates with (on raw/'s emulated rig, a supply path
    narrower against the exhaust than the family allows reads as a valve delay of -3.3 ms):
    jointly, theta = -(G~'G~)^-1 G~' r with G~ the columns less what the knobs mimic, its
    covariance by the same stroke-block sandwich as the one-direction test,
    A^-1 (sum_b s_b s_b') A^-1 x blocks / dof, A = G~'G~, s_b = sum_{i in b} G~_i e_i,
    e = r + G~ theta. Returns theta and se (lists, the columns' order), their correlation
    matrix and dof; NaN where the columns left over are (nearly) collinear (A's condition
    number above 1 / rcond) or dof < 1."""
    k = gs.shape[1] if gs.ndim == 2 else 0
    nan = [math.nan] * k
    out = {"theta": nan, "se": nan, "correlation": [nan] * k, "dof": 0}
    if k == 0 or gs.shape[0] != r.size or r.size == 0 or not np.all(np.isfinite(gs)):
        return out
    u = _knob_basis(jac, rcond)
    gt = gs - u @ (u.T @ gs) if u.shape[1] else gs.copy()
    a = gt.T @ gt
    w = np.linalg.eigvalsh(a)
    if not (w[0] > 0 and w[-1] / w[0] < 1.0 / rcond):
        return out
    a_inv = np.linalg.inv(a)
    theta = -a_inv @ (gt.T @ r)
    e = r + gt @ theta
    ub, inv = np.unique(blocks, return_inverse=True)
    dof = int(ub.size - np.unique(block_strata(ub)).size)
    out.update(theta=[float(v) for v in theta], dof=dof)
    if dof < 1:
        return out
    score = np.zeros((ub.size, k))
    np.add.at(score, inv, gt * e[:, None])
    cov = a_inv @ (score.T @ score) @ a_inv * (ub.size / dof)
    se = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    out.update(se=[float(v) for v in se], correlation=[[float(v) for v in row] for row in corr])
    return out


def residual_blocks(model: ModelParams, runs: list[CalRun], params: CalibrationParams) -> np.ndarray:
    """The block (run, stroke) of every point of `residuals`, in its order: a stroke runs
    from one command edge to the next (before the first edge: block 0 of the run). All
    channels of one stroke share its block (their model errors are correlated)."""
    out = []
    for i, run in enumerate(runs):
        sim = simulate(model, run.spec, sample_rate_hz=run.sample_rate_hz)
        edges = np.array([t for t, _ in run.spec.command_edges()], float)
        stroke = np.searchsorted(edges, run.t_s, side="right")
        for name in params.channels:
            r = getattr(sim, name) - run.channels[name]
            out.append(i * 100000 + stroke[np.isfinite(r)])
    return np.concatenate(out) if out else np.zeros(0, int)


def block_strata(block_ids: np.ndarray) -> np.ndarray:
    """The stratum of each block id of `residual_blocks`: the run and the command state of the
    stroke (0 rest before the first edge, 1 extending, 2 retracting), as run x 10 + state.
    Blocks are resampled within their stratum, so that every replicate keeps strokes of both
    directions (each direction has its own friction)."""
    stroke = block_ids % 100000
    return (block_ids // 100000) * 10 + np.where(stroke == 0, 0, 1 + (stroke - 1) % 2)


def fewest_strokes_per_stratum(blocks: np.ndarray) -> int:
    """The smallest number of strokes (blocks after a command edge) in one stratum (run and
    direction) of `residual_blocks`' ids; 0 without strokes. The rest before the first edge
    is one block per run and not counted: it never varies between replicates."""
    ub = np.unique(blocks)
    ub = ub[ub % 100000 > 0]
    if not ub.size:
        return 0
    _, counts = np.unique(block_strata(ub), return_counts=True)
    return int(counts.min())


def choose_interval_method(setting: str, min_strokes_per_stratum: int, min_blocks: int) -> str:
    """The interval method used: `setting` unless it is "auto"; "auto" takes the block
    bootstrap when every stratum (run and direction) has at least `min_blocks` strokes, else
    the sandwich covariance. Why: resampling n strokes with replacement has few distinct
    replicates and keeps (n - 1) / n of their spread; measured, the bootstrap covers 80-92 %
    at 2 strokes per direction on the simulator and 82-88 % at 2-3 even on a linear model with
    white noise, 92-94 % from 10 (bench_calibration_coverage.py, --linear-analog), while the
    sandwich needs no blocks."""
    if setting != "auto":
        return setting
    return "block_bootstrap" if min_strokes_per_stratum >= min_blocks else "sandwich"


def gram(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a' b by fsum_dot per entry (the same bits on every machine; a BLAS matmul is not)."""
    return np.array([[fsum_dot(a[:, i], b[:, j]) for j in range(b.shape[1])]
                     for i in range(a.shape[1])]).reshape(a.shape[1], b.shape[1])


def small_matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a b for small matrices, each entry by math.fsum."""
    return np.array([[math.fsum(float(a[i, k]) * float(b[k, j]) for k in range(a.shape[1]))
                      for j in range(b.shape[1])] for i in range(a.shape[0])]
                    ).reshape(a.shape[0], b.shape[1])


def jacobi_eigh(a: np.ndarray, sweeps: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (ascending) and eigenvectors (columns) of a small symmetric matrix by cyclic
    Jacobi rotations in plain floats: no LAPACK, the same bits on every machine. Each vector's
    largest component is made positive (a fixed sign)."""
    n = a.shape[0]
    m = [[float(a[i, j]) for j in range(n)] for i in range(n)]
    v = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    for _ in range(sweeps):
        off = math.fsum(m[i][j] * m[i][j] for i in range(n) for j in range(n) if i != j)
        scale = math.fsum(m[i][i] * m[i][i] for i in range(n))
        if off <= 1e-32 * scale or off == 0.0:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                if m[p][q] == 0.0:
                    continue
                theta = (m[q][q] - m[p][p]) / (2.0 * m[p][q])
                t = math.copysign(1.0, theta) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                sn = t * c
                for k in range(n):          # columns p, q
                    mkp, mkq = m[k][p], m[k][q]
                    m[k][p], m[k][q] = c * mkp - sn * mkq, sn * mkp + c * mkq
                for k in range(n):          # rows p, q
                    mpk, mqk = m[p][k], m[q][k]
                    m[p][k], m[q][k] = c * mpk - sn * mqk, sn * mpk + c * mqk
                for k in range(n):
                    vkp, vkq = v[k][p], v[k][q]
                    v[k][p], v[k][q] = c * vkp - sn * vkq, sn * vkp + c * vkq
    w = np.array([m[i][i] for i in range(n)])
    vec = np.array(v).reshape(n, n)
    order = np.argsort(w, kind="stable")
    w, vec = w[order], vec[:, order]
    for j in range(n):
        if vec[int(np.argmax(np.abs(vec[:, j]))), j] < 0:
            vec[:, j] = -vec[:, j]
    return w, vec


def normal_draws(rng: np.random.Generator, mean: np.ndarray, cov: np.ndarray,
                 n: int) -> np.ndarray:
    """n draws of the normal (mean, cov) as rng.multivariate_normal(method="eigh") makes them
    (standard normals times the eigen-factor), the factor and its products in fixed order."""
    w, v = jacobi_eigh(cov)
    factor = (np.sqrt(np.maximum(w, 0.0))[:, None] * v.T)        # (k, k): z @ factor
    z = rng.standard_normal((n, mean.size))
    return mean[None, :] + small_matmul(z, factor)


def _eig_pinv(jtj: np.ndarray, rcond: float) -> tuple[np.ndarray, np.ndarray]:
    """Pseudo-inverse of a symmetric J'J (eigenvalues below rcond x the largest dropped) and
    the mask of parameters with a component above 0.05 along a dropped (singular) direction."""
    w, v = jacobi_eigh(jtj)
    wmax = float(w.max()) if w.size else 0.0
    good = w > rcond * wmax if wmax > 0 else np.zeros_like(w, dtype=bool)
    inv = small_matmul(v[:, good] / w[good], v[:, good].T)
    bad = np.zeros(w.size, dtype=bool)
    for k in np.flatnonzero(~good):
        bad |= np.abs(v[:, k]) > 0.05
    return inv, bad


def _mark_singular(cov: np.ndarray, bad: np.ndarray) -> np.ndarray:
    cov = cov.copy()
    cov[bad, :] = np.nan
    cov[:, bad] = np.nan
    cov[bad, bad] = np.inf
    return cov


def sandwich_covariance(jac: np.ndarray, r: np.ndarray, ranges: np.ndarray,
                        rcond: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """Heteroscedasticity-consistent (HC0) covariance of a least-squares estimate,
    (J'J)^-1 (sum_i r_i^2 J_i J_i') (J'J)^-1, computed on range-scaled columns.

    Unlike s^2 (J'J)^-1 it does not assume one noise level for all points: the channels have
    their own sensor noise (position 0.2 mm / x_scale_m, pressure 300 Pa / p_scale_pa) and a
    sensor clipped at its range (the position at the end stops) is quieter there, where the
    position carries no information about the knobs; a pooled s^2 then makes the intervals of
    the knobs that the moving strokes determine too narrow. Returns (cov, cov_finite): cov
    with infinite variance (NaN covariances) for a parameter along a singular direction of
    J'J (as `covariance`); cov_finite the same without that marking (no spread along singular
    directions), for drawing parameter sets.
    """
    js = jac * ranges[None, :]
    inv, bad = _eig_pinv(gram(js, js), rcond)
    g = js * r[:, None]
    cov = small_matmul(small_matmul(inv, gram(g, g)), inv) * ranges[:, None] * ranges[None, :]
    return _mark_singular(cov, bad), cov


def block_bootstrap(jac: np.ndarray, r: np.ndarray, blocks: np.ndarray, ranges: np.ndarray,
                    n_draws: int, rng: np.random.Generator, rcond: float = 1e-10) -> np.ndarray:
    """Linearized block bootstrap of a least-squares estimate: (n_draws, k) parameter shifts.

    Each replicate resamples the blocks (strokes) with replacement within their stratum
    (run and direction; multinomial counts w_b)
    and takes the Gauss-Newton step of the reweighted problem from the estimate,
    delta = -(J' W J)^+ J' W r, W the counts of each point's block. Within-stroke correlation
    of the residuals (model error) is kept, so the spread is not that of independent points.
    Directions of J'WJ below rcond x its largest eigenvalue get no step (pseudo-inverse).
    The shifts are scaled by sqrt(blocks / (blocks - strata)) (small-sample correction)."""
    js = jac * ranges[None, :]
    ub, inv = np.unique(blocks, return_inverse=True)
    nb, k = ub.size, js.shape[1]
    strata = block_strata(ub)
    groups = [np.flatnonzero(strata == s) for s in np.unique(strata)]
    a = np.zeros((nb, k, k))
    g = np.zeros((nb, k))
    np.add.at(a, inv, js[:, :, None] * js[:, None, :])
    np.add.at(g, inv, js * r[:, None])
    out = np.empty((n_draws, k))
    for d in range(n_draws):
        w = np.zeros(nb)
        for grp in groups:
            w[grp] = rng.multinomial(grp.size, np.full(grp.size, 1.0 / grp.size))
        out[d] = -np.linalg.pinv(np.tensordot(w, a, axes=1), rcond=rcond, hermitian=True) @ (w @ g)
    # small-sample correction (as the CR1 cluster-robust covariance): resampling n blocks of
    # a stratum reproduces (n - 1) / n of their variance; with few strokes per stratum the
    # spread is scaled by sqrt(blocks / (blocks - strata))
    if nb > len(groups):
        out *= math.sqrt(nb / (nb - len(groups)))
    return out * ranges[None, :]


def residuals(model: ModelParams, runs: list[CalRun], params: CalibrationParams) -> np.ndarray:
    """Scaled residuals (simulated - measured) of every run and channel, NaN points dropped.

    Raises ModelError if the simulator fails."""
    out = []
    for run in runs:
        sim = simulate(model, run.spec, sample_rate_hz=run.sample_rate_hz)
        for name in params.channels:
            meas = run.channels[name]
            simv = getattr(sim, name)
            scale = params.x_scale_m if name == "x_m" else params.p_scale_pa
            r = (simv - meas) / scale
            out.append(r[np.isfinite(r)])
    return np.concatenate(out) if out else np.zeros(0)


@dataclass(frozen=True)
class CalibrationResult:
    """Result of `calibrate`. estimates: one dict per knob (name, value, stderr, lo, hi, initial,
    min, max, at_bound, identifiable, reason); correlation: knob -> knob -> r (NaN where
    undefined); model: the calibrated ModelParams."""

    model: ModelParams
    start_model: ModelParams
    estimates: list[dict]
    correlation: dict
    rms_before: float
    rms_after: float
    n_points: int
    nfev: int
    success: bool
    message: str
    runs: tuple[str, ...]
    synthetic: bool
    seconds: float
    phi: float = 0.0
    inflation: float = 1.0
    draws: np.ndarray | None = None      # (n, k) parameter draws, knob order: bootstrap
                                         # replicates or the normal of the covariance
    knobs: tuple[str, ...] = ()
    interval_method: str = "covariance"  # the method used (`auto` resolved)
    n_blocks: int = 0
    interval_method_setting: str = ""    # validate.calibration.interval_method as set
    fewest_strokes_per_stratum: int = 0  # what `auto` decided on
    misfit_over_noise: dict = field(default_factory=dict)  # "run_id:channel" -> ratio
                                         # (`misfit_over_noise`), the misfit test of a prediction
    omitted: dict = field(default_factory=dict)  # OMITTED_DIRECTIONS name -> the score test of
                                         # `omitted_direction_test` (+ what, unit), issue 25

    @property
    def worst_misfit(self) -> tuple[str, float]:
        """(run_id:channel, ratio) of the largest `misfit_over_noise`; ("", NaN) if none."""
        vals = [(k, v) for k, v in self.misfit_over_noise.items() if math.isfinite(v)]
        return max(vals, key=lambda kv: kv[1]) if vals else ("", math.nan)

    def summary(self) -> dict:
        return {"start_model": self.start_model.name, "runs": list(self.runs),
                "synthetic": self.synthetic, "n_points": self.n_points, "nfev": self.nfev,
                "success": self.success, "message": self.message,
                "rms_scaled_before": self.rms_before, "rms_scaled_after": self.rms_after,
                "estimates": self.estimates,
                "correlation": self.correlation, "residual_phi": self.phi,
                "variance_inflation": self.inflation, "interval_method": self.interval_method,
                "bootstrap_blocks": self.n_blocks,
                "interval_method_setting": self.interval_method_setting,
                "fewest_strokes_per_stratum": self.fewest_strokes_per_stratum,
                "bootstrap_draws": 0 if self.draws is None else int(len(self.draws)),
                "misfit_over_noise": dict(self.misfit_over_noise),
                "misfit_over_noise_max": self.worst_misfit[1],
                "misfit_over_noise_worst": self.worst_misfit[0],
                "omitted_directions": {k: dict(v) for k, v in self.omitted.items()}}


def covariance(jac: np.ndarray, rss: float, dof: int, ranges: np.ndarray,
               rcond: float = 1e-10) -> np.ndarray:
    """s^2 (J'J)^-1 with s^2 = rss / dof, computed on range-scaled columns.

    Directions of J'J with eigenvalue below rcond x the largest are singular: every parameter
    with a component above 0.05 along one gets an infinite variance (and NaN covariances).
    """
    js = jac * ranges[None, :]
    s2 = rss / max(dof, 1)
    inv, bad = _eig_pinv(gram(js, js), rcond)
    return _mark_singular(s2 * inv * ranges[:, None] * ranges[None, :], bad)


def calibrate(start: ModelParams, runs: list[CalRun], params: CalibrationParams) -> CalibrationResult:
    """Fit the knobs of `params.parameters` to `runs`, starting from `start`.

    Returns a CalibrationResult. Raises AnalysisError if there is nothing to fit (no knobs,
    no runs, fewer residual points than knobs) or the start model itself cannot be simulated.
    """
    if not params.parameters:
        raise AnalysisError("calibration: no parameters to fit (validate.calibration.parameters)")
    if not runs:
        raise AnalysisError("calibration: no experiment runs to fit")
    t0 = time.perf_counter()
    names = list(params.parameters)
    init = {n: (b.initial if b.initial is not None else knob_value(start, n))
            for n, b in params.parameters.items()}
    for n, b in params.parameters.items():
        init[n] = min(max(init[n], b.min), b.max)
    lo_b = np.array([params.parameters[n].min for n in names])
    hi_b = np.array([params.parameters[n].max for n in names])
    ranges = hi_b - lo_b
    # the optimizer works on each knob scaled to its bounds, u = (value - min) / range in
    # [0, 1]: its finite-difference step (diff_step) and its tolerance are then a fraction of
    # the range for every knob (scipy's relative steps on raw values gave a knob of 1e-5 m3 a
    # step of 1e-3: a secant across its whole range)
    u0 = np.array([(init[n] - lo_b[j]) / ranges[j] for j, n in enumerate(names)])

    def model_for(values: dict[str, float]) -> ModelParams:
        # simulated at solver_rtol: the cost is then smooth at the scale of diff_step
        return apply_knobs(start, values, params.static_over_coulomb,
                           base=start).replace(rtol=params.solver_rtol)

    def values_at(u: np.ndarray) -> dict[str, float]:
        return {n: float(lo_b[j] + u[j] * ranges[j]) for j, n in enumerate(names)}

    try:
        r0 = residuals(model_for(init), runs, params)
    except ModelError as exc:
        raise AnalysisError(f"calibration: the start model fails on the runs: {exc}") from None
    if r0.size <= len(names):
        raise AnalysisError(f"calibration: {r0.size} residual points for {len(names)} parameters")

    def fcn(u: np.ndarray) -> np.ndarray:
        try:
            return residuals(model_for(values_at(u)), runs, params)
        except (ModelError, ParamsError):
            return np.full(r0.size, FIT_FAILED_RESIDUAL)

    res = fixed_order_lm(fcn, u0, diff_step=params.diff_step, xtol=params.tolerance,
                         max_nfev=params.max_nfev)

    def resid_at(xv: np.ndarray) -> np.ndarray:
        return residuals(model_for(dict(zip(names, xv))), runs, params)

    def jacobian_at(xv: np.ndarray, rv: np.ndarray) -> np.ndarray:
        # central differences, steps jacobian_rel_step x the bound range, inside the bounds;
        # where the simulator fails on one side, the one-sided difference; on both, a zero
        # column (no information: the knob is reported not identifiable)
        jac = np.zeros((rv.size, len(names)))
        for j in range(len(names)):
            h = params.jacobian_rel_step * ranges[j]
            xp, xm = xv.copy(), xv.copy()
            xp[j] = min(xv[j] + h, hi_b[j])
            xm[j] = max(xv[j] - h, lo_b[j])
            side = []
            for xs in (xp, xm):
                try:
                    side.append(resid_at(xs))
                except (ModelError, ParamsError):
                    side.append(None)
            (rp, rm), (up, um) = side, (xp[j], xm[j])
            if rp is None:
                rp, up = rv, xv[j]
            if rm is None:
                rm, um = rv, xv[j]
            if up > um:
                jac[:, j] = (rp - rm) / (up - um)
        return jac

    x = np.minimum(np.maximum(lo_b + res.u * ranges, lo_b), hi_b)
    r1 = resid_at(x)
    jac = jacobian_at(x, r1)
    best = dict(zip(names, map(float, x)))
    model = model_for(best)
    rss = fsum_dot(r1, r1)
    dof = r1.size - len(names)
    pieces = residual_pieces(model, runs, params)
    phi = min(max(lag1_phi(pieces), 0.0), params.phi_max)
    labels = [f"{run.run_id}:{name}" for run in runs for name in params.channels]
    misfit = {k: misfit_over_noise([r]) for k, r in zip(labels, pieces) if r.size >= 3}
    inflation = (1 + phi) / (1 - phi) if params.ar1_inflation else 1.0
    blocks = residual_blocks(model, runs, params)
    n_blocks = int(np.unique(blocks).size)
    fewest = fewest_strokes_per_stratum(blocks)
    omitted, columns = {}, {}
    for name in omitted_directions_for(names):
        what, unit, step = OMITTED_DIRECTIONS[name]
        moved = omitted_direction(model, name, step)
        if moved is None:
            continue
        try:
            g = (residuals(moved, runs, params) - r1) / step
        except (ModelError, ParamsError) as exc:
            omitted[name] = {"what": what, "unit": unit, "z": math.nan, "reason": str(exc)}
            continue
        omitted[name] = {"what": what, "unit": unit, "step": step,
                         **omitted_direction_test(jac, r1, g, blocks)}
        columns[name] = g
    if len(columns) > 1:
        joint = omitted_joint_estimate(jac, r1, np.column_stack(list(columns.values())), blocks)
        for j, name in enumerate(columns):
            omitted[name].update(theta_joint=joint["theta"][j], se_joint=joint["se"][j],
                                 joint_with=[n for n in columns if n != name])
    method = choose_interval_method(params.interval_method, fewest, params.bootstrap_min_blocks)
    rng = np.random.default_rng(params.bootstrap_seed)
    if method == "sandwich":
        cov, cov_finite = sandwich_covariance(jac, r1, ranges)
        cov, cov_finite = cov * inflation, cov_finite * inflation
    else:
        cov = covariance(jac, rss, dof, ranges) * inflation
        js = jac * ranges[None, :]
        cov_finite = (rss / max(dof, 1) * inflation * _eig_pinv(gram(js, js), 1e-10)[0]
                      * ranges[:, None] * ranges[None, :])
    tq = t_ppf(0.5 + params.confidence / 2, max(dof, 1))
    se = np.sqrt(np.diag(cov))
    if method == "block_bootstrap":
        draws = x[None, :] + block_bootstrap(jac, r1, blocks, ranges, params.bootstrap_draws, rng)
        q = (0.5 - params.confidence / 2, 0.5 + params.confidence / 2)
        boot_lo, boot_hi = np.quantile(draws, q[0], axis=0), np.quantile(draws, q[1], axis=0)
    else:
        # parameter sets for propagation (C_re): the normal of the interval's covariance
        # (no spread along singular directions; such knobs are reported not identifiable)
        draws = normal_draws(rng, x, 0.5 * (cov_finite + cov_finite.T), params.bootstrap_draws)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    estimates = []
    for j, n in enumerate(names):
        b = params.parameters[n]
        at_bound = bool(min(x[j] - b.min, b.max - x[j]) <= 1e-6 * ranges[j])
        if method == "block_bootstrap":
            lo, hi = float(min(boot_lo[j], x[j])), float(max(boot_hi[j], x[j]))
        else:
            lo, hi = float(x[j] - tq * se[j]), float(x[j] + tq * se[j])
        half = 0.5 * (hi - lo) if np.isfinite(se[j]) else math.inf
        scale = max(abs(x[j]), 1e-3 * ranges[j])
        high = [(names[k], float(corr[j, k])) for k in range(len(names))
                if k != j and np.isfinite(corr[j, k]) and abs(corr[j, k]) > params.high_correlation]
        if not res.success:
            ident, reason = False, f"fit did not converge ({res.message}): interval not reliable"
        elif not np.isfinite(se[j]):
            ident, reason = False, "not identifiable: singular direction of J'J (no information)"
        elif at_bound:
            ident, reason = False, f"at its bound ({b.min:g} .. {b.max:g}): interval not meaningful"
        elif half > params.identifiable_rel_halfwidth * scale:
            ident, reason = False, (f"not identifiable: {params.confidence:.0%} half-width "
                                    f"{half:.3g} is {half / scale:.0%} of the estimate")
        else:
            ident, reason = True, f"{params.confidence:.0%} half-width {half / scale:.1%} of the estimate"
        if high:
            reason += "; high correlation with " + ", ".join(f"{k} (r = {r:+.3f})" for k, r in high)
        if not ident:
            # never a narrow interval for what the data do not determine: the bounds
            lo, hi = float(b.min), float(b.max)
            reason += "; interval shown: the bounds"
        estimates.append({
            "name": n, "value": float(x[j]), "stderr": float(se[j]),
            "lo": lo, "hi": hi, "initial": float(init[n]),
            "min": b.min, "max": b.max, "at_bound": at_bound, "identifiable": ident,
            "reason": reason,
        })
    correlation = {n: {m: (float(corr[j, k]) if np.isfinite(corr[j, k]) else None)
                       for k, m in enumerate(names)} for j, n in enumerate(names)}
    return CalibrationResult(
        model=dataclasses.replace(model, name=f"calibrated({start.name})", rtol=start.rtol),
        start_model=start,
        estimates=estimates, correlation=correlation,
        rms_before=math.sqrt(fsum_dot(r0, r0) / r0.size),
        rms_after=math.sqrt(fsum_dot(r1, r1) / r1.size),
        n_points=int(r1.size), nfev=int(res.nfev), success=bool(res.success),
        message=str(res.message), runs=tuple(r.run_id for r in runs),
        synthetic=any(r.synthetic for r in runs), seconds=time.perf_counter() - t0,
        phi=phi, inflation=inflation, draws=draws, knobs=tuple(names),
        interval_method=method, n_blocks=n_blocks, interval_method_setting=params.interval_method,
        fewest_strokes_per_stratum=fewest, misfit_over_noise=misfit,
        omitted=omitted)
