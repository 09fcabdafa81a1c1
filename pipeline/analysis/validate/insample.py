"""Calibration per rig, in-sample marks, and the leave-one-supply-out check on the step sweeps.

A row is *in sample* when the calibration that produced its model saw the run it compares
(a trace or scalar row of a calibration run; a tau_c row of a step run used in the fit; a knee
row of a supply whose step runs were used). Headline verdicts count out-of-sample rows only;
in-sample rows are fit quality.
"""
from __future__ import annotations

import dataclasses
import math

import pandas as pd

from pipeline.analysis.calibrate import (CalibrationParams, CalibrationResult, calibrate,
                                         calibration_run)
from pipeline.analysis.validate.common import Run, verdict_counts
from pipeline.analysis.validate.matching import longest, model_for_run, scenario_key, spec_for_run
from pipeline.analysis.validate.params import ValidateParams
from pipeline.cache.memo import Memo, add_memo_counts, memo_counts, no_memo, worker_memo
from pipeline.model.params import ModelParams


def rig_of(run: Run) -> str:
    return str(run.meta.get("rig_id", "")) or "unknown-rig"


def by_rig(runs: list[Run]) -> dict[str, list[Run]]:
    """Runs grouped by rig_id, rigs in sorted order, runs in their given order."""
    out: dict[str, list[Run]] = {}
    for r in runs:
        out.setdefault(rig_of(r), []).append(r)
    return dict(sorted(out.items()))


def calibration_selection(runs: list[Run], cp: CalibrationParams, match_pressure_pa: float,
                          supplies: tuple[float, ...] | None = None) -> list[Run]:
    """The runs of one rig that calibration `cp` uses: experiments of the types
    cp.experiments, and step runs at the p_r0 levels cp.step_p_r0_gauge_pa; with `supplies`,
    only runs at those supplies. One run per scenario (the longest)."""
    def wanted(e: Run) -> bool:
        k = scenario_key(e.meta)
        if supplies is not None and not any(abs(k["supply_gauge_pa"] - s) <= match_pressure_pa
                                            for s in supplies):
            return False
        if k["experiment"] in cp.experiments:
            return True
        return k["experiment"] == "step" and any(
            abs(k["p_r0_gauge_pa"] - p) <= match_pressure_pa for p in cp.step_p_r0_gauge_pa)
    return longest([e for e in runs if wanted(e)])


def not_calibrated(start: ModelParams, cp: CalibrationParams, why: str) -> CalibrationResult:
    """The result standing for a calibration that had nothing to fit: the start model."""
    return CalibrationResult(
        model=start, start_model=start, estimates=[], correlation={},
        rms_before=math.nan, rms_after=math.nan, n_points=0, nfev=0, success=False,
        message=(f"not calibrated: {why} (experiments {list(cp.experiments)}, step presets "
                 f"{list(cp.step_p_r0_gauge_pa)} Pa); the start model is compared instead"),
        runs=(), synthetic=False, seconds=0.0)


def calibration_task(start: ModelParams, sel: list[Run], cp: CalibrationParams) -> tuple:
    """(start model for the rig, resampled calibration runs, params): what calibrate needs,
    picklable, small (the runs are resampled to cp.sample_rate_hz)."""
    cal_runs = []
    for e in sel:
        # with max_duration_s only that much of a run is fitted: only that much is read
        samples = e.head(cp.max_duration_s) if cp.max_duration_s else e.samples
        cal_runs.append(calibration_run(e.meta, samples, spec_for_run(e.meta, samples),
                                        cp.sample_rate_hz, cp.max_duration_s))
    # bounds as a plain dict: params.build freezes mappings (mappingproxy cannot be pickled to
    # a worker process); equal content, so the same memo key
    plain = dataclasses.replace(cp, parameters=dict(cp.parameters))
    return model_for_run(start, sel[0].meta), cal_runs, plain


def calibration_work(task: tuple, *, memo: Memo = no_memo) -> dict:
    """calibrate() of one task through `memo` (one entry per task, by content); a top-level
    function for a process pool's map. Returns {"result", "memo": (hits, misses)}."""
    memo = worker_memo(memo)
    start, cal_runs, cp = task
    result = memo("calibrate", (start, cal_runs, cp), lambda: calibrate(start, cal_runs, cp))
    return {"result": result, "memo": memo_counts(memo)}


def calibrate_tasks(tasks: dict, *, memo: Memo, mapper) -> dict[str, CalibrationResult]:
    """{name: task} -> {name: CalibrationResult}, the tasks mapped through `mapper`."""
    import functools

    names = list(tasks)
    out = {}
    work = functools.partial(calibration_work, memo=memo)
    for name, res in zip(names, mapper(work, [tasks[n] for n in names])):
        add_memo_counts(memo, res["memo"])
        out[name] = res["result"]
    return out


def mark_in_sample(res: dict, run_ids: set[str], knee_supplies: set[float],
                   match_pressure_pa: float, rig: str) -> None:
    """Set in_sample on every row of a compare_variant result (in place): traces, scalars and
    tau_c rows by run id, knee rows by supply (in sample if a step run of that supply was fitted)."""
    for part in ("traces", "scalars", "steps"):
        for r in res[part]:
            r["in_sample"] = r.get("run_id", "") in run_ids
            r["calibration_rig"] = rig
    for r in res["knees"]:
        ps = r.get("p_s_gauge_pa", math.nan)
        r["in_sample"] = any(abs(ps - s) <= match_pressure_pa for s in knee_supplies)
        r["calibration_rig"] = rig


def split_counts(rows: list[dict]) -> dict:
    """Verdict counts of out-of-sample rows (the headline) and of in-sample rows (fit quality)."""
    return {"out_of_sample": verdict_counts([r for r in rows if not r.get("in_sample")]),
            "in_sample": verdict_counts([r for r in rows if r.get("in_sample")])}


def merge_results(parts: list[dict]) -> dict:
    """One compare_variant-shaped result from several (one per rig)."""
    out: dict = {}
    for p in parts:
        for k, v in p.items():
            if isinstance(v, list):
                out.setdefault(k, []).extend(v)
            elif isinstance(v, dict):
                out.setdefault(k, {}).update(v)
            elif isinstance(v, pd.DataFrame):
                out[k] = v if k not in out or out[k].empty else (
                    out[k] if v.empty else pd.concat([out[k], v], ignore_index=True))
            else:
                out[k] = v
    return out


def step_supplies(runs: list[Run]) -> list[float]:
    """Distinct supplies (gauge Pa) of the step runs with a reservoir, sorted."""
    vals: list[float] = []
    for r in runs:
        k = scenario_key(r.meta)
        if k["experiment"] == "step" and k["exhaust"] == "reservoir" and \
                not any(abs(k["supply_gauge_pa"] - v) < 1.0 for v in vals):
            vals.append(k["supply_gauge_pa"])
    return sorted(vals)


def loso_tasks(rigs: dict[str, list[Run]], start: ModelParams, vp: ValidateParams) -> dict:
    """{(rig, held-out supply): calibration task} for every rig whose step sweeps cover at
    least three supplies: calibrate (validate.loso) on the step runs of the other supplies."""
    lp = vp.loso
    tasks = {}
    for rig, runs in rigs.items():
        supplies = step_supplies(runs)
        if len(supplies) < 3:
            continue
        for held in supplies:
            train = tuple(s for s in supplies if s != held)
            sel = calibration_selection(runs, lp, vp.match_pressure_pa, supplies=train)
            if not sel:
                continue
            tasks[(rig, held)] = calibration_task(start, sel, lp)
    return tasks


def loso_section(folds: list[dict]) -> dict:
    """validation.json `leave_one_supply_out`: folds and the counts over all of them."""
    rows = [r for f in folds for r in f["tau_c"] + f["knee"]]
    return {"folds": folds, "counts": verdict_counts(rows),
            "note": ("per rig with step sweeps at >= 3 supplies: calibrated (validate.loso) on "
                     "the step runs of the other supplies, starting from validate.model_set; "
                     "the held-out supply's tau_c per step run and its knee / C_re predicted; "
                     "every row out of sample") if folds else
                    "no rig has step sweeps at three or more supplies"}


def fold_record(rig: str, held: float, train: tuple, cal: CalibrationResult, res: dict) -> dict:
    for part in ("steps", "knees"):
        for r in res[part]:
            r["in_sample"] = False
            r["calibration_rig"] = rig
            r["held_out_supply_gauge_pa"] = held
    return {"rig_id": rig, "held_out_supply_gauge_pa": held,
            "trained_on_supply_gauge_pa": list(train), "calibration_runs": list(cal.runs),
            "calibration_success": cal.success, "nfev": cal.nfev,
            "rms_scaled_after": cal.rms_after,
            "estimates": {e["name"]: e["value"] for e in cal.estimates},
            "tau_c": res["steps"], "knee": res["knees"],
            "counts": verdict_counts(res["steps"] + res["knees"])}

