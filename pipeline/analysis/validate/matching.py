"""Matching experiment runs with simulated runs of the same scenario, and what an on-demand
simulation of an experiment run's scenario needs (its RunSpec and model)."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from pipeline.analysis.validate.common import Run, finite
from pipeline.analysis.validate.params import ValidateParams
from pipeline.errors import AnalysisError
from pipeline.model.params import ModelParams
from pipeline.model.scenarios import RunSpec
from pipeline.model.simulate import simulate
from pipeline.schema import PA_PER_BAR, is_synthetic, meta_float

def scenario_key(meta: dict) -> dict:
    """The scenario of a run: experiment, exhaust, supply (gauge Pa), p_r0 (gauge Pa; 0 for
    exhaust=atmosphere), reservoir volume (m^3, NaN for atmosphere). Raises AnalysisError."""
    exhaust = str(meta.get("exhaust", ""))
    return {
        "experiment": str(meta.get("experiment", "")), "exhaust": exhaust,
        "supply_gauge_pa": meta_float(meta, "supply_gauge_pa"),
        "p_r0_gauge_pa": 0.0 if exhaust == "atmosphere" else meta_float(meta, "reservoir_initial_gauge_pa", 0.0),
        "reservoir_volume_m3": math.nan if exhaust == "atmosphere" else meta_float(meta, "reservoir_volume_m3"),
    }


def same_scenario(a: dict, b: dict, params: ValidateParams) -> bool:
    """Whether two scenario keys match within the tolerances of `params`."""
    if a["experiment"] != b["experiment"] or a["exhaust"] != b["exhaust"]:
        return False
    for k in ("supply_gauge_pa", "p_r0_gauge_pa"):
        if not (finite(a[k]) and finite(b[k])) or abs(a[k] - b[k]) > params.match_pressure_pa:
            return False
    va, vb = a["reservoir_volume_m3"], b["reservoir_volume_m3"]
    if a["exhaust"] == "reservoir":
        if not (finite(va) and finite(vb)) or abs(va - vb) > params.match_volume_rel * abs(va):
            return False
    return True


def match_runs(experiments: list[dict], simulated: list[dict], params: ValidateParams,
               model_set: str | None = None) -> list[dict]:
    """Pair each experiment run's metadata with a simulated run of the same scenario.

    simulated: metadata of source=sim runs; only those of parameter set `model_set` (default
    params.model_set) count. Returns one dict per experiment run: run_id, key, sim_run_id (None
    when no simulated run matches: the caller simulates on demand), synthetic.
    """
    model_set = model_set or params.model_set
    pool = [(m, scenario_key(m)) for m in simulated
            if m.get("model_parameter_set", "") == model_set]
    out = []
    for meta in experiments:
        key = scenario_key(meta)
        hit = next((m for m, k in pool if same_scenario(key, k, params)), None)
        out.append({"run_id": meta.get("run_id", ""), "key": key,
                    "sim_run_id": hit.get("run_id") if hit else None,
                    "synthetic": is_synthetic(meta)})
    return out


def command_edges(t_s, valve) -> np.ndarray:
    """Times (s) of every change of the logged valve command (the sample where it changed)."""
    v = np.asarray(valve)
    idx = np.flatnonzero(v[1:] != v[:-1]) + 1
    return np.asarray(t_s, float)[idx]


def spec_for_run(meta: dict, samples: pd.DataFrame, *, sample_rate_hz: float | None = None) -> RunSpec:
    """The RunSpec that simulates the scenario of an experiment run (for on-demand simulation).

    Command timing from the logged valve column (first edge, and for cyclic runs the period as
    twice the median edge spacing); duration from the run's time span. Raises AnalysisError for
    a run without command edges or missing metadata.
    """
    key = scenario_key(meta)
    t = samples["t_s"].to_numpy(float)
    edges = command_edges(t, samples["valve"].to_numpy())
    if edges.size == 0:
        raise AnalysisError(f"run {meta.get('run_id', '?')}: column valve never changes; "
                            f"no command edge to simulate")
    if not finite(key["supply_gauge_pa"]):
        raise AnalysisError(f"run {meta.get('run_id', '?')}: metadata supply_gauge_pa missing")
    period = 2.0 * float(np.median(np.diff(edges))) if edges.size > 1 else meta_float(meta, "period_s", 6.0)
    fs = sample_rate_hz or meta_float(meta, "sample_rate_hz", 0.0) or 1.0 / float(np.median(np.diff(t)))
    return RunSpec(run_id=f"ondemand_{meta.get('run_id', '')}", scenario=str(meta.get("scenario", "")),
                   experiment=key["experiment"], exhaust=key["exhaust"],
                   supply_gauge_pa=key["supply_gauge_pa"],
                   reservoir_initial_gauge_pa=key["p_r0_gauge_pa"],
                   t_end_s=float(t[-1]), period_s=period if period > 0 else 6.0,
                   t_first_edge_s=float(edges[0]), sample_rate_hz=float(fs))


def model_for_run(model: ModelParams, meta: dict) -> ModelParams:
    """`model` with the run's reservoir volume (effective, hoses included) and stroke, so an
    on-demand simulation matches the run's rig. Raises ParamsError for impossible values."""
    changes = {}
    v = meta_float(meta, "reservoir_volume_m3")
    if meta.get("exhaust") == "reservoir" and finite(v) and abs(v - model.reservoir_volume_m3) > 1e-12:
        changes["Vr_m3"] = v - model.hose_volume_r_m3 if v > model.hose_volume_r_m3 else v
        if v <= model.hose_volume_r_m3:
            changes["hose_volume_r_m3"] = 0.0
    s = meta_float(meta, "stroke_m")
    if finite(s) and abs(s - model.stroke_m) > 1e-12:
        changes["stroke_m"] = s
    return model.replace(**changes) if changes else model


def sim_run(model: ModelParams, spec: RunSpec, *, sample_rate_hz: float | None = None):
    """Simulate and return (meta, samples) in the normalized layout of an ingested run, with
    metadata on_demand=true. Raises ModelError if the integration fails."""
    sim = simulate(model, spec, sample_rate_hz=sample_rate_hz)
    meta = dict(sim.meta)
    meta["on_demand"] = "true"
    samples = pd.DataFrame({"t_s": sim.t_s, "x_m": sim.x_m, "p_a_pa": sim.p_a_pa,
                            "p_b_pa": sim.p_b_pa, "p_r_pa": sim.p_r_pa, "p_s_pa": sim.p_s_pa,
                            "valve": sim.valve.astype(np.int8)})
    return meta, samples



def longest(runs: list[Run]) -> list[Run]:
    """One run per scenario key: the longest in time (a truncated copy drops out)."""
    best: dict = {}
    for r in runs:
        k = tuple(str(v) for v in scenario_key(r.meta).values())
        span = r.span_s()       # a stored run answers from its file's footer
        if k not in best or span > best[k][1]:
            best[k] = (r, span)
    return [r for r, _ in best.values()]


def scenario_label(key: dict) -> str:
    """Short text of a scenario key, e.g. "step-reservoir ps5bar pr01.5bar"."""
    s = f"{key['experiment']}-{key['exhaust']} ps{key['supply_gauge_pa'] / PA_PER_BAR:g}bar"
    if key["exhaust"] == "reservoir" and key["experiment"] == "step":
        s += f" pr0{key['p_r0_gauge_pa'] / PA_PER_BAR:g}bar"
    return s
