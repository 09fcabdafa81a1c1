"""Cache folders: a hit marks an entry as used; prune_cache removes what was not used."""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.cache.cachedir import prune_cache
from pipeline.cache.runcache import DiskMemo, RunCache

DAY = 86400.0


def _age(path: Path, days: float) -> None:
    t = time.time() - days * DAY
    os.utime(path, (t, t))


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}


def test_entries_unused_longer_than_the_limit_go_whole_and_the_rest_stays(tmp_path):
    root = tmp_path / "cache"
    cache = RunCache(root, "f" * 16)
    (tmp_path / "a").write_bytes(b"a")
    (tmp_path / "b").write_bytes(b"b")
    old, new = cache.key(tmp_path / "a"), cache.key(tmp_path / "b")
    for key in (old, new):
        cache.put_file(key, "velocity.parquet", b"v" * 1000)
        cache.put_json(key, {"n": 1}, "summary")
    out = tmp_path / "out" / "velocity.parquet"
    assert cache.link_file(old, "velocity.parquet", out)  # a stage output, hard-linked
    for p in root.rglob(f"{old}.*"):
        _age(p, 40)
    leftover = root / old[:2] / f".{old}.summary.json.x1y2.tmp"   # a kill -9 mid-write
    leftover.write_bytes(b"{")
    _age(leftover, 40)
    fresh_tmp = root / new[:2] / f".{new}.summary.json.z9.tmp"    # maybe being written now
    fresh_tmp.write_bytes(b"{")
    orphan = root / "ab" / "ab12-ffff.velocity.parquet"           # data part, no JSON part
    orphan.parent.mkdir(parents=True, exist_ok=True)
    orphan.write_bytes(b"o")
    _age(orphan, 31)
    (root / "stat-index.json").write_text("{}")
    _age(root / "stat-index.json", 400)

    pruned = prune_cache(root, 30 * DAY)

    assert pruned.entries == 3 and pruned.files == 4
    assert pruned.bytes == 1000 + len('{"n": 1}') + 1 + 1
    left = _files(root)
    assert left == {f"{new[:2]}/{new}.velocity.parquet", f"{new[:2]}/{new}.summary.json",
                    f"{new[:2]}/{fresh_tmp.name}", "stat-index.json"}
    assert out.read_bytes() == b"v" * 1000          # the output's link is not touched
    assert cache.get_json(old, "summary") is None   # a miss: computed again when needed
    assert prune_cache(root, 30 * DAY).entries == 0 and prune_cache(tmp_path / "none", 0).files == 0
    with pytest.raises(ValueError, match="must be >= 0"):
        prune_cache(root, -1)


def test_a_hit_is_a_use_for_every_kind_of_cache(tmp_path):
    # RunCache (kinematics, fit): reading the JSON part refreshes the entry
    cache = RunCache(tmp_path / "rc", "f" * 16)
    (tmp_path / "run").write_bytes(b"r")
    key = cache.key(tmp_path / "run")
    cache.put_file(key, "velocity.parquet", b"v")
    cache.put_json(key, {"n": 1}, "summary")
    for p in (tmp_path / "rc").rglob("*"):
        if p.is_file():
            _age(p, 60)
    assert cache.get_json(key, "summary") == {"n": 1}
    assert prune_cache(tmp_path / "rc", 30 * DAY).entries == 0
    assert len(_files(tmp_path / "rc")) == 2        # data part kept with its fresh JSON part
    # DiskMemo (validate, report): a hit refreshes the pickle
    memo = DiskMemo(tmp_path / "dm", "g" * 16)
    assert memo("pair", (np.arange(3),), lambda: 7) == 7
    (pkl,) = (tmp_path / "dm").rglob("*.pkl")
    _age(pkl, 60)
    assert memo("pair", (np.arange(3),), lambda: 8) == 7 and memo.hits == {"pair": 1}
    assert prune_cache(tmp_path / "dm", 30 * DAY).entries == 0
    _age(pkl, 60)
    assert prune_cache(tmp_path / "dm", 30 * DAY).entries == 1
    assert memo("pair", (np.arange(3),), lambda: 9) == 9   # pruned: computed again


def test_the_ingest_cache_marks_the_entries_it_serves(tmp_path):
    from pipeline.ingest import IngestParams
    from pipeline.ingest.api import ingest_paths

    src = Path(__file__).resolve().parent.parent / "raw" / "emulated"
    log = sorted(src.glob("*.mcap"))[0]
    cache_dir = tmp_path / "cache"
    ingest_paths([str(log)], tmp_path / "out1", IngestParams(), cache_dir=cache_dir)
    entries = list((cache_dir / "entries").iterdir())
    assert {p.suffix for p in entries} == {".json", ".parquet"}
    for p in entries:
        _age(p, 60)
    summary = ingest_paths([str(log)], tmp_path / "out2", IngestParams(), cache_dir=cache_dir)
    assert summary.cache_hits == 1
    assert prune_cache(cache_dir, 30 * DAY).entries == 0
    for p in entries:
        _age(p, 60)
    assert prune_cache(cache_dir, 30 * DAY).entries == 1
    assert (cache_dir / "stat-index.json").is_file()
    assert (tmp_path / "out2" / "runs").is_dir() and any((tmp_path / "out2" / "runs").iterdir())
