"""Every column of the normalized tables, named once with its unit and dtype.

A normalized run is a table of samples (`SAMPLE_COLUMNS`) plus its run metadata
(`RUN_METADATA_KEYS`). Pressures inside aircap are absolute, in Pa; gauge values appear only
at the edges, under names ending in ``_gauge_pa``.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.errors import AircapError, SchemaError

# --- physical constants: their one home (tests/test_one_home.py fails on a copy elsewhere) ---
P_ATM_DEFAULT_PA = 101325.0     # standard atmosphere: ambient when a run's metadata has none
KAPPA_AIR = 1.4                 # heat capacity ratio of air (paper, eq. 2)
R_AIR_J_KG_K = 287.0            # specific gas constant of air (paper, Table 1)
T_AIR_K = 293.0                 # air temperature (paper, Table 1)


@dataclass(frozen=True)
class Column:
    name: str
    dtype: str
    unit: str
    description: str
    nullable: bool = False


SAMPLE_COLUMNS: tuple[Column, ...] = (
    Column("t_s", "float64", "s", "time since the run's first sample"),
    Column("x_m", "float64", "m", "piston position from the retracted end", nullable=True),
    Column("p_a_pa", "float64", "Pa abs", "chamber A pressure", nullable=True),
    Column("p_b_pa", "float64", "Pa abs", "chamber B pressure", nullable=True),
    Column("p_r_pa", "float64", "Pa abs", "reservoir pressure (NaN when not fitted)", nullable=True),
    Column("p_s_pa", "float64", "Pa abs", "supply pressure", nullable=True),
    Column("valve", "int8", "1", "command: 1 = extend (A supplied), 0 = retract (B supplied)"),
)
SAMPLE_COLUMN_NAMES = tuple(c.name for c in SAMPLE_COLUMNS)
SIGNAL_COLUMN_NAMES = ("x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")

RUN_ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")   # matched whole (fullmatch)
#: a run_id names files (runs/<run_id>.parquet and temporary names beside it): file names are
#: at most 255 bytes on common filesystems; params.yaml ingest.max_run_id_chars is the limit
#: applied to logs, this the bound that limit must stay under
RUN_ID_MAX_CHARS = 200
EXPERIMENTS = ("cyclic", "step")
EXHAUSTS = ("atmosphere", "reservoir")
SOURCES = ("rig", "sim", "emulated")
REQUIRED_METADATA = ("run_id", "experiment", "exhaust", "supply_gauge_pa")
RUN_METADATA_KEYS = (
    "rig_id", "run_id", "started_at", "experiment", "exhaust", "supply_gauge_pa",
    "reservoir_initial_gauge_pa", "reservoir_volume_m3", "stroke_m", "bore_m", "p_atm_pa",
    "source", "operator", "notes",
)


def check_run_id(run_id: str, max_chars: int = RUN_ID_MAX_CHARS) -> str:
    """Return `run_id` if it is a plain name (letters, digits, '-', '_', '.') of at most
    `max_chars` characters; raise SchemaError otherwise.

    Rejects path separators, '..', control characters (a trailing newline included) and empty
    names, so a run id can never escape an output folder, and over-long names, so that the
    file names made from it fit the filesystem.
    """
    if not isinstance(run_id, str) or not RUN_ID_RE.fullmatch(run_id) or ".." in run_id:
        raise SchemaError(f"run_id {run_id!r} is not a plain name (letters, digits, '-', '_', '.')")
    if len(run_id) > min(max_chars, RUN_ID_MAX_CHARS):
        raise SchemaError(f"run_id has {len(run_id)} characters (first 40: {run_id[:40]!r}); "
                          f"at most {min(max_chars, RUN_ID_MAX_CHARS)} allowed (file names)")
    return run_id


def check_metadata(meta: dict[str, str], *, max_run_id_chars: int = RUN_ID_MAX_CHARS
                   ) -> dict[str, str]:
    """Check the required run metadata keys and their allowed values; return `meta` unchanged.

    Raises SchemaError naming the first missing key or bad value.
    """
    missing = [k for k in REQUIRED_METADATA if not str(meta.get(k, "")).strip()]
    if (meta.get("experiment") == "step" and meta.get("exhaust") == "reservoir"
            and not str(meta.get("reservoir_initial_gauge_pa", "")).strip()):
        missing.append("reservoir_initial_gauge_pa")
    if missing:
        raise SchemaError(f"missing required run metadata: {', '.join(missing)}")
    check_run_id(meta["run_id"], max_run_id_chars)
    if meta["experiment"] not in EXPERIMENTS:
        raise SchemaError(f"experiment={meta['experiment']!r}; expected one of {EXPERIMENTS}")
    if meta["exhaust"] not in EXHAUSTS:
        raise SchemaError(f"exhaust={meta['exhaust']!r}; expected one of {EXHAUSTS}")
    if "source" in meta and meta["source"] not in SOURCES:
        raise SchemaError(f"source={meta['source']!r}; expected one of {SOURCES}")
    for key in ("supply_gauge_pa", "reservoir_initial_gauge_pa", "reservoir_volume_m3",
                "stroke_m", "bore_m", "p_atm_pa"):
        if str(meta.get(key, "")).strip():
            try:
                value = float(meta[key])
            except ValueError:
                raise SchemaError(f"{key}={meta[key]!r} is not a number") from None
            if not np.isfinite(value):
                raise SchemaError(f"{key}={meta[key]!r} is not finite")
    return meta


def validate_samples(df: pd.DataFrame, *, where: str = "samples",
                     columns: tuple[str, ...] = SAMPLE_COLUMN_NAMES) -> pd.DataFrame:
    """Check a sample table against `SAMPLE_COLUMNS`; return it unchanged.

    Checks column set and order, dtypes, that `t_s` is finite and strictly increasing, that
    non-nullable columns have no NaN and that `valve` is 0 or 1. `columns`: a table read with
    only these (t_s among them, in schema order) is checked as far as it goes. Raises
    SchemaError naming `where`, the column and the problem.
    """
    names = tuple(df.columns)
    if names != columns:
        raise SchemaError(f"{where}: columns {names}; expected {columns}")
    for col in SAMPLE_COLUMNS:
        if col.name not in names:
            continue
        if str(df[col.name].dtype) != col.dtype:
            raise SchemaError(f"{where}: column {col.name} has dtype {df[col.name].dtype}; "
                              f"expected {col.dtype}")
        if not col.nullable and df[col.name].isna().any():
            raise SchemaError(f"{where}: column {col.name} has missing values")
    t = df["t_s"].to_numpy()
    # one comparison pass: times that increase strictly between finite ends are all finite
    # (a NaN fails every comparison, and every value lies between the ends); otherwise the
    # full checks below say which rule is broken
    fast = (t.size > 1 and math.isfinite(t[0]) and math.isfinite(t[-1])
            and bool(np.greater(t[1:], t[:-1]).all()))
    if not fast and not np.all(np.isfinite(t)):
        raise SchemaError(f"{where}: column t_s has non-finite values")
    if not fast and t.size > 1 and not np.all(np.diff(t) > 0):
        raise SchemaError(f"{where}: column t_s is not strictly increasing")
    v = df["valve"].to_numpy() if "valve" in names else np.zeros(0, np.int8)
    # valve is an integer column here (its dtype is checked above): 0/1 is its range
    if v.size and not (int(v.min()) >= 0 and int(v.max()) <= 1):
        raise SchemaError(f"{where}: column valve has values other than 0 and 1")
    return df


def first_seconds(samples: pd.DataFrame, duration_s: float) -> pd.DataFrame:
    """The first `duration_s` of a sample table (t_s increasing): the rows with
    t_s <= t_s[0] + duration_s; the table itself when it is no longer than that."""
    t = samples["t_s"].to_numpy(float)
    if not t.size or t[-1] - t[0] <= duration_s:
        return samples
    return samples.iloc[:int(np.searchsorted(t, t[0] + duration_s, side="right"))]


def samples_frame(t_s, x_m, p_a_pa, p_b_pa, p_r_pa, p_s_pa, valve) -> pd.DataFrame:
    """Build a sample table with the schema's column order and dtypes from 1-D arrays."""
    arrays = {"t_s": t_s, "x_m": x_m, "p_a_pa": p_a_pa, "p_b_pa": p_b_pa, "p_r_pa": p_r_pa,
              "p_s_pa": p_s_pa, "valve": valve}
    return pd.DataFrame({c.name: np.asarray(arrays[c.name]).astype(c.dtype, copy=False)
                         for c in SAMPLE_COLUMNS})


# --- units, sources and metadata numbers: one home for every stage ---------------------------

PA_PER_BAR = 1e5                          # 1 bar = 1e5 Pa (bar-to-Pa everywhere)
NS_PER_S = 1_000_000_000                  # t_ns <-> t_s (integer: exact in int64 arithmetic)
# The one rule of what each source is (every stage and the report import it, issue 23.3):
# `rig` data are measured, `emulated` data are synthetic (the simulator plus sensor noise: an
# emulated rig, labelled SYNTHETIC wherever shown), `sim` data are the model's.
SOURCE_KIND = {"rig": "measured", "emulated": "synthetic", "sim": "model"}
EXPERIMENT_SOURCES = ("rig", "emulated")  # sources compared with the model
SYNTHETIC_SOURCES = tuple(s for s, k in SOURCE_KIND.items() if k == "synthetic")
MODEL_SOURCES = tuple(s for s, k in SOURCE_KIND.items() if k == "model")
NOT_MEASURED_SOURCES = SYNTHETIC_SOURCES + MODEL_SOURCES   # synthetic or model: not a measurement
SIM_SOURCE = "sim"


def source_kind(source: str) -> str:
    """"measured", "synthetic" or "model" for a run's `source` ("" when it is unknown)."""
    return SOURCE_KIND.get(str(source), "")


def is_synthetic(meta: dict) -> bool:
    """True for runs of a synthetic experiment source: they must be labelled wherever shown."""
    return str(meta.get("source", "")) in SYNTHETIC_SOURCES


def meta_float(meta: dict, key: str, default: float | None = float("nan"), *,
               required: bool = False, finite: bool = False, lenient: bool = False,
               error: type[AircapError] = SchemaError) -> float | None:
    """Metadata value `key` as a number (`default` when absent, None or empty).

    The one reader of a number in run metadata (issue 28). Raises `error` naming the run and
    key when the value is not a number, when it is absent and `required`, or when it is not
    finite and `finite` is asked for. `lenient`: those values give `default` instead of an
    error (ingest's checks, which report a bad value once, through check_metadata, and go on
    checking the samples without it)."""
    run = meta.get("run_id", "?")
    value = meta.get(key)
    missing = value is None or (isinstance(value, float) and math.isnan(value))  # pandas' NA
    raw = "" if missing else str(value).strip()
    if not raw:
        if required and not lenient:
            raise error(f"run {run}: metadata {key} is missing")
        return default
    try:
        number = float(raw)
    except ValueError:
        if lenient:
            return default
        raise error(f"run {run}: metadata {key}={raw!r} is not a number") from None
    if finite and not math.isfinite(number):
        if lenient:
            return default
        raise error(f"run {run}: metadata {key}={raw!r} is not finite")
    return number


P_ATM_RANGE_PA = (50_000.0, 120_000.0)   # an ambient pressure outside this is not one


def p_atm_pa(meta: dict, *, error: type[AircapError] = SchemaError) -> float:
    """The run's ambient pressure in Pa: metadata ``p_atm_pa``, P_ATM_DEFAULT_PA when the
    metadata has none (absent or empty). The one reader of it (issue 28).

    Raises `error` naming the run when the value is not a number or outside P_ATM_RANGE_PA."""
    value = meta_float(meta, "p_atm_pa", P_ATM_DEFAULT_PA, error=error)
    lo, hi = P_ATM_RANGE_PA
    if not lo <= value <= hi:
        raise error(f"run {meta.get('run_id', '?')}: metadata p_atm_pa={value!r} Pa is not an "
                    f"ambient pressure ({lo:g}..{hi:g} Pa)")
    return value


def stall_position(strokes: pd.DataFrame) -> int | None:
    """Position (0-based, in stroke order) of a run's stall, None when it never stalls.

    The one rule for where a run stops (issue 28). Strokes are taken in order (column `stroke`
    when present). The stall is the first stroke flagged `stalled` (kinematics: it never
    reached its end before the next edge); a table without that column (the simulator's truth
    strokes) stalls at its first stroke that is not full."""
    if "stroke" in strokes.columns:
        strokes = strokes.sort_values("stroke", kind="stable")
    stop = (strokes["stalled"].astype(bool).to_numpy() if "stalled" in strokes.columns
            else ~strokes["full"].astype(bool).to_numpy())
    first = np.flatnonzero(stop)
    return int(first[0]) if first.size else None


def strokes_before_stall(strokes: pd.DataFrame) -> tuple[int, bool]:
    """(full strokes before the stall, stalled at all) of one run's strokes.

    The full strokes before `stall_position`: a short stroke that still reached its end (a
    first stroke from mid-travel) is not counted and does not end the count. A run that never
    stalls returns (its full strokes, False)."""
    if "stroke" in strokes.columns:
        strokes = strokes.sort_values("stroke", kind="stable")
    at = stall_position(strokes)
    full = strokes["full"].astype(bool).to_numpy()
    return int(full[:at].sum()), at is not None
