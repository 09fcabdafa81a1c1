"""Per-stroke truth of a simulated run (from the model's exact velocity, not a derivative).

Used by the model's own tests, by validation (issue 6) and as the reference against which the
kinematics estimates are checked.
"""
from __future__ import annotations

import numpy as np
import pandas as pd


def truth_strokes(sim, *, full_fraction: float = 0.9) -> pd.DataFrame:
    """One row per commanded stroke (between command edges) of a SimResult.

    Columns: stroke, direction (+1 extend, -1 retract), t_start_s, t_end_s, travel_m, full
    (travel >= full_fraction * stroke), peak_v_m_s (|v| max), t_peak_s, p_r_start_pa,
    p_r_end_pa, p_r_at_peak_pa (absolute; NaN without reservoir). Empty before the first edge.
    """
    edges = sim.spec.command_edges()
    bounds = [t for t, _ in edges] + [sim.spec.t_end_s]
    stroke_m = sim.model.stroke_m
    rows = []
    for i, (t_edge, u) in enumerate(edges):
        sel = (sim.t_s >= t_edge) & (sim.t_s < bounds[i + 1])
        if sel.sum() < 2:
            continue
        idx = np.flatnonzero(sel)
        x, v = sim.x_m[idx], sim.v_m_s[idx]
        k = int(np.argmax(np.abs(v)))
        direction = 1 if u == 1 else -1
        travel = float(direction * (x[-1] - x[0]))
        rows.append({
            "stroke": i, "direction": direction, "t_start_s": float(t_edge),
            "t_end_s": float(bounds[i + 1]), "travel_m": travel,
            "full": bool(travel >= full_fraction * stroke_m),
            "peak_v_m_s": float(abs(v[k])), "t_peak_s": float(sim.t_s[idx[k]]),
            "p_r_start_pa": float(sim.p_r_pa[idx[0]]), "p_r_end_pa": float(sim.p_r_pa[idx[-1]]),
            "p_r_at_peak_pa": float(sim.p_r_pa[idx[k]]),
        })
    return pd.DataFrame(rows)

