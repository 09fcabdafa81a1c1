"""Fixed-order least squares: the same bits on every machine (issue 23, item 1).

A BLAS dot product or matrix product sums in the order its kernel chooses (and with FMA or
without), so results that pass through BLAS / LAPACK / MINPACK move in their last bits with
the OpenBLAS kernel (`OPENBLAS_CORETYPE`) and the CPU. The helpers here use none of them:
sums by `math.fsum` (correctly rounded, so any order gives the same bits), small systems by a
Cholesky in plain Python floats, and a Levenberg-Marquardt on top of those. Used by the
calibration (pipeline/analysis/calibrate.py), the step fits' first-order model
(pipeline/analysis/stepfit.py) and the velocity filter's edge fits
(pipeline/analysis/velocity.py). docs/model.md, "Same bytes on every machine".
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LMResult:
    u: np.ndarray          # the parameters at the end (the calibration: knobs scaled to [0, 1])
    nfev: int
    success: bool
    message: str


def fsum_dot(a: np.ndarray, b: np.ndarray) -> float:
    """sum(a * b), correctly rounded (math.fsum of the IEEE products): the same bits whatever
    the BLAS kernel or SIMD width (a BLAS dot product sums in the order its kernel chooses)."""
    return math.fsum((np.asarray(a, float) * np.asarray(b, float)).tolist())


def cholesky_solve(a: list[list[float]], b: list[float]) -> list[float] | None:
    """x with a x = b for a symmetric positive definite a (plain floats, fixed order); None
    when a is not positive definite."""
    n = len(b)
    low = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            d = a[i][j] - math.fsum(low[i][k] * low[j][k] for k in range(j))
            if i == j:
                if not d > 0.0:
                    return None
                low[i][i] = math.sqrt(d)
            else:
                low[i][j] = d / low[j][j]
    y = [0.0] * n
    for i in range(n):
        y[i] = (b[i] - math.fsum(low[i][k] * y[k] for k in range(i))) / low[i][i]
    x = [0.0] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - math.fsum(low[k][i] * x[k] for k in range(i + 1, n))) / low[i][i]
    return x


def fixed_order_lm(fcn, u0: np.ndarray, *, diff_step: float, xtol: float, max_nfev: int,
                   jac=None, lower=0.0, upper=1.0, scale=1.0) -> LMResult:
    """Levenberg-Marquardt on u in [lower, upper] (bounds by projection; default [0, 1]^k, the
    calibration's scaled knobs; +-inf for none), in fixed-order arithmetic.

    Jacobian: `jac(u)` (an (n, k) array) if given, else forward differences (step diff_step,
    away from an upper bound). Normal equations summed by fsum_dot, Marquardt's diagonal
    damping, Cholesky in plain floats: no BLAS or LAPACK call, so the path is the same on
    every machine once fcn (and jac) are. A parameter at a bound whose gradient points outward
    is held there. Converged (success) when a step would move no parameter by more than
    xtol x its `scale` (default 1: a fraction of a scaled knob's range); stops unconverged
    before an iteration (a Jacobian and a trial step) would pass max_nfev evaluations (every
    call of fcn counts, a difference Jacobian's too; an analytic jac's calls do not).
    """
    k = u0.size
    lo = np.broadcast_to(np.asarray(lower, float), (k,))
    hi = np.broadcast_to(np.asarray(upper, float), (k,))
    sc = np.broadcast_to(np.asarray(scale, float), (k,))
    u = np.minimum(np.maximum(np.asarray(u0, float), lo), hi)
    r = fcn(u)
    nfev, cost, lam = 1, fsum_dot(r, r), 1e-3
    per_jac = 0 if jac is not None else k
    while nfev + per_jac < max_nfev:        # room for a Jacobian and one trial step
        if jac is not None:
            jm = np.asarray(jac(u), float)
        else:
            jm = np.zeros((r.size, k))
            for j in range(k):
                up = u.copy()
                up[j] = u[j] + diff_step if u[j] + diff_step <= hi[j] else u[j] - diff_step
                jm[:, j] = (fcn(up) - r) / (up[j] - u[j])
                nfev += 1
        g = [fsum_dot(jm[:, j], r) for j in range(k)]           # half the cost's gradient
        free = [j for j in range(k) if not ((u[j] <= lo[j] and g[j] > 0.0)
                                            or (u[j] >= hi[j] and g[j] < 0.0))]
        a = [[fsum_dot(jm[:, i], jm[:, j]) for j in free] for i in free]
        while True:
            damped = [[a[p][q] + (lam * (a[p][p] if a[p][p] > 0 else 1.0) if p == q else 0.0)
                       for q in range(len(free))] for p in range(len(free))]
            step = cholesky_solve(damped, [-g[j] for j in free]) if free else []
            if step is None:
                lam *= 10.0
                if lam > 1e300:
                    return LMResult(u, nfev, False, "not converged: the damped normal "
                                                    "equations are not positive definite")
                continue
            u_new = u.copy()
            for p, j in enumerate(free):
                u_new[j] = min(max(u[j] + step[p], lo[j]), hi[j])
            if float(np.max(np.abs(u_new - u) / sc)) <= xtol:
                return LMResult(u, nfev, True, f"converged: no knob moves by more than "
                                               f"{xtol:g} of its range")
            if nfev >= max_nfev:
                break
            r_new = fcn(u_new)
            nfev += 1
            cost_new = fsum_dot(r_new, r_new)
            if cost_new < cost:
                u, r, cost, lam = u_new, r_new, cost_new, max(lam / 10.0, 1e-12)
                break
            lam *= 10.0
    return LMResult(u, nfev, False, f"not converged: max_nfev = {max_nfev} evaluations reached")
