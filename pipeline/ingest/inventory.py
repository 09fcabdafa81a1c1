"""The run inventory: one row per input file, every column named once with unit and dtype."""
from __future__ import annotations

import io
import json

import numpy as np
import pandas as pd

from pipeline.errors import SchemaError
from pipeline.formats import csvcells
from pipeline.formats.atomic import atomic_write_bytes
from pipeline.schema import RUN_METADATA_KEYS, Column

STATUSES = ("ok", "recovered", "rejected")

INVENTORY_COLUMNS: tuple[Column, ...] = (
    Column("file", "str", "", "the input path as given (or as found under a given folder)"),
    Column("run_id", "str", "", "run id from the metadata (empty if unreadable)"),
    Column("status", "str", "", "ok | recovered | rejected"),
    Column("reason", "str", "", "why rejected or what was salvaged; empty when ok"),
    Column("recovered_fraction", "float64", "1", "samples kept / samples the file held (est.)"),
    Column("source", "str", "", "rig | sim | emulated"),
    Column("experiment", "str", "", "cyclic | step"),
    Column("exhaust", "str", "", "atmosphere | reservoir"),
    Column("n_samples", "int64", "1", "samples in the normalized table (0 if rejected early)"),
    Column("format", "str", "", "mcap-block | mcap-sample | plc-csv | profile-<dialect> | unknown"),
    Column("sha256", "str", "", "sha256 of the input file's bytes"),
    Column("size_bytes", "int64", "B", "input file size"),
    Column("t0_ns", "Int64", "ns", "first sample, ns since the epoch (MCAP; empty for CSV)"),
    Column("duration_s", "float64", "s", "last minus first sample time"),
    Column("sample_rate_hz", "float64", "Hz", "1 / median sample interval"),
    Column("dt_jitter_s", "float64", "s", "standard deviation of the non-gap intervals"),
    Column("n_gaps", "int64", "1", "intervals longer than gap_factor x the median"),
    Column("longest_gap_s", "float64", "s", "longest such interval (0 if none)"),
    Column("n_dropouts", "int64", "1", "missing values in the signal columns"),
    Column("n_duplicates_removed", "int64", "1", "exact duplicate samples dropped"),
    Column("notes", "str", "", "remarks that do not change the status, '; '-separated"),
    Column("run_file", "str", "", "normalized run, relative to the output folder; empty if rejected"),
    *(Column(f"meta_{k}", "str", "", f"run metadata {k}") for k in RUN_METADATA_KEYS
      if k not in ("run_id", "source", "experiment", "exhaust")),
    Column("meta_extra", "str", "", "other metadata keys, as a JSON object"),
)
INVENTORY_COLUMN_NAMES = tuple(c.name for c in INVENTORY_COLUMNS)
_META_COLUMNS = {c.name: c.name[5:] for c in INVENTORY_COLUMNS
                 if c.name.startswith("meta_") and c.name != "meta_extra"}


def meta_fields(meta: dict[str, str]) -> dict[str, str]:
    """Inventory fields for run metadata: known keys as columns, the rest as JSON."""
    out = {col: str(meta.get(key, "")) for col, key in _META_COLUMNS.items()}
    extra = {k: str(v) for k, v in meta.items() if k not in RUN_METADATA_KEYS}
    out["meta_extra"] = json.dumps(extra, sort_keys=True) if extra else ""
    return out


def inventory_frame(rows: list[dict]) -> pd.DataFrame:
    """Build the inventory table from row dicts (missing fields empty); validate it."""
    data = {}
    for col in INVENTORY_COLUMNS:
        values = [r.get(col.name) for r in rows]
        if col.dtype == "str":
            data[col.name] = pd.Series(["" if v is None else str(v) for v in values],
                                       dtype="object")
        elif col.dtype == "Int64":
            data[col.name] = pd.array(values, dtype="Int64")
        elif col.dtype == "int64":
            data[col.name] = np.asarray([0 if v is None else int(v) for v in values],
                                        dtype=np.int64)
        else:
            data[col.name] = np.asarray([np.nan if v is None else float(v) for v in values],
                                        dtype=np.float64)
    return validate_inventory(pd.DataFrame(data))


def validate_inventory(df: pd.DataFrame, *, where: str = "inventory") -> pd.DataFrame:
    """Check the inventory's columns, statuses and fractions; return it unchanged.

    Raises SchemaError naming `where`, the column and the problem.
    """
    if tuple(df.columns) != INVENTORY_COLUMN_NAMES:
        missing = [c for c in INVENTORY_COLUMN_NAMES if c not in df.columns]
        raise SchemaError(f"{where}: columns differ from the inventory schema "
                          f"(missing: {missing or 'none'}; order or extras differ otherwise)")
    bad = ~df["status"].isin(STATUSES)
    if bad.any():
        raise SchemaError(f"{where}: column status has {df['status'][bad].iloc[0]!r}; "
                          f"expected one of {STATUSES}")
    frac = df["recovered_fraction"].to_numpy(dtype=float)
    if np.any((frac < 0) | (frac > 1)):
        raise SchemaError(f"{where}: column recovered_fraction outside [0, 1]")
    ok = df["status"] != "rejected"
    if (df.loc[ok, "run_file"] == "").any() or (df.loc[ok, "run_id"] == "").any():
        raise SchemaError(f"{where}: an ok/recovered row has no run_id or run_file")
    return df


#: beside inventory.csv: the text cells the CSV cuts (csvcells.MAX_CELL_CHARS), whole
FULL_TEXT_NAME = "inventory_full_text.json"


def write_inventory(path, df: pd.DataFrame) -> None:
    """Write the inventory as CSV (comma-separated, UTF-8) atomically, and beside it
    FULL_TEXT_NAME: the cells the CSV cuts, whole (`{"cells": []}` when none), so nothing
    is lost."""
    from pathlib import Path

    validate_inventory(df, where=str(path))
    buf = io.StringIO()
    csvcells.write_csv(buf, df, lineterminator="\n")   # spreadsheet-safe text cells
    atomic_write_bytes(path, buf.getvalue().encode("utf-8"))
    full = csvcells.long_cells(df, "file")
    atomic_write_bytes(Path(path).with_name(FULL_TEXT_NAME),
                       (json.dumps({"cells": full}, ensure_ascii=False, indent=1) + "\n").encode("utf-8"))


def read_inventory(path) -> pd.DataFrame:
    """Read an inventory written by `write_inventory`, with the schema's dtypes; validate it."""
    dtypes = {c.name: ("string" if c.dtype == "str" else c.dtype) for c in INVENTORY_COLUMNS}
    df = csvcells.read_csv(path, dtype=dtypes, keep_default_na=False,
                     na_values={c.name: [""] for c in INVENTORY_COLUMNS if c.dtype != "str"})
    for c in INVENTORY_COLUMNS:
        if c.dtype == "str":
            df[c.name] = df[c.name].astype(object)
        elif c.dtype == "int64":
            df[c.name] = df[c.name].fillna(0).astype(np.int64)
    return validate_inventory(df, where=str(path))


def read_inventory_table(ingest_dir) -> pd.DataFrame:
    """The inventory of an ingest output folder as strings, for the stages after ingest.

    Raises InputFileError naming the file if it is missing, unreadable or lacks run_id/status.
    """
    from pathlib import Path

    from pipeline.errors import InputFileError

    path = Path(ingest_dir) / "inventory.csv"
    try:
        inv = csvcells.read_csv(path, dtype=str, keep_default_na=False)
    except FileNotFoundError:
        raise InputFileError(path, "no inventory (run `aircap ingest` first)") from None
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise InputFileError(path, f"not a readable inventory CSV ({exc})") from None
    missing = [c for c in ("run_id", "status") if c not in inv.columns]
    if missing:
        raise InputFileError(path, f"inventory lacks column(s) {', '.join(missing)}")
    return inv
