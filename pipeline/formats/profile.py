"""Rig profiles: a declarative YAML file that says how to read a lab's own export.

A profile maps a source (a CSV dialect, or MCAP topics and fields) to the rig's fields
(rig-log-format.md, section 4). It is given by name (a shipped profile, pipeline/profiles/
NAME.yaml), by file (``--profile FILE``), or found as ``aircap-profile.yaml`` in a log's folder
or a folder above it (up to the input folder given). A user profile names a shipped
``dialect``; the dialect's profile gives the defaults and the user's keys override them.

`load_profile` validates the whole file; every problem is a ProfileError naming the file and
the key (``columns.x_m.unit``). `run_sidecar` reads ``<log file name>.run.yaml``.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from pipeline.errors import AircapError
from pipeline.formats.plc_csv import POSITION_UNITS, PRESSURE_UNITS, TIME_UNITS
from pipeline.params import load_yaml
from pipeline.schema import SIGNAL_COLUMN_NAMES

PROFILE_FILE_NAME = "aircap-profile.yaml"
SIDECAR_SUFFIX = ".run.yaml"
RIG_FIELDS = SIGNAL_COLUMN_NAMES + ("valve",)
REQUIRED_FIELDS = ("x_m", "p_a_pa", "p_b_pa", "p_s_pa", "valve")
PRESSURE_FIELDS = tuple(f for f in SIGNAL_COLUMN_NAMES if f != "x_m")
#: units a profile may name: the PLC export's (one home, plc_csv) plus those of other tools
PROFILE_TIME_UNITS = {**TIME_UNITS, "ns": 1e-9, "us": 1e-6, "µs": 1e-6, "min": 60.0}
PROFILE_POSITION_UNITS = {**POSITION_UNITS, "cm": 1e-2, "um": 1e-6, "µm": 1e-6, "in": 0.0254}
PROFILE_PRESSURE_UNITS = {**PRESSURE_UNITS, "mbar": 100.0, "hPa": 100.0,
                          "psi": 6894.757293168361}
DIALECTS = ("csv", "twincat-scope", "tia-trace", "codesys-trace", "labview-lvm", "diadem",
            "pandas-csv", "ros2", "mcap")
MCAP_DIALECTS = ("ros2", "mcap")
REFERENCES = ("gauge", "absolute")
DELIMITERS = {";": ";", ",": ",", "\\t": "\t", "\t": "\t", "tab": "\t", " ": " ",
              "space": " ", "whitespace": "whitespace"}
_TOP_KEYS = {"dialect", "description", "csv", "time", "columns", "metadata", "join",
             "auto_columns"}
_CSV_KEYS = {"delimiter", "decimal", "quotechar", "encoding", "comment", "header_row",
             "header_match", "units_row", "time_per_channel",
             "metadata_lines", "true_values", "false_values", "skip_after_header",
             "end_marker", "header"}
_TIME_KEYS = {"name", "column", "unit", "origin", "topic", "field"}
_COLUMN_KEYS = {"name", "column", "unit", "reference", "scale", "offset", "topic", "field",
                "threshold", "derive", "invert", "absent"}
_JOIN_KEYS = {"tolerance_ms", "base"}


class ProfileError(AircapError):
    """A rig profile (or a sidecar metadata file) is not valid. Names the file and the key."""

    def __init__(self, path, key: str, problem: str):
        self.path, self.key, self.problem = str(path), key, problem
        super().__init__(f"{self.path}: {key}: {problem}" if key else f"{self.path}: {problem}")


@dataclass(frozen=True)
class ColumnSpec:
    """One rig field's source: a column (CSV) or topic + field path (MCAP)."""

    rig_field: str
    name: str | None = None
    topic: str | None = None
    field: str | None = None
    unit: str | None = None
    reference: str | None = None       # pressures: gauge or absolute
    scale: float = 1.0                 # value_si = (value * scale + offset) * unit factor
    offset: float = 0.0
    threshold: float | None = None     # valve: analog above threshold = extend
    derive: str | None = None          # valve: "motion"
    invert: bool = False               # valve: 1 = retract in the source
    column: int | None = None          # CSV: the column's number (1 = first) instead of name
    absent: bool = False               # a pressure this rig has no sensor for (NaN)

    def source(self) -> str:
        if self.topic is not None:
            return f"{self.topic}:{self.field}"
        if self.name is None and self.column is not None:
            return f"column {self.column}"
        return str(self.name)


@dataclass(frozen=True)
class CsvDialect:
    delimiter: str | None = None       # None: guessed from the header row (; , tab)
    decimal: str = "."
    quotechar: str = '"'
    encoding: str = "utf-8"
    comment: str | None = "#"          # metadata 'key=value' lines start with it
    header: bool = True                # False: no header row; columns by number (column: N)
    header_row: int | None = None      # 0-based line of the header row (of the data: no header)
    header_match: str | None = None    # or: the first line matching this regex
    units_row: int | None = None       # lines after the header row holding the units
    skip_after_header: int = 0         # further lines between the header (units) and data
    time_per_channel: bool = False     # TwinCAT Scope: a time column before each value column
    metadata_lines: str = "comment"    # 'comment' (# key=value lines) or 'none'
    true_values: tuple[str, ...] = ("TRUE", "True", "true")
    false_values: tuple[str, ...] = ("FALSE", "False", "false")
    end_marker: str | None = None      # a line that ends the data (TwinCAT's 'EOF')


@dataclass(frozen=True)
class Profile:
    path: str
    dialect: str
    description: str = ""
    csv: CsvDialect = field(default_factory=CsvDialect)
    time: ColumnSpec | None = None
    time_origin: str = "first"
    columns: dict[str, ColumnSpec] = field(default_factory=dict)
    metadata: dict[str, str] = field(default_factory=dict)
    join_tolerance_ms: float = 1.0
    join_base: str = "x_m"
    auto_columns: bool = False
    digest: str = ""

    @property
    def is_mcap(self) -> bool:
        return self.dialect in MCAP_DIALECTS


# --------------------------------------------------------------------------- loading

def shipped_profiles() -> list[str]:
    """Names of the profiles shipped as package data (pipeline/profiles/*.yaml)."""
    root = resources.files("pipeline") / "profiles"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def _shipped_text(name: str) -> str | None:
    entry = resources.files("pipeline") / "profiles" / f"{name}.yaml"
    return entry.read_text(encoding="utf-8") if entry.is_file() else None


def resolve_profile(ref: str | Path) -> Profile:
    """A profile by shipped name (``twincat-scope``) or by file path. Raises ProfileError."""
    text = _shipped_text(str(ref)) if "/" not in str(ref) and not str(ref).endswith(
        (".yaml", ".yml")) else None
    if text is not None:
        return parse_profile(text, f"profile {ref}")
    path = Path(ref)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ProfileError(ref, "", "no such profile file, and not a shipped profile "
                                    f"(shipped: {', '.join(shipped_profiles())})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProfileError(ref, "", f"cannot be read ({exc})") from None
    return parse_profile(text, str(path))


def parse_profile(text: str, where: str) -> Profile:
    """Validate a profile's YAML text; merge it over its dialect's shipped profile."""
    raw = _yaml_mapping(text, where)
    dialect = raw.get("dialect", "csv")
    if not isinstance(dialect, str) or dialect not in DIALECTS:
        raise ProfileError(where, "dialect", f"{dialect!r} is not a dialect; expected one of "
                                             f"{', '.join(DIALECTS)}")
    base: dict = {}
    if dialect != "csv" and dialect != "mcap":
        shipped = _shipped_text(dialect)
        if shipped is not None:
            base = _yaml_mapping(shipped, f"profile {dialect}")
            base.pop("dialect", None)
    merged = _merge(base, raw)
    digest = hashlib.sha256((text + "\0" + repr(sorted(base.items()))).encode()).hexdigest()
    return _build(merged, where, dialect, digest)


def _yaml_mapping(text: str, where: str) -> dict:
    try:
        raw = load_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" (line {mark.line + 1})" if mark is not None else ""
        raise ProfileError(where, "", f"is not valid YAML{line}: "
                                      f"{getattr(exc, 'problem', exc)}") from None
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ProfileError(where, "", f"must be a YAML mapping, not {type(raw).__name__}")
    return raw


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and k != "columns":
            out[k] = _merge(out[k], v)
        elif k == "columns" and isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **v}   # a field named by the user replaces the dialect's
        else:
            out[k] = v
    return out


def _unknown(mapping: dict, allowed: set, where: str, prefix: str) -> None:
    for k in mapping:
        if k not in allowed:
            raise ProfileError(where, f"{prefix}{k}", f"unknown key; expected one of "
                                                       f"{', '.join(sorted(allowed))}")


def _mapping(value, where: str, key: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ProfileError(where, key, f"must be a mapping, not {value!r}")
    return value


def _str(value, where: str, key: str, *, allow_none: bool = True) -> str | None:
    if value is None and allow_none:
        return None
    if not isinstance(value, (str, int, float)) or isinstance(value, bool):
        raise ProfileError(where, key, f"must be a string, not {value!r}")
    return str(value)


def _number(value, where: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProfileError(where, key, f"must be a number, not {value!r}")
    if not math.isfinite(float(value)):
        raise ProfileError(where, key, f"must be finite, not {value!r}")
    return float(value)


def _int(value, where: str, key: str, lo: int = 0) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise ProfileError(where, key, f"must be an integer >= {lo}, not {value!r}")
    return value


def _unit_table(rig_field: str) -> dict[str, float] | None:
    if rig_field == "t_ns":
        return PROFILE_TIME_UNITS
    if rig_field == "x_m":
        return PROFILE_POSITION_UNITS
    if rig_field in PRESSURE_FIELDS:
        return PROFILE_PRESSURE_UNITS
    return None


def _column(rig_field: str, raw, where: str, key: str, mcap: bool) -> ColumnSpec:
    if isinstance(raw, str):
        raw = {"name": raw}
    raw = _mapping(raw, where, key)
    _unknown(raw, _TIME_KEYS if rig_field == "t_ns" else _COLUMN_KEYS, where, key + ".")
    spec = {k: raw.get(k) for k in ("name", "topic", "field", "unit", "reference")}
    for k in ("name", "topic", "field", "unit", "reference"):
        spec[k] = _str(spec[k], where, f"{key}.{k}")
    derive = _str(raw.get("derive"), where, f"{key}.derive")
    column = raw.get("column")
    if column is not None:
        if mcap:
            raise ProfileError(where, f"{key}.column", "an MCAP dialect names topic and field")
        column = _int(column, where, f"{key}.column", lo=1)
    absent = raw.get("absent", False)
    if not isinstance(absent, bool):
        raise ProfileError(where, f"{key}.absent", f"must be true or false, not {absent!r}")
    if absent:
        if rig_field not in PRESSURE_FIELDS:
            raise ProfileError(where, f"{key}.absent", "only a pressure may be absent (no "
                                                       "sensor); x_m and the valve are needed")
        if set(raw) - {"absent"}:
            raise ProfileError(where, key, "an absent field has no other keys")
        return ColumnSpec(rig_field, absent=True)
    if derive is not None:
        if rig_field != "valve":
            raise ProfileError(where, f"{key}.derive", "only the valve can be derived")
        if derive != "motion":
            raise ProfileError(where, f"{key}.derive", f"{derive!r}; expected 'motion'")
    elif mcap:
        if rig_field != "t_ns" and (spec["topic"] is None or spec["field"] is None):
            raise ProfileError(where, key, "needs 'topic' and 'field' (an MCAP dialect)")
    elif spec["name"] is None and column is None and rig_field != "t_ns":
        raise ProfileError(where, f"{key}.name", "missing: the column's header name (or "
                                                 "column: N, its number)")
    elif spec["name"] is not None and column is not None:
        raise ProfileError(where, f"{key}.column", "give name or column, not both")
    table = _unit_table(rig_field)
    if spec["unit"] is not None:
        if table is None:
            raise ProfileError(where, f"{key}.unit", f"{rig_field} has no unit")
        if spec["unit"] not in table and not (rig_field == "t_ns" and spec["unit"] == "iso"):
            extra = ", iso (date-time text)" if rig_field == "t_ns" else ""
            raise ProfileError(where, f"{key}.unit", f"unknown unit {spec['unit']!r}; expected "
                                                     f"one of {', '.join(table)}{extra}")
    if spec["reference"] is not None:
        if rig_field not in PRESSURE_FIELDS:
            raise ProfileError(where, f"{key}.reference", "only pressures have a reference")
        if spec["reference"] not in REFERENCES:
            raise ProfileError(where, f"{key}.reference", f"{spec['reference']!r}; expected "
                                                          "gauge or absolute")
    scale = _number(raw.get("scale", 1.0), where, f"{key}.scale")
    offset = _number(raw.get("offset", 0.0), where, f"{key}.offset")
    if scale == 0.0:
        raise ProfileError(where, f"{key}.scale", "must not be 0")
    threshold = raw.get("threshold")
    if threshold is not None:
        if rig_field != "valve":
            raise ProfileError(where, f"{key}.threshold", "only the valve has a threshold")
        threshold = _number(threshold, where, f"{key}.threshold")
    invert = raw.get("invert", False)
    if not isinstance(invert, bool):
        raise ProfileError(where, f"{key}.invert", f"must be true or false, not {invert!r}")
    return ColumnSpec(rig_field, spec["name"], spec["topic"], spec["field"], spec["unit"],
                      spec["reference"], scale, offset, threshold, derive, invert, column)


def _build(raw: dict, where: str, dialect: str, digest: str) -> Profile:
    _unknown(raw, _TOP_KEYS, where, "")
    mcap = dialect in MCAP_DIALECTS
    csv_raw = _mapping(raw.get("csv"), where, "csv")
    _unknown(csv_raw, _CSV_KEYS, where, "csv.")
    if mcap and csv_raw:
        raise ProfileError(where, "csv", f"dialect {dialect} is MCAP: a csv block does not apply")
    kw: dict[str, Any] = {}
    if "delimiter" in csv_raw:
        d = csv_raw["delimiter"]
        if d not in DELIMITERS:
            raise ProfileError(where, "csv.delimiter", f"{d!r}; expected one of "
                                                       "';' ',' '\\t' tab ' ' whitespace")
        kw["delimiter"] = DELIMITERS[d]
    if "decimal" in csv_raw:
        if csv_raw["decimal"] not in (".", ","):
            raise ProfileError(where, "csv.decimal", f"{csv_raw['decimal']!r}; expected '.' or ','")
        kw["decimal"] = csv_raw["decimal"]
    for k in ("quotechar", "encoding", "comment", "header_match", "end_marker"):
        if k in csv_raw:
            kw[k] = _str(csv_raw[k], where, f"csv.{k}")
    if kw.get("quotechar") is not None and len(kw["quotechar"]) != 1:
        raise ProfileError(where, "csv.quotechar", "must be one character")
    if "encoding" in kw:
        import codecs
        try:
            codecs.lookup(kw["encoding"])
        except LookupError:
            raise ProfileError(where, "csv.encoding", f"unknown encoding {kw['encoding']!r}") from None
    if kw.get("header_match") is not None:
        import re
        try:
            re.compile(kw["header_match"])
        except re.error as exc:
            raise ProfileError(where, "csv.header_match", f"not a regular expression ({exc})") from None
    for k in ("header_row", "units_row", "skip_after_header"):
        if k in csv_raw:
            kw[k] = _int(csv_raw[k], where, f"csv.{k}", lo=1 if k == "units_row" else 0)
    if "header" in csv_raw:
        if not isinstance(csv_raw["header"], bool):
            raise ProfileError(where, "csv.header", "must be true or false")
        kw["header"] = csv_raw["header"]
    if "time_per_channel" in csv_raw:
        if not isinstance(csv_raw["time_per_channel"], bool):
            raise ProfileError(where, "csv.time_per_channel", "must be true or false")
        kw["time_per_channel"] = csv_raw["time_per_channel"]
    if "metadata_lines" in csv_raw:
        if csv_raw["metadata_lines"] not in ("comment", "none"):
            raise ProfileError(where, "csv.metadata_lines", "expected comment ('# key=value' "
                                                            "lines are run metadata) or none")
        kw["metadata_lines"] = csv_raw["metadata_lines"]
    for k in ("true_values", "false_values"):
        if k in csv_raw:
            v = csv_raw[k]
            if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
                raise ProfileError(where, f"csv.{k}", "must be a list of strings")
            kw[k] = tuple(v)
    if kw.get("delimiter") == kw.get("decimal", ".") == ",":
        raise ProfileError(where, "csv.decimal", "',' is also the delimiter")
    csv = CsvDialect(**kw)
    if not csv.header and (csv.units_row is not None or csv.time_per_channel):
        raise ProfileError(where, "csv.header", "without a header row there is no units row "
                                                "or channel row")

    time_raw = raw.get("time")
    time = None
    origin = "first"
    if time_raw is not None:
        time_map = _mapping(time_raw, where, "time")
        origin = time_map.get("origin", "first")
        if origin not in ("first", "as-written"):
            raise ProfileError(where, "time.origin", f"{origin!r}; expected first (times from "
                                                     "the first sample) or as-written")
        time = _column("t_ns", {k: v for k, v in time_map.items() if k != "origin"},
                       where, "time", mcap)
        if not mcap and not csv.time_per_channel and time.name is None and time.column is None:
            raise ProfileError(where, "time.name", "missing: the time column's header name "
                                                   "(or column: N)")
        if time.unit is None and not mcap and csv.units_row is None and not csv.time_per_channel:
            raise ProfileError(where, "time.unit", "missing: the unit of the time column "
                                                   f"({', '.join(PROFILE_TIME_UNITS)}, iso)")
    columns_raw = _mapping(raw.get("columns"), where, "columns")
    columns = {}
    for name, spec in columns_raw.items():
        if name not in RIG_FIELDS:
            raise ProfileError(where, f"columns.{name}", f"not a rig field; expected one of "
                                                         f"{', '.join(RIG_FIELDS)}")
        if spec is None:
            continue  # `p_r_pa: null` removes a dialect's default
        columns[name] = _column(name, spec, where, f"columns.{name}", mcap)
    meta_raw = _mapping(raw.get("metadata"), where, "metadata")
    metadata = {}
    for k, v in meta_raw.items():
        if not isinstance(k, str) or isinstance(v, (dict, list)) or v is None:
            raise ProfileError(where, f"metadata.{k}", f"must be a plain value, not {v!r}")
        metadata[k] = _meta_text(v)
    join_raw = _mapping(raw.get("join"), where, "join")
    _unknown(join_raw, _JOIN_KEYS, where, "join.")
    tol = _number(join_raw.get("tolerance_ms", 1.0), where, "join.tolerance_ms")
    if tol < 0:
        raise ProfileError(where, "join.tolerance_ms", "must be >= 0")
    base = join_raw.get("base", "x_m")
    if base not in RIG_FIELDS:
        raise ProfileError(where, "join.base", f"{base!r} is not a rig field")
    auto = raw.get("auto_columns", False)
    if not isinstance(auto, bool):
        raise ProfileError(where, "auto_columns", "must be true or false")
    return Profile(where, dialect, str(raw.get("description", "")), csv, time, origin,
                   columns, metadata, tol, base, auto, digest)


def _meta_text(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


# --------------------------------------------------------------------------- per folder

def folder_profile(log: Path, root: Path | None) -> Path | None:
    """The nearest ``aircap-profile.yaml`` in the folder of `log` or a folder above it,
    up to and including `root` (the input folder given); None if there is none."""
    folder = log.parent
    stop = root.resolve() if root is not None else None
    while True:
        candidate = folder / PROFILE_FILE_NAME
        if candidate.is_file():
            return candidate
        if stop is None or folder.resolve() == stop or folder.parent == folder:
            return None
        folder = folder.parent


# --------------------------------------------------------------------------- sidecar

def sidecar_path(log: Path) -> Path:
    return log.with_name(log.name + SIDECAR_SUFFIX)


def run_sidecar(log: Path) -> tuple[dict[str, str], str]:
    """Run metadata from ``<log file name>.run.yaml`` beside `log` and the sha256 of its
    bytes; ({}, "") when there is none. Raises ProfileError naming the key."""
    path = sidecar_path(log)
    if not path.is_file():
        return {}, ""
    try:
        data = path.read_bytes()
        text = data.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ProfileError(path, "", f"cannot be read ({exc})") from None
    raw = _yaml_mapping(text, str(path))
    meta = {}
    for k, v in raw.items():
        if not isinstance(k, str) or isinstance(v, (dict, list)) or v is None:
            raise ProfileError(path, str(k), f"must be a plain value (a run metadata key), "
                                             f"not {v!r}")
        meta[k] = _meta_text(v)
    return meta, hashlib.sha256(data).hexdigest()


def merge_metadata(path: str, from_log: dict[str, str], sidecar: dict[str, str],
                   profile_meta: dict[str, str], sidecar_name: str) -> tuple[dict[str, str], list[str]]:
    """Profile defaults < sidecar < the log. A key that the log and the sidecar both give with
    different values is an error (returns the merged metadata and notes)."""
    from pipeline.errors import InputFileError

    out = dict(profile_meta)
    out.update(sidecar)
    notes = []
    for k, v in from_log.items():
        if k in sidecar and sidecar[k] != v:
            raise InputFileError(path, f"metadata {k}={v!r} in the log but {k}={sidecar[k]!r} "
                                       f"in {sidecar_name}: the sidecar must not contradict it")
        out[k] = v
    if sidecar:
        notes.append(f"run metadata from {sidecar_name}: {', '.join(sorted(sidecar))}")
    given = sorted(set(profile_meta) - set(sidecar) - set(from_log))
    if given:
        notes.append(f"run metadata from the profile: {', '.join(given)}")
    return out, notes
