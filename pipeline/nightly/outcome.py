"""What a night reports in reports/nightly.json (pure: values in, dicts out).

The summary starts as `new_summary` (status "failed" until the night gets through) and is
filled step by step: `intake_entries` (waiting, ignored, intake problems), `dvc_entry`,
then at the end `night_files` (the inventory rows no finished night has reported), their
`night_counts`, the `verdict` (status, exit status, message) and the `headline` values.
Writing it, the ledger and nights.json is pipeline.nightly.summary's job.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import pandas as pd

from pipeline.nightly import intake as ik
from pipeline.nightly.context import NightContext
from pipeline.nightly.dvcrun import DvcResult
from pipeline.nightly.progress import printable
from pipeline.nightly.summary import SCHEMA
from pipeline.schema import NOT_MEASURED_SOURCES

EXIT_OK, EXIT_PARTIAL, EXIT_FAILED = 0, 1, 2

_KNEE_COLUMNS = ("source", "rig_id", "p_s_gauge_pa", "knee_gauge_pa", "knee_lo_gauge_pa",
                 "knee_hi_gauge_pa", "c_re", "c_re_lo", "c_re_hi", "status", "n_used")
_LATEST_COLUMNS = ["source", "rig_id", "night", "quantity", "condition", "value", "unit",
                   "baseline", "drift_rel", "alarm"]


def new_summary(ctx: NightContext) -> dict[str, Any]:
    """The summary of a night that has not got through yet (status "failed", exit 2)."""
    p = ctx.paths
    return {
        "schema": SCHEMA, "night": ctx.night,
        "started_at": ctx.started.isoformat(timespec="seconds"),
        "drop": str(p.drop), "project": str(p.project), "status": "failed", "exit_status": 2,
        "message": "", "counts": {}, "files": [], "waiting": [], "ignored": [],
        "intake_problems": [], "repaired": [], "dvc": {}, "headline": {}, "alarms": [],
        "trends_csv": str(Path(ctx.nightly.history_dir) / "trends.csv"),
        "synthetic_note": ("runs with source emulated or sim are SYNTHETIC (simulator), "
                           "not measurements"),
    }


def intake_entries(items: Sequence[ik.DropFile]) -> dict[str, list[dict]]:
    """The summary's `waiting`, `ignored` and `intake_problems` lists."""
    def of(*actions: str) -> list[dict]:
        return [it.as_dict() for it in items if it.action in actions]

    return {"waiting": of(ik.WAITING), "ignored": of(ik.IGNORED),
            "intake_problems": of(ik.REJECTED, ik.UNREADABLE, ik.DUPLICATE)}


def dvc_entry(res: DvcResult, log: str) -> dict[str, Any]:
    """The summary's `dvc` entry; `log`: the dvc log's path relative to the project."""
    return {"returncode": res.returncode, "stages_run": res.stages_run,
            "stages_skipped": res.stages_skipped, "seconds": round(res.seconds, 3),
            "stage_seconds": res.stage_seconds, "timed_out": res.timed_out, "log": log}


def dvc_failure(res: DvcResult, log_path: Path) -> str:
    """The message of a failed `dvc repro`: why, its last lines, where its output is."""
    disk = any("No space left" in line for line in res.lines)
    why = "disk full" if disk else ("timed out" if res.timed_out else "failed")
    tail = "\n".join(printable(line) for line in res.lines[-8:])
    return (f"dvc repro {why} (exit {res.returncode}); last lines:\n{tail}\n"
            f"full output: {log_path}")


def _ok_runs(table: pd.DataFrame | None) -> set:
    return set(table.loc[table["status"] == "ok", "run_id"]) if table is not None else set()


def night_files(tables: Mapping[str, pd.DataFrame | None], tonight: set[str],
                ledger: Mapping[str, Any]) -> list[dict]:
    """The new inventory rows (content hashes no finished night reported, or files taken in
    tonight: `tonight` relative to the project), each with whether it was fitted and its
    kinematics analysed."""
    inv = tables["inventory"]
    new = inv[((inv["sha256"] != "") & ~inv["sha256"].isin(set(ledger)))
              | inv["file"].isin(tonight)]
    fitted, kin_ok = _ok_runs(tables["steps"]), _ok_runs(tables["runs_k"])
    return [{"file": rec["file"], "run_id": rec["run_id"], "status": rec["status"],
             "reason": rec["reason"], "source": rec["source"],
             "synthetic": rec["source"] in NOT_MEASURED_SOURCES,
             "experiment": rec["experiment"], "sha256": rec["sha256"],
             "fitted": rec["run_id"] in fitted, "kinematics": rec["run_id"] in kin_ok}
            for rec in new.to_dict("records")]


def taken_relative(items: Sequence[ik.DropFile], project: Path) -> set[str]:
    """The raw/ paths (relative to the project) of the files taken in tonight."""
    return {os.path.relpath(it.raw_path, project) for it in items if it.action == ik.TAKEN_IN}


def night_counts(files: list[dict], items: Sequence[ik.DropFile], summary: Mapping,
                 inventory: pd.DataFrame, trends: pd.DataFrame) -> dict[str, int]:
    """The summary's `counts`."""
    n_intake_rejected = sum(it.action in (ik.REJECTED, ik.UNREADABLE) for it in items)
    return {
        "taken_in": sum(it.action == ik.TAKEN_IN for it in items),
        "new": len(files),
        "analysed": sum(f["status"] != "rejected" for f in files),
        "recovered": sum(f["status"] == "recovered" for f in files),
        "rejected": sum(f["status"] == "rejected" for f in files) + n_intake_rejected,
        "waiting": len(summary["waiting"]),
        "duplicates": sum(it.action == ik.DUPLICATE for it in items),
        "ignored": len(summary["ignored"]),
        "runs_total": int((inventory["status"] != "rejected").sum()),
        "alarms": int(trends["alarm"].sum()) if len(trends) else 0,
    }


def verdict(counts: Mapping[str, int], items: Sequence[ik.DropFile]) -> tuple[str, int, str]:
    """(status, exit status, message) of a night that got through: "failed" (2) if a drop
    file could not be read, "partial" (1) if files were rejected or only partly recovered,
    else "ok" (0); files waiting for the next night are said in every case."""
    unreadable = [it for it in items if it.action == ik.UNREADABLE]
    if unreadable:
        status, code = "failed", EXIT_FAILED
        message = (f"{len(unreadable)} file(s) in the drop folder could not be read and were "
                   f"left there: {', '.join(Path(u.drop_path).name for u in unreadable)}")
    elif counts["rejected"] or counts["recovered"]:
        status, code = "partial", EXIT_PARTIAL
        message = (f"{counts['rejected']} file(s) rejected, {counts['recovered']} only partly "
                   f"recovered")
    else:
        status, code, message = "ok", EXIT_OK, "all files analysed"
    if counts["waiting"]:   # a file that waits is not analysed yet
        message += (f"; {counts['waiting']} file(s) waiting for the next night (still being "
                    "written)")
    return status, code, message


def headline(knee: pd.DataFrame | None, trends: pd.DataFrame, runs_k: pd.DataFrame | None
             ) -> dict:
    """The summary's `headline`: the knee table, each series' latest trend value, and the
    peak speeds of the runs whose kinematics are ok."""
    head: dict[str, Any] = {"knee": [], "latest": [], "peak_speeds": []}
    if knee is not None and not knee.empty:
        head["knee"] = knee[[c for c in _KNEE_COLUMNS if c in knee.columns]].to_dict("records")
    if not trends.empty:
        last = trends.sort_values("night").groupby(
            ["source", "rig_id", "quantity", "condition"], sort=True).tail(1)
        head["latest"] = last[_LATEST_COLUMNS].to_dict("records")
    if runs_k is not None and not runs_k.empty and "peak_v_extend_m_s" in runs_k.columns:
        ok = runs_k[runs_k["status"] == "ok"]
        head["peak_speeds"] = ok[["run_id", "source", "peak_v_extend_m_s",
                                  "peak_v_retract_m_s"]].to_dict("records")
    return head
