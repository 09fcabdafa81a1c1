"""Normalized runs as Parquet: the sample table plus the run metadata in the file's key-value
metadata (key ``aircap.run``, JSON of string values). Written atomically.
"""
from __future__ import annotations

import io
import json
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.errors import InputFileError
from pipeline.formats.atomic import atomic_write_bytes
from pipeline.schema import validate_samples

META_KEY = b"aircap.run"


def write_run(path: str | Path, meta: dict[str, str], samples: pd.DataFrame) -> None:
    """Write one normalized run (schema-validated sample table + metadata) to `path` atomically."""
    validate_samples(samples, where=str(path))
    table = pa.Table.from_pandas(samples, preserve_index=False)
    existing = table.schema.metadata or {}
    table = table.replace_schema_metadata(
        {**existing, META_KEY: json.dumps({str(k): str(v) for k, v in meta.items()},
                                          sort_keys=True).encode()})
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    atomic_write_bytes(path, buf.getvalue())


def read_run(path: str | Path) -> tuple[dict[str, str], pd.DataFrame]:
    """Read a run written by `write_run`; return (metadata, validated sample table).

    Raises InputFileError if the file is not such a Parquet file.
    """
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as exc:
        raise InputFileError(path, f"not a readable Parquet file ({exc})") from None
    raw = (table.schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise InputFileError(path, "Parquet file has no aircap run metadata")
    meta = json.loads(raw)
    samples = table.to_pandas()
    return meta, validate_samples(samples, where=str(path))


def read_run_meta(path: str | Path) -> dict[str, str]:
    """Only the run metadata of a file written by `write_run` (reads the footer, not the
    samples). Raises InputFileError if the file is not such a Parquet file."""
    try:
        schema = pq.read_schema(path)
    except (OSError, pa.ArrowException) as exc:
        raise InputFileError(path, f"not a readable Parquet file ({exc})") from None
    raw = (schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise InputFileError(path, "Parquet file has no aircap run metadata")
    return json.loads(raw)
