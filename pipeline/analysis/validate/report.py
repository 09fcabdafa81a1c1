"""Orchestration: the whole validation of one set of runs (matching, comparisons before and
after calibration, the paper table, the what-if table), its metrics and plot tables."""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pandas as pd

from pipeline.analysis.kinematics import KinematicsParams
from pipeline.analysis.validate.common import Run, clean, finite, records
from pipeline.analysis.validate.insample import (by_rig, calibration_selection,
                                                 calibration_task, calibration_work,
                                                 fold_record, loso_section,
                                                 loso_tasks, mark_in_sample, merge_results,
                                                 not_calibrated, split_counts, step_supplies)
from pipeline.analysis.validate.matching import (longest, match_runs, model_for_run,
                                                 scenario_key, sim_run, spec_for_run)
from pipeline.analysis.validate.pairs import OnDemand, compare_variant
from pipeline.analysis.validate.paper import (agreement_by_construction, levels_of,
                                              paper_summary, paper_table)
from pipeline.analysis.validate.params import ValidateParams
from pipeline.analysis.validate.scalars import run_scalars
from pipeline.analysis.validate.decision import (capture_stop_run, prediction_withheld_reason,
                                                 stop_pressure, whatif_table)
from pipeline.errors import AircapError
from pipeline.cache.memo import (Memo, add_memo_counts, memo_counts, memo_scope, no_memo,
                                 worker_memo)
from pipeline.model.params import ModelParams
from pipeline.schema import EXPERIMENT_SOURCES, PA_PER_BAR, SIM_SOURCE, is_synthetic, p_atm_pa

def _five_bar_cyclic(runs: list[Run], scalars: dict, exhaust: str) -> dict:
    for r in runs:
        k = scenario_key(r.meta)
        if k["experiment"] == "cyclic" and k["exhaust"] == exhaust and abs(k["supply_gauge_pa"] - 5e5) < 2e3:
            rid = r.meta.get("run_id", "")
            if rid in scalars:
                return scalars[rid]
    return {}


def _calibration_tasks(rigs: dict[str, list[Run]], start: ModelParams, vp: ValidateParams,
                       failed: dict | None = None) -> dict:
    """{("rig", rig): task} of each rig's calibration and {("loso", rig, supply): task} of the
    leave-one-supply-out folds, for the runs `rigs` (by_rig). A rig whose tasks cannot be
    built (AircapError: e.g. a run without a command edge) gets none, and with `failed` the
    reason goes into failed[("rig", rig)]; without `failed` the error is raised."""
    cp = vp.calibration
    tasks = {}
    for rig, rr in rigs.items():
        try:
            sel = calibration_selection(rr, cp, vp.match_pressure_pa)
            if sel:
                tasks[("rig", rig)] = calibration_task(start, sel, cp)
            tasks.update({("loso", *k): t for k, t in loso_tasks({rig: rr}, start, vp).items()})
        except AircapError as exc:
            if failed is None:
                raise
            failed[("rig", rig)] = str(exc)
    return tasks


def _skip_row(part: str, reason: str, *, run_id: str = "", rig_id: str = "",
              source: str = "") -> dict:
    """One row of validation.json "skipped": what could not be compared or calibrated, and why."""
    return {"run_id": run_id, "rig_id": rig_id, "source": source, "part": part,
            "reason": reason}


class _Alongside:
    """A mapper that puts `extra` tasks of `extra_fn` first into the next map it is given
    (one map: the workers take the long extra tasks and the short ones side by side); the
    extra results are kept for extra_results(). Results are those of fn and extra_fn."""

    def __init__(self, mapper, extra_fn, extra: list):
        self.mapper, self.extra_fn, self.extra = mapper, extra_fn, extra
        self._results = None

    def __call__(self, fn, tasks):
        tasks = list(tasks)
        calls = [(self.extra_fn, t) for t in self.extra] + [(fn, t) for t in tasks]
        results = self.mapper(_call, calls)
        self._results = [next(results) for _ in self.extra] if not tasks else None
        return self._rest(results)

    def _rest(self, results):
        if self._results is None:
            self._results = [next(results) for _ in self.extra]
        yield from results

    def extra_results(self) -> list:
        """The results of the extra tasks, in their order."""
        if self._results is None:
            self._results = [self.extra_fn(t) for t in self.extra]   # no map was given
        return self._results


def _call(call: tuple):
    fn, arg = call
    return fn(arg)


def table1_scalars(table1: ModelParams, spec, kin: KinematicsParams, drop_fraction: float,
                   memo: Memo = no_memo) -> dict:
    """run_scalars of the paper table's table1 cyclic run of `spec` through `memo`
    ("t1_scalars"), keyed by exactly what they read: the model, the scenario (they fix the
    simulated run, itself memo "sim_run"), the kinematics parameters and the speed-drop
    fraction. None of these is a night's data, so every later night (and a knee parameter's
    `dvc exp run`) reads the scalars instead of loading the run and differentiating it."""
    def compute() -> dict:
        meta, samples = memo("sim_run", (table1, spec), lambda: sim_run(table1, spec))
        return run_scalars(meta, samples, kin, drop_fraction)
    return memo("t1_scalars", (table1, spec, kin, drop_fraction), compute)


def _calibration_attempt(task: tuple, *, memo: Memo) -> dict:
    """calibration_work, with an analysis error returned (raised by the caller if it uses
    this result: a speculative calibration may be thrown away)."""
    try:
        return dict(calibration_work(task, memo=memo), error=None)
    except AircapError as exc:
        return {"result": None, "memo": ({}, {}), "error": exc}


def validation_report(runs: list[Run], *, vp: ValidateParams, kin: KinematicsParams, fit,
                      start: ModelParams, table1: ModelParams, table1_specs: dict,
                      reference: dict, memo: Memo = no_memo, mapper=map
                      ) -> tuple[dict, dict, dict]:
    """The whole validation of one set of runs: matching (simulating on demand), comparisons
    with `start` (the model_set, "before"), calibration, comparisons with the calibrated model
    ("after"), the paper table (with `table1` simulated for `table1_specs` = {"atmosphere":
    RunSpec, "reservoir": RunSpec}), the what-if table.

    fit: FitParams of pipeline.analysis.fitparams. Returns (validation dict, metrics dict, plot tables
    {file name: DataFrame}), JSON-safe (NaN -> None). Raises AnalysisError if the calibration
    has nothing to fit; runs that cannot be compared are listed in validation["skipped"].

    memo: where the per-run work (simulations, trace comparisons, scalars, step fits) and the
    calibration are cached by content (pipeline.cache.memo; default: nothing cached). mapper: how
    the independent per-run pairs are worked (map, or a process pool's map, for
    pipeline.stages.validate's `parallel:` block). The result is the same either way.
    """
    exps = [r for r in runs if r.meta.get("source") in EXPERIMENT_SOURCES]
    sims = [r for r in runs if r.meta.get("source") == SIM_SOURCE]
    by_id = {r.meta.get("run_id"): r for r in sims}
    matches = match_runs([r.meta for r in exps], [r.meta for r in sims], vp)
    # the aligned traces are kept for the plots only: the longest cyclic run per scenario
    plotted = {e.meta.get("run_id", "") for e in
               longest([e for e in exps if e.meta.get("experiment") == "cyclic"])}
    partners = [by_id[m["sim_run_id"]] if m["sim_run_id"] else OnDemand(start) for m in matches]
    # the calibrations need the runs the "before" comparison could use; that is every run
    # unless one is skipped, so they start now, in the same map as the before pairs (the long
    # fits beside the short pairs), and are used if no run was skipped
    cp = vp.calibration
    try:
        guess = _calibration_tasks(by_rig(exps), start, vp)
    except (AircapError, OSError):
        guess = None            # a run that cannot be read: the comparison says which
    if mapper is not map:
        # work for the workers: the knee's compiled code loaded before they are forked, not
        # once per worker for its first knee
        from pipeline.analysis.knee import load_knee_kernels
        load_knee_kernels()
    alongside = _Alongside(mapper, functools.partial(_calibration_attempt, memo=memo),
                           list(guess.values()) if guess else [])
    before = compare_variant(exps, partners, params=vp, kin=kin, fit=fit,
                             variant=vp.model_set, memo=memo, keep_aligned=plotted,
                             mapper=alongside)
    for e, m in zip(exps, matches):
        if m["sim_run_id"]:
            m["on_demand"] = False
        else:                                     # None: the simulation failed (skipped)
            pm = before["partner_meta"].get(e.meta.get("run_id", ""))
            m["on_demand"] = None if pm is None else True
            m["sim_run_id"] = None if pm is None else pm["run_id"]
    used = before["used"]
    meta_of = {e.meta.get("run_id", ""): e.meta for e in exps}

    def run_skips(rows: list[dict], part: str) -> list[dict]:
        return [_skip_row(part, s["reason"], run_id=s["run_id"],
                          rig_id=str(meta_of.get(s["run_id"], {}).get("rig_id", "")),
                          source=str(meta_of.get(s["run_id"], {}).get("source", "")))
                for s in rows]
    skipped = run_skips(before["skipped"], f"comparison with {vp.model_set}")

    for r in before["traces"] + before["scalars"] + before["steps"] + before["knees"]:
        r["in_sample"] = False                   # the uncalibrated model saw no run

    # calibration per rig (its selected runs, one per scenario) and the leave-one-supply-out
    # folds: started beside the before pairs (above) with every run; again here with the runs
    # used when the before comparison skipped one
    rigs = by_rig(used)
    sel = {rig: calibration_selection(rr, cp, vp.match_pressure_pa) for rig, rr in rigs.items()}
    failed: dict = {}       # task name -> why it has no result (a skipped row, not a stop)
    if guess is not None and len(used) == len(exps):
        names, results = list(guess), alongside.extra_results()
    else:
        tasks = _calibration_tasks(rigs, start, vp, failed)
        names = list(tasks)
        results = list(mapper(functools.partial(_calibration_attempt, memo=memo),
                              [tasks[n] for n in names]))
    fitted = {}
    for name, res in zip(names, results):
        add_memo_counts(memo, res["memo"])
        if res["error"] is not None:
            failed[name] = str(res["error"])
        else:
            fitted[name] = res["result"]
    for name, why in failed.items():
        rig = name[1]
        part = ("calibration" if name[0] == "rig" else
                f"leave one supply out, {name[2] / PA_PER_BAR:g} bar held out")
        src = sorted({str(e.meta.get("source", "")) for e in rigs.get(rig, [])})
        skipped.append(_skip_row(part, why, rig_id=rig, source=",".join(src)))
    cals = {k[1]: c for k, c in fitted.items() if k[0] == "rig"}
    lcal = {(k[1], k[2]): c for k, c in fitted.items() if k[0] == "loso"}
    for rig in rigs:
        if rig not in cals:
            # a night (or folder) without the runs calibration uses: validate against the
            # start model and say so, instead of failing the whole pipeline
            cals[rig] = not_calibrated(start, cp, failed[("rig", rig)] if ("rig", rig) in failed
                                       else "no experiment run of the kinds calibration "
                                            f"uses on rig {rig}")
    parts = []
    for rig, rr in rigs.items():
        res = compare_variant(rr, [OnDemand(cals[rig].model)] * len(rr), params=vp, kin=kin,
                              fit=fit, variant=cals[rig].model.name, memo=memo,
                              keep_aligned=plotted, mapper=mapper)
        ids = set(cals[rig].runs)
        knee_ps = {scenario_key(e.meta)["supply_gauge_pa"] for e in sel[rig]
                   if e.meta.get("run_id", "") in ids and e.meta.get("experiment") == "step"}
        mark_in_sample(res, ids, knee_ps, vp.match_pressure_pa, rig)
        parts.append(res)
    after = merge_results(parts) if parts else compare_variant(
        [], [], params=vp, kin=kin, fit=fit, variant=start.name, memo=memo, mapper=mapper)
    skipped += run_skips(after["skipped"], "comparison with the calibrated model")
    main_rig = max(rigs, key=lambda g: (len(cals[g].runs), len(rigs[g]), g)) if rigs else ""
    cal = cals[main_rig] if rigs else not_calibrated(start, cp, "no experiment run")

    # leave one supply out on the step sweeps: calibrate on the others, predict the held-out one
    folds = []
    for (rig, held), lc in lcal.items():
        test = [e for e in rigs[rig] if e.meta.get("experiment") == "step"
                and abs(scenario_key(e.meta)["supply_gauge_pa"] - held) <= vp.match_pressure_pa]
        res = compare_variant(test, [OnDemand(lc.model)] * len(test), params=vp, kin=kin,
                              fit=fit, variant=f"{lc.model.name} without {held / PA_PER_BAR:g} bar",
                              memo=memo, keep_aligned=set(), mapper=mapper)
        train = tuple(s for s in step_supplies(rigs[rig]) if s != held)
        folds.append(fold_record(rig, held, train, lc, res))
    loso = loso_section(folds)

    # the paper table: 5 bar cyclic runs of the start model, of table1 (on demand) and experiment
    t1 = {ex: table1_scalars(table1, table1_specs[ex], kin, vp.speed_drop_fraction, memo)
          for ex in ("atmosphere", "reservoir")}
    # the paper's experiment is one rig: the paper table uses the main rig's runs
    exp_long = longest([e for e in rigs.get(main_rig, []) if e.meta.get("experiment") == "cyclic"])
    sides = {"simulation": before["sim_scalars"], "calibrated": after["sim_scalars"],
             "experiment": before["exp_scalars"]}
    sides = {k: {ex: _five_bar_cyclic(exp_long, v, ex) for ex in ("atmosphere", "reservoir")}
             for k, v in sides.items()}
    sides["simulation_table1"] = t1
    synthetic = any(is_synthetic(e.meta) for e in used)

    def rig_knee(tab):
        return tab[tab["rig_id"] == main_rig] if tab is not None and len(tab) and \
            "rig_id" in tab else tab
    paper = paper_table(reference, sides=sides,
                        knees={"simulation": rig_knee(before["sim_knee"]),
                               "calibrated": rig_knee(after["sim_knee"]),
                               "experiment": rig_knee(before["exp_knee"])},
                        steps_levels={"experiment": levels_of(rig_knee(before["exp_steps"]))},
                        table1=table1, tolerances=vp.paper, sim_variant=vp.model_set,
                        exp_synthetic=synthetic)
    summary = paper_summary(paper)
    decision, whatif, dec_skips = decision_rows(rigs, cals, before, vp, kin, fit, table1_specs,
                                                memo, mapper)
    skipped += dec_skips

    def section(res: dict) -> dict:
        rows = res["traces"] + res["scalars"] + res["steps"] + res["knees"]
        split = split_counts(rows)
        return {"counts": split["out_of_sample"], "counts_in_sample": split["in_sample"],
                "counts_note": ("counts: out-of-sample rows only (the headline); "
                                "counts_in_sample: rows of runs the calibration was fitted to "
                                "(fit quality, not validation)"),
                "traces": res["traces"], "scalars": res["scalars"],
                "tau_c": res["steps"], "knee": res["knees"],
                "experiment_knee": records(res["exp_knee"], ["source", "p_s_gauge_pa", "status", "reason", "knee_gauge_pa", "c_re", "c_re_lo", "c_re_hi"]),
                "simulation_knee": records(res["sim_knee"], ["p_s_gauge_pa", "status", "reason", "knee_gauge_pa", "c_re", "c_re_lo", "c_re_hi"])}
    sec_before, sec_after = section(before), section(after)
    validation = {
        "synthetic": synthetic,
        "synthetic_note": ("experiment runs of source emulated are SYNTHETIC (simulator + sensor "
                           "noise), not measurements" if synthetic else ""),
        "model_variant_before": vp.model_set, "model_variant_after": cal.model.name,
        "matches": matches, "skipped": skipped,
        "comparisons": {"before": sec_before, "after": sec_after},
        "paper": {"rows": paper, "rig_id": main_rig,
                  "note": ("simulation claims judged against the uncalibrated model "
                           f"{vp.model_set}, experiment claims against the experiment (rig "
                           f"{main_rig}); inputs, definitions and duplicates listed, not counted; "
                           "the count is paper_summary")},
        "paper_summary": summary,
        "agreement_by_construction": agreement_by_construction(
            fit.knee.rise_fraction, fit.knee.slowdowns, vp.model_set, synthetic),
        "calibration": {**cal_summary(cal, main_rig), "static_over_coulomb": cp.static_over_coulomb,
                        "channels": list(cp.channels), "sample_rate_hz": cp.sample_rate_hz},
        "calibrations": {rig: cal_summary(c, rig) for rig, c in cals.items()},
        "leave_one_supply_out": loso,
        "decision": decision,
        "whatif": whatif,
    }
    metrics = _metrics(validation, before, after, cal)
    plots = _plots(before, after, used, vp, cal.model.name)
    plots.update(_decision_plots(validation))
    return clean(validation), clean(metrics), plots


def decision_work(task: tuple, *, memo: Memo = no_memo) -> dict:
    """One (rig, supply) of the decision through `memo`: part "run" the capture-stop run,
    part "whatif" the what-if rows with their intervals from the calibration's draws (the
    costlier part, its own task so that the workers share it). A top-level function for a
    process pool's map. Returns {"row", "whatif", "memo"}."""
    memo = worker_memo(memo)
    row, model, spec, cal, kin, fit, dp, soc, part = task
    row = dict(row)
    whatif: list = []
    error = None
    try:
        with memo_scope(memo):   # the what-if sweeps' step fits and knees (pairs.py)
            if part == "run" and finite(row["stop_gauge_pa"]):
                iv = (row["stop_lo_gauge_pa"], row["stop_hi_gauge_pa"])
                row.update(memo("capture_stop",
                                (model, spec, row["stop_gauge_pa"], iv, kin, dp),
                                lambda: capture_stop_run(model, spec, row["stop_gauge_pa"], kin,
                                                         dp, iv)))
            ps = row["p_s_gauge_pa"]
            if part == "whatif":
                key = (model, float(ps), dp, fit, row["rig_id"], cal.knobs, cal.estimates,
                       cal.draws, cal.start_model, soc)
                whatif = memo("whatif", key,
                              lambda: whatif_table(model, ps, dp, fit, row["rig_id"], cal,
                                                   static_over_coulomb=soc))
    except AircapError as exc:   # one rig and supply without this part: a skipped row
        error = str(exc)
    return {"row": row, "whatif": whatif, "error": error, "memo": memo_counts(memo)}


def withhold(whatif: list[dict], why: str) -> list[dict]:
    """What-if rows stamped `withheld` / `withheld_reason`; when `why` is not empty (the
    calibration cannot carry a prediction, decision.prediction_withheld_reason) they lose their
    C_re, its interval and the knee, as c_re_predicted does (issue 25: one rule)."""
    gone = {"c_re": None, "c_re_lo": None, "c_re_hi": None, "knee_gauge_pa": None} if why else {}
    return [dict(r, withheld=bool(why), withheld_reason=why, **gone) for r in whatif]


PREDICTED_KEYS = ("p_s_gauge_pa", "c_re", "c_re_lo", "c_re_hi", "draws", "draws_failed",
                  "interval_method", "interval_reason")


def decision_rows(rigs: dict, cals: dict, before: dict, vp: ValidateParams, kin, fit,
                  table1_specs: dict, memo: Memo, mapper=map
                  ) -> tuple[list[dict], list[dict], list[dict]]:
    """Per rig and supply pressure: where to stop capturing (knee, else the cyclic run's
    speed drop), the stored exergy share and the checks of a run stopped there (calibrated
    model of the rig), the what-if C_re table with intervals from the calibration's draws,
    and (at the supply of the calibration runs) C_re predicted with its interval: the
    what-if row as calibrated. Returns (rows, what-if rows, skipped rows: the parts that
    could not be worked, with their reasons)."""
    import functools

    exp_knee = before["exp_knee"]
    tasks, predict = [], []
    for rig, runs in rigs.items():
        res_runs = [e for e in runs if e.meta.get("exhaust") == "reservoir"]
        if not res_runs:
            continue
        cyclic = {}
        for e in longest([e for e in res_runs if e.meta.get("experiment") == "cyclic"]):
            rid = e.meta.get("run_id", "")
            if rid in before["exp_scalars"]:
                cyclic[scenario_key(e.meta)["supply_gauge_pa"]] = (e, before["exp_scalars"][rid])
        knee_rows = {} if exp_knee is None or not len(exp_knee) else {
            float(r["p_s_gauge_pa"]): r for r in exp_knee.to_dict("records")
            if str(r.get("rig_id", "")) == rig}
        cal = cals[rig]
        cal_supplies = {scenario_key(e.meta)["supply_gauge_pa"] for e in runs
                        if e.meta.get("run_id", "") in set(cal.runs)}
        model = model_for_run(cal.model, res_runs[0].meta)
        for ps in sorted(set(knee_rows) | set(cyclic)):
            cyc_run, cyc = cyclic.get(ps, (None, None))
            stop = stop_pressure(knee_rows.get(ps), cyc)
            if cyc_run is not None:
                # a long run repeats its cycles: its first compare_max_duration_s, as compared
                spec = spec_for_run(cyc_run.meta, cyc_run.head(vp.compare_max_duration_s))
            else:
                spec = dataclasses.replace(table1_specs["reservoir"], supply_gauge_pa=float(ps),
                                           run_id=f"decision_{rig}_ps{ps / PA_PER_BAR:g}")
            row = {"rig_id": rig, "p_s_gauge_pa": float(ps), "model": model.name,
                   "calibrated": bool(cal.runs), **stop,
                   "stop_gauge_bar": stop["stop_gauge_pa"] / PA_PER_BAR,
                   "stop_lo_gauge_bar": stop["stop_lo_gauge_pa"] / PA_PER_BAR,
                   "stop_hi_gauge_bar": stop["stop_hi_gauge_pa"] / PA_PER_BAR,
                   "stop_over_supply": stop["stop_gauge_pa"] / ps,
                   "experiment_c_re": float(knee_rows[ps]["c_re"]) if ps in knee_rows else math.nan,
                   "scenario": f"cyclic {spec.t_end_s:g} s, period {spec.period_s:g} s"}
            soc = vp.calibration.static_over_coulomb
            for part in ("run", "whatif"):
                tasks.append((row, model, spec, cal, kin, fit, vp.decision, soc, part))
            predict.append(bool(cal.runs) and any(abs(ps - c) <= vp.match_pressure_pa
                                                  for c in cal_supplies))
    out, whatif, skipped = [], [], []
    for task, res in zip(tasks, mapper(functools.partial(decision_work, memo=memo), tasks)):
        add_memo_counts(memo, res["memo"])
        if res["error"] is not None:
            src = sorted({str(e.meta.get("source", "")) for e in rigs.get(task[0]["rig_id"], [])})
            skipped.append(_skip_row(
                f"decision {task[-1]}, {task[0]['p_s_gauge_pa'] / PA_PER_BAR:g} bar",
                res["error"], rig_id=task[0]["rig_id"], source=",".join(src)))
        if task[-1] == "run":
            out.append(res["row"])
            continue
        # issue 25: what a calibration cannot carry is not published, in the what-if table
        # as in c_re_predicted (its as-calibrated row): one rule, one reason
        why = prediction_withheld_reason(task[3], task[6])
        whatif += withhold(res["whatif"], why)
        if predict[len(out) - 1]:
            here = next((r for r in res["whatif"] if r["as_calibrated"]), None)
            if here is not None:
                pred = {k: here.get(k) for k in PREDICTED_KEYS}
                if why:     # issue 25: not published from a calibration that cannot carry it
                    pred.update(c_re=None, c_re_lo=None, c_re_hi=None)
                pred.update(withheld=bool(why), withheld_reason=why)
                out[-1]["c_re_predicted"] = pred
    return out, whatif, skipped


def cal_summary(cal, rig: str) -> dict:
    return {**cal.summary(), "rig_id": rig,
            "effective_reservoir_volume_m3": cal.model.reservoir_volume_m3}


def _metrics(v: dict, before: dict, after: dict, cal) -> dict:
    def nrmse(res, exhaust):
        vals = [r["nrmse"] for r in res["traces"] if r["quantity"] == "x_m" and f"cyclic-{exhaust}" in r["scenario"]]
        return float(np.nanmax(vals)) if vals else math.nan
    m = {"synthetic": v["synthetic"],
         "counts_note": "before/after: out-of-sample rows only; after_in_sample: fit quality",
         "before": {**v["comparisons"]["before"]["counts"],
                    "x_nrmse_cyclic_reservoir": nrmse(before, "reservoir"),
                    "x_nrmse_cyclic_atmosphere": nrmse(before, "atmosphere")},
         "after": {**v["comparisons"]["after"]["counts"],
                   "x_nrmse_cyclic_reservoir": nrmse(after, "reservoir"),
                   "x_nrmse_cyclic_atmosphere": nrmse(after, "atmosphere")},
         "after_in_sample": v["comparisons"]["after"]["counts_in_sample"],
         "leave_one_supply_out": {
             **v["leave_one_supply_out"]["counts"],
             **{f"{f['rig_id']}_c_re_ps{f['held_out_supply_gauge_pa'] / PA_PER_BAR:g}bar_{side}": r[side]
                for f in v["leave_one_supply_out"]["folds"] for r in f["knee"]
                if r["quantity"] == "c_re" for side in ("experiment", "simulation")}},
         "paper_summary": v["paper_summary"],
         "calibration": {"rms_scaled_before": cal.rms_before, "rms_scaled_after": cal.rms_after,
                         "nfev": cal.nfev, "success": cal.success,
                         **{e["name"]: e["value"] for e in cal.estimates},
                         "identifiable": sum(e["identifiable"] for e in cal.estimates)}}
    for r in v["decision"]:
        tag = f"{r['rig_id']}_ps{r['p_s_gauge_pa'] / PA_PER_BAR:g}bar"
        d = {k: r.get(k) for k in ("stop_gauge_bar", "stop_lo_gauge_bar", "stop_hi_gauge_bar",
                                   "exergy_stored_share", "exergy_stored_share_lo",
                                   "exergy_stored_share_hi", "peak_speed_check",
                                   "mass_balance_check")}
        pred = r.get("c_re_predicted") or {}
        d.update({f"c_re_predicted{s}": pred.get(f"c_re{s}") for s in ("", "_lo", "_hi")} if pred else {})
        m.setdefault("decision", {})[tag] = d
    for r in v["whatif"]:
        key = (f"{r['rig_id']}_ps{r['p_s_gauge_pa'] / PA_PER_BAR:g}bar_v{r['reservoir_volume_m3'] * 1e3:g}L"
               f"_area{r['supply_area_factor']:g}")
        m.setdefault("whatif_c_re", {})[key] = {k: r.get(k) for k in ("c_re", "c_re_lo", "c_re_hi",
                                                                     "draws", "draws_failed")}
    for tag, tab in (("experiment", before["exp_knee"]), ("simulation", before["sim_knee"]),
                     ("calibrated", after["sim_knee"])):
        if tab is not None and len(tab):
            for rec in tab.to_dict("records"):
                m.setdefault("c_re", {})[f"{tag}_ps{rec['p_s_gauge_pa'] / PA_PER_BAR:g}bar"] = rec.get("c_re")
    return m


def _wide(rows: list[dict], x: str, series: str, y: str) -> pd.DataFrame:
    if not rows:
        return pd.DataFrame()
    w = pd.DataFrame(rows).pivot_table(index=x, columns=series, values=y, aggfunc="first").reset_index()
    w.columns.name = None
    return w


def _decision_plots(v: dict) -> dict:
    """plots/: verdict counts in and out of sample, the leave-one-supply-out tau_c curves,
    the decision per rig and supply, and the what-if C_re against volume."""
    counts = []
    for name, sec in (("uncalibrated", v["comparisons"]["before"]),
                      ("calibrated", v["comparisons"]["after"])):
        for which, c in (("out of sample", sec["counts"]), ("in sample (fit)", sec["counts_in_sample"])):
            counts.append({"comparison": f"{name}, {which}", **c})
    lo = v["leave_one_supply_out"]["counts"]
    counts.append({"comparison": "leave one supply out", **lo})
    counts.append({"comparison": "paper claims", **{k: v["paper_summary"][k] for k in ("pass", "fail", "n/a")}})
    loso = []
    for f in v["leave_one_supply_out"]["folds"]:
        for r in f["tau_c"]:
            tag = f"{f['rig_id']}_{f['held_out_supply_gauge_pa'] / PA_PER_BAR:g}bar"
            loso.append({"p_r0_gauge_bar": r["p_r0_gauge_pa"] / PA_PER_BAR, "series": f"experiment_{tag}",
                         "tau_c_s": r["experiment"]})
            loso.append({"p_r0_gauge_bar": r["p_r0_gauge_pa"] / PA_PER_BAR, "series": f"predicted_{tag}",
                         "tau_c_s": r["simulation"]})
    dec = [{"rig_supply": f"{r['rig_id']} {r['p_s_gauge_pa'] / PA_PER_BAR:g} bar",
            **{k: r.get(k) for k in ("stop_gauge_bar", "stop_lo_gauge_bar", "stop_hi_gauge_bar",
                                     "exergy_stored_share", "exergy_stored_share_lo",
                                     "exergy_stored_share_hi", "peak_speed_worst_drop",
                                     "stop_source")}} for r in v["decision"]]
    wi = [{"reservoir_volume_l": r["reservoir_volume_m3"] * 1e3,
           "series": f"c_re_{r['rig_id']}_{r['p_s_gauge_pa'] / PA_PER_BAR:g}bar", "c_re": r["c_re"]}
          for r in v["whatif"] if r["supply_area_factor"] == 1.0]
    return {"verdicts.csv": pd.DataFrame(counts),
            "loso_tau_c.csv": _wide(loso, "p_r0_gauge_bar", "series", "tau_c_s"),
            "decision.csv": pd.DataFrame(dec),
            "whatif_c_re.csv": _wide(wi, "reservoir_volume_l", "series", "c_re"),
            "whatif_c_re_long.csv": pd.DataFrame(v["whatif"])}


def _plots(before, after, exps, vp, cal_name) -> dict:
    rows = []
    for tag, short, steps in (("experiment", "experiment", before["exp_steps"]),
                              (f"sim {vp.model_set}", "simulation", before["sim_steps"]),
                              (f"sim {cal_name}", "calibrated", after["sim_steps"])):
        if steps is None or steps.empty:
            continue
        for rec in steps.to_dict("records"):
            synth = tag == "experiment" and str(rec.get("source")) == "emulated"
            rows.append({"p_r0_gauge_bar": rec["p_r0_gauge_pa"] / PA_PER_BAR,
                         "tau_c_s": rec["tau_c_s"] if rec.get("status") == "ok" else math.nan,
                         "source": tag + (" (SYNTHETIC)" if synth else ""),
                         "supply_gauge_bar": rec["p_s_gauge_pa"] / PA_PER_BAR,
                         "series": f"{short}_{rec['p_s_gauge_pa'] / PA_PER_BAR:g}bar",
                         "status": rec.get("status")})
    tau = pd.DataFrame(rows)
    wide = pd.DataFrame()
    if len(tau):
        wide = tau.pivot_table(index="p_r0_gauge_bar", columns="series", values="tau_c_s",
                               aggfunc="first").reset_index()
        wide.columns.name = None
    traces = {}
    for e in longest([e for e in exps if e.meta.get("experiment") == "cyclic"]):
        rid = e.meta.get("run_id", "")
        a, b = before["aligned"].get(rid), after["aligned"].get(rid)
        if a is None:
            continue
        step = max(1, math.ceil(len(a) / vp.trace_max_points))
        sub = a.iloc[::step]
        subb = b.iloc[::step] if b is not None else None
        ex = scenario_key(e.meta)["exhaust"]
        p_atm = p_atm_pa(e.meta)   # gauge for the plot, as the rig shows
        traces[f"traces_{ex}.csv"] = pd.DataFrame({
            "t_s": sub["t_s"].to_numpy(), "run": rid + (" (SYNTHETIC)" if is_synthetic(e.meta) else ""),
            "x_exp_m": sub["x_exp_m"].to_numpy(), "x_sim_m": sub["x_sim_m"].to_numpy(),
            "x_cal_m": subb["x_sim_m"].to_numpy() if subb is not None else np.nan,
            "p_r_exp_bar": (sub["p_r_exp_pa"].to_numpy() - p_atm) / PA_PER_BAR,
            "p_r_sim_bar": (sub["p_r_sim_pa"].to_numpy() - p_atm) / PA_PER_BAR,
            "p_r_cal_bar": ((subb["p_r_sim_pa"].to_numpy() - p_atm) / PA_PER_BAR) if subb is not None else np.nan,
        })
    return {"tau_c.csv": tau, "tau_c_by_series.csv": wide, **traces}
