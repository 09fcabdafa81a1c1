"""The PLC data logger's CSV export (rig-log-format.md, section 3).

Text, UTF-8: ``# key=value`` metadata lines, one header row with units in square brackets,
one row per sample. Pressures are gauge. Time is written from the run's first sample.
The reader (`read_plc_csv`) returns the same normalized columns as the MCAP readers.
"""
from __future__ import annotations

import io
import re
from typing import BinaryIO, TextIO

import numpy as np
import pandas as pd

from pipeline.errors import InputFileError
from pipeline.formats.logrun import SIGNALS, LogRun, p_atm_from_meta
from pipeline.schema import P_ATM_DEFAULT_PA

# logical column -> header name in the PLC export
HEADER_NAMES = {"t_ns": "Time", "x_m": "Position", "p_a_pa": "pA", "p_b_pa": "pB",
                "p_r_pa": "pR", "p_s_pa": "pS", "valve": "Valve"}
DEFAULT_ORDER = ("t_ns", "x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa", "valve")
PRESSURE_COLUMNS = ("p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")
# unit -> factor from the unit to SI (s, m, Pa)
TIME_UNITS = {"ms": 1e-3, "s": 1.0}
POSITION_UNITS = {"mm": 1e-3, "m": 1.0}
PRESSURE_UNITS = {"bar": 1e5, "kPa": 1e3, "Pa": 1.0, "MPa": 1e6}
SEPARATORS = (";", ",")
DECIMALS = (".", ",")


def write_plc_csv(text_stream: TextIO, meta: dict[str, str], columns: dict[str, np.ndarray], *,
                  sep: str = ";", decimal: str = ",", time_unit: str = "ms",
                  position_unit: str = "mm", pressure_unit: str = "bar",
                  column_order: tuple[str, ...] | list[str] | None = None) -> int:
    """Write one run as a PLC CSV export to a text stream; return the number of sample rows.

    meta: run metadata, one ``# key=value`` line each. columns: as for
    `pipeline.formats.mcap_block.write_block_mcap` (``t_ns`` int64 ns since the epoch, ``x_m``
    m, pressures absolute Pa, ``valve`` 0/1). Time is written relative to the first sample in
    `time_unit`; pressures as gauge (meta ``p_atm_pa``, default 101325 Pa) in `pressure_unit`;
    NaN values as empty fields. The ``pR`` column is left out when p_r_pa is NaN throughout.
    `column_order` lists the logical column names (keys of `columns`) in the order wanted.
    Values are written with the shortest repr that round-trips the converted float.

    Raises ValueError on an unknown unit/separator/decimal mark, ``,`` as both separator and
    decimal mark, a column order that is not a permutation of the columns, newlines or ``=``
    problems in metadata, or unequal column lengths.
    """
    if sep not in SEPARATORS:
        raise ValueError(f"sep={sep!r}; expected one of {SEPARATORS}")
    if decimal not in DECIMALS:
        raise ValueError(f"decimal={decimal!r}; expected one of {DECIMALS}")
    if sep == decimal:
        raise ValueError("with ',' as decimal mark the separator must be ';'")
    for unit, table, what in ((time_unit, TIME_UNITS, "time"), (position_unit, POSITION_UNITS,
                              "position"), (pressure_unit, PRESSURE_UNITS, "pressure")):
        if unit not in table:
            raise ValueError(f"{what} unit {unit!r}; expected one of {tuple(table)}")
    t_ns = np.asarray(columns["t_ns"], dtype=np.int64)
    n = t_ns.size
    p_atm_pa = float(meta.get("p_atm_pa", P_ATM_DEFAULT_PA) or P_ATM_DEFAULT_PA)
    present = [c for c in DEFAULT_ORDER
               if not (c == "p_r_pa" and np.all(np.isnan(np.asarray(columns[c], dtype=float))))]
    order = tuple(column_order) if column_order is not None else tuple(DEFAULT_ORDER)
    if sorted(order) != sorted(DEFAULT_ORDER):
        raise ValueError(f"column_order={order!r} is not a permutation of {DEFAULT_ORDER}")
    order = tuple(c for c in order if c in present)

    units = {"t_ns": time_unit, "x_m": position_unit, "valve": None,
             **{c: pressure_unit for c in PRESSURE_COLUMNS}}
    data = {}
    for c in order:
        arr = np.asarray(columns[c])
        if arr.shape != (n,):
            raise ValueError(f"column {c} has shape {arr.shape}; expected ({n},)")
        if c == "t_ns":
            rel_ns = t_ns - t_ns[0] if n else t_ns
            if time_unit == "ms":
                data[c] = rel_ns / 1e6
            else:
                data[c] = rel_ns / 1e9
        elif c == "x_m":
            data[c] = arr.astype(np.float64) * (1000.0 if position_unit == "mm" else 1.0)
        elif c == "valve":
            data[c] = arr.astype(np.int64)
        else:
            data[c] = (arr.astype(np.float64) - p_atm_pa) / PRESSURE_UNITS[pressure_unit]
    headers = [HEADER_NAMES[c] + (f" [{units[c]}]" if units[c] else "") for c in order]
    frame = pd.DataFrame({h: data[c] for h, c in zip(headers, order)})

    for key, value in meta.items():
        key, value = str(key), str(value)
        if "\n" in key + value or "\r" in key + value or "=" in key or not key.strip():
            raise ValueError(f"metadata {key!r}={value!r} cannot be written as a '# key=value' line")
        text_stream.write(f"# {key}={value}\n")
    frame.to_csv(text_stream, sep=sep, decimal=decimal, index=False, lineterminator="\n",
                 na_rep="")
    return n


# --------------------------------------------------------------------------- reading

_HEADER_CELL = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_ ]*?)\s*(?:\[\s*([^\]]*?)\s*\])?\s*$")
_NAME_TO_COLUMN = {v.lower(): k for k, v in HEADER_NAMES.items()}
REQUIRED = ("t_ns", "x_m", "p_a_pa", "p_b_pa", "p_s_pa", "valve")
PROBE_BYTES = 1 << 16
CSV_SLICE_ROWS = 1 << 18


def read_plc_csv(stream: BinaryIO, path: str = "<stream>", *,
                 file_path: str | None = None) -> LogRun:
    """Read a PLC CSV export from a binary stream into a `LogRun` (SI units, absolute Pa).

    Detects the separator (``;`` or ``,``) from the header row and the decimal mark from the
    data; accepts the columns in any order and the units of rig-log-format.md section 3; pR
    may be absent (then p_r_pa is NaN). Time is from the run's first sample (``t_absolute``
    False). Gauge pressures become absolute with meta ``p_atm_pa`` (default 101325 Pa).

    `path` is used in messages. `file_path`, if given, is the file `stream` reads (opened by
    the caller): pandas then parses from the path, which is faster than from a Python stream.

    Raises InputFileError naming the file and the problem: not UTF-8, no header row, a missing
    or repeated column, a missing or unknown unit, rows that do not parse as numbers, empty
    time or valve fields.
    """
    data = _contents(stream)
    bom = data[:3] == b"\xef\xbb\xbf"
    if bom:
        data = data[3:]
    head = data[:PROBE_BYTES]
    lines = head.split(b"\n")
    meta: dict[str, str] = {}
    notes: list[str] = []
    skip = 0
    header = None
    for i, raw in enumerate(lines[:-1] if len(lines) > 1 else lines):
        try:
            line = raw.decode("utf-8").rstrip("\r")
        except UnicodeDecodeError:
            raise InputFileError(path, f"line {i + 1} is not UTF-8 text") from None
        if line.startswith("#"):
            body = line[1:].strip()
            if "=" in body:
                key, value = body.split("=", 1)
                key, value = key.strip(), value.strip()
                if key in meta:
                    notes.append(f"metadata key {key!r} repeated on line {i + 1}; the first is used")
                else:
                    meta[key] = value
            elif body:
                notes.append(f"comment line {i + 1} without key=value ignored")
            skip += 1
            continue
        if not line.strip():
            skip += 1
            continue
        header = (i, line)
        break
    if header is None:
        raise InputFileError(path, "no header row (only metadata lines, or the first "
                                   f"{PROBE_BYTES} bytes hold no complete line)")
    header_line_no, header_text = header
    sep = ";" if ";" in header_text else ","
    cells = header_text.split(sep)
    usecols, names, factors = [], [], {}
    for j, cell in enumerate(cells):
        m = _HEADER_CELL.match(cell)
        if not m:
            raise InputFileError(path, f"header row (line {header_line_no + 1}): column {j + 1} "
                                       f"{cell!r} is not 'Name [unit]'")
        name, unit = m.group(1), m.group(2)
        col = _NAME_TO_COLUMN.get(name.lower())
        if col is None:
            notes.append(f"column {name!r} is not a rig column; ignored")
            continue
        if col in names:
            raise InputFileError(path, f"header row: column {name!r} appears twice")
        table = (TIME_UNITS if col == "t_ns" else POSITION_UNITS if col == "x_m"
                 else PRESSURE_UNITS if col in PRESSURE_COLUMNS else None)
        if table is not None:
            if not unit:
                raise InputFileError(path, f"header row: column {name!r} has no unit "
                                           f"(expected one of {', '.join(table)})")
            if unit not in table:
                raise InputFileError(path, f"header row: column {name!r} has unknown unit "
                                           f"[{unit}] (expected one of {', '.join(table)})")
            factors[col] = (unit, table[unit])
        usecols.append(j)
        names.append(col)
    missing = [HEADER_NAMES[c] for c in REQUIRED if c not in names]
    if missing:
        raise InputFileError(path, f"header row: missing column(s) {', '.join(missing)} "
                                   f"(found {header_text.strip()!r})")
    decimal = "."
    if sep == ";":
        sample = b"\n".join(lines[header_line_no + 1:-1])
        if b"," in sample:
            decimal = ","
    body_start = sum(len(line) + 1 for line in lines[:header_line_no + 1])
    n_seps = header_text.count(sep)
    # With every column read, pandas itself refuses rows with too many fields; with unknown
    # columns left out (usecols) it would drop extra fields silently, so check every row then.
    all_columns = len(usecols) == len(cells)
    body_end, damage, n_rows = _check_field_counts(data, body_start, sep, n_seps,
                                                   header_line_no + 2, path,
                                                   exact=not all_columns)
    if body_end < len(data):
        source = io.BytesIO(data[:body_end])
    elif file_path is not None and not bom:
        source = file_path
        data = None  # pandas reads the file itself: free the copy before it parses
    else:
        source = io.BytesIO(data)
    # Parsed in slices straight into preallocated columns: pandas' parser needs about three
    # times its output while it works, so one slice at a time keeps the peak near 1x.
    arrays = {c: np.empty(n_rows, dtype=np.float64) for c in names}
    pos = 0
    try:
        with pd.read_csv(source, sep=sep, decimal=decimal, skiprows=skip, header=0,
                         usecols=None if all_columns else usecols, dtype=np.float64,
                         encoding="utf-8", engine="c", skip_blank_lines=True,
                         chunksize=CSV_SLICE_ROWS) as reader:
            for part in reader:
                if all_columns:
                    part = part.iloc[:, usecols]
                k = len(part)
                if pos + k > n_rows:  # cannot happen when the line count is right; be safe
                    grown = max(pos + k, 2 * n_rows)
                    arrays = {c: np.concatenate([a[:pos], np.empty(grown - pos)])
                              for c, a in arrays.items()}
                    n_rows = grown
                for j, c in enumerate(names):
                    arrays[c][pos:pos + k] = part.iloc[:, j].to_numpy(dtype=np.float64)
                pos += k
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        if data is None:
            with open(file_path, "rb") as fh:
                data = fh.read()
        _check_field_counts(data, body_start, sep, n_seps, header_line_no + 2, path, exact=True)
        problem = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputFileError(path, f"data rows do not parse as numbers "
                                   f"(sep={sep!r}, decimal={decimal!r}): {problem}") from None
    arrays = {c: a[:pos] for c, a in arrays.items()}
    first_data_line = header_line_no + 2
    for col in ("t_ns", "valve"):
        bad = ~np.isfinite(arrays[col])
        if bad.any():
            first = int(np.flatnonzero(bad)[0])
            raise InputFileError(path, f"column {HEADER_NAMES[col]}: {int(bad.sum())} empty or "
                                       f"non-numeric value(s), first on data row {first + 1} "
                                       f"(line {first_data_line + first} if no blank lines)")
    t_unit = factors["t_ns"][0]
    t_raw = arrays["t_ns"]
    np.multiply(t_raw, 1e6 if t_unit == "ms" else 1e9, out=t_raw)
    t_ns = np.rint(t_raw, out=t_raw).astype(np.int64)
    p_atm = p_atm_from_meta(meta, path)
    signals = {}
    x_unit = factors["x_m"][0]
    signals["x_m"] = arrays["x_m"]
    if x_unit == "mm":
        np.divide(signals["x_m"], 1000.0, out=signals["x_m"])  # our own arrays: in place
    for col in PRESSURE_COLUMNS:
        if col in arrays:
            signals[col] = arrays[col]
            np.multiply(signals[col], factors[col][1], out=signals[col])
            np.add(signals[col], p_atm, out=signals[col])
        else:
            signals[col] = np.full(t_ns.size, np.nan)
    valve = arrays["valve"]
    valve_int = valve.astype(np.int64)
    if not np.array_equal(valve_int, valve):
        first = int(np.flatnonzero(valve_int != valve)[0])
        raise InputFileError(path, f"column Valve: value {float(valve[first])!r} on data row "
                                   f"{first + 1} is not an integer")
    return LogRun(format="plc-csv", meta=meta, t_ns=t_ns, t_absolute=False,
                  signals={k: signals[k] for k in SIGNALS}, valve=valve_int,
                  notes=notes, damage=damage, samples_lost_estimate=len(damage))


def _contents(stream: BinaryIO):
    """The stream's bytes: a read-only memory map for a real file (no copy), else read()."""
    import mmap
    import os
    try:
        fileno = stream.fileno()
        if os.fstat(fileno).st_size > 0:
            return mmap.mmap(fileno, 0, access=mmap.ACCESS_READ)
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        pass
    return stream.read()


def _check_field_counts(data: bytes, start: int, sep: str, n_seps: int, first_line: int,
                        path: str, *, exact: bool) -> tuple[int, list[str], int]:
    """Check that every data row has the header's number of fields (pandas would silently
    drop extra fields with `usecols` and pad short rows with NaN).

    Returns (end of the data to parse, damage, number of data rows). A short last row without a line end (a file
    cut while being written) is dropped and reported as damage; any other row with the wrong
    field count raises InputFileError naming its line.
    """
    if len(data) <= start:
        return len(data), [], 0
    if not exact:
        # Fast path: the separators add up to the header's count on every line. Only a long
        # row can hide a short one, and pandas rejects long rows. Counted in slices, so no
        # temporary the size of the file.
        n_newlines = n_sep_total = 0
        sep_code = ord(sep)
        for lo in range(start, len(data), 1 << 24):
            block = np.frombuffer(data, dtype=np.uint8, count=min(1 << 24, len(data) - lo),
                                  offset=lo)
            n_newlines += int(np.count_nonzero(block == 10))
            n_sep_total += int(np.count_nonzero(block == sep_code))
        n_lines = n_newlines + (0 if data[-1:] == b"\n" else 1)
        if n_sep_total == n_lines * n_seps:
            return len(data), [], n_lines
    arr = np.frombuffer(data, dtype=np.uint8)[start:]
    newlines = np.flatnonzero(arr == 10)
    starts = np.concatenate(([0], newlines + 1))
    ends = np.concatenate((newlines, [arr.size]))
    if starts[-1] == arr.size:  # the file ends with a line break
        starts, ends = starts[:-1], ends[:-1]
    counts = np.add.reduceat((arr == ord(sep)).view(np.uint8), starts, dtype=np.int64)
    lengths = ends - starts
    cr = arr[np.maximum(ends - 1, 0)] == 13
    lengths = lengths - (cr & (lengths > 0))
    nonblank = lengths > 0
    bad = (counts != n_seps) & nonblank
    if not bad.any():
        return len(data), [], int(nonblank.sum())
    where = np.flatnonzero(bad)
    last = starts.size - 1
    cut_last = where[0] == last and ends[last] == arr.size
    if cut_last:
        return start + int(starts[last]), [
            f"last line {first_line + last} is cut short ({int(counts[last]) + 1} of "
            f"{n_seps + 1} fields, no line end): dropped"], int(nonblank.sum()) - 1
    k = int(where[0])
    raise InputFileError(path, f"line {first_line + k} has {int(counts[k]) + 1} field(s); the "
                               f"header row has {n_seps + 1} (separator {sep!r})"
                               + (f"; {where.size} such line(s)" if where.size > 1 else ""))
