"""First-order-plus-dead-time (FOPDT) fits of a step response, with intervals that hold under
autocorrelated residuals, the model-free t63, and flags for runs that must not enter the knee.

The model (position x in m, time t in s, step at t_step_s)::

    x(t) = x0                                              t <  t_step + theta
    x(t) = x0 + K (1 - exp(-(t - t_step - theta) / tau))   t >= t_step + theta

tau_c = theta + tau is the time the model takes to reach 1 - 1/e = 63.2 % of its final value
after the step (the paper's time constant). The fit is ordinary least squares (lmfit,
Levenberg-Marquardt with the analytic Jacobian). Its nominal covariance assumes white residuals;
a cylinder is not exactly first order, so residuals are strongly autocorrelated and the nominal
standard errors are far too small. The covariance reported here is the sandwich
``s^2 (J'J)^-1 J' R J (J'J)^-1`` with R the correlation of a stationary AR(1) process plus
white noise fitted to the residuals (phi from rho(2) / rho(1), bias-corrected for the short
fitted series), s^2 = RSS / (n - tr(H R)), and the interval uses Student's t with the effective
degrees of freedom n (1 - phi) / (1 + phi) - p (at least 2).
See docs/fits.md for the definitions and the measured coverage.

Pure computation: arrays in, frozen results out; nothing here opens a file.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import lmfit
import numpy as np
from scipy import signal, special

from pipeline.errors import AnalysisError, ParamsError

ONE_MINUS_INV_E = 1.0 - math.exp(-1.0)   # 0.632...
PARAM_NAMES = ("x0", "k", "theta", "tau")
MIN_TRAVEL_M = 1e-6   # below this the piston did not move at all (round-off of a simulator)

# step-run statuses; only STATUS_OK enters the knee
STATUS_OK = "ok"
STATUS_NO_STEP = "no_step"
STATUS_NO_DATA = "no_data"
STATUS_STALLED = "stalled"
STATUS_INCOMPLETE = "incomplete"
STATUS_FIT_FAILED = "fit_failed"
STATUS_POOR_FIT = "poor_fit"
STATUS_T63_DISAGREES = "t63_disagrees"
FLAG_SYSTEMATIC = "systematic_residuals"   # a flag only: the run still enters the knee


@dataclass(frozen=True)
class StepFitParams:
    """The `fit.step` block of params.yaml. Times in s, positions in m.

    pre_step_s: samples this long before the step enter the fit (they pin x0).
    window_s: fit window after the step; 0 means to the end of the run.
    theta_max_s, tau_min_s, tau_max_s: bounds of the dead time and the time constant.
    confidence: level of the reported intervals (e.g. 0.95).
    phi_max: upper clip of the residual lag-1 autocorrelation used in the covariance.
    phi_systematic: a raw lag-1 autocorrelation above this flags "systematic_residuals": the
        residual is model misfit rather than noise, and the interval is wide by design.
    t63_tolerance_s, t63_tolerance_rel: |tau_c - t63| above both flags the run.
    reach_fraction: travel / stroke below which the run did not reach the end.
    settle_s, settle_speed_m_s: the run's last settle_s must move slower than this, else it
        was still moving when the record ended ("incomplete").
    r2_min: fits with R^2 below this are flagged "poor_fit".
    """

    pre_step_s: float = 0.05
    window_s: float = 0.0
    theta_max_s: float = 1.0
    tau_min_s: float = 1e-3
    tau_max_s: float = 10.0
    confidence: float = 0.95
    phi_max: float = 0.999
    phi_systematic: float = 0.995
    t63_tolerance_s: float = 0.02
    t63_tolerance_rel: float = 0.15
    reach_fraction: float = 0.9
    settle_s: float = 0.1
    settle_speed_m_s: float = 0.01
    r2_min: float = 0.95

    def check(self, where: str) -> None:
        for name in ("pre_step_s", "window_s", "theta_max_s", "t63_tolerance_s",
                     "t63_tolerance_rel", "settle_s", "settle_speed_m_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ParamsError(f"{where}.{name} = {value!r} must be zero or positive")
        if not (math.isfinite(self.tau_min_s) and 0 < self.tau_min_s < self.tau_max_s
                and math.isfinite(self.tau_max_s)):
            raise ParamsError(f"{where}: need 0 < tau_min_s ({self.tau_min_s}) < tau_max_s "
                              f"({self.tau_max_s})")
        if not 0.5 < self.confidence < 1:
            raise ParamsError(f"{where}.confidence = {self.confidence} must lie in (0.5, 1)")
        for name in ("phi_max", "phi_systematic"):
            if not 0 < getattr(self, name) < 1:
                raise ParamsError(f"{where}.{name} = {getattr(self, name)} must lie in (0, 1)")
        if not 0 < self.reach_fraction <= 1:
            raise ParamsError(f"{where}.reach_fraction = {self.reach_fraction} must lie in (0, 1]")
        if not 0 <= self.r2_min < 1:
            raise ParamsError(f"{where}.r2_min = {self.r2_min} must lie in [0, 1)")


@dataclass(frozen=True)
class StepFit:
    """Result of `fit_step`. Positions in m, times in s (from the step), NaN where unknown.

    `se_*` are the autocorrelation-corrected standard errors, `*_lo`/`*_hi` the interval at
    `confidence`; `se_tau_c_nominal_s` is lmfit's white-noise standard error, kept for
    comparison. `phi` is the residual lag-1 autocorrelation (raw), `inflation` the ratio of the
    corrected to the nominal standard error of tau_c. `status` is one of the STATUS_* names and
    `reason` says why a run is not "ok".
    """

    status: str
    reason: str = ""
    n: int = 0
    x0_m: float = math.nan
    k_m: float = math.nan
    theta_s: float = math.nan
    tau_s: float = math.nan
    tau_c_s: float = math.nan
    se_x0_m: float = math.nan
    se_k_m: float = math.nan
    se_theta_s: float = math.nan
    se_tau_s: float = math.nan
    se_tau_c_s: float = math.nan
    se_tau_c_nominal_s: float = math.nan
    k_lo_m: float = math.nan
    k_hi_m: float = math.nan
    theta_lo_s: float = math.nan
    theta_hi_s: float = math.nan
    tau_lo_s: float = math.nan
    tau_hi_s: float = math.nan
    tau_c_lo_s: float = math.nan
    tau_c_hi_s: float = math.nan
    confidence: float = math.nan
    t63_s: float = math.nan
    rms_m: float = math.nan
    r2: float = math.nan
    phi: float = math.nan
    dof_eff: float = math.nan
    inflation: float = math.nan
    travel_m: float = math.nan
    nfev: int = 0
    flags: tuple[str, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK

    def as_row(self) -> dict:
        """The result as a flat dict (for a CSV row); flags joined with ';'."""
        row = {name: getattr(self, name) for name in self.__dataclass_fields__}
        row["flags"] = ";".join(self.flags)
        return row


# --- the model ----------------------------------------------------------------------------

def fopdt(t_s, x0_m: float, k_m: float, theta_s: float, tau_s: float,
          t_step_s: float = 0.0) -> np.ndarray:
    """FOPDT step response x(t) in m at times `t_s` (s); the step is at `t_step_s`."""
    u = np.asarray(t_s, dtype=float) - t_step_s - theta_s
    return x0_m + k_m * np.where(u > 0, -np.expm1(-np.maximum(u, 0.0) / tau_s), 0.0)


def fopdt_jacobian(t_s, x0_m: float, k_m: float, theta_s: float, tau_s: float,
                   t_step_s: float = 0.0) -> np.ndarray:
    """d x / d (x0, k, theta, tau) at `t_s`, shape (n, 4)."""
    u = np.asarray(t_s, dtype=float) - t_step_s - theta_s
    on = u > 0
    uu = np.where(on, u, 0.0)
    e = np.where(on, np.exp(-uu / tau_s), 0.0)
    jac = np.empty((u.size, 4))
    jac[:, 0] = 1.0
    jac[:, 1] = np.where(on, 1.0 - e, 0.0)
    jac[:, 2] = -k_m / tau_s * e
    jac[:, 3] = -k_m * uu / tau_s ** 2 * e
    return jac


def t63_from_fopdt(theta_s: float, tau_s: float) -> float:
    """Time after the step at which the FOPDT model reaches 63.2 %: theta + tau (s)."""
    return theta_s + tau_s


# --- initial guesses and the model-free t63 -----------------------------------------------

def find_step_time(t_s, valve) -> float:
    """Time (s) of the first valve 0 -> 1 edge. Raises AnalysisError if there is none."""
    v = np.asarray(valve)
    t = np.asarray(t_s, dtype=float)
    edges = np.flatnonzero((v[1:] == 1) & (v[:-1] == 0))
    if edges.size == 0:
        raise AnalysisError("column valve has no 0 -> 1 edge (no step command)")
    return float(t[edges[0] + 1])


def _levels(t_rel: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    pre = x[t_rel < 0]
    x0 = float(np.median(pre)) if pre.size >= 3 else float(np.median(x[:max(3, x.size // 100)]))
    tail = x[-max(5, x.size // 20):]
    return x0, float(np.median(tail))


def crossing_time(t_s, x_m, level_m: float, rising: bool = True) -> float:
    """First time (s) at which `x_m` crosses `level_m`, linearly interpolated; NaN if never."""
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


def model_free_t63(t_s, x_m, t_step_s: float, x0_m: float, x_final_m: float) -> float:
    """Time after the step (s) at which x first passes 63.2 % of the way from x0 to x_final.

    Read straight off the data (linear interpolation between samples); NaN if never reached.
    """
    t = np.asarray(t_s, dtype=float)
    keep = t >= t_step_s
    level = x0_m + ONE_MINUS_INV_E * (x_final_m - x0_m)
    tc = crossing_time(t[keep], np.asarray(x_m, dtype=float)[keep], level,
                       rising=x_final_m >= x0_m)
    return tc - t_step_s


def guess(t_s, x_m, t_step_s: float = 0.0) -> dict[str, float]:
    """Initial FOPDT parameters from the data: x0, k (m), theta, tau (s).

    x0 is the median before the step, the final value the median of the last 5 %; theta is
    where the response first passes 5 % of the rise, tau the 63.2 % crossing minus theta.
    """
    t = np.asarray(t_s, dtype=float) - t_step_s
    x = np.asarray(x_m, dtype=float)
    x0, xf = _levels(t, x)
    k = xf - x0
    rising = k >= 0
    after = t >= 0
    t05 = crossing_time(t[after], x[after], x0 + 0.05 * k, rising)
    t63 = crossing_time(t[after], x[after], x0 + ONE_MINUS_INV_E * k, rising)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1e-3
    if not math.isfinite(t63):
        t63 = float(t[-1]) / 2
    # a first-order response passes 5 % at theta + 0.051 tau; solve the two crossings
    tau = max((t63 - t05) / (1.0 - 0.0513), dt) if math.isfinite(t05) else max(t63, dt)
    theta = max(t63 - tau, 0.0)
    return {"x0": x0, "k": k, "theta": theta, "tau": tau}


class FopdtModel(lmfit.Model):
    """lmfit Model of `fopdt` with a data-driven `guess()` (t_step_s is an independent var)."""

    def __init__(self, **kwargs):
        def fopdt_model(t_s, x0, k, theta, tau, t_step_s=0.0):
            return fopdt(t_s, x0, k, theta, tau, t_step_s)
        super().__init__(fopdt_model, independent_vars=["t_s", "t_step_s"], **kwargs)

    def guess(self, data, t_s=None, t_step_s: float = 0.0, **kwargs):
        if t_s is None:
            raise AnalysisError("FopdtModel.guess needs t_s")
        g = guess(t_s, data, t_step_s)
        pars = self.make_params(x0=g["x0"], k=g["k"], theta=dict(value=g["theta"], min=0),
                                tau=dict(value=g["tau"], min=1e-9))
        return lmfit.models.update_param_vals(pars, self.prefix, **kwargs)


# --- the fit ------------------------------------------------------------------------------

def ar1_phi(resid: np.ndarray) -> float:
    """Lag-1 autocorrelation of `resid` (mean removed), in [-1, 1]; 0 for constant input."""
    r = np.asarray(resid, dtype=float)
    r = r - r.mean()
    den = float(np.dot(r, r))
    return float(np.dot(r[1:], r[:-1]) / den) if den > 0 else 0.0


def _debias(rho: float, n: int, p: int) -> float:
    # the lag-k estimate from residuals of a p-parameter fit is biased low by about
    # (1 + 3 rho) / n + p (1 + rho) / n; solve for rho
    return (rho + (1 + p) / n) / (1 - (3 + p) / n)


def ar1_plus_white(resid: np.ndarray, p: int, phi_max: float) -> tuple[float, float]:
    """(phi, c): residual autocorrelation modelled as c phi^k for lags k >= 1 (AR(1) plus
    white noise such as quantization); phi from rho(2) / rho(1), both bias-corrected for a
    p-parameter fit. Returns (0, 0) when rho(1) is not significant (white residuals)."""
    r = np.asarray(resid, dtype=float)
    r = r - r.mean()
    n = r.size
    den = float(r @ r)
    if den <= 0 or n < 10:
        return 0.0, 0.0
    rho1 = float(r[1:] @ r[:-1]) / den
    rho2 = float(r[2:] @ r[:-2]) / den
    if rho1 < 2.0 / math.sqrt(n):
        return 0.0, 0.0
    rho1c = min(_debias(rho1, n, p), phi_max)
    if rho2 <= 0:
        return rho1c, 1.0
    phi = min(max(_debias(rho2 / rho1, n, p), rho1c), phi_max)
    return phi, min(rho1c / phi, 1.0)


def ar1_meat(jac: np.ndarray, phi: float) -> np.ndarray:
    """J' R J for the AR(1) correlation matrix R_ij = phi^|i-j|, in O(n p^2) by filtering."""
    jtj = jac.T @ jac
    if phi == 0.0:
        return jtj
    g = signal.lfilter([1.0], [1.0, -phi], jac, axis=0)   # g_t = sum_{s<=t} phi^(t-s) J_s
    m = jac.T @ g
    return m + m.T - jtj


def _fail(status: str, reason: str, **kw) -> StepFit:
    return StepFit(status=status, reason=reason, **kw)


def fit_step(t_s, x_m, t_step_s: float, params: StepFitParams,
             stroke_m: float | None = None) -> StepFit:
    """Fit the FOPDT model to one position step response and judge the run.

    Parameters
    ----------
    t_s, x_m : 1-D arrays (s, m) of the whole run; NaN positions are dropped.
    t_step_s : time of the step command (s), e.g. from `find_step_time`.
    params : StepFitParams.
    stroke_m : cylinder stroke (m); when given, a travel below reach_fraction * stroke marks
        the run "stalled" (or "incomplete" if it was still moving at the end of the record).

    Returns a StepFit; it never raises for bad data (the status says what went wrong), but
    raises AnalysisError if t_s and x_m differ in length.
    """
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x_m, dtype=float)
    if t.shape != x.shape or t.ndim != 1:
        raise AnalysisError(f"t_s and x_m must be 1-D arrays of one length, got {t.shape} "
                            f"and {x.shape}")
    good = np.isfinite(t) & np.isfinite(x)
    t, x = t[good], x[good]
    lo = t_step_s - params.pre_step_s
    hi = t_step_s + params.window_s if params.window_s > 0 else math.inf
    sel = (t >= lo) & (t <= hi)
    t, x = t[sel], x[sel]
    tr = t - t_step_s
    n_after = int(np.count_nonzero(tr >= 0))
    if n_after < 20:
        return _fail(STATUS_NO_DATA, f"only {n_after} position samples after the step "
                                     f"(need 20)", n=int(t.size))
    flags: list[str] = []
    x0_g, xf = _levels(tr, x)
    travel = xf - x0_g
    # stalled / never reached the end: judged on the data before any fitting
    dt = float(np.median(np.diff(tr)))
    tail = tr >= tr[-1] - max(params.settle_s, 5 * dt)
    speed = (float(np.ptp(x[tail])) / max(float(np.ptp(tr[tail])), dt))
    moving_at_end = speed > params.settle_speed_m_s
    status, reason = STATUS_OK, ""
    if stroke_m is not None and math.isfinite(stroke_m) and stroke_m > 0:
        if abs(travel) < params.reach_fraction * stroke_m:
            if moving_at_end:
                status = STATUS_INCOMPLETE
                reason = (f"record ends while still moving ({speed:.3g} m/s) at travel "
                          f"{travel:.4g} m of stroke {stroke_m:.4g} m")
            else:
                status = STATUS_STALLED
                reason = (f"stopped at travel {travel:.4g} m, below {params.reach_fraction:g} "
                          f"of stroke {stroke_m:.4g} m")
    elif moving_at_end:
        status = STATUS_INCOMPLETE
        reason = f"record ends while still moving ({speed:.3g} m/s)"
    if status != STATUS_OK:
        flags.append(status)
    if not abs(travel) > MIN_TRAVEL_M:
        # the piston did not move: nothing to fit (stalled if we know the stroke)
        return _fail(status if status != STATUS_OK else STATUS_NO_DATA,
                     f"no displacement after the step (travel {travel:.3g} m)", n=int(t.size),
                     travel_m=travel, flags=tuple(flags))

    t63 = model_free_t63(tr, x, 0.0, x0_g, xf)
    g = guess(tr, x, 0.0)
    theta_max = min(params.theta_max_s, float(tr[-1]))
    pars = lmfit.Parameters()
    pars.add("x0", value=g["x0"])
    pars.add("k", value=g["k"])
    pars.add("theta", value=min(max(g["theta"], 0.0), theta_max * 0.999), min=0.0,
             max=theta_max)
    pars.add("tau", value=min(max(g["tau"], params.tau_min_s * 1.001), params.tau_max_s * 0.999),
             min=params.tau_min_s, max=params.tau_max_s)

    cache: dict = {}

    def _shape(theta, tau):
        # exp(-(t - theta) / tau) after the dead time (1 before), shared by residual and Jacobian
        key = (theta, tau)
        if cache.get("key") != key:
            u = tr - theta
            uu = np.maximum(u, 0.0)
            cache.update(key=key, uu=uu, e=np.where(u > 0, np.exp(-uu / tau), 1.0))
        return cache["uu"], cache["e"]

    def resid(p):
        v = p.valuesdict()
        _, e = _shape(v["theta"], v["tau"])
        return v["x0"] + v["k"] * (1.0 - e) - x

    def jac(p):
        v = p.valuesdict()
        uu, e = _shape(v["theta"], v["tau"])
        on_e = np.where(uu > 0, e, 0.0)
        out = np.empty((tr.size, 4))
        out[:, 0] = 1.0
        out[:, 1] = 1.0 - e
        out[:, 2] = -v["k"] / v["tau"] * on_e
        out[:, 3] = -v["k"] * uu / v["tau"] ** 2 * on_e
        return out

    base = dict(n=int(t.size), t63_s=t63, travel_m=travel, confidence=params.confidence)
    try:
        out = lmfit.minimize(resid, pars, method="leastsq", Dfun=jac, calc_covar=False)
    except (ValueError, np.linalg.LinAlgError) as exc:
        return _fail(STATUS_FIT_FAILED, f"lmfit raised {exc}", flags=tuple(flags + ["fit_failed"]),
                     **base)
    v = out.params.valuesdict()
    est = np.array([v[name] for name in PARAM_NAMES])
    r = out.residual
    n, p = r.size, len(PARAM_NAMES)
    fit_reason = ""
    if not out.success or not np.all(np.isfinite(est)) or not np.all(np.isfinite(r)):
        fit_reason = f"lmfit did not converge ({out.message})"
    else:
        at = [name for name, top in (("theta", theta_max), ("tau", params.tau_max_s))
              if math.isclose(v[name], top, rel_tol=1e-6)]
        if math.isclose(v["tau"], params.tau_min_s, rel_tol=1e-6):
            at.append("tau (lower)")
        if at:
            fit_reason = f"fit ended at the bound of {', '.join(at)}"
    j = fopdt_jacobian(tr, *est)
    rss = float(r @ r)
    phi_raw = ar1_phi(r)
    phi, c_ar = ar1_plus_white(r, p, params.phi_max)
    try:
        jtj = j.T @ j
        jtj_inv = np.linalg.inv(jtj)
        meat = (1 - c_ar) * jtj + c_ar * ar1_meat(j, phi)
        # E[RSS] = s^2 (n - tr(H R)) for correlation matrix R: the unbiased residual variance
        tr_hr = float(np.trace(jtj_inv @ meat))
        sigma2 = rss / max(n - tr_hr, 1.0)
        cov = sigma2 * jtj_inv @ meat @ jtj_inv
        cov_nom = rss / max(n - p, 1) * jtj_inv
    except np.linalg.LinAlgError:
        cov = cov_nom = np.full((p, p), np.nan)
        fit_reason = fit_reason or "singular Jacobian (parameters not identifiable)"
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    c = np.array([0.0, 0.0, 1.0, 1.0])
    se_tc = float(math.sqrt(max(c @ cov @ c, 0.0)))
    se_tc_nom = float(math.sqrt(max(c @ cov_nom @ c, 0.0)))
    # Student t on the effective number of observations less the parameters, at least 2
    dof = max(n * (1 - phi) / (1 + phi) - p, 2.0)
    q = float(special.stdtrit(dof, 0.5 + params.confidence / 2))
    tau_c = v["theta"] + v["tau"]
    ss_tot = float(np.sum((x - x.mean()) ** 2))
    r2 = 1.0 - rss / ss_tot if ss_tot > 0 else math.nan
    res = dict(
        x0_m=v["x0"], k_m=v["k"], theta_s=v["theta"], tau_s=v["tau"], tau_c_s=tau_c,
        se_x0_m=se[0], se_k_m=se[1], se_theta_s=se[2], se_tau_s=se[3], se_tau_c_s=se_tc,
        se_tau_c_nominal_s=se_tc_nom,
        k_lo_m=v["k"] - q * se[1], k_hi_m=v["k"] + q * se[1],
        theta_lo_s=v["theta"] - q * se[2], theta_hi_s=v["theta"] + q * se[2],
        tau_lo_s=v["tau"] - q * se[3], tau_hi_s=v["tau"] + q * se[3],
        tau_c_lo_s=tau_c - q * se_tc, tau_c_hi_s=tau_c + q * se_tc,
        rms_m=math.sqrt(rss / n), r2=r2, phi=phi_raw, dof_eff=dof,
        inflation=se_tc / se_tc_nom if se_tc_nom > 0 else math.nan, nfev=int(out.nfev),
    )
    base.update(res)
    if fit_reason:
        return StepFit(status=STATUS_FIT_FAILED, reason=fit_reason,
                       flags=tuple(flags + [STATUS_FIT_FAILED]), **base)
    if phi_raw > params.phi_systematic:
        flags.append(FLAG_SYSTEMATIC)
    if math.isfinite(r2) and r2 < params.r2_min:
        flags.append(STATUS_POOR_FIT)
        if status == STATUS_OK:
            status, reason = STATUS_POOR_FIT, f"R^2 = {r2:.4f} below r2_min = {params.r2_min}"
    diff = abs(tau_c - t63) if math.isfinite(t63) else math.inf
    tol = max(params.t63_tolerance_s, params.t63_tolerance_rel * tau_c)
    if diff > tol:
        flags.append(STATUS_T63_DISAGREES)
        if status == STATUS_OK:
            status = STATUS_T63_DISAGREES
            reason = (f"fitted tau_c = {tau_c:.4g} s and data t63 = {t63:.4g} s differ by "
                      f"{diff:.3g} s > {tol:.3g} s")
    return StepFit(status=status, reason=reason, flags=tuple(flags), **base)


# --- one normalized run -> one row of steps.csv --------------------------------------------

def _meta_float(meta: dict, key: str, default: float | None = None) -> float:
    raw = str(meta.get(key, "")).strip()
    if not raw:
        if default is None:
            raise AnalysisError(f"run {meta.get('run_id', '?')}: metadata {key} is missing")
        return default
    try:
        value = float(raw)
    except ValueError:
        raise AnalysisError(f"run {meta.get('run_id', '?')}: metadata {key}={raw!r} is not a "
                            f"number") from None
    if not math.isfinite(value):
        raise AnalysisError(f"run {meta.get('run_id', '?')}: metadata {key}={raw!r} is not finite")
    return value


def step_run_conditions(meta: dict) -> dict[str, float]:
    """Supply, initial reservoir and ambient pressure of a step run from its metadata.

    Returns p_s_gauge_pa, p_r0_gauge_pa (0 for exhaust=atmosphere: the reference run),
    p_atm_pa (default 101325) and stroke_m (NaN if absent). Raises AnalysisError naming the
    run and key for a missing or non-numeric value.
    """
    p_atm = _meta_float(meta, "p_atm_pa", 101325.0)
    p_s = _meta_float(meta, "supply_gauge_pa")
    if meta.get("exhaust") == "atmosphere":
        p_r0 = 0.0
    else:
        p_r0 = _meta_float(meta, "reservoir_initial_gauge_pa")
    return {"p_s_gauge_pa": p_s, "p_r0_gauge_pa": p_r0, "p_atm_pa": p_atm,
            "stroke_m": _meta_float(meta, "stroke_m", math.nan)}


def fit_step_run(meta: dict, samples, params: StepFitParams) -> dict:
    """Fit one normalized step run (metadata + sample table of pipeline.schema).

    Returns a flat dict: run_id, source, rig_id, exhaust, the run's pressures (gauge, as the rig speaks),
    every StepFit field and status/reason. A run without a step edge gets status "no_step".
    Raises AnalysisError for missing or bad metadata.
    """
    cond = step_run_conditions(meta)
    row = {"run_id": meta.get("run_id", ""), "source": meta.get("source", ""),
           "rig_id": meta.get("rig_id", ""), "exhaust": meta.get("exhaust", ""), **cond}
    t = samples["t_s"].to_numpy(dtype=float)
    try:
        t_step = find_step_time(t, samples["valve"].to_numpy())
    except AnalysisError as exc:
        return {**row, **StepFit(status=STATUS_NO_STEP, reason=str(exc)).as_row(),
                "t_step_s": math.nan}
    stroke = cond["stroke_m"] if math.isfinite(cond["stroke_m"]) else None
    fit = fit_step(t, samples["x_m"].to_numpy(dtype=float), t_step, params, stroke_m=stroke)
    return {**row, "t_step_s": t_step, **fit.as_row()}
