"""Air balance of a capture run: the air the reservoir captured per cycle against an
isothermal estimate of the air supplied, as a *check* with a tolerance, not a result.

The captured mass comes from aircap kinematics (strokes.csv `m_captured_kg`: V_r dp_r/(R T)).
The supplied mass is estimated from the driving chamber: p V / (R T) at the stroke's end
minus at its start, V the swept volume (piston area from the bore; dead volumes and the rod
neglected, no supply flow is logged). That estimate is biased low (the dead volume is
filled too), so captured / supplied can exceed 1 without air from nowhere: the check says
whether the ratio lies within [1 - tol, 1 + tol]; no share above 100 % is a finding.

Units: pressures Pa absolute, volumes m^3, masses kg, R J/(kg K), T K.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd


def supplied_mass_kg(x_m: np.ndarray, p_drive_pa: np.ndarray, i_start: int, i_end: int,
                     direction: str, bore_m: float, stroke_m: float, R: float,
                     T: float) -> float:
    """Isothermal estimate of the air supplied in one stroke (kg): the driving chamber's gas
    content p V / (R T) at the stroke's end minus at its start, V = A x (extend, chamber A)
    or A (stroke - x) (retract, chamber B); NaN when bore or stroke are unknown."""
    if not (math.isfinite(bore_m) and math.isfinite(stroke_m)) or i_end <= i_start:
        return math.nan
    area = math.pi * bore_m ** 2 / 4
    i_end = min(i_end, len(x_m) - 1)

    def vol(i):
        return area * x_m[i] if direction == "extend" else area * (stroke_m - x_m[i])
    return float((p_drive_pa[i_end] * vol(i_end) - p_drive_pa[i_start] * vol(i_start))
                 / (R * T))


@dataclass(frozen=True)
class CycleBalance:
    cycle: int                 # 1-based
    strokes: tuple[int, ...]
    captured_kg: float
    supplied_kg: float
    ratio: float               # captured / supplied (NaN when not estimable)
    stalled: bool
    p_r_end_pa: float          # absolute


def cycle_balance(strokes: pd.DataFrame, x_m: np.ndarray, p_a_pa: np.ndarray,
                  p_b_pa: np.ndarray, bore_m: float, stroke_m: float, R: float,
                  T: float) -> list[CycleBalance]:
    """Per cycle (two strokes: stroke // 2) of one run: captured and supplied air."""
    out = []
    for cyc, g in strokes.groupby(strokes["stroke"] // 2, sort=True):
        cap = pd.to_numeric(g["m_captured_kg"], errors="coerce").sum(min_count=1)
        sup = sum(supplied_mass_kg(x_m, p_a_pa if r.direction == "extend" else p_b_pa,
                                   int(r.i_start), int(r.i_end), r.direction, bore_m,
                                   stroke_m, R, T) for r in g.itertuples())
        ratio = float(cap / sup) if np.isfinite(cap) and np.isfinite(sup) and sup > 0 \
            else math.nan
        p_end = pd.to_numeric(g["p_r_end_pa"], errors="coerce").iloc[-1]
        out.append(CycleBalance(int(cyc) + 1, tuple(int(s) for s in g["stroke"]), float(cap),
                                float(sup), ratio, bool(g["stalled"].astype(bool).any()),
                                float(p_end)))
    return out


def balance_check(cycles: list[CycleBalance], tolerance_rel: float) -> dict:
    """The mass balance over the unstalled cycles as a check: the mean captured / supplied
    ratio, and whether it lies within 1 ± tolerance_rel (the supplied-air estimate's bias)."""
    r = [c.ratio for c in cycles if not c.stalled and math.isfinite(c.ratio)]
    if not r:
        return {"n_cycles": 0, "ratio": math.nan, "passed": None,
                "tolerance_rel": tolerance_rel}
    mean = float(np.mean(r))
    return {"n_cycles": len(r), "ratio": mean, "passed": abs(mean - 1.0) <= tolerance_rel,
            "tolerance_rel": tolerance_rel,
            "captured_kg": float(np.mean([c.captured_kg for c in cycles
                                          if not c.stalled and math.isfinite(c.ratio)]))}
