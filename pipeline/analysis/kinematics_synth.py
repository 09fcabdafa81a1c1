"""Analytic synthetic runs with known truth, for the kinematics tests and benchmarks.

A square-wave command drives strokes between the end stops x = 0 and x = stroke_m. Each stroke
starts `delay_s` after its command edge with zero acceleration, approaches its cruise speed
as v = V (1 - (1 + s/tau) exp(-s/tau)) and stops dead at the end stop (a hard impact: the
velocity drops to zero within one sample). Optional stick phases slow the piston to rest with
a cosine ramp, hold it, and let it go again; optional stalls stop the piston for good.
Velocity is built on a grid 10x finer than the sample grid and integrated (trapezoid), so
x_m and v_m_s are consistent to well below the sensor noise. Like PyNumDiff's simulators,
the truth is returned beside the noisy measurement.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

RIG_NOISE_M = 2.0e-4                  # potentiometer noise, rms
RIG_QUANTUM_M = 0.35 / 6000.0         # 1/6000 analog module over 0.35 m


@dataclass(frozen=True)
class Stick:
    """A stick phase in stroke `stroke` (0-based), starting when the piston reaches
    `at_fraction` of the stroke length: decelerate over `ramp_s`, rest `hold_s`, re-accelerate
    over `ramp_s`. hold_s = inf makes it a stall (the piston stays until the next edge)."""

    stroke: int
    at_fraction: float
    hold_s: float
    ramp_s: float = 0.01


@dataclass(frozen=True)
class SynthRun:
    t_s: np.ndarray
    x_m: np.ndarray            # truth
    v_m_s: np.ndarray          # truth
    valve: np.ndarray          # int8 command
    stuck: np.ndarray          # truth: piston at rest inside a stick or stall phase (mid-stroke)
    stroke_m: float
    edges_s: tuple[float, ...]
    full: tuple[bool, ...]     # per stroke: reached the end stop
    sticks: tuple[tuple[float, float], ...] = field(default=())  # (start, end) of holds, s


def synthetic_run(sample_rate_hz: float, *, period_s: float = 3.0, n_strokes: int = 6,
                  stroke_m: float = 0.35, v_extend_m_s: float = 0.34,
                  v_retract_m_s: float = 0.30, tau_s: float = 0.03, delay_s: float = 0.05,
                  t_first_edge_s: float = 0.2, sticks: tuple[Stick, ...] = (),
                  wobble: float = 0.05) -> SynthRun:
    """A cyclic run of `n_strokes` strokes (extend first) sampled at `sample_rate_hz`.

    `wobble` adds a slow relative speed modulation (1 + wobble sin) during cruise so that the
    mid-stroke velocity is not constant. Returns the noise-free truth (see SynthRun).
    """
    sub = 10
    fs_fine = sample_rate_hz * sub
    t_end = t_first_edge_s + n_strokes * period_s / 2.0
    n_fine = int(round(t_end * fs_fine)) + 1
    tf = np.arange(n_fine) / fs_fine
    v = np.zeros(n_fine)
    x = np.zeros(n_fine)
    stuck = np.zeros(n_fine, dtype=bool)
    valve = np.zeros(n_fine, dtype=np.int8)
    edges = tuple(t_first_edge_s + k * period_s / 2.0 for k in range(n_strokes))
    full = []
    holds = []
    pos = 0.0
    for k, te in enumerate(edges):
        direction = 1 if k % 2 == 0 else -1
        i0 = int(round(te * fs_fine))
        i1 = int(round((te + period_s / 2.0) * fs_fine)) if k + 1 < n_strokes else n_fine
        valve[i0:i1] = 1 if direction > 0 else 0
        s = tf[i0:i1] - te - delay_s
        V = v_extend_m_s if direction > 0 else v_retract_m_s
        u = np.where(s > 0, V * (1 - (1 + s / tau_s) * np.exp(-np.maximum(s, 0) / tau_s)), 0.0)
        u *= 1 + wobble * np.sin(2 * np.pi * np.maximum(s, 0) / 0.7)
        target = stroke_m if direction > 0 else 0.0
        dip = np.ones_like(u)
        stuck_k = np.zeros(u.size, dtype=bool)
        for st in (st for st in sticks if st.stroke == k):
            travel = np.concatenate([[0.0], np.cumsum(0.5 * (u[1:] * dip[1:] + u[:-1] * dip[:-1])
                                                      / fs_fine)])
            j = int(np.searchsorted(travel, st.at_fraction * stroke_m))
            if j >= u.size:
                continue
            nr = max(1, int(round(st.ramp_s * fs_fine)))
            down = 0.5 * (1 + np.cos(np.pi * np.arange(1, nr + 1) / nr))
            nh = u.size if np.isinf(st.hold_s) else int(round(st.hold_s * fs_fine))
            jd = min(u.size, j + nr)
            dip[j:jd] *= down[: jd - j]
            jh = min(u.size, jd + nh)
            dip[jd:jh] = 0.0
            stuck_k[jd:jh] = True
            ju = min(u.size, jh + nr)
            dip[jh:ju] *= down[::-1][: ju - jh]
            holds.append((float(tf[min(i0 + jd, n_fine - 1)]), float(tf[min(i0 + jh, n_fine - 1)])))
        u = u * dip
        travel = np.concatenate([[0.0], np.cumsum(0.5 * (u[1:] + u[:-1]) / fs_fine)])
        remaining = abs(target - pos)
        hit = np.flatnonzero(travel >= remaining)
        seg_x = pos + direction * np.minimum(travel, remaining)
        seg_v = direction * u
        if hit.size:
            seg_v[hit[0]:] = 0.0
            full.append(True)
        else:
            full.append(False)
        x[i0:i1] = seg_x
        v[i0:i1] = seg_v
        stuck[i0:i1] = stuck_k & (np.abs(seg_v) == 0)
        pos = float(seg_x[-1])
    # before the first edge the piston rests at x = 0
    pick = np.arange(0, n_fine, sub)
    return SynthRun(t_s=tf[pick], x_m=x[pick], v_m_s=v[pick], valve=valve[pick],
                    stuck=stuck[pick], stroke_m=stroke_m, edges_s=edges, full=tuple(full),
                    sticks=tuple(holds))


def measure_position(x_m: np.ndarray, rng: np.random.Generator, noise_m: float = RIG_NOISE_M,
                     quantum_m: float = RIG_QUANTUM_M) -> np.ndarray:
    """The rig's position sensor: Gaussian noise (rms `noise_m`) then quantization (m)."""
    noisy = np.asarray(x_m, dtype=float) + rng.normal(0.0, noise_m, size=np.shape(x_m))
    return np.round(noisy / quantum_m) * quantum_m


def truth_events(t_s, x_m, v_m_s, edges, t_end_s: float, *, stroke_m: float,
                 params) -> list[tuple]:
    """Stick-slip and stall events of a run's *true* motion, by the analysis' own definition.

    t_s (s), x_m (m), v_m_s (m/s): the true trajectory (a simulator's exact velocity, not a
    derivative); edges: [(t_edge_s, valve)] command edges (valve 1 extends), each starting a
    stroke that lasts to the next edge or `t_end_s`; params: a StickSlipParams (threshold,
    hysteresis, minimum duration, band). Rows as stickslip.EVENT_COLUMNS (run_id empty).
    """
    from pipeline.analysis.stickslip import stroke_events   # analysis code, truth by it

    t = np.asarray(t_s, dtype=float)
    bounds = [float(te) for te, _ in edges] + [float(t_end_s)]
    rows: list[tuple] = []
    for k, (t_edge, u) in enumerate(edges):
        a = int(np.searchsorted(t, t_edge))
        b = int(np.searchsorted(t, bounds[k + 1]))
        rows += stroke_events(t, x_m, v_m_s, a, b, 1 if u == 1 else -1, stroke_m=stroke_m,
                              params=params, stroke=k)
    return rows


def match_events(truth: list[tuple[float, float]], found: list[tuple[float, float]]) -> int:
    """Number of one-to-one matches of (t_start_s, t_end_s) intervals that overlap in time.

    Both lists in time order; each found interval matches at most one truth interval (the
    first unmatched one it overlaps), so one long found event covering two truth events counts
    once.
    """
    used = [False] * len(found)
    n = 0
    for a0, a1 in truth:
        for j, (b0, b1) in enumerate(found):
            if not used[j] and min(a1, b1) > max(a0, b0):
                used[j] = True
                n += 1
                break
    return n
