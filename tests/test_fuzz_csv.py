"""Seeded mutation fuzzing of the shipped PLC CSV exports through ingest (issue 13).

Mutants of raw/emulated/*.csv: truncation, bit flips, deleted data lines, odd bytes in the
metadata block and in the header row, huge numbers and non-numbers in a field. All are ingested in one child
process (its peak memory measured with resource.getrusage) with a time limit per file. For
every mutant: no exception escapes `ingest_file`, the status is ok / recovered / rejected with
a non-empty reason when not ok, and the kept samples are consistent with the original: a
prefix of it after a cut, the original minus the deleted line, the original itself after a
metadata or header change; never more samples than the file held.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EMU = ROOT / "raw" / "emulated"
SOURCES = [EMU / "emu-01_20261212T0322_step_ps5_pr0.csv",
           EMU / "emu-01_20261212T0336_step_ps5_pr3.5.csv",
           EMU / "emu-01_20261212T0400_cyclic_atmosphere_unknown-unit.csv"]
PER_KIND = 4            # mutants per kind and source file
SECONDS_PER_FILE = 2.0  # the files are ~120 kB: a read takes ~20 ms here
MAX_GROWTH_MB = 150.0   # peak resident memory the mutants may add to the child's
ODD = [b"\x00", b"\xff", b"\xe9", b"\r", b"\t", b";", b",", b"[", b"]", b"=", b"#",
       b"\xef\xbb\xbf", b"\x1b[2J", "é".encode(), b"\n", b" " * 5000]
HUGE = [b"1e308", b"1e309", b"-1e400", b"99999999999999999999999", b"9" * 400, b"nan",
        b"inf"]
NOT_NUMBERS = [b"NA", b"null", b"#N/A", b"0x1F", b"--1", b"1..5", b"N/A"]  # always rejected

WORKER = r"""
import json, resource, sys, time
from pathlib import Path
import numpy as np
from pipeline.ingest import IngestParams
from pipeline.ingest.api import ingest_file

params = IngestParams()
manifest = json.loads(Path(sys.argv[1]).read_text())
out = {"files": {}}
def arrays(samples):
    return None if samples is None else {c: samples[c].to_numpy().tolist()
                                         for c in ("t_s", "x_m", "p_a_pa", "p_s_pa", "valve")}
for src in manifest["sources"]:
    row, meta, samples = ingest_file(Path(src), params)
    out.setdefault("originals", {})[src] = arrays(samples)
out["rss_before_kb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
for m in manifest["mutants"]:
    print("start", m["path"], flush=True)
    t0 = time.perf_counter()
    try:
        row, meta, samples = ingest_file(Path(m["path"]), params)
        err = None
    except BaseException as exc:
        row, samples, err = {}, None, f"{type(exc).__name__}: {exc}"
    out["files"][m["path"]] = {"seconds": time.perf_counter() - t0, "error": err,
                               "status": row.get("status"), "reason": row.get("reason"),
                               "arrays": arrays(samples)}
out["rss_after_kb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
Path(sys.argv[2]).write_text(json.dumps(out))
"""


def _data_lines(data: bytes) -> tuple[int, list[int]]:
    """Index of the header line and the byte offsets of every line start."""
    starts = [0] + [i + 1 for i, b in enumerate(data) if b == 10][:-1]
    header = next(k for k, s in enumerate(starts) if not data[s:s + 1] == b"#")
    return header, starts


def _mutants(src: Path, rng: np.random.Generator, out: Path) -> list[dict]:
    data = src.read_bytes()
    header, starts = _data_lines(data)
    body0 = starts[header + 1]
    n_rows = len(starts) - header - 1
    made = []

    def emit(kind, blob, **extra):
        path = out / f"{src.stem}.{kind}{len(made)}.csv"
        path.write_bytes(blob)
        made.append({"path": str(path), "source": str(src), "kind": kind, **extra})

    for _ in range(PER_KIND):
        cut = int(rng.integers(0, len(data)))
        # rows whose line end survives the cut are complete
        whole = sum(1 for s in starts[header + 1:] if data.find(b"\n", s) < cut)
        emit("cut", data[:cut], complete_rows=whole)
    for _ in range(PER_KIND):
        blob = bytearray(data)
        for pos in rng.integers(0, len(blob), int(rng.integers(1, 6))):
            blob[pos] ^= 1 << int(rng.integers(0, 8))
        emit("flip", bytes(blob))
    for _ in range(PER_KIND):
        k = int(rng.integers(1, n_rows))  # not the first row: t_s counts from it
        s = starts[header + 1 + k]
        e = data.index(b"\n", s) + 1
        emit("drop_line", data[:s] + data[e:], dropped_row=k)
    for _ in range(PER_KIND):
        line = int(rng.integers(0, header))
        s, e = starts[line], starts[line + 1] - 1
        pos = int(rng.integers(s + 1, e))
        emit("meta", data[:pos] + ODD[int(rng.integers(0, len(ODD)))] + data[pos:])
    for _ in range(PER_KIND):
        s, e = starts[header], body0 - 1
        pos = int(rng.integers(s, e))
        emit("header", data[:pos] + ODD[int(rng.integers(0, len(ODD)))] + data[pos:])
    for _ in range(PER_KIND):
        k = int(rng.integers(0, n_rows))
        s = starts[header + 1 + k]
        e = data.index(b"\n", s)
        fields = data[s:e].split(b";")
        j = int(rng.integers(0, len(fields)))
        fields[j] = HUGE[int(rng.integers(0, len(HUGE)))]
        emit("huge", data[:s] + b";".join(fields) + data[e:], row=k)
    for _ in range(PER_KIND):
        k = int(rng.integers(0, n_rows))
        s = starts[header + 1 + k]
        e = data.index(b"\n", s)
        fields = data[s:e].split(b";")
        fields[int(rng.integers(0, len(fields)))] = NOT_NUMBERS[int(rng.integers(0, len(NOT_NUMBERS)))]
        emit("not_a_number", data[:s] + b";".join(fields) + data[e:], row=k)
    return made


@pytest.fixture(scope="module")
def fuzzed(tmp_path_factory):
    work = tmp_path_factory.mktemp("fuzz_csv")
    rng = np.random.default_rng(20261216)
    mutants = [m for src in SOURCES for m in _mutants(src, rng, work)]
    manifest = work / "manifest.json"
    manifest.write_text(json.dumps({"sources": [str(s) for s in SOURCES],
                                    "mutants": mutants}))
    result = work / "result.json"
    limit = 30.0 + SECONDS_PER_FILE * len(mutants) / 4
    try:
        done = subprocess.run([sys.executable, "-c", WORKER, str(manifest), str(result)],
                              capture_output=True, text=True, timeout=limit, cwd=ROOT)
    except subprocess.TimeoutExpired as exc:
        started = [ln for ln in (exc.stdout or "").splitlines() if ln.startswith("start")]
        pytest.fail(f"ingest hung: no result after {limit:.0f} s; last file started: "
                    f"{started[-1] if started else 'none'}")
    assert done.returncode == 0, done.stderr[-3000:]
    return mutants, json.loads(result.read_text())


def test_every_mutant_gives_a_row_quickly_and_memory_stays_bounded(fuzzed):
    mutants, res = fuzzed
    assert len(res["files"]) == len(mutants) == len(SOURCES) * 7 * PER_KIND
    for m in mutants:
        r = res["files"][m["path"]]
        assert r["error"] is None, (m, r["error"])
        assert r["status"] in ("ok", "recovered", "rejected"), (m, r)
        if r["status"] != "ok":
            assert r["reason"], (m, r)
        assert r["seconds"] < SECONDS_PER_FILE, (m, r["seconds"])
    growth_mb = (res["rss_after_kb"] - res["rss_before_kb"]) / 1024
    assert growth_mb < MAX_GROWTH_MB, growth_mb
    kinds = {m["kind"] for m in mutants}
    statuses = {res["files"][m["path"]]["status"] for m in mutants}
    assert kinds == {"cut", "flip", "drop_line", "meta", "header", "huge", "not_a_number"}
    for m in mutants:  # docs/ingest.md: a field that is not a number rejects the file
        if m["kind"] == "not_a_number":
            assert res["files"][m["path"]]["status"] == "rejected", m
    assert {"ok", "rejected"} <= statuses  # the mutations do reach both outcomes


def test_kept_samples_are_consistent_with_the_original(fuzzed):
    mutants, res = fuzzed
    checked = 0
    for m in mutants:
        kept = res["files"][m["path"]]["arrays"]
        orig = res["originals"][m["source"]]
        if kept is None:
            continue
        assert orig is not None or m["kind"] in ("flip", "header", "huge"), m
        if orig is None:
            continue
        n, n0 = len(kept["t_s"]), len(orig["t_s"])
        assert n <= n0, m
        if m["kind"] == "cut":
            expect = {c: v[:n] for c, v in orig.items()}
            assert n <= m["complete_rows"] + 1, m
        elif m["kind"] == "drop_line":
            k = m["dropped_row"]
            expect = {c: v[:k] + v[k + 1:] for c, v in orig.items()}
        elif m["kind"] in ("meta", "header"):
            expect = orig
        else:
            continue  # flipped or huge values: only the bounds above
        for c in expect:
            assert np.array_equal(np.asarray(kept[c]), np.asarray(expect[c]), equal_nan=True), \
                (m, c)
        checked += 1
    assert checked >= 10  # the comparison did run on a good share of the mutants
