"""The pipeline's results as a night reads them: its tables in processed/, and the trends.

`read_tables` reads what the stages wrote (None for a stage that has not run), `run_nights`
gives every run of the inventory its night, `night_trends` builds the trend table
(pipeline.nightly.trends) from both, `write_trends` writes it. `compute_trends` is the same
from the raw params.yaml mapping, for `aircap nightly --trends-only` (the DVC trends stage),
so a nightly job and a manual `dvc repro` give the same trends.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import pandas as pd

from pipeline.errors import AircapError
from pipeline.formats import csvcells
from pipeline.formats.atomic import atomic_open
from pipeline.nightly.context import NIGHT_FORMAT, TrendSettings, trend_settings
from pipeline.nightly.params import NightlyParams
from pipeline.nightly.trends import trend_table


def _read_csv(path: Path) -> pd.DataFrame | None:
    """A table the pipeline wrote, or None if that stage has not produced it."""
    try:
        return csvcells.read_csv(path, keep_default_na=True)
    except FileNotFoundError:
        return None
    except (pd.errors.EmptyDataError, pd.errors.ParserError) as exc:
        raise AircapError(f"{path}: not a readable table ({exc})") from None


def read_tables(project: Path, np_: NightlyParams) -> dict[str, pd.DataFrame | None]:
    """The pipeline's tables the summary and trends use (None: that stage has not run).

    Raises AircapError if there is no inventory or a table cannot be parsed.
    """
    inv = _read_csv(project / np_.ingest_dir / "inventory.csv")
    if inv is None:
        raise AircapError(f"{project / np_.ingest_dir / 'inventory.csv'} does not exist: "
                          f"the pipeline produced no inventory")
    for col in ("file", "run_id", "status", "reason", "sha256", "source", "experiment",
                "exhaust"):
        if col not in inv.columns:
            inv[col] = ""
        inv[col] = inv[col].astype(object).fillna("").astype(str)  # an all-empty column reads as float
    return {"inventory": inv,
            "steps": _read_csv(project / np_.fit_dir / "steps.csv"),
            "knee": _read_csv(project / np_.fit_dir / "knee.csv"),
            "strokes": _read_csv(project / np_.kinematics_dir / "strokes.csv"),
            "runs_k": _read_csv(project / np_.kinematics_dir / "runs.csv")}


def _night_of(rec: dict, prefix: str) -> str:
    """The <night> folder of `prefix<night>/...`; else the date of started_at; else unknown."""
    file = str(rec.get("file", "")).replace(os.sep, "/")
    if prefix in file or file.startswith(prefix):
        part = file.split(prefix, 1)[1].split("/", 1)[0]
        if NIGHT_FORMAT.match(part):
            return part
    started = str(rec.get("meta_started_at", "") or "")
    return started[:10] if NIGHT_FORMAT.match(started[:10]) else "unknown"


def run_nights(inventory: pd.DataFrame, raw_subdir: str) -> pd.DataFrame:
    """RUN_INFO table of pipeline.nightly.trends: night of every run of the inventory.

    Night: the <night> folder of `raw_subdir/<night>/...`; else the date of the run's
    started_at metadata; else "unknown". Depends on the inventory only, so the trends of a
    nightly job and of a manual `dvc repro` (the `--trends-only` stage) are the same.
    """
    prefix = raw_subdir.rstrip("/") + "/"
    nights = [_night_of(rec, prefix) for rec in inventory.to_dict("records")]
    inv = inventory.assign(night=nights)
    p_s = pd.to_numeric(inv.get("meta_supply_gauge_pa", pd.Series(dtype=float)),
                        errors="coerce")
    rig = inv.get("meta_rig_id", pd.Series([""] * len(inv), index=inv.index))
    return pd.DataFrame({
        "run_id": inv["run_id"].fillna("").astype(str), "night": inv["night"],
        "source": inv["source"].fillna("").astype(str),
        "rig_id": rig.fillna("").astype(str),
        "experiment": inv["experiment"].fillna("").astype(str),
        "exhaust": inv["exhaust"].fillna("").astype(str),
        "p_s_gauge_pa": p_s.astype(float)})


def night_trends(tables: dict, settings: TrendSettings, np_: NightlyParams,
                 memo=None) -> pd.DataFrame:
    """The trend table from `read_tables` output, with fit.knee and fit.kappa; memo: the
    knee curves' memo (pipeline.cache.curves; default none)."""
    info = run_nights(tables["inventory"], np_.raw_subdir)
    return trend_table(info, tables["steps"], tables["strokes"], np_, settings.knee,
                       settings.kappa, settings.knee.seed, memo)


def compute_trends(tables: dict, params: Mapping[str, Any], np_: NightlyParams,
                   memo=None) -> pd.DataFrame:
    """night_trends with fit.knee and fit.kappa parsed from the whole params.yaml mapping
    (for `--trends-only`). Raises ParamsError naming a missing key (fit.kappa has no
    default)."""
    return night_trends(tables, trend_settings(params), np_, memo)


def write_trends(path: Path, trends: pd.DataFrame) -> None:
    """Write the trend table as CSV atomically."""
    with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
        csvcells.write_csv(fh, trends)
