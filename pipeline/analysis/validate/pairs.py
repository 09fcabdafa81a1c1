"""The per-run work of a model variant: each experiment run against its partner (a simulated
run, or simulated on demand), through a memo and a mapper; then the step fits and knees of
both sides."""
from __future__ import annotations

import dataclasses
import functools
import math
from collections import OrderedDict
from dataclasses import dataclass

import pandas as pd

from pipeline.analysis.kinematics import KinematicsParams
from pipeline.analysis.knee import knee_table
from pipeline.analysis.stepfit import fit_step_run
from pipeline.analysis.validate.common import Run
from pipeline.analysis.validate.matching import model_for_run, scenario_key, sim_run, spec_for_run
from pipeline.analysis.validate.params import ValidateParams
from pipeline.analysis.validate.scalars import (compare_knees, compare_scalars, compare_steps,
                                                run_scalars)
from pipeline.analysis.validate.traces import compare_traces, trace_comparison
from pipeline.errors import AircapError
from pipeline.cache.memo import (Memo, active_memo, add_memo_counts, content_key, memo_counts,
                                 no_memo, worker_memo)
from pipeline.model.params import ModelParams
from pipeline.schema import SIM_SOURCE, is_synthetic


def steps_table(runs: list[Run], step_params) -> pd.DataFrame:
    """fit_step_run of every run, one row each; each through the active memo ("step_fit",
    keyed by the run's metadata, samples and the step parameters: a knee parameter does not
    refit the what-if sweeps; pipeline.cache.memo.memo_scope)."""
    memo = active_memo()
    return pd.DataFrame([memo("step_fit", (r.meta, r.samples, step_params),
                              lambda r=r: fit_step_run(r.meta, r.samples, step_params))
                         for r in runs])


def knees(steps: pd.DataFrame, fit, memo: Memo | None = None) -> pd.DataFrame:
    """knee_table of a step-fit table (an empty table with the key columns when empty), its
    curves through `memo` (default: the active memo)."""
    if steps.empty:
        return pd.DataFrame(columns=["p_s_gauge_pa", "status", "c_re", "knee_gauge_pa"])
    return knee_table(steps, fit.knee, fit.knee.seed, fit.kappa,
                      memo=active_memo() if memo is None else memo)


@dataclass(frozen=True)
class OnDemand:
    """A partner to simulate: the experiment run's scenario with model_for_run(model, meta)."""

    model: ModelParams


def _decimated(table: pd.DataFrame, max_points: int) -> pd.DataFrame:
    """Every k-th row, k = ceil(rows / max_points): what the trace plots keep (idempotent)."""
    step = max(1, math.ceil(len(table) / max_points))
    return table.iloc[::step].reset_index(drop=True) if step > 1 else table


def _pair_results(e_meta: dict, e_samples: pd.DataFrame, s_meta: dict, s_samples: pd.DataFrame,
                  *, drop_fraction: float, kin: KinematicsParams, step_params,
                  trace_max_points: int) -> dict:
    rows, table = trace_comparison(e_meta, e_samples, s_samples, kin)
    out = {"partner_meta": dict(s_meta), "rows": rows,
           "table": _decimated(table, trace_max_points), "scalars": None, "fits": None}
    del table
    if scenario_key(e_meta)["experiment"] == "cyclic":
        out["scalars"] = (run_scalars(e_meta, e_samples, kin, drop_fraction),
                          run_scalars(s_meta, s_samples, kin, drop_fraction))
    else:
        out["fits"] = (fit_step_run(e_meta, e_samples, step_params),
                       fit_step_run(s_meta, s_samples, step_params))
    return out


_ON_DEMAND: OrderedDict = OrderedDict()      # this process's last on-demand simulations
ON_DEMAND_KEEP = 4


def simulated_on_demand(model: ModelParams, spec) -> tuple[dict, pd.DataFrame]:
    """sim_run(model, spec), shared by the runs whose specs differ only in their name: a night
    of one scenario (the same command timing and window) is simulated once per process, not
    once per run. The metadata names this run's partner; the samples are the same table."""
    key = content_key("on demand", model, dataclasses.replace(spec, run_id=""))
    hit = _ON_DEMAND.get(key)
    if hit is None:
        hit = sim_run(model, spec)           # a failure names this run, and is not kept
        _ON_DEMAND[key] = hit
        while len(_ON_DEMAND) > ON_DEMAND_KEEP:
            _ON_DEMAND.popitem(last=False)
    else:
        _ON_DEMAND.move_to_end(key)
    meta, samples = hit
    return {**meta, "run_id": spec.run_id}, samples


def pair_work(task: tuple, *, drop_fraction: float, kin: KinematicsParams, step_params,
              trace_max_points: int, max_duration_s: float, memo: Memo) -> dict:
    """The per-run work of one experiment run and its partner (a run, or OnDemand: simulated
    here from the experiment's spec): trace comparison (with the aligned traces decimated as
    the plots use them), cyclic-run scalars or step fits.

    task = (experiment run, partner). A top-level function of picklable arguments, so that
    compare_variant can hand pairs to worker processes. Through `memo` as one entry per pair,
    keyed by the experiment run's content and the partner's: its content, or for OnDemand the
    model and spec it is simulated from, so that a known pair costs no simulation and the
    cache holds no samples (only results: rows, scalars, fits, a decimated table). Both runs
    are compared over their first max_duration_s only (Run.head, schema.first_seconds; a
    stored run reads only that part): an on-demand partner
    is simulated for that window, not for the whole of a long run. Returns
    {"partner_meta", "rows", "table", "scalars": (exp, sim) or None, "fits": (exp row, sim row)
    or None, "error": None or the AircapError text, "memo": (hits, misses) of this pair}."""
    e, partner = task
    # a memo that counts is copied, so that the counts of this pair come back (also from a
    # worker process) and the caller adds them up
    memo = worker_memo(memo)
    try:
        e_samples = e.head(max_duration_s)   # read once here, only the window
        de = content_key(e.meta, e_samples)
        if isinstance(partner, OnDemand):
            model = model_for_run(partner.model, e.meta)
            spec = spec_for_run(e.meta, e_samples)
            ds = content_key("simulated on demand", model, spec)

            def partner_data():
                return simulated_on_demand(model, spec)
        else:
            s_samples = partner.head(max_duration_s)
            ds = content_key(partner.meta, s_samples)

            def partner_data():
                return partner.meta, s_samples
        params = (drop_fraction, kin, step_params, trace_max_points)

        def compute():
            s_meta, s_samples = partner_data()
            return _pair_results(e.meta, e_samples, s_meta, s_samples, drop_fraction=drop_fraction,
                                 kin=kin, step_params=step_params,
                                 trace_max_points=trace_max_points)
        out = dict(memo("pair", (de, ds, params), compute))
        out["error"] = None
    except AircapError as exc:
        out = {"error": str(exc)}
    out["memo"] = memo_counts(memo)
    return out


def compare_variant(exps: list, partners, *, params: ValidateParams,
                    kin: KinematicsParams, fit, variant: str, memo: Memo = no_memo,
                    keep_aligned=None, mapper=map) -> dict:
    """All comparisons of experiment runs `exps` against their simulated partners.

    partners: a list, same order as exps, of runs or OnDemand (simulate the experiment's
    scenario with that model); a partner that cannot be simulated (AircapError) puts its run
    in "skipped". The per-run work (pair_work) goes through `mapper` (map, or a process pool's
    map: the pairs are independent), and each pair is let go after its results are taken, so
    memory holds about one pair per worker: the aligned trace tables, decimated to at most
    params.trace_max_points rows as the plots use them, are kept only for run ids in
    `keep_aligned` (None: all). fit: FitParams of pipeline.analysis.fitparams (step fits and knee).
    memo: caches the per-run work (pipeline.cache.memo).
    Returns {"traces": rows, "scalars": rows, "steps": rows, "knees": rows, "exp_steps":
    DataFrame, "sim_steps": DataFrame, "exp_knee": DataFrame, "sim_knee": DataFrame,
    "aligned": {run_id: DataFrame}, "exp_scalars": {run_id: dict}, "sim_scalars": {run_id:
    dict}, "used": experiment runs compared, "skipped": [{run_id, reason}],
    "partner_meta": {run_id: metadata of its partner}}."""
    work = functools.partial(pair_work, drop_fraction=params.speed_drop_fraction, kin=kin,
                             step_params=fit.step, trace_max_points=params.trace_max_points,
                             max_duration_s=params.compare_max_duration_s,
                             memo=memo)
    traces, scalars, aligned, es, ss, used, skipped = [], [], {}, {}, {}, [], []
    step_e, step_s, partner_meta = [], [], {}
    for e, res in zip(exps, mapper(work, zip(exps, partners))):
        add_memo_counts(memo, res["memo"])
        rid = e.meta.get("run_id", "")
        if res["error"] is not None:
            skipped.append({"run_id": rid, "reason": res["error"]})
            continue
        used.append(e)
        sm = res["partner_meta"]
        partner_meta[rid] = sm
        key = scenario_key(e.meta)
        rows = [dict(r) for r in res["rows"]]
        for r in rows:
            r["run_id"] = rid
            r["sim_run_id"] = sm.get("run_id", "")
        traces += compare_traces(rows, key, params, variant, is_synthetic(e.meta))
        if keep_aligned is None or rid in keep_aligned:
            aligned[rid] = res["table"]
        if res["scalars"] is not None:
            a, b = (dict(x) for x in res["scalars"])
            es[a["run_id"]], ss[a["run_id"]] = a, b
            for row in compare_scalars(a, b, params, variant):
                row["run_id"] = a["run_id"]
                scalars.append(row)
        if res["fits"] is not None:
            step_e.append(dict(res["fits"][0]))
            step_s.append(dict(res["fits"][1]))
    exp_steps, sim_steps = pd.DataFrame(step_e), pd.DataFrame(step_s)
    if len(sim_steps):
        sim_steps["source"] = SIM_SOURCE       # one curve per side, whatever the partner run
        # the partner of each experiment run stands for that run's rig
        sim_steps["rig_id"] = exp_steps["rig_id"].to_numpy() if "rig_id" in exp_steps else variant
    steps = compare_steps(exp_steps, sim_steps, params, variant) if len(exp_steps) else []
    exp_knee, sim_knee = knees(exp_steps, fit, memo), knees(sim_steps, fit, memo)
    knee_rows = compare_knees(exp_knee, sim_knee, params, variant) if len(exp_knee) else []
    return {"traces": traces, "scalars": scalars, "steps": steps, "knees": knee_rows,
            "exp_steps": exp_steps, "sim_steps": sim_steps, "exp_knee": exp_knee,
            "sim_knee": sim_knee, "aligned": aligned, "exp_scalars": es, "sim_scalars": ss,
            "used": used, "skipped": skipped, "partner_meta": partner_meta}


