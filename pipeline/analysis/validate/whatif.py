"""What-if predictions of the calibrated model: C_re for supplies and reservoir volumes that
were not measured."""
from __future__ import annotations

import math

import numpy as np

from pipeline.analysis.validate.common import Run
from pipeline.analysis.validate.matching import sim_run
from pipeline.analysis.validate.pairs import knees, steps_table
from pipeline.analysis.validate.params import WhatIfParams
from pipeline.model.params import ModelParams
from pipeline.model.scenarios import RunSpec
from pipeline.schema import PA_PER_BAR, SIM_SOURCE


def whatif_c_re(model: ModelParams, whatif: WhatIfParams, fit, *, measured_supply_gauge_pa:
                tuple[float, ...], measured_volume_m3: float) -> list[dict]:
    """C_re predicted by `model` for each (supply, effective reservoir volume) of the what-if
    grid, plus each grid supply at the measured volume and each grid volume at the measured
    supplies. Step sweep p_r0 = 0, step, ... below the supply; noise-free simulation; step fits
    and knee as the fit stage does them. Rows: p_s_gauge_pa, reservoir_volume_m3, c_re, c_re_lo,
    c_re_hi, knee_gauge_pa, status, reason, measured (whether both were measured)."""
    supplies = sorted(set(whatif.supply_gauge_pa) | set(measured_supply_gauge_pa))
    volumes = sorted(set(whatif.reservoir_volume_m3) | {measured_volume_m3})
    rows = []
    for ps in supplies:
        for vr in volumes:
            if ps not in whatif.supply_gauge_pa and vr not in whatif.reservoir_volume_m3:
                continue   # measured conditions: compared above, not predicted here
            m = model.replace(Vr_m3=max(vr - model.hose_volume_r_m3, 1e-9)) \
                if vr > model.hose_volume_r_m3 else model.replace(Vr_m3=vr, hose_volume_r_m3=0.0)
            levels = np.arange(0.0, ps, whatif.p_r0_step_gauge_pa)
            runs = []
            for pr0 in levels:
                spec = RunSpec(run_id=f"whatif_ps{ps / PA_PER_BAR:g}_v{vr * 1e3:g}L_pr{pr0 / PA_PER_BAR:g}",
                               scenario="whatif", experiment="step", exhaust="reservoir",
                               supply_gauge_pa=float(ps), reservoir_initial_gauge_pa=float(pr0),
                               t_end_s=whatif.t_end_s, sample_rate_hz=whatif.sample_rate_hz)
                meta, samples = sim_run(m, spec)
                runs.append(Run(meta, samples))
            steps = steps_table(runs, fit.step)
            steps["source"] = SIM_SOURCE
            steps["rig_id"] = "whatif"
            k = knees(steps, fit)
            r = k.iloc[0].to_dict() if len(k) else {"status": "no_data", "reason": "no runs"}
            rows.append({"p_s_gauge_pa": float(ps), "reservoir_volume_m3": float(vr),
                         "c_re": r.get("c_re", math.nan), "c_re_lo": r.get("c_re_lo", math.nan),
                         "c_re_hi": r.get("c_re_hi", math.nan),
                         "knee_gauge_pa": r.get("knee_gauge_pa", math.nan),
                         "status": r.get("status"), "reason": r.get("reason", ""),
                         "n_levels": int(levels.size), "model": model.name})
    return rows


