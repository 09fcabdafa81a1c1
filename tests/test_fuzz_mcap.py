"""Seeded mutation of the shipped MCAP logs (raw/emulated) through the whole ingest of a file.

Every mutant (truncation, bit flips, overwritten record lengths, oversized declared chunk
sizes, odd bytes in the run metadata, garbage between records, a chunk replaced by a zstd
bomb of 48 or 256 MiB of zeros) must give one inventory row:
no exception escapes `ingest_file`, none takes longer than PER_FILE_S, the status is ok /
recovered / rejected with a reason unless ok, and the samples kept are exactly original
samples, in their order (a prefix of them when the file was cut). The mutants run in a child
process, whose peak resident memory (resource.getrusage) must stay within MEMORY_MB of what it
held before: a zstd bomb or a huge declared size must not take the memory.
"""
from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
FILES = sorted((ROOT / "raw" / "emulated").glob("*.mcap"))
SEED = 20261216
PER_FILE_S = 5.0
MEMORY_MB = 150.0
KINDS = ("truncate", "flip", "length", "declared", "metadata", "garbage", "bomb")
_FRAMES: dict = {}


def _zeros_frame(n: int, content_size: bool) -> bytes:
    """A zstd frame of n zero bytes (compressed without holding them), made once."""
    import zstandard

    if (n, content_size) not in _FRAMES:
        cobj = zstandard.ZstdCompressor(write_content_size=content_size).compressobj(
            size=n if content_size else -1)
        mib, out = bytes(2**20), []
        for _ in range(n // 2**20):
            out.append(cobj.compress(mib))
        _FRAMES[n, content_size] = b"".join(out) + cobj.flush()
    return _FRAMES[n, content_size]


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, length) of the top-level records of an intact file."""
    pos, out = 8, []
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        out.append((op, pos, length))
        if op == 0x02:
            break
        pos += 9 + length
    return out


def mutate(data: bytes, kind: str, rng: np.random.Generator) -> bytes:
    bad = bytearray(data)
    recs = _records(data)
    if kind == "truncate":
        return bytes(bad[:int(rng.integers(0, len(bad)))])
    if kind == "flip":
        for pos in rng.integers(0, len(bad), int(rng.integers(1, 6))):
            bad[pos] ^= 1 << int(rng.integers(0, 8))
    elif kind == "length":
        _, start, length = recs[int(rng.integers(0, len(recs)))]
        new = int(rng.choice([0, length - 1, length + 1, length + 40, 2**40, 2**64 - 1]))
        struct.pack_into("<Q", bad, start + 1, max(0, new) % 2**64)
    elif kind == "declared":  # a chunk's uncompressed size
        chunks = [r for r in recs if r[0] == 0x06]
        _, start, _ = chunks[int(rng.integers(0, len(chunks)))]
        usize = struct.unpack_from("<Q", bad, start + 9 + 16)[0]
        new = int(rng.choice([2**40, 2**31, usize * 1000, usize + 1, 0]))
        struct.pack_into("<Q", bad, start + 9 + 16, new)
    elif kind == "metadata":
        _, start, length = [r for r in recs if r[0] == 0x0C][0]
        for pos in rng.integers(start + 9, start + 9 + length, int(rng.integers(1, 4))):
            bad[pos] = int(rng.choice([0x00, 0xFF, 0x0A, 0x22, 0x80, 0xC3]))
    elif kind == "bomb":  # a chunk's data replaced by a frame of many zeros, declared or not
        chunks = [r for r in recs if r[0] == 0x06]
        _, start, length = chunks[int(rng.integers(0, len(chunks)))]
        n, honest = int(rng.choice([256, 48])) * 2**20, bool(rng.random() < 0.7)
        body = bytes(bad[start + 9:start + 9 + length])
        t0, t1, usize, _ = struct.unpack_from("<QQQI", body, 0)
        frame = _zeros_frame(n, content_size=bool(rng.random() < 0.5))
        body = (struct.pack("<QQQI", t0, t1, n if honest else usize, 0) + struct.pack("<I", 4)
                + b"zstd" + struct.pack("<Q", len(frame)) + frame)
        bad[start:start + 9 + length] = struct.pack("<BQ", 0x06, len(body)) + body
    else:  # garbage between two records
        at = recs[int(rng.integers(1, len(recs)))][1]
        junk = rng.integers(0, 256, int(rng.integers(1, 80)), dtype=np.uint8).tobytes()
        if rng.random() < 0.5:
            junk = b"\x06" + junk  # looks like the start of a chunk
        bad[at:at] = junk
    return bytes(bad)


def _abs_ns(row: dict, samples) -> np.ndarray:
    return int(row["t0_ns"]) + np.rint(samples["t_s"].to_numpy() * 1e9).astype(np.int64)


def child(out_dir: str) -> None:
    import resource
    import time

    from pipeline.ingest import IngestParams
    from pipeline.ingest.api import ingest_file

    params = IngestParams()
    originals = {}
    for path in FILES:
        row, _, samples = ingest_file(path, params)
        originals[path.name] = (row, samples)
    before_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    problems, n, slowest, statuses = [], 0, 0.0, {}
    rng = np.random.default_rng(SEED)
    work = Path(out_dir)
    for path in FILES:
        data = path.read_bytes()
        orig_row, orig = originals[path.name]
        for kind in KINDS:
            bad = mutate(data, kind, rng)
            target = work / f"{kind}_{path.name}"
            target.write_bytes(bad)
            where = f"{kind} of {path.name}"
            t = time.perf_counter()
            try:
                row, _, samples = ingest_file(target, params)
            except BaseException as exc:  # noqa: BLE001 - what the test looks for
                problems.append(f"{where}: {type(exc).__name__}: {exc}")
                continue
            finally:
                slowest = max(slowest, time.perf_counter() - t)
                target.unlink()
            n += 1
            if time.perf_counter() - t > PER_FILE_S:
                problems.append(f"{where}: took {time.perf_counter() - t:.1f} s")
            status, reason = row["status"], str(row.get("reason") or "")
            statuses[f"{kind} {status}"] = statuses.get(f"{kind} {status}", 0) + 1
            if status not in ("ok", "recovered", "rejected") or (status != "ok" and not reason):
                problems.append(f"{where}: status {status!r}, reason {reason!r}")
            if (samples is None) != (status == "rejected"):
                problems.append(f"{where}: status {status} with samples {samples is not None}")
            if samples is None or orig is None:
                continue
            t_orig, t_kept = _abs_ns(orig_row, orig), _abs_ns(row, samples)
            idx = np.searchsorted(t_orig, t_kept)
            if idx.size and (idx.max() >= t_orig.size or not np.array_equal(t_orig[idx], t_kept)
                             or np.any(np.diff(idx) <= 0)):
                problems.append(f"{where}: kept samples are not original samples in order")
                continue
            for col in ("x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa", "valve"):
                if not np.array_equal(samples[col].to_numpy(), orig[col].to_numpy()[idx],
                                      equal_nan=True):
                    problems.append(f"{where}: column {col} differs from the original")
            if kind == "truncate" and not np.array_equal(idx, np.arange(idx.size)):
                problems.append(f"{where}: a cut file kept more than a prefix")
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"problems": problems, "n": n, "slowest_s": slowest, "statuses": statuses,
                      "growth_mb": (peak_kb - before_kb) / 1024}))


def test_mutated_shipped_mcap_files_always_give_one_clean_row(tmp_path):
    assert len(FILES) >= 10, "the shipped MCAP files are missing"
    proc = subprocess.run([sys.executable, __file__, str(tmp_path)], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["problems"] == []
    assert out["n"] == len(FILES) * len(KINDS)
    assert out["slowest_s"] < PER_FILE_S
    assert out["growth_mb"] < MEMORY_MB, out


def test_the_mutations_do_what_they_say():
    data = FILES[0].read_bytes()
    rng = np.random.default_rng(1)
    assert len(mutate(data, "truncate", rng)) < len(data)
    for kind in KINDS[1:]:
        assert mutate(data, kind, np.random.default_rng(2)) != data, kind


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    child(sys.argv[1])
