"""The PLC data logger's CSV export (rig-log-format.md, section 3).

Text, UTF-8: ``# key=value`` metadata lines, one header row with units in square brackets,
one row per sample. Pressures are gauge. Time is written from the run's first sample.
The reader (`read_plc_csv`) returns the same normalized columns as the MCAP readers.
"""
from __future__ import annotations

import csv
import io
import mmap
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import BinaryIO, TextIO

import numpy as np
import pandas as pd

from pipeline.errors import InputFileError
from pipeline.formats.logrun import SIGNALS, LogRun, p_atm_from_meta
from pipeline.schema import NS_PER_S, PA_PER_BAR, p_atm_pa

# logical column -> header name in the PLC export
HEADER_NAMES = {"t_ns": "Time", "x_m": "Position", "p_a_pa": "pA", "p_b_pa": "pB",
                "p_r_pa": "pR", "p_s_pa": "pS", "valve": "Valve"}
DEFAULT_ORDER = ("t_ns", "x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa", "valve")
PRESSURE_COLUMNS = ("p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")
# unit -> factor from the unit to SI (s, m, Pa)
TIME_UNITS = {"ms": 1e-3, "s": 1.0}
POSITION_UNITS = {"mm": 1e-3, "m": 1.0}
PRESSURE_UNITS = {"bar": PA_PER_BAR, "kPa": 1e3, "Pa": 1.0, "MPa": 1e6}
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
    p_atm = p_atm_pa(meta)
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
                data[c] = rel_ns / NS_PER_S
        elif c == "x_m":
            data[c] = arr.astype(np.float64) * (1000.0 if position_unit == "mm" else 1.0)
        elif c == "valve":
            data[c] = arr.astype(np.int64)
        else:
            data[c] = (arr.astype(np.float64) - p_atm) / PRESSURE_UNITS[pressure_unit]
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
#: the metadata block and header row are searched this far: notes are free text and may be
#: long, but not without bound (a file of comment lines is not a log)
HEADER_BYTES = 1 << 20
_INT_LIMIT = 2.0 ** 62   # |time in ns| and |valve| beyond this do not fit int64 safely
SLICE_BYTES = 16 << 20  # data rows parsed per pandas call
DEFAULT_THREADS = 2


def read_plc_csv(stream: BinaryIO, path: str = "<stream>", *,
                 threads: int = DEFAULT_THREADS, slice_bytes: int = SLICE_BYTES) -> LogRun:
    """Read a PLC CSV export from a binary stream into a `LogRun` (SI units, absolute Pa).

    Detects the separator (``;`` or ``,``) from the header row and the decimal mark from the
    data; accepts the columns in any order and the units of rig-log-format.md section 3; pR
    may be absent (then p_r_pa is NaN). Time is from the run's first sample (``t_absolute``
    False). Gauge pressures become absolute with meta ``p_atm_pa`` (default 101325 Pa).

    `path` is used in messages. A real file is memory-mapped, not copied; its data rows are
    parsed in slices of about `slice_bytes` in `threads` threads (see `_Body`).

    Raises InputFileError naming the file and the problem: not UTF-8, no header row, a missing
    or repeated column, a missing or unknown unit, rows that do not parse as numbers, empty
    time or valve fields.
    """
    data = _contents(stream)
    bom = data[:3] == b"\xef\xbb\xbf"
    head = data[3 if bom else 0:HEADER_BYTES]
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
        if "\x00" in line:
            raise InputFileError(path, f"line {i + 1} holds a NUL byte: not a text line")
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
                                   f"{HEADER_BYTES} bytes hold no complete line)")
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
        keys = "; ".join(f"columns.{c}: {{name: ...}}" for c in REQUIRED if c not in names)
        raise InputFileError(path, f"header row (line {header_line_no + 1}): missing column(s) "
                                   f"{', '.join(missing)} (required: "
                                   f"{', '.join(HEADER_NAMES[c] for c in REQUIRED)}; found "
                                   f"{header_text.strip()!r}). If the columns are there under "
                                   f"other names, map them in a rig profile: {keys} "
                                   "(docs/ingest.md, 'Your own exports')")
    body_start = sum(len(line) + 1 for line in lines[:header_line_no + 1]) + (3 if bom else 0)
    decimal = "."
    if sep == ";" and data.find(b",", body_start) >= 0:
        decimal = ","  # anywhere in the data rows: it may first appear late in the file
    p_atm = p_atm_from_meta(meta, path)
    # file units -> SI: (multiply by, divide by, add); time to integer ns
    units = {"t_ns": (1e6 if factors["t_ns"][0] == "ms" else NS_PER_S, 1.0, 0.0),
             "x_m": (1.0, 1000.0 if factors["x_m"][0] == "mm" else 1.0, 0.0),
             "valve": (1.0, 1.0, 0.0),
             **{col: (factors[col][1], 1.0, p_atm) for col in PRESSURE_COLUMNS if col in names}}
    body = _Body(data, body_start, sep=sep, decimal=decimal, n_seps=header_text.count(sep),
                 usecols=usecols, first_line=header_line_no + 2, path=path)
    # With every column read, pandas refuses rows with too many fields; with unknown columns
    # left out (usecols) it would drop extra fields silently, so check every row then.
    arrays, damage = body.parse(names, units, exact=len(usecols) != len(cells),
                                threads=threads, slice_bytes=slice_bytes)
    n = arrays["t_ns"].size
    signals = {col: arrays[col] if col in arrays else np.full(n, np.nan) for col in SIGNALS}
    return LogRun(format="plc-csv", meta=meta, t_ns=arrays["t_ns"], t_absolute=False,
                  signals=signals, valve=arrays["valve"],
                  notes=notes, damage=damage, samples_lost_estimate=len(damage),
                  gauge_fields=tuple(c for c in PRESSURE_COLUMNS if c in arrays),
                  gauge_p_atm_pa=p_atm)


def _contents(stream: BinaryIO):
    """The stream's bytes: a read-only memory map for a real file (no copy), else read()."""
    import os
    try:
        fileno = stream.fileno()
        if os.fstat(fileno).st_size > 0:
            return mmap.mmap(fileno, 0, access=mmap.ACCESS_READ)
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        pass
    return stream.read()


@dataclass
class _Rows:
    """What one slice of the data rows holds, counted from its bytes."""
    lo: int            # slice start (byte offset in the file)
    hi: int            # slice end; after a dropped cut-short last line, that line's start
    lines: int         # physical lines (line ends, plus a last line without one)
    rows: int | None   # non-blank rows; None: the quick count did not settle it
    bad: list = field(default_factory=list)   # (line index in the slice, fields) of bad lines
    n_bad: int = 0
    cut_last: str | None = None  # damage note when the last line is cut short and dropped


class _Body:
    """The data rows of one export, data[start:], parsed by pandas in slices of whole lines.

    Slices are counted, then parsed, in `threads` threads (pandas' C tokenizer and number
    conversion release the GIL), each straight into its rows of preallocated columns: peak
    memory stays near the output, and a bad row is named by its line in the file.
    """

    def __init__(self, data, start: int, *, sep: str, decimal: str, n_seps: int,
                 usecols: list[int], first_line: int, path: str):
        self.data, self.start = data, start
        self.sep, self.decimal, self.n_seps = sep, decimal, n_seps
        self.usecols, self.first_line, self.path = usecols, first_line, path

    def parse(self, names: list[str], units: dict[str, tuple[float, float, float]], *,
              exact: bool, threads: int = DEFAULT_THREADS, slice_bytes: int = SLICE_BYTES
              ) -> tuple[dict[str, np.ndarray], list[str]]:
        """Columns keyed by `names`, converted by `units` (name: multiply by, divide by, add),
        and damage notes. ``t_ns`` comes out as int64 (rounded), ``valve`` as int64, the
        others as float64.

        exact: check every line's field count (needed when pandas reads only some columns:
        it then drops extra fields silently); else a quick count per slice, and the exact one
        only where the quick one does not add up (blank lines, short or long rows).
        Raises InputFileError for a row with the wrong number of fields (other than a last
        row cut short, which is dropped and reported), a value that is not a number, an
        empty time or valve field, a valve value that is not an integer.
        """
        slices = _slices(self.data, self.start, len(self.data), slice_bytes)
        counts = _pmap(lambda s: self._count(s, exact), slices, threads)
        counts = [c if c.rows is not None else self._count((c.lo, c.hi), True) for c in counts]
        self._raise_bad_lines(counts)
        damage = [c.cut_last for c in counts if c.cut_last]
        at = np.concatenate(([0], np.cumsum([c.rows for c in counts], dtype=np.int64)))
        out = {name: np.empty(int(at[-1]), dtype=np.int64 if name in ("t_ns", "valve")
                              else np.float64) for name in names}
        jobs = [(c, int(at[i])) for i, c in enumerate(counts) if c.rows]
        try:
            found = _pmap(lambda job: self._parse_into(job[0], job[1], names, units, out),
                          jobs, threads)
        except _SliceError as err:
            self._raise_value_error(err, counts)
        self._raise_bad_values(found)
        return out, damage

    def _release(self, lo: int, hi: int) -> None:
        """Unmap the pages of data[lo:hi] once read (a memory-mapped file only): they stay in
        the page cache but leave this process's resident memory, which would otherwise grow
        by the size of the file."""
        if isinstance(self.data, mmap.mmap) and hasattr(mmap, "MADV_DONTNEED"):
            lo -= lo % mmap.PAGESIZE
            try:
                self.data.madvise(mmap.MADV_DONTNEED, lo, hi - lo)
            except OSError:
                pass  # only memory is at stake

    # ------------------------------------------------------------------ counting

    def _count(self, s: tuple[int, int], exact: bool) -> _Rows:
        try:
            return self._count_lines(*s, exact)
        finally:
            self._release(*s)

    def _count_lines(self, lo: int, hi: int, exact: bool) -> _Rows:
        block = np.frombuffer(self.data, dtype=np.uint8, count=hi - lo, offset=lo)
        is_nl = block == 10
        n_nl = int(np.count_nonzero(is_nl))
        lines = n_nl + (0 if block[-1] == 10 else 1)
        if not exact:
            first_end = self.data.find(b"\n", lo, hi)
            first_end = hi if first_end < 0 else first_end
            seps = block == ord(self.sep)
            if (int(np.count_nonzero(seps)) == lines * self.n_seps
                    and int(np.count_nonzero(seps[:first_end - lo])) == self.n_seps):
                # Every line has the header's field count, unless a long row makes up for a
                # short one; pandas rejects the long row (it is not the first: checked).
                return _Rows(lo, hi, lines, lines)
            return _Rows(lo, hi, lines, None)
        starts, ends, nonblank = _lines(block, is_nl)
        counts = np.add.reduceat((block == ord(self.sep)).view(np.uint8), starts, dtype=np.int64)
        bad = np.flatnonzero((counts != self.n_seps) & nonblank)
        rows = _Rows(lo, hi, lines, int(nonblank.sum()))
        last = starts.size - 1
        if bad.size and bad[-1] == last and hi == len(self.data) and ends[last] == block.size:
            # the file's last line, without a line end: a file cut while being written
            rows.cut_last = (f"{int(counts[last]) + 1} of {self.n_seps + 1} fields, no line end")
            rows.hi, rows.rows, bad = lo + int(starts[last]), rows.rows - 1, bad[:-1]
        rows.bad = [(int(k), int(counts[k]) + 1) for k in bad[:1]]
        rows.n_bad = int(bad.size)
        return rows

    def _raise_bad_lines(self, counts: list[_Rows]) -> None:
        line0 = self.first_line
        for c in counts:
            if c.cut_last:
                c.cut_last = f"last line {line0 + c.lines - 1} is cut short ({c.cut_last}): dropped"
            line0 += c.lines
        n_bad = sum(c.n_bad for c in counts)
        if not n_bad:
            return
        line0 = self.first_line
        for c in counts:
            if c.bad:
                k, fields = c.bad[0]
                raise InputFileError(self.path, f"line {line0 + k} has {fields} field(s); the "
                                                f"header row has {self.n_seps + 1} (separator "
                                                f"{self.sep!r})" + (f"; {n_bad} such line(s)"
                                                                    if n_bad > 1 else ""))
            line0 += c.lines

    # ------------------------------------------------------------------ parsing

    def _read(self, c: _Rows, **kw) -> pd.DataFrame:
        # every column is parsed when all are rig columns: pandas then refuses long rows
        all_columns = len(self.usecols) == self.n_seps + 1
        return pd.read_csv(_SliceReader(memoryview(self.data)[c.lo:c.hi]), sep=self.sep,
                           decimal=self.decimal, header=None, index_col=False,
                           usecols=None if all_columns else self.usecols, encoding="utf-8",
                           engine="c", skip_blank_lines=True, quoting=csv.QUOTE_NONE,
                           # only an empty field is a dropout: 'NA', 'null', '#N/A' ... are
                           # not numbers and reject the file (pandas would read them as NaN)
                           keep_default_na=False, na_values=[""], **kw)

    def _parse_into(self, c: _Rows, at: int, names: list[str], units: dict, out: dict) -> list:
        """Parse slice `c` into rows at.. of `out`, converted; return the bad values found:
        [(data row, column, what, count)] (time and valve must be finite, valve integer)."""
        try:
            part = self._read(c, dtype=np.float64)
        except (ValueError, pd.errors.ParserError, UnicodeDecodeError) as exc:
            raise _SliceError(c, exc) from None
        finally:
            self._release(c.lo, c.hi)
        if len(part) != c.rows:
            raise InputFileError(self.path, f"bytes {c.lo}-{c.hi}: pandas read {len(part)} "
                                            f"rows where {c.rows} lines were counted")
        found = []
        order = self.usecols if part.shape[1] > len(names) else range(len(names))
        for name, j in zip(names, order):
            values = part.iloc[:, j].to_numpy(dtype=np.float64)
            dst = out[name][at:at + c.rows]
            mul, div, add = units[name]
            if name in ("t_ns", "valve"):
                scaled = values * mul if mul != 1.0 else values
                for kind, bad in (("empty", ~np.isfinite(values)),
                                  ("out of range", ~(np.abs(scaled) <= _INT_LIMIT))):
                    if bad.any():
                        k = np.flatnonzero(bad)
                        found.append((at + int(k[0]), name, kind, float(values[k[0]]), k.size))
                        break
                else:
                    if name == "t_ns":
                        dst[:] = np.rint(scaled)
                        continue
                    dst[:] = values
                    k = np.flatnonzero(dst != values)
                    if k.size:
                        found.append((at + int(k[0]), name, "not an integer",
                                      float(values[k[0]]), k.size))
                continue
            np.multiply(values, mul, out=dst) if mul != 1.0 else np.copyto(dst, values)
            if div != 1.0:
                np.divide(dst, div, out=dst)
            if add:
                np.add(dst, add, out=dst)
        return found

    def _raise_bad_values(self, found: list[list]) -> None:
        problems = sorted(p for part in found for p in part)
        if not problems:
            return
        row, name, kind, value, _ = problems[0]
        column = HEADER_NAMES[name]
        if kind == "empty":
            total = sum(p[4] for p in problems if p[1] == name and p[2] == kind)
            raise InputFileError(self.path, f"column {column}: {total} empty or non-numeric "
                                            f"value(s), first on data row {row + 1} (line "
                                            f"{self.first_line + row} if no blank lines)")
        raise InputFileError(self.path, f"column {column}: value {value!r} on data row "
                                        f"{row + 1} is {kind}")

    def _raise_value_error(self, err: "_SliceError", counts: list[_Rows]):
        # a long row that the quick count let through (it made up for a short one)
        recount = [self._count((c.lo, c.hi), True) if c is err.rows else c for c in counts]
        self._raise_bad_lines(recount)
        problem = (str(err.exc).strip().splitlines() or [type(err.exc).__name__])[0]
        where = ""
        line0 = self.first_line + sum(c.lines for c in counts if c.lo < err.rows.lo)
        try:
            text = self._read(err.rows, dtype=str)
            first = []  # (row, value) of the first non-number of each column
            for col in text.columns:
                values = text[col]
                numbers = pd.to_numeric(values.str.replace(",", ".") if self.decimal == ","
                                        else values, errors="coerce")
                bad = np.flatnonzero((numbers.isna() & values.notna()).to_numpy())
                if bad.size:
                    first.append((int(bad[0]), values.iloc[bad[0]]))
            if first:
                k, value = min(first)
                where = f"first on line {line0 + self._line_of_row(err.rows, k)}: {value!r}"
        except (ValueError, pd.errors.ParserError, UnicodeDecodeError):
            pass
        raise InputFileError(self.path, f"data rows do not parse as numbers (sep={self.sep!r}, "
                                        f"decimal={self.decimal!r}): "
                                        + (f"{where} ({problem})" if where else problem))

    def _line_of_row(self, c: _Rows, k: int) -> int:
        """Line index in the slice of its k-th non-blank row."""
        block = np.frombuffer(self.data, dtype=np.uint8, count=c.hi - c.lo, offset=c.lo)
        nonblank = np.flatnonzero(_lines(block, block == 10)[2])
        return int(nonblank[k]) if k < nonblank.size else k


class _SliceReader:
    """A file-like view of bytes for pandas: copies only what each read() asks for (the C
    tokenizer reads 256 KiB at a time), where io.BytesIO would copy the whole slice first."""

    def __init__(self, view: memoryview):
        self.view, self.pos = view, 0

    def read(self, n: int = -1) -> bytes:
        end = len(self.view) if n is None or n < 0 else min(self.pos + n, len(self.view))
        out = self.view[self.pos:end].tobytes()
        self.pos = end
        return out

    def __iter__(self):  # pandas counts an object as a file when it has read and __iter__
        return iter(self.view.tobytes().splitlines(keepends=True))


class _SliceError(Exception):
    def __init__(self, rows: _Rows, exc: Exception):
        super().__init__(str(exc))
        self.rows, self.exc = rows, exc


def _lines(block: np.ndarray, is_nl: np.ndarray):
    """(starts, ends, nonblank) of the lines of a byte block: start and end offsets (the end
    excludes the line end) and whether the line holds anything but a CR."""
    newlines = np.flatnonzero(is_nl)
    starts = np.concatenate(([0], newlines + 1))
    ends = np.concatenate((newlines, [block.size]))
    if starts[-1] == block.size:  # the block ends with a line end
        starts, ends = starts[:-1], ends[:-1]
    lengths = ends - starts
    cr = block[np.maximum(ends - 1, 0)] == 13
    return starts, ends, (lengths - (cr & (lengths > 0))) > 0


def _slices(data, lo: int, hi: int, size: int) -> list[tuple[int, int]]:
    """[lo, hi) cut into pieces of about `size` bytes, each ending after a line end."""
    out = []
    while lo < hi:
        cut = min(lo + max(size, 1), hi)
        if cut < hi:
            nl = data.find(b"\n", cut - 1, hi)
            cut = hi if nl < 0 else nl + 1
        out.append((lo, cut))
        lo = cut
    return out


def _pmap(fn, items: list, threads: int) -> list:
    if threads <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(min(threads, len(items))) as pool:
        return list(pool.map(fn, items))
