"""Provenance of a report: git commit, params.yaml hash and its values that differ from the
code's defaults, input file hashes, package versions, and when / on what it ran.

The time shown never comes from the clock: it is SOURCE_DATE_EPOCH when set (the reproducible
builds convention), else the commit time of the newest commit that changed code, parameters or inputs; the data's own times come from the runs'
`started_at` metadata. `collect` runs `git` (read-only); everything else here is pure.
"""
from __future__ import annotations

import dataclasses
import datetime as dt
import importlib.metadata
import math
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

import pandas as pd

PACKAGES = ("numpy", "pandas", "scipy", "lmfit", "matplotlib", "jinja2", "weasyprint", "pydyf",
            "pyarrow", "mcap", "protobuf", "zstandard", "PyYAML", "dvc")


def default_classes() -> dict[str, type]:
    """params.yaml block -> the frozen dataclass whose field defaults are the code's defaults."""
    from pipeline.analysis.kinematics import KinematicsParams
    from pipeline.ingest.params import IngestParams
    from pipeline.report.params import ReportParams
    from pipeline.analysis.fitparams import FitParams

    return {"ingest": IngestParams, "kinematics": KinematicsParams, "fit": FitParams,
            "report": ReportParams}


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    if isinstance(d, tuple):
        d = list(d)
    return {prefix: d}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and \
            not isinstance(a, bool) and not isinstance(b, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=0.0)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def param_differences(params: dict[str, Any], classes: dict[str, type]
                      ) -> tuple[list[tuple[str, str, str]], list[str]]:
    """([(key.path, value in params.yaml, code default)], blocks without code defaults).

    Only keys present in params.yaml are compared; a block named in `classes` but missing
    from params is reported as ("<block>", "(block missing)", "defaults").
    """
    diffs = []
    for name, cls in sorted(classes.items()):
        if name not in params:
            diffs.append((name, "(block missing)", "defaults"))
            continue
        default = _flatten(dataclasses.asdict(cls()), name)
        given = _flatten(params[name], name)
        for key in sorted(given):
            if key not in default:
                diffs.append((key, repr(given[key]), "(no such default)"))
            elif not _same(given[key], default[key]):
                diffs.append((key, repr(given[key]), repr(default[key])))
    others = sorted(k for k in params if k not in classes)
    return diffs, others


def _git(repo: Path, *args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True,
                             timeout=20, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def package_versions(names=PACKAGES) -> list[tuple[str, str]]:
    out = [("python", platform.python_version())]
    for n in names:
        try:
            out.append((n, importlib.metadata.version(n)))
        except importlib.metadata.PackageNotFoundError:
            out.append((n, "not installed"))
    return out


# what the results are made of; a commit touching only other files (dvc.lock, README, docs,
# tests, bench) is not shown as the report's commit
RESULT_PATHS = ("pipeline", "params.yaml", "dvc.yaml", "reference", "raw", "pyproject.toml",
                "constraints.txt", "Makefile", "scripts")


def _iso(ts: float) -> str:
    return dt.datetime.fromtimestamp(ts, tz=dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def collect(*, repo_dir: str | Path, params_path: str | Path, params: dict[str, Any],
            params_sha256: str, files: list[tuple[str, str, int]],
            inventory: pd.DataFrame | None, command: str) -> dict:
    """Everything the provenance section shows, as plain values (strings and lists)."""
    repo = Path(repo_dir)
    # the newest commit that changed what the results are made of (code, parameters, inputs,
    # set-up): committing the dvc.lock this very build wrote, or docs, must not change the
    # report, else no committed dvc.lock can match a fresh clone's `make run`
    code_commit = _git(repo, "log", "-1", "--format=%H %ct", "--", *RESULT_PATHS)
    commit, commit_time = (code_commit.split() + ["", ""])[:2] if code_commit else ("", "")
    # dvc.lock is rewritten by the very `dvc repro` that builds this report: not a change
    dirty = _git(repo, "status", "--porcelain", "--untracked-files=no", "--", ".",
                 ":(exclude)dvc.lock")
    sde = os.environ.get("SOURCE_DATE_EPOCH")
    if sde and sde.strip().isdigit():
        built, built_from = _iso(int(sde)), "SOURCE_DATE_EPOCH"
    elif commit_time and commit_time.isdigit():
        built, built_from = _iso(int(commit_time)), "commit time of the newest change to code, parameters or inputs"
    else:
        built, built_from = "unknown", "no SOURCE_DATE_EPOCH and no git commit"
    diffs, others = param_differences(params, default_classes())
    data_span = "unknown"
    raw_files = []
    if inventory is not None:
        if "meta_started_at" in inventory.columns:
            t = inventory["meta_started_at"].dropna().astype(str)
            t = t[t != ""]
            if len(t):
                data_span = f"{min(t)} to {max(t)} (runs' started_at metadata)"
        for rec in inventory.to_dict("records"):
            sha = rec.get("sha256")
            raw_files.append((str(rec.get("file", "")),
                              sha if isinstance(sha, str) and sha else "–",
                              rec.get("size_bytes")))
    return {
        "commit": commit or "unknown (not a git checkout)",
        "dirty": bool(dirty),
        "built": built, "built_from": built_from,
        "data_span": data_span,
        "command": command,
        "params_path": str(params_path), "params_sha256": params_sha256,
        "params_diffs": diffs, "params_other_blocks": others,
        "files": files, "raw_files": raw_files,
        "packages": package_versions(),
        # no kernel release (platform.release()): it differs from machine to machine, and a
        # report whose bytes depend on the machine that built it changes dvc.lock there
        "platform": f"{platform.system()} {platform.machine()}, "
                    f"Python {sys.version.split()[0]} ({platform.python_implementation()})",
    }
