"""Normalized runs as Parquet: the sample table plus the run metadata in the file's key-value
metadata (key ``aircap.run``, JSON of string values). Written atomically.
"""
from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.errors import InputFileError
from pipeline.formats.atomic import atomic_write_bytes
from pipeline.schema import SAMPLE_COLUMN_NAMES, first_seconds, validate_samples

META_KEY = b"aircap.run"

# How a run file's columns are written (a one-hour 1 kHz run, CPU, docs/ingest.md "Performance"):
# t_s has as many values as samples: no dictionary (it only costs time), byte-stream split and
# zstd (0.24 MB); the ADC-quantized channels are dictionary-encoded, their pages not compressed
# (the indices are bit-packed already: 19 MB written in 0.28 s and its used columns read in
# 0.061 s, against 15 MB, 0.32 s and 0.074 s with zstd on them too); statistics only for t_s,
# the one column whose statistics are read (read_run_head, read_run_span_s)
RUN_PARQUET_OPTIONS = {
    "compression": {name: ("zstd" if name == "t_s" else "none") for name in SAMPLE_COLUMN_NAMES},
    "use_byte_stream_split": ["t_s"],
    "use_dictionary": [name for name in SAMPLE_COLUMN_NAMES if name != "t_s"],
    "write_statistics": ["t_s"],
}


def write_run(path: str | Path, meta: dict[str, str], samples: pd.DataFrame) -> None:
    """Write one normalized run (schema-validated sample table + metadata) to `path` atomically."""
    validate_samples(samples, where=str(path))
    table = arrow_table(samples)
    existing = table.schema.metadata or {}
    table = table.replace_schema_metadata(
        {**existing, META_KEY: json.dumps({str(k): str(v) for k, v in meta.items()},
                                          sort_keys=True).encode()})
    buf = io.BytesIO()
    pq.write_table(table, buf, **RUN_PARQUET_OPTIONS)
    atomic_write_bytes(path, buf.getvalue())


def arrow_column(values: np.ndarray) -> pa.Array:
    """The column as pa.Table.from_pandas makes it (NaN of a float column as null), without
    its per-value conversion: the values' buffer as is, nulls as a bitmap from isnan."""
    values = np.ascontiguousarray(values)
    kind = pa.from_numpy_dtype(values.dtype)
    valid, nulls = None, 0
    if values.dtype.kind == "f":
        nan = np.isnan(values)
        nulls = int(np.count_nonzero(nan))
        if nulls:
            valid = pa.py_buffer(np.packbits(~nan, bitorder="little"))
    return pa.Array.from_buffers(kind, values.size, [valid, pa.py_buffer(values)],
                                 null_count=nulls)


def arrow_table(samples: pd.DataFrame) -> pa.Table:
    """pa.Table.from_pandas(samples, preserve_index=False) for a table of numeric columns: the
    same schema (with its pandas metadata), values and nulls, column by column from the
    arrays (a one-hour 1 kHz run: 0.03 s instead of 0.08 s). Written tables go through it
    (write_run, the kinematics stage's velocity tables)."""
    schema = pa.Schema.from_pandas(samples, preserve_index=False)
    return pa.Table.from_arrays([arrow_column(samples[name].to_numpy())
                                 for name in schema.names], schema=schema)


def read_run(path: str | Path, columns: tuple[str, ...] | None = None
             ) -> tuple[dict[str, str], pd.DataFrame]:
    """Read a run written by `write_run`; return (metadata, validated sample table).

    columns: only these sample columns (in schema order, t_s among them), e.g. what an
    analysis uses of a long run; the others are neither read nor decompressed.
    Raises InputFileError if the file is not such a Parquet file.
    """
    if columns is not None:
        wanted = set(columns)
        columns = tuple(c for c in SAMPLE_COLUMN_NAMES if c in wanted)
        if "t_s" not in wanted or len(columns) != len(wanted):
            raise ValueError(f"read_run columns {sorted(wanted)}: expected t_s and names of "
                             f"{SAMPLE_COLUMN_NAMES}")
    try:
        table = pq.read_table(path, columns=None if columns is None else list(columns))
    except (OSError, pa.ArrowException) as exc:
        raise InputFileError(path, f"not a readable Parquet file ({exc})") from None
    meta = _run_meta(table.schema, path)
    # split_blocks: one numpy array per column, not one consolidated copy of all floats
    samples = table.to_pandas(split_blocks=True)
    return meta, validate_samples(samples, where=str(path),
                                  columns=SAMPLE_COLUMN_NAMES if columns is None else columns)


def _run_meta(schema: pa.Schema, path: str | Path) -> dict[str, str]:
    """The run metadata a `write_run` file carries in its schema. Raises InputFileError."""
    raw = (schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise InputFileError(path, "Parquet file has no aircap run metadata")
    return json.loads(raw)


def _opened(path: str | Path) -> pq.ParquetFile:
    try:
        return pq.ParquetFile(path)
    except (OSError, pa.ArrowException) as exc:
        raise InputFileError(path, f"not a readable Parquet file ({exc})") from None


def _t_stats(pf: pq.ParquetFile) -> list[tuple[float, float]] | None:
    """(min, max) of t_s per row group from the footer's statistics; None where any is
    missing (a file written without statistics: the caller reads the column)."""
    md = pf.metadata
    names = [md.schema.column(i).name for i in range(md.num_columns)]
    if "t_s" not in names:
        return None
    col = names.index("t_s")
    out = []
    for g in range(md.num_row_groups):
        st = md.row_group(g).column(col).statistics
        if st is None or not st.has_min_max:
            return None
        out.append((float(st.min), float(st.max)))
    return out


def read_run_span_s(path: str | Path) -> float:
    """t_s[-1] - t_s[0] of a run written by `write_run`, from the footer's row-group statistics
    (t_s increases: write_run validates it), without reading the samples; from the t_s
    column where the statistics are missing. Raises InputFileError for an unreadable file."""
    pf = _opened(path)
    stats = _t_stats(pf)
    if stats is None:
        try:
            t = pf.read(columns=["t_s"]).column("t_s").to_numpy()
        except (OSError, KeyError, pa.ArrowException) as exc:
            raise InputFileError(path, f"no readable t_s column ({exc})") from None
        return float(t[-1] - t[0]) if t.size else 0.0
    return stats[-1][1] - stats[0][0] if stats else 0.0


def read_run_head(path: str | Path, duration_s: float) -> tuple[dict[str, str], pd.DataFrame]:
    """Like `read_run`, but only the first `duration_s` of the run (schema.first_seconds):
    only the row groups that hold it are read and decompressed (footer statistics of t_s).
    A long run's comparison window costs a fraction of the file. Raises InputFileError."""
    pf = _opened(path)
    meta = _run_meta(pf.schema_arrow, path)
    stats = _t_stats(pf)
    try:
        if stats:
            end = stats[0][0] + duration_s
            n = next((g + 1 for g, (_, hi) in enumerate(stats) if hi >= end), len(stats))
            table = pf.read_row_groups(list(range(n)))
        else:
            table = pf.read()
    except (OSError, pa.ArrowException) as exc:
        raise InputFileError(path, f"not a readable Parquet file ({exc})") from None
    samples = first_seconds(table.to_pandas(split_blocks=True), duration_s)
    return meta, validate_samples(samples, where=str(path))


def read_run_meta(path: str | Path) -> dict[str, str]:
    """Only the run metadata of a file written by `write_run` (reads the footer, not the
    samples). Raises InputFileError if the file is not such a Parquet file."""
    try:
        schema = pq.read_schema(path)
    except (OSError, pa.ArrowException) as exc:
        raise InputFileError(path, f"not a readable Parquet file ({exc})") from None
    return _run_meta(schema, path)
