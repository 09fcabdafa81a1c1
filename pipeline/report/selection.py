"""Run selection and accessors: which run a figure or table shows (first readable run of a
kind, step runs of one supply pressure), the knee rows, the stick-slip events of a run, and
the checks of validation.json whatever its exact layout. Reads only `Inputs` (data.py)."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from pipeline.analysis.stickslip import PAPER_THRESHOLD_M_S
from pipeline.report.cells import frame_or, is_num, natural_key
from pipeline.report.data import Inputs
from pipeline.schema import meta_float, p_atm_pa as p_atm  # noqa: F401 (figlist, tables)


def run_index(inputs: Inputs) -> pd.DataFrame:
    """Inventory rows with run_id, source, experiment, exhaust, status (empty if absent)."""
    inv = frame_or(inputs.inventory)
    if inv is None:
        return pd.DataFrame(columns=["file", "run_id", "status", "source", "experiment",
                                     "exhaust"])
    return inv


def pick_run(inputs: Inputs, *, experiment: str, exhaust: str, sim: bool,
             supply_gauge_pa: float | None = None, rig: tuple[str, str] | None = None) -> str | None:
    """run_id of the first readable run of that kind (status ok before recovered), of the
    experiment rig `rig` = (source, rig_id) when given."""
    inv = run_index(inputs)
    if inv.empty:
        return None
    m = (inv["experiment"] == experiment) & (inv["exhaust"] == exhaust) & \
        (inv["status"] != "rejected")
    m &= (inv["source"] == "sim") if sim else (inv["source"] != "sim")
    if rig is not None:
        m &= (inv["source"] == rig[0]) & (_rig_ids(inv) == rig[1])
    if supply_gauge_pa is not None and "meta_supply_gauge_pa" in inv.columns:
        m &= np.isclose(pd.to_numeric(inv["meta_supply_gauge_pa"], errors="coerce"),
                        supply_gauge_pa)
    cand = inv[m]
    for status in ("ok", "recovered"):
        for run_id in cand.loc[cand["status"] == status, "run_id"]:
            if run_id in inputs.samples:
                return run_id
    return None


def run_source(inputs: Inputs, run_id: str) -> str:
    return str(inputs.meta.get(run_id, {}).get("source", ""))



def _rig_ids(inv: pd.DataFrame) -> pd.Series:
    col = inv["meta_rig_id"] if "meta_rig_id" in inv.columns else pd.Series("", index=inv.index)
    return col.fillna("").astype(str)


def rigs(inputs: Inputs) -> list[tuple[str, str]]:
    """(source, rig_id) of every experiment rig with a readable run, in natural order of the
    rig name (emu-2 before emu-10)."""
    inv = run_index(inputs)
    if inv.empty:
        return []
    m = (inv["status"] != "rejected") & (inv["source"].fillna("") != "sim") & \
        inv["run_id"].isin(list(inputs.samples))
    found = set(zip(inv.loc[m, "source"].fillna("").astype(str), _rig_ids(inv)[m]))
    return sorted(found, key=lambda r: (natural_key(r[1]), r[0]))


def pair(inputs: Inputs, experiment: str, exhaust: str) -> list[str]:
    """run_ids of the simulation's run of one kind and each experiment rig's (those that
    exist): the simulation first, then the rigs in natural order."""
    out = []
    rid = pick_run(inputs, experiment=experiment, exhaust=exhaust, sim=True)
    if rid is not None:
        out.append(rid)
    for rig in rigs(inputs):
        rid = pick_run(inputs, experiment=experiment, exhaust=exhaust, sim=False, rig=rig)
        if rid is not None:
            out.append(rid)
    return out


def no_runs(kind: str) -> str:
    return f"no readable {kind} run (simulation or experiment) in the ingest inventory"


def events(inputs: Inputs, run_id: str) -> list[tuple[float, float, str]]:
    ev = frame_or(inputs.stick_slip)
    if ev is None:
        return []
    sub = ev[ev["run_id"] == run_id]
    return [(float(a), float(b), str(k)) for a, b, k in
            zip(sub["t_start_s"], sub["t_end_s"], sub["kind"])]


def most_events_run(inputs: Inputs) -> str | None:
    """The readable cyclic run with the most stick-slip events (the paper's Fig. 12 run)."""
    ev = frame_or(inputs.stick_slip)
    if ev is None or ev.empty:
        return None
    ss = ev[ev["kind"] != "stall"] if "kind" in ev.columns else ev
    counts = ss.groupby("run_id").size().sort_values(ascending=False, kind="stable")
    for rid, n in counts.items():
        if rid in inputs.samples and rid in inputs.velocity and n > 0:
            return str(rid)
    return None


def threshold_m_s(inputs: Inputs) -> float:
    """The stick-slip threshold the kinematics stage used (runs.csv), else the paper's."""
    kr = frame_or(inputs.kin_runs)
    if kr is not None and "threshold_m_s" in kr.columns:
        v = pd.to_numeric(kr["threshold_m_s"], errors="coerce").dropna()
        if len(v):
            return float(v.iloc[0])
    return PAPER_THRESHOLD_M_S



def step_runs(inputs: Inputs, sim: bool, supply_gauge_pa: float) -> list[tuple[float, str]]:
    """(p_r0 gauge Pa, run_id) of the readable step runs of one supply pressure, by p_r0."""
    inv = run_index(inputs)
    out = []
    for rec in inv.to_dict("records"):
        rid = rec.get("run_id")
        if rec.get("experiment") != "step" or rid not in inputs.samples:
            continue
        if (rec.get("source") == "sim") != sim:
            continue
        meta = inputs.meta[rid]
        if not math.isclose(meta_float(meta, "supply_gauge_pa"), supply_gauge_pa, rel_tol=1e-6):
            continue
        pr0 = meta_float(meta, "reservoir_initial_gauge_pa")
        out.append((pr0, rid))
    return sorted(out)



def knee_rows(inputs: Inputs) -> pd.DataFrame | None:
    k = frame_or(inputs.knee)
    if k is None:
        return None
    if "source" not in k.columns:
        k = k.assign(source="")
    return k



def validation_checks(validation: dict) -> list[dict]:
    """The list of checks of validation.json, whatever its exact layout: a list under
    "checks" (or "results"), or a mapping name -> check. Each check is a dict."""
    for key in ("checks", "results", "validation"):
        v = validation.get(key)
        if isinstance(v, list):
            return [c if isinstance(c, dict) else {"value": c} for c in v]
        if isinstance(v, dict):
            return [{"name": k, **(c if isinstance(c, dict) else {"value": c})}
                    for k, c in v.items()]
    out = []
    for k, c in validation.items():
        if isinstance(c, dict):
            out.append({"name": k, **c})
    return out


def _first(d: dict, *keys):
    for k in keys:
        if k in d and d[k] is not None:
            return d[k]
    return None


def check_passed(c: dict) -> bool | None:
    v = _first(c, "passed", "pass", "ok")
    if isinstance(v, bool):
        return v
    s = _first(c, "status", "result", "verdict")
    if isinstance(s, str):
        s = s.lower()
        if s in ("pass", "passed", "ok", "true"):
            return True
        if s in ("fail", "failed", "false"):
            return False
    return None


def check_name(c: dict, i: int) -> str:
    return str(_first(c, "name", "id", "check", "quantity") or f"check {i + 1}")


def check_value(c: dict):
    return _first(c, "value", "measured", "observed", "actual", "model", "estimate")


def check_reference(c: dict):
    return _first(c, "reference", "expected", "paper", "target")


def residual_rows(validation: dict) -> list[dict]:
    """Experiment-vs-model comparisons of validation.json (comparisons.<before|after>.
    {scalars,tau_c,knee}) as rows: label, difference / allowed before and after, verdict."""
    comp = validation.get("comparisons")
    if not isinstance(comp, dict):
        return []
    def rows_of(which):
        out = {}
        part = comp.get(which) or {}
        for group in ("scalars", "knee", "tau_c", "traces"):
            for r in part.get(group) or []:
                if not isinstance(r, dict):
                    continue
                label = f"{r.get('quantity', '?')} · {r.get('scenario', '')}"
                d, allowed = r.get("difference"), r.get("allowed")
                if group == "traces":     # a trace: its normalized RMSE against the allowed one
                    d = r.get("nrmse")
                    rig = str(r.get("calibration_rig") or "")
                    label += f" · {rig}" if rig else ""
                    if r.get("in_sample") or r.get("verdict") != "fail":
                        continue          # only the failing out-of-sample traces are drawn
                z = float(d) / float(allowed) if is_num(d) and is_num(allowed) and allowed else math.nan
                out[label] = (z, r.get("verdict"))
        return out
    after, before = rows_of("after"), rows_of("before")
    return [{"label": k, "z_after": z, "verdict": v, "z_before": before.get(k, (math.nan,))[0]}
            for k, (z, v) in after.items()]



def ref(reference: dict, *path, default=None):
    node = reference
    for p in path:
        if not isinstance(node, dict) or p not in node:
            return default
        node = node[p]
    return node

