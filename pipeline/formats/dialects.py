"""CSV-like exports of other tools read through a rig profile (rig-log-format.md, section 4).

One reader for every text dialect (TwinCAT Scope, TIA Portal trace, CODESYS trace, LabVIEW
LVM, DIAdem, pandas `to_csv`, the spec's own layout with other names): the dialect's settings
(`profile.csv`: delimiter, decimal mark, quoting, encoding, header row, units row, a time column
per channel) say where the header and the data are, the profile's `columns` which column is
which rig field. Foreign exports are small (a scope buffer, a trace): the file is decoded as
text and parsed by one `pandas.read_csv` call with every field as a string, so that each
field that is not a number can be named with its line and column.
"""
from __future__ import annotations

import csv
import io
import re

import numpy as np
import pandas as pd

from pipeline.errors import InputFileError
from pipeline.formats.logrun import LogRun
from pipeline.formats.profile import (PROFILE_POSITION_UNITS, PROFILE_PRESSURE_UNITS,
                                      PROFILE_TIME_UNITS, ColumnSpec, Profile)
from pipeline.formats.rigmap import Channel, build_logrun, missing_fields_message, time_to_ns

_SHOWN_CHARS = 160


def _shown(line: str) -> str:
    return repr(line if len(line) <= _SHOWN_CHARS else line[:_SHOWN_CHARS] + "...")


def _decode(data: bytes, path: str, encoding: str) -> str:
    if encoding.replace("-", "").lower() in ("utf8", "utf8sig") and data[:3] == b"\xef\xbb\xbf":
        data = data[3:]
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise InputFileError(path, f"line {line} is not {encoding} text (the profile's "
                                   "csv.encoding)") from None


def _guess_delimiter(line: str) -> str:
    counts = {d: line.count(d) for d in ("\t", ";", ",")}
    return max(counts, key=lambda d: counts[d]) if any(counts.values()) else ","


def _cells(line: str, delimiter: str, quotechar: str) -> list[str]:
    if delimiter == "whitespace":
        return line.split()
    return next(csv.reader([line], delimiter=delimiter, quotechar=quotechar))


def read_profiled_csv(data: bytes, path: str, profile: Profile) -> LogRun:
    """Read a text export through `profile` into a LogRun (SI units, absolute Pa).

    Raises InputFileError naming the file and, where it is the profile that does not fit, the
    header row as read, the columns found and the profile key to write.
    """
    d = profile.csv
    text = _decode(data, path, d.encoding)
    lines = text.splitlines()
    meta: dict[str, str] = {}
    notes: list[str] = []
    header_i = _header_line(lines, d, path, meta, notes)
    header_text = lines[header_i]
    delimiter = d.delimiter or _guess_delimiter(header_text)
    header = [c.strip() for c in _cells(header_text, delimiter, d.quotechar)]
    if not d.header:  # no header row: the columns are numbered, the data start here
        header = [f"#{j + 1}" for j in range(len(header))]
    units = None
    after = header_i + (1 if d.header else 0)
    if d.units_row is not None:
        ui = header_i + d.units_row
        if ui >= len(lines):
            raise InputFileError(path, f"no units row {d.units_row} line(s) below the header "
                                       f"row (line {header_i + 1}; profile csv.units_row)")
        units = [c.strip() for c in _cells(lines[ui], delimiter, d.quotechar)]
        after = ui + 1
    after += d.skip_after_header
    if d.time_per_channel:  # the data begin after the blank line that ends the header block
        while after < len(lines) and lines[after].strip():
            after += 1
    while after < len(lines) and not lines[after].strip():
        after += 1
    if d.time_per_channel:
        names = [header[k] for k in range(1, len(header), 2)]
        index = {name: 2 * k + 1 for k, name in enumerate(names)}
    else:
        names = header
        index = {}
        for j, name in enumerate(header):
            index.setdefault(name, j)
    where = (f"header row (line {header_i + 1}) {_shown(header_text)}" if d.header else
             f"first data row (line {header_i + 1}; no header row) {_shown(header_text)}")
    specs = {k: _numbered(v, index, d, path) for k, v in profile.columns.items()}
    time_spec = _numbered(profile.time, index, d, path) if profile.time is not None else None
    if profile.auto_columns:
        auto_time, auto = auto_map(names)
        for k, v in auto.items():
            specs.setdefault(k, v)
        if time_spec is None:
            time_spec = auto_time
    probe = Profile(profile.path, profile.dialect, columns=specs)
    message = missing_fields_message(probe, names, f"columns in the {where}")
    if message:
        raise InputFileError(path, message)
    wanted = [s for s in specs.values() if s.derive is None and not s.absent]
    absent = [s.rig_field for s in specs.values() if s.absent]
    if absent:
        notes.append(f"no sensor for {', '.join(absent)} (profile: absent)")
    for s in wanted:
        if s.name not in index:
            raise InputFileError(path, f"columns.{s.rig_field}.name {s.name!r} is not in the "
                                       f"{where}; the columns found: "
                                       f"{', '.join(repr(n) for n in names if n)}")
    if not d.time_per_channel:
        if time_spec is None or time_spec.name is None:
            raise InputFileError(path, f"no time column: write time: {{name: ..., unit: ...}} "
                                       f"in the profile; the columns found: "
                                       f"{', '.join(repr(n) for n in names if n)}")
        if time_spec.name not in index:
            raise InputFileError(path, f"time.name {time_spec.name!r} is not in the {where}; "
                                       f"the columns found: "
                                       f"{', '.join(repr(n) for n in names if n)}")
    stop = len(lines)
    if d.end_marker is not None:
        stop = next((i for i in range(after, len(lines)) if lines[i].strip() == d.end_marker),
                    len(lines))
        if stop < len(lines) and any(ln.strip() for ln in lines[stop + 1:]):
            notes.append(f"{sum(1 for ln in lines[stop + 1:] if ln.strip())} line(s) after the "
                         f"end marker {d.end_marker!r} (line {stop + 1}) ignored")
    body = "\n".join(lines[after:stop])
    if not body.strip():
        raise InputFileError(path, f"no data rows after the {where}")
    try:
        frame = pd.read_csv(io.StringIO(body), sep=r"\s+" if delimiter == "whitespace"
                            else delimiter, header=None, dtype=str, keep_default_na=False,
                            quotechar=d.quotechar, skip_blank_lines=True, engine="c"
                            if delimiter != "whitespace" else "python")
    except (pd.errors.ParserError, ValueError) as exc:
        raise InputFileError(path, f"data rows after line {after} do not parse ({exc})") from None
    # pandas skips blank lines: the file's line number of each row
    nonblank = [i for i, line in enumerate(lines[after:stop], start=after + 1) if line.strip()]
    line_of = np.asarray(nonblank[:len(frame)], dtype=np.int64)

    def column(j: int, label: str, spec: ColumnSpec | None, *, allow_empty: bool) -> np.ndarray:
        if j >= frame.shape[1]:
            raise InputFileError(path, f"column {label!r} (field {j + 1}) is beyond the "
                                       f"{frame.shape[1]} fields of the data rows")
        return _numbers(frame.iloc[:, j], label, line_of, d, path, allow_empty)

    unit_of = {}
    if units is not None:
        for s in wanted + ([time_spec] if time_spec is not None else []):
            j = index.get(s.name) if s.name is not None else None
            if s.unit is None and j is not None and j < len(units):
                unit_of[s.rig_field] = _unit_from_cell(units[j])
    channels = {}
    t_ns = None
    if d.time_per_channel:
        time_unit = time_spec.unit if time_spec is not None and time_spec.unit else "ms"
        keep = None
        for s in wanted:
            j = index[s.name]
            t = column(j - 1, f"time of {s.name}", None, allow_empty=True)
            v = column(j, s.name, s, allow_empty=True)
            ok = ~np.isnan(t)  # channels of other lengths end with empty fields
            channels[s.rig_field] = Channel(_with_unit(s, unit_of), v[ok],
                                            time_to_ns(t[ok], time_unit))
            keep = ok if keep is None else keep
        t_absolute = False
    else:
        tj = index[time_spec.name]
        unit = time_spec.unit or unit_of.get("t_ns")
        if unit == "iso":
            raw = frame.iloc[:, tj].str.strip()
            stamps = pd.to_datetime(raw, errors="coerce", utc=True, format="ISO8601")
            if stamps.isna().any():
                i = int(np.flatnonzero(stamps.isna().to_numpy())[0])
                raise InputFileError(path, f"line {line_of[i]}: time {raw.iloc[i]!r} in column "
                                           f"{time_spec.name!r} is not an ISO 8601 date-time")
            t_ns = stamps.astype("int64").to_numpy()
            t_absolute = True
        else:
            if unit not in PROFILE_TIME_UNITS:
                raise InputFileError(path, f"time column {time_spec.name!r}: unit "
                                           f"{unit!r} unknown: write time.unit in the profile "
                                           f"({', '.join(PROFILE_TIME_UNITS)}, iso)")
            t = column(tj, time_spec.name, None, allow_empty=False)
            t_ns = time_to_ns(t, unit)
            t_absolute = False
        if profile.time_origin == "first" and not t_absolute and t_ns.size:
            t_ns = t_ns - t_ns[0]
        for s in wanted:
            channels[s.rig_field] = Channel(_with_unit(s, unit_of),
                                            column(index[s.name], s.name, s,
                                                   allow_empty=s.rig_field != "valve"))
    if "valve" in specs and specs["valve"].derive is not None:
        channels["valve"] = Channel(specs["valve"], np.zeros(0))
    ignored = [n for n in names if n and n not in {s.name for s in wanted}
               and (time_spec is None or n != time_spec.name)]
    if ignored:
        notes.append(f"{len(ignored)} column(s) not mapped by the profile ignored: "
                     + ", ".join(ignored[:12]) + (" ..." if len(ignored) > 12 else ""))
    run_profile = profile if specs == profile.columns else Profile(
        profile.path, profile.dialect, columns=specs, join_tolerance_ms=profile.join_tolerance_ms,
        join_base=profile.join_base)
    return build_logrun(path, run_profile, meta, channels, t_ns, t_absolute=t_absolute,
                        fmt=f"profile-{profile.dialect}", notes=notes)


def _numbered(spec: ColumnSpec, index: dict[str, int], d, path: str) -> ColumnSpec:
    """A spec that names its column by number (column: N) gets the label '#N' in `index`."""
    if spec.column is None:
        return spec
    if d.time_per_channel:
        raise InputFileError(path, f"columns.{spec.rig_field}.column: a dialect with a time "
                                   "column per channel names its channels")
    from dataclasses import replace
    index[f"#{spec.column}"] = spec.column - 1
    return replace(spec, name=f"#{spec.column}")


def _with_unit(spec: ColumnSpec, unit_of: dict[str, str]) -> ColumnSpec:
    if spec.unit is not None or spec.rig_field not in unit_of:
        return spec
    from dataclasses import replace
    return replace(spec, unit=unit_of[spec.rig_field])


_UNIT_CELL = re.compile(r"^\s*\[?\s*([^\]\s(]+)")


def _unit_from_cell(cell: str) -> str | None:
    m = _UNIT_CELL.match(cell)
    return m.group(1) if m else None


def _header_line(lines: list[str], d, path: str, meta: dict, notes: list) -> int:
    """Index of the header row; `# key=value` lines before it (csv.comment) are metadata."""
    pattern = re.compile(d.header_match) if d.header_match else None
    for i, line in enumerate(lines):
        if d.header_row is not None:
            if i < d.header_row:
                _metadata_line(line, d, meta, notes, i)
                continue
            return i
        if d.comment and line.startswith(d.comment):
            _metadata_line(line, d, meta, notes, i)
            continue
        if pattern is not None:
            if pattern.search(line):
                return i
            continue
        if line.strip():
            return i
    if d.header_row is not None:
        raise InputFileError(path, f"has {len(lines)} lines: no header row at line "
                                   f"{d.header_row + 1} (profile csv.header_row)")
    if pattern is not None:
        first = next((ln for ln in lines if ln.strip()), "")
        raise InputFileError(path, f"no line matches the header pattern {d.header_match!r} "
                                   f"(profile csv.header_match); the first line: {_shown(first)}")
    raise InputFileError(path, "holds no header row (only comment or blank lines)")


def _metadata_line(line: str, d, meta: dict, notes: list, i: int) -> None:
    if d.metadata_lines != "comment" or not d.comment or not line.startswith(d.comment):
        return
    body = line[len(d.comment):].strip()
    if "=" in body:
        key, value = (x.strip() for x in body.split("=", 1))
        if key in meta:
            notes.append(f"metadata key {key!r} repeated on line {i + 1}; the first is used")
        else:
            meta[key] = value


def _numbers(col: pd.Series, label: str, line_of: np.ndarray, d, path: str,
             allow_empty: bool) -> np.ndarray:
    s = col.str.strip()
    truth = s.isin(d.true_values)
    falsity = s.isin(d.false_values)
    text = s.str.replace(",", ".", regex=False) if d.decimal == "," else s
    empty = s == ""
    values = pd.to_numeric(text.where(~(truth | falsity | empty), None), errors="coerce")
    out = np.array(values.to_numpy(dtype=np.float64, na_value=np.nan))
    out[truth.to_numpy()] = 1.0
    out[falsity.to_numpy()] = 0.0
    bad = np.isnan(out) & ~empty.to_numpy()
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputFileError(path, f"line {line_of[i]}: column {label!r} holds {s.iloc[i]!r}, "
                                   f"not a number ({int(bad.sum())} such field(s); decimal mark "
                                   f"{d.decimal!r}: profile csv.decimal)")
    if not allow_empty and empty.any():
        i = int(np.flatnonzero(empty.to_numpy())[0])
        raise InputFileError(path, f"line {line_of[i]}: column {label!r} is empty")
    return out


# --------------------------------------------------------------------------- unit names

_AUTO_BASES = {"x": "x_m", "pos": "x_m", "position": "x_m", "p_a": "p_a_pa", "p_b": "p_b_pa",
               "p_r": "p_r_pa", "p_s": "p_s_pa"}
_AUTO_TIME = re.compile(r"^(?:t|time)_(ns|us|ms|s|min)$", re.IGNORECASE)


def auto_map(names: list[str]) -> tuple[ColumnSpec | None, dict[str, ColumnSpec]]:
    """Rig fields from column names that carry their unit (pandas-csv): ``t_s``/``time_ms``;
    ``x_m``/``x_mm``; ``p_a_pa``, ``p_a_bar`` (absolute), ``p_a_gauge_pa``/``p_a_gauge_bar``
    (gauge); ``valve``. The first column of a pandas `to_csv` (an empty name: the index) is
    the time when no time column is named and the index is named ``t_s`` or the like."""
    units = {u.lower(): u for u in (*PROFILE_POSITION_UNITS, *PROFILE_PRESSURE_UNITS)}
    time = None
    cols: dict[str, ColumnSpec] = {}
    for name in names:
        m = _AUTO_TIME.match(name)
        if m and time is None:
            time = ColumnSpec("t_ns", name=name, unit=m.group(1).lower())
            continue
        if name.lower() == "valve":
            cols.setdefault("valve", ColumnSpec("valve", name=name))
            continue
        low = name.lower()
        for base, rig in _AUTO_BASES.items():
            if not low.startswith(base + "_"):
                continue
            rest = low[len(base) + 1:]
            ref = "absolute"
            if rest.startswith("gauge_"):
                ref, rest = "gauge", rest[len("gauge_"):]
            elif rest.startswith("abs_"):
                rest = rest[len("abs_"):]
            unit = units.get(rest)
            if unit is None:
                continue
            table = PROFILE_POSITION_UNITS if rig == "x_m" else PROFILE_PRESSURE_UNITS
            if unit not in table:
                continue
            cols.setdefault(rig, ColumnSpec(rig, name=name, unit=unit,
                                            reference=None if rig == "x_m" else ref))
            break
    return time, cols
