"""The per-run cache proposed for the kinematics and fit stages (pipeline.cache.runcache)."""
from __future__ import annotations

from dataclasses import dataclass

from pipeline.cache.runcache import RunCache, fingerprint


@dataclass(frozen=True)
class _P:
    cutoff_hz: float = 8.0


def test_fingerprint_changes_with_params_and_code(tmp_path):
    code = tmp_path / "a.py"
    code.write_text("x = 1\n")
    f0 = fingerprint(_P(), [code])
    assert f0 == fingerprint(_P(), [code]) and len(f0) == 16
    assert fingerprint(_P(cutoff_hz=9.0), [code]) != f0
    code.write_text("x = 2\n")
    assert fingerprint(_P(), [code]) != f0


def test_entry_round_trip_miss_and_link(tmp_path):
    run = tmp_path / "run.parquet"
    run.write_bytes(b"samples")
    cache = RunCache(tmp_path / "cache", "f" * 16)
    key = cache.key(run)
    assert key.endswith("-" + "f" * 16) and len(key) == 64 + 17
    assert cache.get_json(key) is None and not cache.link_file(key, "v.parquet", tmp_path / "o")
    cache.put_file(key, "v.parquet", b"velocity")
    cache.put_json(key, {"strokes": 3, "v": 0.25})
    assert cache.get_json(key) == {"strokes": 3, "v": 0.25}
    out = tmp_path / "out" / "velocity" / "r.parquet"
    assert cache.link_file(key, "v.parquet", out) and out.read_bytes() == b"velocity"
    run.write_bytes(b"other samples")                       # new content: a new key, a miss
    assert cache.get_json(cache.key(run)) is None


def test_damaged_json_part_is_a_miss(tmp_path):
    cache = RunCache(tmp_path, "0" * 16)
    key = "ab" + "c" * 62 + "-" + "0" * 16
    cache.put_json(key, [1, 2])
    (tmp_path / "ab" / f"{key}.result.json").write_text("{half")
    assert cache.get_json(key) is None
