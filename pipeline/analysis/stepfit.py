"""One step run: tau_c measured from the data (the paper's definition), its companions, an
interval from the sensor noise, a first-order model fitted beside it, and the run's status.

Primary: tau_c_s = the time after the step at which the position reaches 63.2 % of the way
from rest to the end stop (pipeline/analysis/stepmeasure.py: local polynomial fit across the
crossing; residual bootstrap for the interval). Companions: t10_s, t90_s, rise_10_90_s and the
cruise (mid-stroke) speed. A run that stalls or ends before reaching the 63.2 % level gives a
censored value: "tau_c above T" (tau_c_censored, tau_c_lower_bound_s), which the knee uses.

The model: dead time, a first-order lag in the velocity, a constant deceleration (the
reservoir's back pressure builds up over the stroke) and the end stop::

    w = max(t - t_step - theta, 0)
    x(t) = x0 + min(V (w - tau (1 - exp(-w / tau))) - a w^2 / 2, x_stop - x0)

(held at the stop once it gets there), fitted by least squares on the samples from
`pre_step_s` before the step to `model_tail_s` after the measured arrival at the end stop, so
it does not depend on how long the record runs on after the piston has settled. Its own time
to 63.2 % is model_tau_c_s; its misfit (model_rms_m, and model_misfit_ratio = model_rms_m /
noise_m) is reported as such and never enters an interval.

Pure computation: arrays in, frozen results out; nothing here opens a file.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pipeline.analysis import stepmeasure as sm
from pipeline.analysis.lm import fixed_order_lm, fsum_dot
from pipeline.errors import AnalysisError, ParamsError
from pipeline.schema import meta_float, p_atm_pa

ONE_MINUS_INV_E = sm.ONE_MINUS_INV_E   # 0.632...
MIN_TRAVEL_M = 1e-6   # below this the piston did not move at all (round-off of a simulator)

# step-run statuses
STATUS_OK = "ok"                   # reached the end stop, tau_c measured
STATUS_NO_STEP = "no_step"
STATUS_BAD_COMMAND = "bad_command"  # the valve command is not one clean 0 -> 1 step
STATUS_NO_DATA = "no_data"
STATUS_STALLED = "stalled"         # stopped short of the end stop
STATUS_INCOMPLETE = "incomplete"   # the record ends while the piston still moves
STATUS_NO_CROSSING = "no_crossing"  # a level was reached but no rising local fit across it
# the first-order model's flags (informative; the primary tau_c is the measured one)
FLAG_MODEL_FAILED = "model_failed"
FLAG_MODEL_MISFIT = "model_misfit"
FLAG_MODEL_T63 = "model_t63_disagrees"

TAU_C_METHOD = "t63_local_fit"      # measured 63.2 % crossing (stepmeasure.local_crossing)
TAU_C_METHOD_CENSORED = "censored_t63"  # the level was not reached: tau_c above T
INTERVAL_BOOTSTRAP = "residual_bootstrap"
# where the valve command's 0 -> 1 edge lies relative to the samples (fit.step.step_phase, or
# the run's metadata key step_phase): "on_sample" = at the first sample reading 1 (a logger
# that records its own command, as the simulator and the shipped emulated logs); "unknown" =
# anywhere in the sample interval before it (a command not locked to the sampling clock): the
# step is taken at the interval's midpoint and a uniform +-dt/2 enters the interval
STEP_PHASES = ("on_sample", "unknown")
INTERVAL_NONE_SIM = "none: deterministic simulation (source=sim) has no sensor noise to sample"

# knee roles of a run (column knee_role)
ROLE_MEASURED = "measured"
ROLE_CENSORED = "censored"
ROLE_EXCLUDED = "excluded"


@dataclass(frozen=True)
class StepFitParams:
    """The `fit.step` block of params.yaml. Times in s, positions in m (reasons there)."""

    pre_step_s: float = 0.05
    rest_s: float = 0.2
    reach_fraction: float = 0.9
    settle_s: float = 0.1
    settle_speed_m_s: float = 0.01
    crossing_window_fraction: float = 0.15
    crossing_degree: int = 3
    crossing_min_samples: int = 8
    bootstrap_draws: int = 200
    bootstrap_seed: int = 20261216
    confidence: float = 0.95
    model_tail_s: float = 0.1
    model_max_samples: int = 600
    model_misfit_ratio_max: float = 2.0
    model_t63_tolerance_rel: float = 0.05
    step_phase: str = "on_sample"

    def check(self, where: str) -> None:
        if self.step_phase not in STEP_PHASES:
            raise ParamsError(f"{where}.step_phase = {self.step_phase!r}; expected one of "
                              f"{', '.join(STEP_PHASES)}")
        for name in ("pre_step_s", "rest_s", "settle_s", "settle_speed_m_s", "model_tail_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ParamsError(f"{where}.{name} = {value!r} must be zero or positive")
        if not 0 < self.reach_fraction <= 1:
            raise ParamsError(f"{where}.reach_fraction = {self.reach_fraction} must lie in (0, 1]")
        if not 0 < self.crossing_window_fraction < 0.3:
            raise ParamsError(f"{where}.crossing_window_fraction = "
                              f"{self.crossing_window_fraction} must lie in (0, 0.3)")
        if self.crossing_degree not in (1, 2, 3):
            raise ParamsError(f"{where}.crossing_degree = {self.crossing_degree} must be 1, 2 "
                              f"or 3")
        if self.crossing_min_samples < self.crossing_degree + 2:
            raise ParamsError(f"{where}.crossing_min_samples = {self.crossing_min_samples} "
                              f"must be at least crossing_degree + 2")
        if self.bootstrap_draws < 50:
            raise ParamsError(f"{where}.bootstrap_draws = {self.bootstrap_draws} must be at "
                              f"least 50")
        if self.bootstrap_seed < 0:
            raise ParamsError(f"{where}.bootstrap_seed must be zero or positive")
        if not 0.5 < self.confidence < 1:
            raise ParamsError(f"{where}.confidence = {self.confidence} must lie in (0.5, 1)")
        if self.model_max_samples < 50:
            raise ParamsError(f"{where}.model_max_samples = {self.model_max_samples} must be at "
                              f"least 50")
        for name in ("model_misfit_ratio_max", "model_t63_tolerance_rel"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ParamsError(f"{where}.{name} must be positive")


@dataclass(frozen=True)
class StepFit:
    """Result of `fit_step`. Positions in m, times in s from the step, NaN where unknown.

    tau_c_s is the measured 63.2 % time (also in t63_s, the old name); tau_c_lo_s/hi_s its
    interval at `confidence` from the residual bootstrap (se_tau_c_s: the draws' sd), NaN for
    a deterministic run (interval_method says why). A censored run has tau_c_s NaN,
    tau_c_censored True and tau_c_lower_bound_s = T. model_* belong to the first-order model.
    """

    status: str
    reason: str = ""
    n: int = 0
    tau_c_s: float = math.nan
    tau_c_lo_s: float = math.nan
    tau_c_hi_s: float = math.nan
    se_tau_c_s: float = math.nan
    tau_c_method: str = ""
    interval_method: str = ""
    confidence: float = math.nan
    tau_c_censored: bool = False
    tau_c_lower_bound_s: float = math.nan
    t63_s: float = math.nan
    t10_s: float = math.nan
    t90_s: float = math.nan
    rise_10_90_s: float = math.nan
    cruise_speed_m_s: float = math.nan
    x0_m: float = math.nan
    x_stop_m: float = math.nan
    stop_source: str = ""
    travel_m: float = math.nan
    noise_m: float = math.nan
    n_crossing: int = 0
    model_theta_s: float = math.nan
    model_tau_s: float = math.nan
    model_v_m_s: float = math.nan
    model_decel_m_s2: float = math.nan
    model_tau_c_s: float = math.nan
    model_rms_m: float = math.nan
    model_misfit_ratio: float = math.nan
    model_t63_rel_diff: float = math.nan
    r2: float = math.nan
    model_window_s: float = math.nan
    knee_role: str = ROLE_EXCLUDED
    flags: tuple[str, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK

    def as_row(self) -> dict:
        """The result as a flat dict (for a CSV row); flags joined with ';'."""
        row = {name: getattr(self, name) for name in self.__dataclass_fields__}
        row["flags"] = ";".join(self.flags)
        return row


# --- the first-order model ---------------------------------------------------------------

def fopdt(t_s, x0_m: float, k_m: float, theta_s: float, tau_s: float,
          t_step_s: float = 0.0) -> np.ndarray:
    """Classic first-order-plus-dead-time step response x(t) (m); kept for synthetic tests."""
    u = np.asarray(t_s, dtype=float) - t_step_s - theta_s
    return x0_m + k_m * np.where(u > 0, -np.expm1(-np.maximum(u, 0.0) / tau_s), 0.0)


def lag_stop(t_s, x0_m: float, x_stop_m: float, theta_s: float, tau_s: float, v_m_s: float,
             decel_m_s2: float, t_step_s: float = 0.0) -> np.ndarray:
    """The model of this stage: dead time, first-order lag in velocity (final speed v_m_s,
    time constant tau_s), constant deceleration decel_m_s2 and the end stop x_stop_m, where it
    stays once it got there. x(t) in m at times t_s (s, sorted)."""
    w = np.maximum(np.asarray(t_s, dtype=float) - t_step_s - theta_s, 0.0)
    y = v_m_s * (w + tau_s * np.expm1(-w / tau_s)) - 0.5 * decel_m_s2 * w * w
    travel = x_stop_m - x0_m
    hit = np.flatnonzero(y >= travel)
    if hit.size:
        y[hit[0]:] = travel
    return x0_m + y


def _lag_jac(w: np.ndarray, held: np.ndarray, tau: float, v: float, a: float) -> np.ndarray:
    e = np.exp(-w / tau)
    on = w > 0
    jac = np.empty((w.size, 4))
    jac[:, 0] = np.where(on, -(v * (1.0 - e) - a * w), 0.0)        # d/d theta
    jac[:, 1] = v * (-(1.0 - e) + (w / tau) * e)                  # d/d tau
    jac[:, 2] = w + tau * np.expm1(-w / tau)                      # d/d v
    jac[:, 3] = -0.5 * w * w                                      # d/d a
    jac[held] = 0.0
    return jac


def model_time_to(level_m: float, theta_s: float, tau_s: float, v_m_s: float,
                  decel_m_s2: float) -> float:
    """Time after the step (s) at which the model's travel first reaches `level_m`; NaN if it
    never does (it peaks below). Bisection on the rising part."""
    def y(w):
        return v_m_s * (w + tau_s * math.expm1(-w / tau_s)) - 0.5 * decel_m_s2 * w * w
    from scipy import optimize    # here: the fit stage's parameter classes need no scipy

    # the rising part ends where the speed v (1 - e^-w/tau) - a w falls to zero
    hi = 1.0
    while y(hi) < level_m:
        hi *= 2.0
        if hi > 1e4:
            return math.nan
        if decel_m_s2 > 0 and v_m_s * -math.expm1(-hi / tau_s) - decel_m_s2 * hi < 0:
            w_peak = optimize.brentq(lambda w: v_m_s * -math.expm1(-w / tau_s) - decel_m_s2 * w,
                                     1e-12, hi)
            if y(w_peak) < level_m:
                return math.nan
            hi = w_peak
            break
    w = optimize.brentq(lambda ww: y(ww) - level_m, 0.0, hi, xtol=1e-12)
    return theta_s + w


MODEL_XTOL = 1e-9
MODEL_MAX_NFEV = 1000


def fit_lag_stop(tr: np.ndarray, x: np.ndarray, x0: float, x_stop: float,
                 t63_guess: float) -> dict | None:
    """Least-squares fit of `lag_stop` (theta, tau, v, a; x0 and x_stop fixed from the data)
    to samples at times tr (s from the step). Returns the parameters and the residual, or None
    if the fit fails or ends outside the physical range (tau or v not positive)."""
    travel = x_stop - x0
    # start: the cruise speed that reaches 63.2 % at t63, a short lag, no deceleration
    v0 = travel * ONE_MINUS_INV_E / max(t63_guess * 0.9, 1e-3)
    p0 = np.array([0.1 * t63_guess, 0.05 * t63_guess, v0, 0.0])
    y = x - x0

    def resid(p):
        th, tau, v, a = p
        if tau <= 0:
            return np.full(tr.size, 1e3)
        return lag_stop(tr, 0.0, travel, th, tau, v, a) - y

    def jac(p):
        th, tau, v, a = p
        w = np.maximum(tr - th, 0.0)
        yy = v * (w + tau * np.expm1(-w / tau)) - 0.5 * a * w * w
        held = np.zeros(tr.size, dtype=bool)
        hit = np.flatnonzero(yy >= travel)
        if hit.size:
            held[hit[0]:] = True
        return _lag_jac(w, held, max(tau, 1e-12), v, a)

    # Levenberg-Marquardt in fixed-order arithmetic (pipeline/analysis/lm.py: no MINPACK, BLAS
    # or LAPACK, so the fitted parameters are the same bits whatever the BLAS kernel; issue 23)
    # to a step of MODEL_XTOL of the parameters' natural scales (times t63, speeds v0)
    t_scale = max(t63_guess, 1e-3)
    scale = np.array([t_scale, t_scale, v0, v0 / t_scale])
    res = fixed_order_lm(resid, p0, jac=jac, diff_step=0.0, xtol=MODEL_XTOL,
                         max_nfev=MODEL_MAX_NFEV, lower=-math.inf, upper=math.inf, scale=scale)
    th, tau, v, a = (float(q) for q in res.u)
    if not (res.success and tau > 0 and v > 0 and all(map(math.isfinite, (th, tau, v, a)))):
        return None
    return {"theta_s": th, "tau_s": tau, "v_m_s": v, "decel_m_s2": a, "resid": resid(res.u),
            "nfev": int(res.nfev)}


# --- step command and data checks ---------------------------------------------------------

def find_step_time(t_s, valve) -> float:
    """Time (s) of the first valve 0 -> 1 edge. Raises AnalysisError if there is none."""
    v = np.asarray(valve)
    t = np.asarray(t_s, dtype=float)
    edges = np.flatnonzero((v[1:] == 1) & (v[:-1] == 0))
    if edges.size == 0:
        raise AnalysisError("column valve has no 0 -> 1 edge (no step command)")
    return float(t[edges[0] + 1])


def command_problem(t_s, valve) -> str:
    """Why the valve command of a step run is not one clean 0 -> 1 step ('' if it is): any
    further change after the first rising edge, or values other than 0 and 1."""
    v = np.asarray(valve)
    t = np.asarray(t_s, dtype=float)
    edges = np.flatnonzero((v[1:] == 1) & (v[:-1] == 0))
    if edges.size == 0:
        return ""
    i = int(edges[0]) + 1
    bad = ~np.isin(v, (0, 1))
    if bad.any():
        return (f"valve command holds {int(bad.sum())} values other than 0 and 1 (first at "
                f"t = {t[np.argmax(bad)]:.4g} s)")
    after = v[i:]
    changes = int(np.count_nonzero(after[1:] != after[:-1]))
    if changes:
        j = i + int(np.argmax(after != 1))
        return (f"valve command is not one clean step: it changes {changes} more time(s) after "
                f"the 0 -> 1 edge at t = {t[i]:.4g} s (first back to {v[j]} at t = "
                f"{t[j]:.4g} s)")
    return ""


def crossing_time(t_s, x_m, level_m: float, rising: bool = True) -> float:
    """First time (s) at which `x_m` crosses `level_m`, linearly interpolated; NaN if never.
    (The raw first crossing; the measured tau_c uses the local fit of stepmeasure.)"""
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x_m, dtype=float)
    above = x >= level_m if rising else x <= level_m
    idx = np.flatnonzero(above)
    if idx.size == 0:
        return math.nan
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    x1, x2 = x[i - 1], x[i]
    frac = (level_m - x1) / (x2 - x1) if x2 != x1 else 1.0
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def _tail_speed(tr: np.ndarray, x: np.ndarray, settle_s: float) -> tuple[float, np.ndarray]:
    """Speed (m/s, least-squares slope, not fooled by noise like a peak-to-peak) over the
    record's last settle_s, and the mask of those samples."""
    dt = float(np.median(np.diff(tr)))
    tail = tr >= tr[-1] - max(settle_s, 5 * dt)
    tt, xx = tr[tail], x[tail]
    if tt.size < 3 or np.ptp(tt) <= 0:
        return 0.0, tail
    slope = np.polyfit(tt - tt.mean(), xx, 1)[0]
    return float(abs(slope)), tail


def _fail(status: str, reason: str, **kw) -> StepFit:
    return StepFit(status=status, reason=reason, **kw)


def fit_step(t_s, x_m, t_step_s: float, params: StepFitParams, stroke_m: float | None = None,
             *, deterministic: bool = False, rng: np.random.Generator | None = None,
             step_phase: str | None = None) -> StepFit:
    """Measure tau_c of one position step response, fit the model beside it, judge the run.

    t_s, x_m: 1-D arrays (s, m) of the whole run (NaN positions dropped); t_step_s: time of the
    step command; stroke_m: the cylinder's stroke (end stop at x0 + stroke when the run never
    gets there; with it a short travel is "stalled"). deterministic: no sensor noise (a
    simulated run): no interval. rng: for the bootstrap (default: from bootstrap_seed and the
    number of samples, so a run's result is reproducible). Never raises for bad data (the
    status says what went wrong); raises AnalysisError if t_s and x_m differ in shape.
    """
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x_m, dtype=float)
    if t.shape != x.shape or t.ndim != 1:
        raise AnalysisError(f"t_s and x_m must be 1-D arrays of one length, got {t.shape} "
                            f"and {x.shape}")
    good = np.isfinite(t) & np.isfinite(x)
    t, x = t[good], x[good]
    phase = params.step_phase if step_phase is None else step_phase
    if phase not in STEP_PHASES:
        raise AnalysisError(f"step_phase {phase!r}; expected one of {', '.join(STEP_PHASES)}")
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    if phase == "unknown":
        t_step_s = t_step_s - 0.5 * dt      # the edge lies somewhere in the interval before
    tr_all = t - t_step_s
    keep = tr_all >= -max(params.rest_s, params.pre_step_s)
    tr, x = tr_all[keep], x[keep]
    after = tr >= 0
    n_after = int(np.count_nonzero(after))
    if n_after < 20:
        return _fail(STATUS_NO_DATA, f"only {n_after} position samples after the step "
                                     f"(need 20)", n=int(t.size))
    pre = x[(tr < 0) & (tr >= -params.rest_s)]
    x0 = float(np.median(pre)) if pre.size >= 3 else float(np.median(x[after][:3]))
    speed_end, tail = _tail_speed(tr, x, params.settle_s)
    x_end = float(np.median(x[tail]))
    travel = x_end - x0
    moving_at_end = speed_end > params.settle_speed_m_s
    has_stroke = stroke_m is not None and math.isfinite(stroke_m) and stroke_m > 0
    flags: list[str] = []
    status, reason = STATUS_OK, ""
    reached = not moving_at_end
    if has_stroke and abs(travel) < params.reach_fraction * stroke_m:
        reached = False
        if moving_at_end:
            status = STATUS_INCOMPLETE
            reason = (f"record ends while still moving ({speed_end:.3g} m/s) at travel "
                      f"{travel:.4g} m of stroke {stroke_m:.4g} m")
        else:
            status = STATUS_STALLED
            reason = (f"stopped at travel {travel:.4g} m, below {params.reach_fraction:g} of "
                      f"stroke {stroke_m:.4g} m")
    elif moving_at_end:
        status = STATUS_INCOMPLETE
        reason = f"record ends while still moving ({speed_end:.3g} m/s)"
    if status != STATUS_OK:
        flags.append(status)
    base = dict(n=int(tr.size), x0_m=x0, travel_m=travel, confidence=params.confidence)
    # the asymptote: the end stop, measured where the run got there, else from the stroke
    if reached:
        x_stop, stop_source = x_end, "measured"
    elif has_stroke:
        x_stop, stop_source = x0 + math.copysign(stroke_m, travel if travel else 1.0), "stroke"
    else:
        return _fail(status, reason + "; no stroke_m in the metadata, so the end stop (the "
                     "asymptote of tau_c) is unknown", flags=tuple(flags), **base)
    base.update(x_stop_m=x_stop, stop_source=stop_source)
    if not abs(travel) > MIN_TRAVEL_M and reached:
        return _fail(STATUS_NO_DATA, f"no displacement after the step (travel {travel:.3g} m)",
                     flags=tuple(flags), **base)
    sgn = 1.0 if x_stop >= x0 else -1.0
    y = sgn * (x - x0)               # rising travel from rest
    span = sgn * (x_stop - x0)
    t_rec = float(tr[-1])
    half = params.crossing_window_fraction * span
    ta, ya = tr[after], y[after]
    env = sm.envelope(ya)

    def cross(frac):
        # near rest or the stop the window shrinks to half the distance (no kink inside)
        hw = min(half, 0.5 * frac * span, 0.5 * (1.0 - frac) * span)
        return sm.local_crossing(ta, ya, frac * span, hw, params.crossing_degree,
                                 params.crossing_min_samples, env)

    c63 = cross(ONE_MINUS_INV_E)
    if c63 is None:
        if ya.max() < ONE_MINUS_INV_E * span:
            # censored: the 63.2 % level of the end stop was never reached in the record
            return StepFit(status=status if status != STATUS_OK else STATUS_INCOMPLETE,
                           reason=(reason or "63.2 % of the way to the end stop never reached")
                           + f"; tau_c above {t_rec:.4g} s", tau_c_censored=True,
                           tau_c_lower_bound_s=t_rec, tau_c_method=TAU_C_METHOD_CENSORED,
                           knee_role=ROLE_CENSORED, flags=tuple(flags), **base)
        return _fail(STATUS_NO_CROSSING, "63.2 % level reached, but no rising local fit across "
                     "it (the response is not monotone there)", flags=tuple(flags), **base)
    tau_c = c63.t_s
    noise = c63.resid_sd_m
    c10, c90, c50 = cross(0.1), cross(0.9), cross(0.5)
    t10 = c10.t_s if c10 else math.nan
    t90 = c90.t_s if c90 else math.nan
    res = dict(tau_c_s=tau_c, t63_s=tau_c, tau_c_method=TAU_C_METHOD, t10_s=t10, t90_s=t90,
               rise_10_90_s=t90 - t10, cruise_speed_m_s=c50.speed_m_s if c50 else math.nan,
               noise_m=noise, n_crossing=c63.n, knee_role=ROLE_MEASURED)
    # the interval: residual bootstrap of the crossing and of the rest / end-stop medians
    if deterministic:
        res.update(interval_method=INTERVAL_NONE_SIM)
    else:
        if rng is None:
            rng = np.random.default_rng([params.bootstrap_seed, int(tr.size)])
        b = params.bootstrap_draws
        # coloured noise: one AR(1) estimate from the noise-only samples (rest, end stop) and
        # the crossing window; the medians of correlated samples vary as those of fewer ones
        segs = (pre,) + ((x[tail],) if stop_source == "measured" else ())
        phi = sm.ar1_phi(*segs)
        x0_d = (sgn * (sm.median_draws(pre, b, rng, phi=phi) - x0) if pre.size >= 3
                else np.zeros(b))
        if stop_source == "measured":
            stop_d = sgn * (sm.median_draws(x[tail], b, rng, phi=phi) - x0)
        else:
            stop_d = np.full(b, span) + x0_d
        levels = x0_d + ONE_MINUS_INV_E * (stop_d - x0_d)
        draws = sm.crossing_draws(ta, ya, c63, levels, params.crossing_degree, rng,
                                  noise_segments=segs)
        if phase == "unknown":
            draws = draws + rng.uniform(-0.5 * dt, 0.5 * dt, draws.size)
        ok = np.isfinite(draws)
        if ok.mean() < 0.9:
            flags.append("bootstrap_unstable")
        d = draws[ok]
        alpha = 1.0 - params.confidence
        lo, hi = (np.quantile(d, [alpha / 2, 1 - alpha / 2]) if d.size else (math.nan,) * 2)
        # the percentile interval of the draws (it always contains the estimate)
        res.update(tau_c_lo_s=float(min(lo, tau_c)), tau_c_hi_s=float(max(hi, tau_c)),
                   se_tau_c_s=float(np.std(d, ddof=1)) if d.size > 1 else math.nan,
                   interval_method=INTERVAL_BOOTSTRAP + ("; step phase +-dt/2" if
                                                         phase == "unknown" else ""))
    base.update(res)
    # the first-order model beside it, on a window the response defines
    t_hit = c90.t_s if c90 else tau_c
    c98 = cross(0.98) if reached else None
    t_stop = c98.t_s if c98 else t_hit
    w_end = (t_stop + params.model_tail_s) if reached else t_rec
    win = np.flatnonzero((tr >= -params.pre_step_s) & (tr <= w_end))
    # at most model_max_samples, evenly thinned (speed; the model is a description, the
    # primary tau_c uses every sample)
    win = win[::max(1, int(math.ceil(win.size / params.model_max_samples)))]
    # started from the raw 63.2 % crossing (plain arithmetic; tau_c's local fit goes through
    # LAPACK, whose last bits would move the start and with it an ill-determined tau)
    fit = fit_lag_stop(tr[win], y[win], 0.0, span,
                       crossing_time(ta, ya, ONE_MINUS_INV_E * span))
    if fit is None:
        flags.append(FLAG_MODEL_FAILED)
    else:
        r = fit["resid"]
        rss = fsum_dot(r, r)
        rms = math.sqrt(rss / r.size)
        yy = y[win]
        ss_tot = float(np.sum((yy - yy.mean()) ** 2))
        m_tc = model_time_to(ONE_MINUS_INV_E * span, fit["theta_s"], fit["tau_s"], fit["v_m_s"],
                             fit["decel_m_s2"])
        ratio = rms / noise if noise > 0 else math.inf
        rel = (m_tc - tau_c) / tau_c if math.isfinite(m_tc) else math.inf
        base.update(model_theta_s=fit["theta_s"], model_tau_s=fit["tau_s"],
                    model_v_m_s=fit["v_m_s"], model_decel_m_s2=fit["decel_m_s2"],
                    model_tau_c_s=m_tc, model_rms_m=rms, model_misfit_ratio=ratio,
                    model_t63_rel_diff=rel, model_window_s=float(w_end + params.pre_step_s),
                    r2=1.0 - rss / ss_tot if ss_tot > 0 else math.nan)
        if not deterministic and ratio > params.model_misfit_ratio_max:
            flags.append(FLAG_MODEL_MISFIT)
        if abs(rel) > params.model_t63_tolerance_rel:
            flags.append(FLAG_MODEL_T63)
    return StepFit(status=status, reason=reason, flags=tuple(flags), **base)


# --- one normalized run -> one row of steps.csv --------------------------------------------

def step_run_conditions(meta: dict) -> dict[str, float]:
    """Supply, initial reservoir and ambient pressure of a step run from its metadata.

    Returns p_s_gauge_pa, p_r0_gauge_pa (0 for exhaust=atmosphere: the reference run),
    p_atm_pa (schema.p_atm_pa) and stroke_m (NaN if absent). Raises AnalysisError naming the
    run and key for a missing or non-numeric value.
    """
    p_atm = p_atm_pa(meta, error=AnalysisError)
    p_s = meta_float(meta, "supply_gauge_pa", required=True, finite=True, error=AnalysisError)
    if meta.get("exhaust") == "atmosphere":
        p_r0 = 0.0
    else:
        p_r0 = meta_float(meta, "reservoir_initial_gauge_pa", required=True, finite=True,
                          error=AnalysisError)
    return {"p_s_gauge_pa": p_s, "p_r0_gauge_pa": p_r0, "p_atm_pa": p_atm,
            "stroke_m": meta_float(meta, "stroke_m", finite=True, error=AnalysisError)}


def reservoir_before_step(t, samples, t_step: float, rest_s: float, p_atm_pa: float) -> dict:
    """The reservoir pressure measured at the step: p_r0_measured_gauge_pa, the mean of p_r_pa
    over the rest_s before the step, minus p_atm; se_p_r0_pa its standard error (sample sd /
    sqrt(n)). NaN when the run has no reservoir signal there (the knee then uses the nominal
    p_r0 without error)."""
    out = {"p_r0_measured_gauge_pa": math.nan, "se_p_r0_pa": math.nan}
    if "p_r_pa" not in samples.columns:
        return out
    pr = samples["p_r_pa"].to_numpy(dtype=float)
    sel = (t < t_step) & (t >= t_step - rest_s) & np.isfinite(pr)
    if sel.sum() >= 2:
        out["p_r0_measured_gauge_pa"] = float(np.mean(pr[sel])) - p_atm_pa
        out["se_p_r0_pa"] = float(np.std(pr[sel], ddof=1)) / math.sqrt(int(sel.sum()))
    return out


def fit_step_run(meta: dict, samples, params: StepFitParams) -> dict:
    """Measure and fit one normalized step run (metadata + sample table of pipeline.schema).

    Returns a flat dict: run_id, source, rig_id, exhaust, the run's pressures (gauge, as the
    rig speaks), t_step_s and every StepFit field. A run without a step edge gets status
    "no_step", one whose valve command is not one clean step "bad_command". Runs with
    source=sim are deterministic: no interval. Raises AnalysisError for missing or bad metadata.
    """
    cond = step_run_conditions(meta)
    row = {"run_id": meta.get("run_id", ""), "source": meta.get("source", ""),
           "rig_id": meta.get("rig_id", ""), "exhaust": meta.get("exhaust", ""), **cond}
    t = samples["t_s"].to_numpy(dtype=float)
    valve = samples["valve"].to_numpy()
    try:
        t_step = find_step_time(t, valve)
    except AnalysisError as exc:
        return {**row, **StepFit(status=STATUS_NO_STEP, reason=str(exc)).as_row(),
                "t_step_s": math.nan}
    problem = command_problem(t, valve)
    if problem:
        return {**row, **StepFit(status=STATUS_BAD_COMMAND, reason=problem,
                                 flags=(STATUS_BAD_COMMAND,)).as_row(), "t_step_s": t_step}
    row.update(reservoir_before_step(t, samples, t_step, params.rest_s, cond["p_atm_pa"]))
    stroke = cond["stroke_m"] if math.isfinite(cond["stroke_m"]) else None
    fit = fit_step(t, samples["x_m"].to_numpy(dtype=float), t_step, params, stroke_m=stroke,
                   deterministic=str(meta.get("source", "")) == "sim",
                   step_phase=str(meta.get("step_phase", "") or params.step_phase))
    return {**row, "t_step_s": t_step, **fit.as_row()}
