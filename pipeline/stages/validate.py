"""aircap validate INGEST_DIR --out DIR: simulation against experiment and against the paper,
with model calibration.

Reads INGEST_DIR (as `aircap ingest` writes it: experiment runs of source rig/emulated and
simulated runs of source sim), the paper's numbers (--reference) and the params.yaml blocks
`validate` (tolerances, calibration bounds, what-if grid), `model` (parameter sets),
`kinematics` and `fit` (the same velocity, stroke, step-fit and knee settings as those stages).
Writes DIR/validation.json (every comparison and verdict, the paper table, the calibration,
the what-if table), DIR/metrics.json (headline numbers for `dvc metrics`) and DIR/plots/*.csv
(tau_c.csv, traces.csv for `dvc plots`). Runs of source emulated are SYNTHETIC and every row
computed from them says so (synthetic: true).

Exit 0: ran and wrote everything (fails are verdicts, not errors); 1: some experiment run could
not be compared (listed in validation.json "skipped"); 2: could not run.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from pipeline.analysis.calibrate import calibrate, calibration_run
from pipeline.analysis.kinematics import kinematics_params
from pipeline.analysis.validate import (EXPERIMENT_SOURCES, PA_PER_BAR, SIM_SOURCE, Run,
                                        ValidateParams, clean, compare_variant, is_synthetic,
                                        match_runs, model_for_run, paper_table, run_scalars,
                                        scenario_key, sim_run, spec_for_run, verdict_counts,
                                        whatif_c_re)
from pipeline.errors import AircapError, InputFileError, ParamsError
from pipeline.formats.atomic import atomic_open, atomic_write_text
from pipeline.ingest.api import load_runs
from pipeline.model.params import model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.params import apply_overrides, block, build, load_params
from pipeline.stages.fit import fit_params

EXIT_OK, EXIT_PARTIAL, EXIT_FAILED = 0, 1, 2


def validate_params(params: dict[str, Any]) -> ValidateParams:
    """ValidateParams from a params.yaml mapping (its `validate` block). Raises ParamsError."""
    return build(ValidateParams, block(params, "validate"), "validate")


def read_reference(path: str | Path) -> dict:
    """The paper's numbers (reference/paper-reference.yaml). Raises InputFileError."""
    try:
        ref = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputFileError(path, "no such reference file") from None
    except yaml.YAMLError as exc:
        raise InputFileError(path, f"not valid YAML ({exc})") from None
    if not isinstance(ref, dict) or not {"simulation", "experiment"} <= set(ref):
        raise InputFileError(path, "needs top-level keys simulation and experiment")
    return ref


def _rows(df: pd.DataFrame, cols: list[str]) -> list[dict]:
    return [] if df is None or df.empty else df[[c for c in cols if c in df.columns]].to_dict("records")


def _longest(runs: list[Run]) -> list[Run]:
    """One run per scenario key: the longest in time (a truncated copy drops out)."""
    best: dict = {}

    def span(r: Run) -> float:
        t = r.samples["t_s"].to_numpy(float)
        return float(t[-1] - t[0]) if t.size else 0.0
    for r in runs:
        k = tuple(str(v) for v in scenario_key(r.meta).values())
        if k not in best or span(r) > span(best[k]):
            best[k] = r
    return list(best.values())


def _five_bar_cyclic(runs: list[Run], scalars: dict, exhaust: str) -> dict:
    for r in runs:
        k = scenario_key(r.meta)
        if k["experiment"] == "cyclic" and k["exhaust"] == exhaust and abs(k["supply_gauge_pa"] - 5e5) < 2e3:
            rid = r.meta.get("run_id", "")
            if rid in scalars:
                return scalars[rid]
    return {}


def validate(runs: list[Run], params: dict, vp: ValidateParams, reference: dict) -> tuple[dict, dict, dict]:
    """Compute everything; return (validation, metrics, plot tables). Pure apart from CPU."""
    kin = kinematics_params(params)
    fit = fit_params(params)
    start = model_params(params, vp.model_set)
    table1 = model_params(params, "table1")
    exps = [r for r in runs if r.meta.get("source") in EXPERIMENT_SOURCES]
    sims = [r for r in runs if r.meta.get("source") == SIM_SOURCE]
    by_id = {r.meta.get("run_id"): r for r in sims}
    matches = match_runs([r.meta for r in exps], [r.meta for r in sims], vp)
    skipped, partners, used = [], [], []
    for e, m in zip(exps, matches):
        try:
            if m["sim_run_id"]:
                partners.append(by_id[m["sim_run_id"]])
                m["on_demand"] = False
            else:
                mm = model_for_run(start, e.meta)
                meta, samples = sim_run(mm, spec_for_run(e.meta, e.samples))
                partners.append(Run(meta, samples))
                m["on_demand"] = True
                m["sim_run_id"] = meta["run_id"]
            used.append(e)
        except AircapError as exc:
            skipped.append({"run_id": e.meta.get("run_id"), "reason": str(exc)})
            m["on_demand"] = None
    before = compare_variant(used, partners, params=vp, kin=kin, fit=fit, variant=vp.model_set)

    # calibration on the selected experiment runs (one per scenario)
    cp = vp.calibration
    sel = [e for e in used if e.meta.get("experiment") in cp.experiments
           or (e.meta.get("experiment") == "step"
               and any(abs(scenario_key(e.meta)["p_r0_gauge_pa"] - p) < vp.match_pressure_pa
                       for p in cp.step_p_r0_gauge_pa))]
    sel = _longest(sel)
    cal_runs = [calibration_run(e.meta, e.samples, spec_for_run(e.meta, e.samples),
                                cp.sample_rate_hz, cp.max_duration_s) for e in sel]
    cal = calibrate(model_for_run(start, sel[0].meta) if sel else start, cal_runs, cp)
    after_partners = []
    for e in used:
        meta, samples = sim_run(model_for_run(cal.model, e.meta), spec_for_run(e.meta, e.samples))
        after_partners.append(Run(meta, samples))
    after = compare_variant(used, after_partners, params=vp, kin=kin, fit=fit,
                            variant=cal.model.name)

    # the paper table: 5 bar cyclic runs of the start model, of table1 (on demand) and experiment
    t1 = {}
    for ex in ("atmosphere", "reservoir"):
        spec = scenario_specs(params, f"cyclic-{ex}")[0]
        meta, samples = sim_run(table1, spec)
        t1[ex] = run_scalars(meta, samples, kin, vp.speed_drop_fraction)
    exp_long = _longest([e for e in used if e.meta.get("experiment") == "cyclic"])
    sim_s = {ex: _five_bar_cyclic(exp_long, before["sim_scalars"], ex) for ex in ("atmosphere", "reservoir")}
    exp_s = {ex: _five_bar_cyclic(exp_long, before["exp_scalars"], ex) for ex in ("atmosphere", "reservoir")}
    cal_s = {ex: _five_bar_cyclic(exp_long, after["sim_scalars"], ex) for ex in ("atmosphere", "reservoir")}
    synthetic = any(is_synthetic(e.meta) for e in used)

    def levels(steps):
        if steps is None or steps.empty:
            return ([], [])
        return (sorted({round(v / PA_PER_BAR, 3) for v in steps["p_r0_gauge_pa"]}),
                sorted({round(v / PA_PER_BAR, 3) for v in steps["p_s_gauge_pa"]}))
    paper = paper_table(reference, sim=sim_s, sim_table1=t1, exp=exp_s,
                        knees={"simulation": before["sim_knee"], "experiment": before["exp_knee"]},
                        steps_levels={"simulation": levels(before["sim_steps"]),
                                      "experiment": levels(before["exp_steps"])},
                        table1=table1, params=vp, sim_variant=vp.model_set,
                        exp_synthetic=synthetic)
    paper_cal = paper_table(reference, sim=cal_s, sim_table1=t1, exp=exp_s,
                            knees={"simulation": after["sim_knee"], "experiment": after["exp_knee"]},
                            steps_levels={"simulation": levels(after["sim_steps"]),
                                          "experiment": levels(after["exp_steps"])},
                            table1=table1, params=vp, sim_variant=cal.model.name,
                            exp_synthetic=synthetic)
    measured_supplies = tuple(sorted({float(v) for v in before["exp_steps"]["p_s_gauge_pa"]})) \
        if len(before["exp_steps"]) else ()
    vol = next((float(e.meta.get("reservoir_volume_m3")) for e in used
                if e.meta.get("exhaust") == "reservoir" and e.meta.get("reservoir_volume_m3")),
               cal.model.reservoir_volume_m3)
    whatif = whatif_c_re(cal.model, vp.whatif, fit, measured_supply_gauge_pa=measured_supplies,
                         measured_volume_m3=vol)

    def section(res: dict) -> dict:
        rows = res["traces"] + res["scalars"] + res["steps"] + res["knees"]
        return {"counts": verdict_counts(rows), "traces": res["traces"], "scalars": res["scalars"],
                "tau_c": res["steps"], "knee": res["knees"],
                "experiment_knee": _rows(res["exp_knee"], ["source", "p_s_gauge_pa", "status", "reason", "knee_gauge_pa", "c_re", "c_re_lo", "c_re_hi"]),
                "simulation_knee": _rows(res["sim_knee"], ["p_s_gauge_pa", "status", "reason", "knee_gauge_pa", "c_re", "c_re_lo", "c_re_hi"])}
    sec_before, sec_after = section(before), section(after)
    validation = {
        "synthetic": synthetic,
        "synthetic_note": ("experiment runs of source emulated are SYNTHETIC (simulator + sensor "
                           "noise), not measurements" if synthetic else ""),
        "model_variant_before": vp.model_set, "model_variant_after": cal.model.name,
        "matches": matches, "skipped": skipped,
        "comparisons": {"before": sec_before, "after": sec_after},
        "paper": {"before": paper, "after": paper_cal,
                  "counts_before": {k: verdict_counts(paper, f"verdict_{k}") for k in ("simulation", "simulation_table1", "experiment")},
                  "counts_after": {k: verdict_counts(paper_cal, f"verdict_{k}") for k in ("simulation", "experiment")}},
        "calibration": {**cal.summary(), "static_over_coulomb": cp.static_over_coulomb,
                        "effective_reservoir_volume_m3": cal.model.reservoir_volume_m3,
                        "channels": list(cp.channels), "sample_rate_hz": cp.sample_rate_hz},
        "whatif": whatif,
    }
    metrics = _metrics(validation, before, after, cal)
    plots = _plots(before, after, used, partners, after_partners, vp, cal.model.name)
    return clean(validation), clean(metrics), plots


def _metrics(v: dict, before: dict, after: dict, cal) -> dict:
    def nrmse(res, exhaust):
        vals = [r["nrmse"] for r in res["traces"] if r["quantity"] == "x_m" and f"cyclic-{exhaust}" in r["scenario"]]
        return float(np.nanmax(vals)) if vals else math.nan
    m = {"synthetic": v["synthetic"],
         "before": {**v["comparisons"]["before"]["counts"],
                    "x_nrmse_cyclic_reservoir": nrmse(before, "reservoir"),
                    "x_nrmse_cyclic_atmosphere": nrmse(before, "atmosphere")},
         "after": {**v["comparisons"]["after"]["counts"],
                   "x_nrmse_cyclic_reservoir": nrmse(after, "reservoir"),
                   "x_nrmse_cyclic_atmosphere": nrmse(after, "atmosphere")},
         "paper_simulation": v["paper"]["counts_before"]["simulation"],
         "paper_experiment": v["paper"]["counts_before"]["experiment"],
         "calibration": {"rms_scaled_before": cal.rms_before, "rms_scaled_after": cal.rms_after,
                         "nfev": cal.nfev, "success": cal.success,
                         **{e["name"]: e["value"] for e in cal.estimates},
                         "identifiable": sum(e["identifiable"] for e in cal.estimates)}}
    for tag, tab in (("experiment", before["exp_knee"]), ("simulation", before["sim_knee"]),
                     ("calibrated", after["sim_knee"])):
        if tab is not None and len(tab):
            for rec in tab.to_dict("records"):
                m.setdefault("c_re", {})[f"{tag}_ps{rec['p_s_gauge_pa'] / PA_PER_BAR:g}bar"] = rec.get("c_re")
    return m


def _plots(before, after, exps, partners, after_partners, vp, cal_name) -> dict:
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
    for e in _longest([e for e in exps if e.meta.get("experiment") == "cyclic"]):
        rid = e.meta.get("run_id", "")
        a, b = before["aligned"].get(rid), after["aligned"].get(rid)
        if a is None:
            continue
        step = max(1, math.ceil(len(a) / vp.trace_max_points))
        sub = a.iloc[::step]
        subb = b.iloc[::step] if b is not None else None
        ex = scenario_key(e.meta)["exhaust"]
        p_atm = float(e.meta.get("p_atm_pa") or 101325.0)   # gauge for the plot, as the rig shows
        traces[f"traces_{ex}.csv"] = pd.DataFrame({
            "t_s": sub["t_s"].to_numpy(), "run": rid + (" (SYNTHETIC)" if is_synthetic(e.meta) else ""),
            "x_exp_m": sub["x_exp_m"].to_numpy(), "x_sim_m": sub["x_sim_m"].to_numpy(),
            "x_cal_m": subb["x_sim_m"].to_numpy() if subb is not None else np.nan,
            "p_r_exp_bar": (sub["p_r_exp_pa"].to_numpy() - p_atm) / PA_PER_BAR,
            "p_r_sim_bar": (sub["p_r_sim_pa"].to_numpy() - p_atm) / PA_PER_BAR,
            "p_r_cal_bar": ((subb["p_r_sim_pa"].to_numpy() - p_atm) / PA_PER_BAR) if subb is not None else np.nan,
        })
    return {"tau_c.csv": tau, "tau_c_by_series.csv": wide, **traces}


def write_outputs(out_dir: str | Path, validation: dict, metrics: dict, plots: dict) -> None:
    """Write DIR/validation.json, DIR/metrics.json and DIR/plots/*.csv atomically."""
    out = Path(out_dir)
    atomic_write_text(out / "validation.json", json.dumps(validation, indent=1, allow_nan=False) + "\n")
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=1, allow_nan=False) + "\n")
    for name, table in plots.items():
        with atomic_open(out / "plots" / name, "w", encoding="utf-8", newline="") as fh:
            table.to_csv(fh, index=False)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("ingest_dir", metavar="INGEST_DIR", help="output folder of aircap ingest")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="folder for validation.json, metrics.json, plots/")
    parser.add_argument("--reference", default="reference/paper-reference.yaml",
                        help="the paper's numbers (default: %(default)s)")
    parser.add_argument("--params", default="params.yaml", help="parameters file (default: %(default)s)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a parameter, e.g. validate.calibration.max_nfev=20")


def run(args: argparse.Namespace) -> int:
    params = apply_overrides(load_params(args.params), args.set)
    vp = validate_params(params)
    reference = read_reference(args.reference)
    runs = [Run(meta, samples) for _row, meta, samples in load_runs(args.ingest_dir)]
    if not any(r.meta.get("source") in EXPERIMENT_SOURCES for r in runs):
        raise InputFileError(Path(args.ingest_dir) / "inventory.csv",
                             "no experiment run (source rig or emulated) to validate")
    validation, metrics, plots = validate(runs, params, vp, reference)
    write_outputs(args.out, validation, metrics, plots)
    b, a = validation["comparisons"]["before"]["counts"], validation["comparisons"]["after"]["counts"]
    cal = validation["calibration"]
    print(f"aircap validate: {len(validation['matches'])} experiment runs"
          f"{' (SYNTHETIC)' if validation['synthetic'] else ''}; {vp.model_set}: {b['pass']} pass, "
          f"{b['fail']} fail, {b['n/a']} n/a; calibrated: {a['pass']} pass, {a['fail']} fail, "
          f"{a['n/a']} n/a; calibration {cal['nfev']} evaluations in {cal['seconds']:.1f} s "
          f"-> {args.out}", file=sys.stderr)
    for s in validation["skipped"]:
        print(f"  {s['run_id']}: not compared: {s['reason']}", file=sys.stderr)
    return EXIT_PARTIAL if validation["skipped"] else EXIT_OK
