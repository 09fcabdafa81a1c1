"""Reading part of a stored run (issue 18): the span from the footer and the first seconds from
only the row groups that hold them, equal to the same window of a full read."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.errors import InputFileError
from pipeline.formats import parquet as P
from pipeline.ingest.api import StoredRun
from pipeline.schema import first_seconds

META = {"run_id": "r1", "source": "emulated"}


def _samples(n: int, rate_hz: float = 1000.0, t0_s: float = 3.0) -> pd.DataFrame:
    rng = np.random.default_rng(1)
    t = t0_s + np.arange(n) / rate_hz
    return pd.DataFrame({"t_s": t, "x_m": rng.uniform(0, 0.2, n),
                         **{c: rng.uniform(1e5, 6e5, n) for c in
                            ("p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")},
                         "valve": (np.arange(n) // 3000 % 2).astype(np.int8)})


@pytest.fixture
def long_run(tmp_path, monkeypatch):
    """A 200 s run at 1 kHz written with row groups of 20 000 rows (20 s each)."""
    real = pq.write_table
    monkeypatch.setattr(pq, "write_table", lambda t, b, **kw: real(t, b, row_group_size=20_000, **kw))
    path = tmp_path / "r1.parquet"
    s = _samples(200_000)
    P.write_run(path, META, s)
    monkeypatch.setattr(pq, "write_table", real)
    return path, s


def test_head_reads_only_the_row_groups_of_the_window_and_equals_a_full_read(long_run, monkeypatch):
    path, s = long_run
    read = []
    real = pq.ParquetFile.read_row_groups
    monkeypatch.setattr(pq.ParquetFile, "read_row_groups",
                        lambda self, groups, **kw: read.append(list(groups)) or real(self, groups, **kw))
    meta, head = P.read_run_head(path, 30.0)
    assert read == [[0, 1]]                       # 30 s of 20 s groups: two of ten
    full = P.read_run(path)[1]
    pd.testing.assert_frame_equal(head, first_seconds(full, 30.0))
    assert head["t_s"].iloc[-1] == pytest.approx(33.0) and meta == META
    # a window longer than the run: the whole run
    pd.testing.assert_frame_equal(P.read_run_head(path, 1e4)[1], full)
    # exactly at a group boundary (t0 + 20 s is the first sample of group 1)
    b = P.read_run_head(path, 20.0)[1]
    pd.testing.assert_frame_equal(b, first_seconds(full, 20.0))
    assert b["t_s"].iloc[-1] == pytest.approx(23.0)


def test_span_from_the_footer_and_without_statistics(long_run, tmp_path):
    path, s = long_run
    assert P.read_run_span_s(path) == pytest.approx(199.999)
    assert StoredRun(path, META).span_s() == pytest.approx(199.999)
    # a file written by another tool without statistics: the t_s column is read instead
    table = pa.Table.from_pandas(s, preserve_index=False).replace_schema_metadata(
        {P.META_KEY: b'{"run_id": "r1"}'})
    bare = tmp_path / "bare.parquet"
    pq.write_table(table, bare, write_statistics=False)
    assert P.read_run_span_s(bare) == pytest.approx(199.999)
    pd.testing.assert_frame_equal(P.read_run_head(bare, 30.0)[1], first_seconds(s, 30.0))


def test_unreadable_files_are_input_errors(tmp_path):
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"PAR1 not really")
    for call in (lambda: P.read_run_span_s(bad), lambda: P.read_run_head(bad, 1.0)):
        with pytest.raises(InputFileError, match="not a readable Parquet file"):
            call()
    plain = tmp_path / "plain.parquet"
    pq.write_table(pa.table({"t_s": [0.0, 1.0]}), plain)
    with pytest.raises(InputFileError, match="no aircap run metadata"):
        P.read_run_head(plain, 1.0)


def test_read_run_with_only_some_columns(long_run):
    path, s = long_run
    meta, part = P.read_run(path, columns=("valve", "t_s", "x_m"))      # any order asked
    assert tuple(part.columns) == ("t_s", "x_m", "valve") and meta == META
    pd.testing.assert_frame_equal(part, P.read_run(path)[1][["t_s", "x_m", "valve"]])
    with pytest.raises(ValueError, match="expected t_s"):
        P.read_run(path, columns=("x_m",))
    with pytest.raises(ValueError, match="expected t_s"):
        P.read_run(path, columns=("t_s", "x_mm"))
