"""Benchmark of ingest against its baselines, in one process, on the same data.

    .venv/bin/python bench/bench_ingest.py [--minutes 60] [--repeat 5] [--dir DIR] [--only ...]

One run of `--minutes` of 1 kHz data (default one hour: 3.6 M samples, 6 channels + time) is
written once per format into DIR (default: a temporary folder; pass --dir to keep the files).
Then, repeated `--repeat` times in alternation, the median wall time of:

  block   pipeline.formats.mcap_read.read_mcap (zstd block layout -> arrays; 1 and 2 threads)
          against the peer path: mcap's official reader (make_reader().iter_messages) + the
          numpy decode of each RigBlock message (target: ours no slower); the full ingest of
          the file (pipeline.ingest.api.ingest_file: read + checks + schema DataFrame); for
          information, pyarrow reading the same samples from an uncompressed Parquet file,
          numpy.fromfile of the raw float64 bytes, and zstandard.decompress of every chunk
          (the floor of any reader of this file);
  sample  read_mcap of the sample layout (one JSON message per sample) against mcap's
          iter_decoded_messages with json.loads per message;
  csv     pipeline.formats.plc_csv.read_plc_csv against pandas.read_csv of the same file;
  memory  peak resident memory of a fresh process doing the full ingest of one file, minus its
          resident memory before, over the size of the normalized table.

Prints medians and ratios, and the load average before and after each comparison. The
machine is shared: look at the spread and the load, not only the medians.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pipeline.formats.mcap_block import write_block_mcap  # noqa: E402
from pipeline.formats.mcap_read import read_mcap  # noqa: E402
from pipeline.formats.mcap_sample import write_sample_mcap  # noqa: E402
from pipeline.formats.plc_csv import read_plc_csv, write_plc_csv  # noqa: E402
from pipeline.ingest import IngestParams  # noqa: E402
from pipeline.ingest.api import ingest_file  # noqa: E402

T0_NS = 1_796_112_000_000_000_000
SIGNALS = ("x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")


def make_columns(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A cyclic run with quantized sensor noise (compresses like real logs, not like zeros)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 1000.0
    phase = 2 * np.pi * t / 6.0
    fill = 0.5 + 0.5 * np.tanh(6 * np.sin(phase))

    def q(a, step):
        return np.round(a / step) * step

    return {
        "t_ns": T0_NS + np.arange(n, dtype=np.int64) * 1_000_000,
        "x_m": np.clip(q(0.175 - 0.175 * np.cos(phase) + rng.normal(0, 2e-5, n), 1e-5), 0, 0.35),
        "p_a_pa": q(1.05e5 + 4.8e5 * fill + rng.normal(0, 300, n), 10.0),
        "p_b_pa": q(1.05e5 + 4.8e5 * (1 - fill) + rng.normal(0, 300, n), 10.0),
        "p_r_pa": q(2.0e5 + 1.0 * t + rng.normal(0, 300, n), 10.0),
        "p_s_pa": q(6.01e5 + rng.normal(0, 300, n), 10.0),
        "valve": (np.sin(phase) >= 0).astype(np.int8),
    }


META = {"rig_id": "bench", "run_id": "bench-1h", "started_at": "2026-12-01T08:00:00+00:00",
        "experiment": "cyclic", "exhaust": "reservoir", "supply_gauge_pa": "500000",
        "reservoir_initial_gauge_pa": "100000", "stroke_m": "0.35", "source": "emulated"}


def write_inputs(d: Path, n: int, only: set[str]) -> dict[str, Path]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = make_columns(n)
    paths = {"block": d / "block.mcap", "parquet": d / "samples.parquet", "raw": d / "raw.f64",
             "sample": d / "sample.mcap", "csv": d / "plc.csv"}
    if not paths["block"].exists():
        with open(paths["block"], "wb") as fh:
            write_block_mcap(fh, META, cols)
    if not paths["parquet"].exists():
        table = pa.table({k: cols[k] for k in cols})
        pq.write_table(table, paths["parquet"], compression="none")
    if not paths["raw"].exists():
        np.stack([cols["t_ns"].astype(np.float64)] + [cols[k] for k in SIGNALS]
                 + [cols["valve"].astype(np.float64)]).tofile(paths["raw"])
    if "sample" in only and not paths["sample"].exists():
        with open(paths["sample"], "wb") as fh:
            write_sample_mcap(fh, META, cols)
    if "csv" in only and not paths["csv"].exists():
        with open(paths["csv"], "w", encoding="utf-8", newline="") as fh:
            write_plc_csv(fh, META, cols)
    return paths


_CPU: dict = {}  # case -> CPU seconds of the process per round (all threads)


def timed(fn, case: str = "") -> float:
    t, c = time.perf_counter(), time.process_time()
    fn()
    _CPU.setdefault(case, []).append(time.process_time() - c)
    return time.perf_counter() - t


def compare(label: str, cases: dict, repeat: int, rounds: dict | None = None) -> dict[str, float]:
    """Run the cases alternately `repeat` times; print and return their medians.

    With `rounds` (a dict), it receives the times of every round: {case: [s, ...]}, for ratios
    paired within a round (cases of one round ran seconds apart, under about the same load).
    """
    times = {k: [] for k in cases}
    for _ in range(repeat):
        for k, fn in cases.items():
            times[k].append(timed(fn, k))
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"\n[{label}]  wall time; CPU time of the process (all threads; under load the "
          "steadier figure)")
    for k, v in times.items():
        cpu = _CPU[k][-len(v):]
        print(f"  {k:<44s} median {med[k]:8.3f} s   (min {min(v):.3f}, max {max(v):.3f})   "
              f"CPU median {statistics.median(cpu):.3f} s")
    if rounds is not None:
        rounds.update(times)
    return med


def ratios(times: dict, a: str, b: str) -> str:
    """a / b as: ratio of the medians; median of the ratios paired by round; ratio of the
    minima. On a shared machine the three differ: quote them together."""
    ta, tb = times[a], times[b]
    paired = statistics.median(x / y for x, y in zip(ta, tb))
    return (f"{statistics.median(ta) / statistics.median(tb):.2f}x (paired {paired:.2f}x, "
            f"minima {min(ta) / min(tb):.2f}x)")


# --------------------------------------------------------------------------- baselines

def baseline_parquet(path):
    import pyarrow.parquet as pq
    table = pq.read_table(path)
    return {name: table.column(name).to_numpy() for name in table.column_names}


def baseline_fromfile(path):
    return np.fromfile(path, dtype=np.float64)


def peer_official_block(path):
    """The peer path: mcap's official reader (make_reader: the seeking reader, log-time
    order, no CRC checks by default) and the numpy decode of each RigBlock message
    (rigblock.decode_block, the same decode as ours), concatenated per field."""
    from mcap.reader import make_reader

    from pipeline.formats import rigblock
    parts = {name: [] for name in rigblock.FIELD_NAMES}
    with open(path, "rb") as fh:
        for _, _, message in make_reader(fh).iter_messages(topics=[rigblock.CHANNEL_TOPIC]):
            block = rigblock.decode_block(message.data)
            for name, values in parts.items():
                values.append(block[name])
    return {name: np.concatenate(values) for name, values in parts.items()}


def floor_zstd(path):
    """Only the zstd decompression of every chunk, as mcap does it (zstandard.decompress),
    the chunks found by mcap's StreamReader: the floor of any reader of this file."""
    import zstandard
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as fh:
        for record in StreamReader(fh, emit_chunks=True).records:
            if isinstance(record, Chunk):
                zstandard.decompress(record.data, record.uncompressed_size)


def baseline_mcap_json(path):
    from mcap.decoder import DecoderFactory
    from mcap.reader import make_reader

    class JsonDecoders(DecoderFactory):
        def decoder_for(self, message_encoding, schema):
            return json.loads if message_encoding == "json" else None

    t, values = [], {k: [] for k in SIGNALS + ("valve",)}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[JsonDecoders()])
        for _, _, message, obj in reader.iter_decoded_messages(topics=["/rig/sample"]):
            t.append(message.log_time)
            for k, v in values.items():
                v.append(obj.get(k, np.nan))
    return np.asarray(t, dtype=np.int64), {k: np.asarray(v) for k, v in values.items()}


def baseline_read_csv(path, skip):
    import pandas as pd
    return pd.read_csv(path, sep=";", decimal=",", skiprows=skip)


def ours_read(path, threads: int = 2):
    with open(path, "rb") as fh:
        if str(path).endswith(".csv"):
            return read_plc_csv(fh, str(path))
        return read_mcap(fh, str(path), threads=threads)


def ours_ingest(path):
    row, meta, samples = ingest_file(Path(path), IngestParams())
    if samples is None:
        raise SystemExit(f"benchmark input rejected: {row['reason']}")
    return samples


def memory_child(path: str) -> None:
    # warm up on a tiny file first, so that lazy imports are not counted as ingest memory
    with tempfile.TemporaryDirectory() as d:
        small = Path(d) / ("w" + Path(path).suffix)
        cols = make_columns(2000)
        if small.suffix == ".csv":
            with open(small, "w", encoding="utf-8", newline="") as fh:
                write_plc_csv(fh, META, cols)
        else:
            with open(small, "wb") as fh:
                write_sample_mcap(fh, META, cols) if "sample" in path else write_block_mcap(
                    fh, META, cols)
        ours_ingest(small)
    before_kb = _status_kb("VmRSS")
    _reset_peak()
    samples = ours_ingest(path)
    peak_kb = _status_kb("VmHWM")  # per address space (ru_maxrss would include the parent's)
    table = int(samples.memory_usage(index=False, deep=True).sum())
    print(json.dumps({"before_mb": before_kb / 1024, "peak_mb": peak_kb / 1024,
                      "table_mb": table / 2**20}))


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return 0


def _reset_peak() -> None:
    """Reset VmHWM to the current RSS (Linux >= 4.0: write 5 to clear_refs)."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        pass


def memory(path: Path) -> dict:
    out = subprocess.run([sys.executable, __file__, "--memory-child", str(path)],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--dir", default=None, help="keep generated inputs here (reused if present)")
    ap.add_argument("--only", nargs="*", default=["block", "sample", "csv", "memory"],
                    choices=["block", "sample", "csv", "memory"])
    ap.add_argument("--memory-child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.memory_child:
        memory_child(args.memory_child)
        return 0
    n = int(round(args.minutes * 60_000))
    only = set(args.only)
    tmp = None
    if args.dir:
        d = Path(args.dir)
        d.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="aircap-bench-")
        d = Path(tmp.name)
    print(f"{n} samples ({args.minutes:g} min at 1 kHz), repeat {args.repeat}, files in {d}, "
          f"{os.cpu_count()} CPUs")
    t = time.perf_counter()
    paths = write_inputs(d, n, only)
    print(f"inputs ready in {time.perf_counter() - t:.1f} s: " + ", ".join(
        f"{k} {p.stat().st_size / 2**20:.0f} MiB" for k, p in paths.items() if p.exists()))
    for p in paths.values():  # warm the page cache for every contender alike
        if p.exists():
            p.read_bytes()

    if "block" in only:
        print(f"\nload average before: {_load()}")
        rounds: dict = {}
        read1, read2 = "ours: read_mcap -> arrays, 1 thread", "ours: read_mcap -> arrays, 2 threads"
        peer = "peer: mcap make_reader + numpy decode"
        full = "ours: full ingest (read + checks + table)"
        pq_, ff = "pyarrow.parquet.read_table (uncompressed)", "numpy.fromfile (raw float64)"
        zs = "(floor) zstandard.decompress of every chunk"
        compare("block-layout MCAP (zstd) -> arrays", {
            read1: lambda: ours_read(paths["block"], 1),
            read2: lambda: ours_read(paths["block"], 2),
            peer: lambda: peer_official_block(paths["block"]),
            full: lambda: ours_ingest(paths["block"]),
            pq_: lambda: baseline_parquet(paths["parquet"]),
            ff: lambda: baseline_fromfile(paths["raw"]),
            zs: lambda: floor_zstd(paths["block"]),
        }, args.repeat, rounds)
        print(f"  load average after: {_load()}")
        cpu = {k: _CPU[k][-args.repeat:] for k in (read1, read2, peer)}
        print(f"  read_mcap 1 thread / peer:   {ratios(rounds, read1, peer)}  target <= 1\n"
              f"  CPU time, 1 thread / peer:   {ratios(cpu, read1, peer)}\n"
              f"  CPU time, 2 threads / peer:  {ratios(cpu, read2, peer)}\n"
              f"  read_mcap 2 threads / peer:  {ratios(rounds, read2, peer)}  target <= 1\n"
              f"  read_mcap 2 / 1 thread:      {ratios(rounds, read2, read1)}  "
              "(threads pay if < 1)\n"
              f"  (info) read_mcap 2 threads / pyarrow:  {ratios(rounds, read2, pq_)}\n"
              f"  (info) read_mcap 2 threads / fromfile: {ratios(rounds, read2, ff)}\n"
              f"  (info) full ingest / pyarrow:  {ratios(rounds, full, pq_)}\n"
              f"  (info) read_mcap 1 thread / zstd floor: {ratios(rounds, read1, zs)}")
    if "sample" in only:
        med = compare("sample-layout MCAP (JSON per sample) -> arrays", {
            "ours: read_mcap -> arrays": lambda: ours_read(paths["sample"]),
            "mcap iter_decoded_messages + json.loads": lambda: baseline_mcap_json(paths["sample"]),
        }, args.repeat)
        print(f"  speed-up {med['mcap iter_decoded_messages + json.loads'] / med['ours: read_mcap -> arrays']:.2f}x "
              "(target >= 3)")
    if "csv" in only:
        skip = len(META)  # one '# key=value' line per metadata key
        rounds = {}
        print(f"\nload average before: {_load()}")
        compare("PLC CSV -> arrays", {
            "ours: read_plc_csv -> arrays": lambda: ours_read(paths["csv"]),
            "pandas.read_csv": lambda: baseline_read_csv(paths["csv"], skip),
        }, args.repeat, rounds)
        print(f"  load average after: {_load()}")
        print(f"  read_plc_csv / pandas.read_csv: "
              f"{ratios(rounds, 'ours: read_plc_csv -> arrays', 'pandas.read_csv')}  target <= 1.5")
    if "memory" in only:
        print("\n[peak memory of a full ingest, fresh process]")
        for key in ("block", "sample", "csv"):
            if paths[key].exists():
                m = memory(paths[key])
                print(f"  {key:<7s} peak - before = {m['peak_mb'] - m['before_mb']:7.1f} MiB; "
                      f"table {m['table_mb']:.1f} MiB; ratio "
                      f"{(m['peak_mb'] - m['before_mb']) / m['table_mb']:.2f}x (target <= 3)")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
