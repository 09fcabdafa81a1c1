"""Integration of one piece of constant valve state and piston mode, with events.

The model is stiff whenever a small chamber sits near the pressure it is connected to (the
regularized orifice then acts like a stiff linear conductance), and non-stiff while the piston
moves. LSODA (scipy.integrate.odeint) switches between Adams and BDF methods by itself and calls
the right-hand side through compiled code, which made it 3-15x faster here than an explicit
Runge-Kutta method on plain floats (bench/bench_simulate.py keeps the baseline comparison).

Events (end-stop impacts, sticking, breakaway) are sign changes of vectorized event functions
g(Y) checked on a grid of at most `check_dt_s` spacing; a crossing is located by secant
iteration on re-integrated states, to 1e-9 s. Linear multistep methods and linear
interpolation keep the linear mass invariant, so the air mass balance holds to round-off.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.errors import ModelError

MIN_DT_S = 1e-9


@dataclass
class PieceResult:
    y_out: np.ndarray      # states at the requested sample times before the end/event
    n_out: int
    t_end: float
    y_end: np.ndarray
    event: str | None
    steps: int
    rhs_calls: int


def _crossed(a: np.ndarray, b: np.ndarray, direction: int) -> np.ndarray:
    # strict on the far side, so a function that starts exactly at zero and moves across
    # (a breakaway located exactly at its threshold) still fires
    rising = (a <= 0) & (b > 0)
    falling = (a >= 0) & (b < 0)
    if direction > 0:
        return rising
    if direction < 0:
        return falling
    return rising | falling


def integrate_piece(rhs, t0: float, t1: float, y0, events, t_samples: np.ndarray, *,
                    rtol: float, atol: np.ndarray, max_step: float,
                    check_dt_s: float = 1e-3, first_chunk_s: float = 0.05,
                    next_chunk=None) -> PieceResult:
    """Integrate dy/dt = rhs(t, y) from t0 to t1, or to the first event, with LSODA.

    events: list of (name, g, direction) with g(Y) vectorized over rows of states; an event
    fires where g changes sign in `direction` (+1 rising, -1 falling, 0 either).
    t_samples: the sample times in [t0, t1] to return. Returns the samples before the event
    (or all, through t1), the state at the end or at the event, and solver counts.
    The piece is integrated in chunks that double in length from `first_chunk_s`, or last as
    long as `next_chunk(y)` predicts (when it returns a number), so little work is spent past an
    event: each LSODA restart costs some 30 right-hand-side calls, each second past an event
    several hundred. Raises ModelError if LSODA reports failure.
    """
    t_samples = np.asarray(t_samples, dtype=float)
    outs, steps, calls = [], 0, 0
    t, y, chunk = t0, np.asarray(y0, dtype=float), first_chunk_s
    while True:
        tc = t1 if t + 1.5 * chunk >= t1 else t + chunk
        last = tc >= t1
        sel = (t_samples >= t) & ((t_samples <= tc) if last else (t_samples < tc))
        res = _chunk(rhs, t, tc, y, events, t_samples[sel], rtol, atol, max_step, check_dt_s)
        steps, calls = steps + res.steps, calls + res.rhs_calls
        outs.append(res.y_out)
        if res.event is not None or last:
            y_out = np.concatenate(outs) if outs else np.empty((0, len(y)))
            return PieceResult(y_out, len(y_out), res.t_end, res.y_end, res.event, steps, calls)
        t, y = tc, res.y_end
        predicted = next_chunk(y) if next_chunk is not None else None
        chunk = predicted if predicted is not None else chunk * 2


def _chunk(rhs, t0, t1, y0, events, t_samples, rtol, atol, max_step, check_dt_s):
    n_check = max(1, int(np.ceil((t1 - t0) / check_dt_s)))
    grid = np.union1d(np.linspace(t0, t1, n_check + 1), t_samples)
    # LSODA refuses output times closer than its round-off: merge points within MIN_DT_S
    grid = grid[np.r_[True, np.diff(grid) > MIN_DT_S]]
    Y, steps, calls = _odeint(rhs, y0, grid, rtol, atol, max_step)
    hit_row = None
    for name, g, direction in events:
        gv = g(Y)
        idx = np.flatnonzero(_crossed(gv[:-1], gv[1:], direction))
        if idx.size and (hit_row is None or idx[0] < hit_row):
            hit_row, hit_name, hit_g, hit_dir = int(idx[0]), name, g, direction
    if hit_row is None:
        keep = _rows(grid, t_samples)
        return PieceResult(Y[keep], t_samples.size, t1, Y[-1].copy(), None, steps, calls)
    # locate the crossing between grid[hit_row] and grid[hit_row + 1] by secant steps
    ta, ya = grid[hit_row], Y[hit_row]
    lo, hi = ta, grid[hit_row + 1]
    glo, ghi = float(hit_g(Y[hit_row:hit_row + 1])[0]), float(hit_g(Y[hit_row + 1:hit_row + 2])[0])
    t_e, y_e = hi, Y[hit_row + 1]
    for _ in range(30):
        t_try = lo - glo * (hi - lo) / (ghi - glo) if ghi != glo else 0.5 * (lo + hi)
        t_try = min(max(t_try, lo + 1e-3 * (hi - lo)), hi - 1e-3 * (hi - lo))
        if t_try - ta <= MIN_DT_S:
            t_e, y_e = lo if lo > ta else ta, ya if lo <= ta else y_e
            break
        Yt, s, c = _odeint(rhs, ya, np.array([ta, t_try]), rtol, atol, max_step)
        steps, calls = steps + s, calls + c
        gt = float(hit_g(Yt[1:2])[0])
        if _crossed(np.array([glo]), np.array([gt]), hit_dir)[0]:
            hi, ghi, t_e, y_e = t_try, gt, t_try, Yt[1]
        else:
            lo, glo = t_try, gt
        if hi - lo < 1e-9:
            break
    n_out = int(np.searchsorted(t_samples, t_e, side="left"))
    keep = _rows(grid, t_samples[:n_out])
    return PieceResult(Y[keep], n_out, float(t_e), np.array(y_e, dtype=float), hit_name,
                       steps, calls)


def _rows(grid: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Row of `grid` for each time in `t` (each lies within MIN_DT_S of a grid point)."""
    i = np.clip(np.searchsorted(grid, t), 1, max(1, grid.size - 1))
    if grid.size == 1:
        return np.zeros(t.size, dtype=int)
    return np.where(np.abs(grid[i - 1] - t) <= np.abs(grid[i] - t), i - 1, i)


def _odeint(rhs, y0, times, rtol, atol, max_step):
    # imported here: only solver lsoda needs scipy.integrate (0.2-0.3 s of every simulate,
    # emulate and validate process otherwise; the default dopri5 never calls this)
    from scipy.integrate import odeint

    Y, info = odeint(rhs, y0, times, tfirst=True, rtol=rtol, atol=atol, hmax=max_step,
                     mxstep=100000, full_output=True)
    if info["message"] != "Integration successful.":
        raise ModelError(f"LSODA failed between t = {times[0]:.6g} s and {times[-1]:.6g} s: "
                         f"{info['message']}")
    steps = int(info["nst"][-1]) if len(info["nst"]) else 0
    calls = int(info["nfe"][-1]) if len(info["nfe"]) else 0
    return Y, steps, calls
