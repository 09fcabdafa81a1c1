"""write_run's Arrow table, built from the arrays, is the one pa.Table.from_pandas makes."""
from __future__ import annotations

import io

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.formats import parquet
from pipeline.schema import samples_frame


def _samples(n: int, rng) -> "object":
    t = np.arange(n) / 1000.0
    x = rng.normal(0.1, 0.01, n)
    x[[min(3, n - 1), n - 1]] = np.nan                   # dropouts: null in Arrow, as from_pandas has it
    return samples_frame(t, x, rng.normal(2e5, 1e3, n), rng.normal(3e5, 1e3, n),
                         np.full(n, np.nan), rng.normal(6e5, 1e3, n), rng.integers(0, 2, n))


def test_the_table_written_is_from_pandas_table_and_reads_back_the_same(tmp_path):
    rng = np.random.default_rng(5)
    for n in (0, 1, 2_000):
        df = _samples(n, rng) if n else _samples(10, rng).iloc[:0]
        want = pa.Table.from_pandas(df, preserve_index=False)
        got = parquet.arrow_table(df)
        assert got.schema.equals(want.schema, check_metadata=True)
        assert got.equals(want)
        assert [got[c].null_count for c in got.column_names] == \
            [want[c].null_count for c in want.column_names]
        path = tmp_path / f"run{n}.parquet"
        parquet.write_run(path, {"run_id": "r"}, df)
        _, back = parquet.read_run(path)
        assert back.equals(df) and list(back.dtypes) == list(df.dtypes)
        kept = pq.read_table(io.BytesIO(path.read_bytes()))
        assert kept.column("x_m").null_count == int(np.isnan(df["x_m"]).sum())
        assert kept.column("p_r_pa").null_count == n
