"""aircap kinematics INGEST_DIR --out DIR: velocity, strokes and stick-slip of every run.

Reads INGEST_DIR/inventory.csv and the runs it lists (its run_file column, else
INGEST_DIR/runs/<run_id>.parquet, as `aircap ingest` writes them) and the `kinematics:` block of params.yaml. Writes, atomically:
  DIR/strokes.csv     one row per stroke (direction, full, stalled, peak/mean velocity, t90,
                      reservoir pressure rise, captured air mass, stick-slip seconds)
  DIR/stick_slip.csv  one row per stick-slip or stall event
  DIR/runs.csv        one row per inventory run: status, sample rate, velocity noise floor,
                      totals, method (status "ok", or why the run has no kinematics)
  DIR/cutoff_effect.csv  per cyclic capture run and velocity cut-off (kinematics.
                      cutoff_effect_hz): stick-slip and stall event counts (the count
                      depends on the filter's cut-off)
  DIR/velocity/<run_id>.parquet   t_s, x_hat_m, v_m_s, flags (for the report's figures)
Definitions: docs/kinematics.md. Exit 0: every run analysed; 1: some runs were rejected at
ingest, unreadable or could not be analysed (see runs.csv; 0 with --exit-zero, for dvc repro);
2: could not run.
"""
from __future__ import annotations

import argparse
import dataclasses
import io
import json
import sys
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.formats import csvcells
from pipeline.ingest.inventory import read_inventory_table
from pipeline.analysis.kinematics import (CUTOFF_COLUMNS, RUN_COLUMNS, USED_SAMPLE_COLUMNS,
                                          KinematicsParams, RunKinematics, cutoff_effect,
                                          kinematics_for_run, kinematics_params,
                                          wants_cutoff_effect)
from pipeline.analysis.stickslip import EVENT_COLUMNS
from pipeline.analysis.strokes import STROKE_COLUMNS
from pipeline.errors import AircapError, ParamsError
from pipeline.formats.atomic import atomic_open, atomic_write_bytes
from pipeline.formats.parquet import arrow_table, read_run
from pipeline import executor
from pipeline.params import add_params_argument, apply_overrides, load_params
from pipeline.schema import check_run_id

EXIT_OK, EXIT_PARTIAL, EXIT_FAILED = 0, 1, 2
STROKE_CSV_COLUMNS = STROKE_COLUMNS + ("stick_slip_n", "stick_slip_s", "stall_event")

__all__ = ["add_arguments", "run", "kinematics_for_run", "kinematics_params",
           "kinematics_ingest_dir", "write_velocity"]


def _read_inventory(ingest_dir: Path) -> pd.DataFrame:
    return read_inventory_table(ingest_dir)


def write_velocity(path: str | Path, rk: RunKinematics) -> None:
    """Write a run's velocity table (t_s, x_hat_m, v_m_s, flags) as Parquet, atomically."""
    table = arrow_table(rk.velocity)        # = pa.Table.from_pandas, without its conversion
    table = table.replace_schema_metadata({
        **(table.schema.metadata or {}),
        b"aircap.kinematics": json.dumps({k: str(v) for k, v in rk.summary.items()},
                                         sort_keys=True).encode()})
    buf = io.BytesIO()
    # the filtered floats have as many distinct values as samples: a dictionary only costs
    # time; byte-stream split lets the codec find their common exponent bytes. LZ4, not zstd:
    # on split floats they compress alike, and this table is written once and read by every
    # later stage (a one-hour 1 kHz run: 45 MB, written in 0.14 s and read in 0.07 s, against
    # 44 MB, 0.20 s and 0.12 s with zstd, and 62 MB in 0.54 s with the defaults). The flags
    # (a few distinct bytes, mostly 0) plain and zstd: 43 kB, cheaper than a dictionary. No
    # statistics: nothing reads them (session 12: 0.18 -> 0.16 s written, the same 45 MB)
    floats = [n for n, t in zip(table.schema.names, table.schema.types) if pa.types.is_floating(t)]
    pq.write_table(table, buf, use_byte_stream_split=floats, use_dictionary=False,
                   compression={n: "lz4" if n in floats else "zstd" for n in table.schema.names},
                   write_statistics=False)
    atomic_write_bytes(path, buf.getvalue())


def _run_cache(cache_dir, params: KinematicsParams):
    if cache_dir is None:
        return None
    from pipeline.cache.runcache import RunCache, fingerprint

    here = Path(__file__).resolve().parents[1]
    code = [here / "analysis" / f"{m}.py" for m in ("kinematics", "velocity", "velocity_kernels",
                                                     "velocity_design",
                                                     "lm", "strokes", "strokes_kernels",
                                                     "stickslip", "stickslip_kernels")]
    return RunCache(cache_dir, fingerprint(params, code + [Path(__file__).resolve()]))


def _cache_hit(cache, key: str | None, velocity_path: Path):
    """(strokes, events, summary, cutoff rows) of cache entry `key`, its velocity file placed
    at `velocity_path`; None if there is no complete entry (the run is analysed)."""
    if key is None or cache.get_json(key, "done") is None:
        return None
    hit = _cached_parts(cache, key)
    if hit is not None and cache.link_file(key, "velocity.parquet", velocity_path):
        return hit
    return None


def _cached_run(cache, run_path: Path, velocity_path: Path, params: KinematicsParams,
                key: str | None = None):
    """(strokes, events, summary, cutoff rows) of one run file, writing its velocity file;
    from `cache` when the run file, the parameters and the code are unchanged (per-run
    caching, nightly job). `key`: the run's cache key, if the caller has it."""
    if key is None and cache is not None:
        key = cache.key(run_path)
    hit = _cache_hit(cache, key, velocity_path)
    if hit is not None:
        return hit
    meta, samples = read_run(run_path, columns=USED_SAMPLE_COLUMNS)   # only what it uses
    rk = kinematics_for_run(meta, samples, params)
    write_velocity(velocity_path, rk)
    cut = (cutoff_effect(meta, samples, params, rk) if wants_cutoff_effect(meta)
           else pd.DataFrame(columns=list(CUTOFF_COLUMNS)))
    if key is not None:
        # the output file itself goes into the cache (a hard link; a copy across file
        # systems), not a second write of its bytes: a one-hour run's table is 44 MB
        cache.place(key, "velocity.parquet", velocity_path)
        for name, frame in (("strokes", rk.strokes), ("events", rk.events), ("cutoff", cut)):
            cache.put_file(key, f"{name}{FRAME_SUFFIX}", _frame_bytes(frame))
        cache.put_file(key, SUMMARY_PART, _summary_bytes(rk.summary))
        cache.put_json(key, {"run_id": rk.run_id}, "done")  # last: the entry is complete
    return rk.strokes, rk.events, rk.summary, cut


#: a cached run's tables: Arrow IPC files (the table as pandas.to_parquet converts it, read
#: back by pyarrow as read_parquet does: the same frame, ~1.9 ms instead of ~4.9 ms a table);
#: its summary: JSON of the (column, value) pairs a one-row table gives (0.1 ms instead of a
#: Parquet read and to_dict, ~13 ms). 60 runs are read back from the cache every night.
FRAME_SUFFIX = ".arrow"
SUMMARY_PART = "summary.json"


def _frame_bytes(df: pd.DataFrame) -> bytes:
    import pyarrow as pa

    table = pa.Table.from_pandas(df, preserve_index=False)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_file(sink, table.schema) as writer:
        writer.write_table(table)
    return sink.getvalue().to_pybytes()


def _summary_bytes(summary: dict) -> bytes:
    import json

    native = pd.DataFrame([summary]).to_dict("records")[0]
    return json.dumps([[k, native[k]] for k in summary]).encode("utf-8")


def _cached_parts(cache, key: str):
    """(strokes, events, summary, cutoff rows) of cache entry `key`, or None if a part is
    missing or damaged (the run is then analysed again)."""
    import json

    import pyarrow as pa

    try:
        frames = []
        for name in ("strokes", "events", "cutoff"):
            path = cache.file(key, f"{name}{FRAME_SUFFIX}")
            if path is None:
                return None
            # the file's bytes in memory (not a memory map: a zero-copy column would point
            # into a mapping that is closed after this)
            frames.append(pa.ipc.open_file(pa.BufferReader(path.read_bytes()))
                          .read_all().to_pandas())
        path = cache.file(key, SUMMARY_PART)
        if path is None:
            return None
        summary = {str(k): v for k, v in json.loads(path.read_bytes())}
    except (OSError, ValueError, TypeError, pa.ArrowException):
        return None
    strokes, events, cut = frames
    return strokes, events, summary, cut


def _run_task(task: tuple) -> tuple:
    """One run, for a worker process: (strokes, events, summary, cutoff rows) or
    (None, None, why, None)."""
    cache, run_id, run_path, velocity_path, params, key = task
    try:
        check_run_id(run_id)
        return _cached_run(cache, run_path, velocity_path, params, key)
    except (AircapError, OSError) as exc:
        return None, None, str(exc), None


def _run_results(tasks: list[tuple], cache, mapper) -> Iterator[tuple]:
    """`_run_task` of every task, in task order: the cache hits read here, only the runs to
    analyse given to `mapper`. A night with one new log among 60 analysed runs so gives the
    mapper one task, which it runs in this process (no worker processes started, none paying
    the imports and numba's start; the hits' tables not pickled back from workers)."""
    keys: list[str | None] = []
    for _, run_id, run_path, _, _, _ in tasks:
        try:
            check_run_id(run_id)
            keys.append(cache.key(run_path) if cache is not None else None)
        except (AircapError, OSError):
            keys.append(None)             # _run_task says why
    todo = [i for i, key in enumerate(keys)
            if key is None or cache.get_json(key, "done") is None]
    computed = iter(mapper(_run_task, [tasks[i][:5] + (keys[i],) for i in todo]))
    # (measured: the single run in a forked worker beside the hits' reading here cost 2x the
    # CPU and more wall time than running it here after them, at load 2-3)
    todo_set = set(todo)
    for i, task in enumerate(tasks):
        if i in todo_set:
            yield next(computed)
            continue
        hit = _cache_hit(cache, keys[i], task[3])
        # a part missing or damaged since it was looked up: analysed here
        yield hit if hit is not None else _run_task(task[:5] + (keys[i],))


def kinematics_ingest_dir(ingest_dir: str | Path, out_dir: str | Path,
                          params: KinematicsParams, *, cache_dir: str | Path | None = None,
                          mapper=map, cutoff_out: list | None = None
                          ) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame, int]:
    """Analyse every run of an ingest folder; write velocity/<run_id>.parquet as it goes.

    The runs are independent: they go through `mapper` (map, or a pipeline.executor
    Executor: processes or a dask cluster; results in inventory order, the same tables).
    Returns (strokes, events, runs, n_problems) and appends the cut-off table
    (cutoff_effect.csv) to `cutoff_out` if given: n_problems counts inventory runs without
    kinematics (rejected at ingest, unreadable, or AnalysisError/ParamsError for that run:
    their runs.csv row says why). Raises InputFileError if the inventory is missing.
    """
    ingest_dir, out_dir = Path(ingest_dir), Path(out_dir)
    inv = _read_inventory(ingest_dir)
    cache = _run_cache(cache_dir, params)
    records = inv.to_dict("records")
    tasks = [(cache, rec["run_id"], ingest_dir / (rec.get("run_file") or
                                                  f"runs/{rec['run_id']}.parquet"),
              out_dir / "velocity" / f"{rec['run_id']}.parquet", params, None)
             for rec in records if rec["status"] != "rejected"]
    results = _run_results(tasks, cache, mapper)
    strokes, events, runs, cutoffs = [], [], [], []
    for rec in records:
        run_id = rec["run_id"]
        base = {"run_id": run_id, "file": rec.get("file", ""), "ingest_status": rec["status"]}
        if rec["status"] == "rejected":
            runs.append({**base, "status": "ingest_rejected",
                         "reason": f"rejected at ingest: {rec.get('reason', '')}"})
            continue
        st, ev, summary, cut = next(results)
        if st is None:
            runs.append({**base, "status": "failed", "reason": summary})
            continue
        strokes.append(st)
        events.append(ev)
        if len(cut):
            cutoffs.append(cut)
        runs.append({**summary, **base, "status": "ok", "reason": ""})
    strokes_df = (pd.concat(strokes, ignore_index=True) if strokes
                  else pd.DataFrame(columns=list(STROKE_CSV_COLUMNS)))
    events_df = (pd.concat(events, ignore_index=True) if events
                 else pd.DataFrame(columns=list(EVENT_COLUMNS)))
    first = ["run_id", "file", "status", "reason", "ingest_status"]
    runs_df = pd.DataFrame(runs, columns=first + [c for c in RUN_COLUMNS if c != "run_id"])
    ints = ["samples", "gaps", "dropouts", "irregular_steps", "breaks", "strokes",
            "full_strokes", "strokes_spanning_gaps",
            "stalled_strokes", "stick_slip_events", "stall_events"]
    runs_df = runs_df.astype({c: "Int64" for c in ints})
    n_problems = int((runs_df["status"] != "ok").sum())
    if cutoff_out is not None:
        cut_df = (pd.concat(cutoffs, ignore_index=True) if cutoffs
                  else pd.DataFrame(columns=list(CUTOFF_COLUMNS)))
        cutoff_out.append(cut_df[list(CUTOFF_COLUMNS)])
    return strokes_df[list(STROKE_CSV_COLUMNS)], events_df[list(EVENT_COLUMNS)], runs_df, \
        n_problems


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("ingest_dir", metavar="INGEST_DIR", help="output folder of aircap ingest")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="folder for strokes.csv, stick_slip.csv, runs.csv, velocity/")
    add_params_argument(parser, "kinematics, parallel")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a parameter, e.g. kinematics.velocity.cutoff_hz=10")
    parser.add_argument("--cache", default=None, metavar="DIR",
                        help="per-run result cache: a run whose file, parameters and code are "
                             "unchanged is not analysed again")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="local processes for the runs (default: parallel.workers; 1: none)")
    executor.add_arguments(parser)
    parser.add_argument("--exit-zero", action="store_true",
                        help="exit 0 even if some runs have no kinematics (they are still "
                             "listed in runs.csv with the reason), for dvc repro")


def run(args: argparse.Namespace) -> int:
    raw = apply_overrides(load_params(args.params), args.set)
    params, pp = kinematics_params(raw), executor.parallel_params(raw)
    if args.workers is not None:
        if args.workers < 1:
            raise ParamsError(f"--workers {args.workers}: must be at least 1")
        pp = dataclasses.replace(pp, workers=args.workers)
    with executor.open_executor(pp, scheduler=args.scheduler) as mapper:
        cut_out: list = []
        strokes, events, runs, n_problems = kinematics_ingest_dir(
            args.ingest_dir, args.out, params, cache_dir=args.cache, mapper=mapper,
            cutoff_out=cut_out)
        cut = cut_out[0]
    out = Path(args.out)
    for name, table in (("strokes.csv", strokes), ("stick_slip.csv", events),
                        ("runs.csv", runs), ("cutoff_effect.csv", cut)):
        with atomic_open(out / name, "w", encoding="utf-8", newline="") as fh:
            csvcells.write_csv(fh, table)
    n_ok = len(runs) - n_problems
    print(f"aircap kinematics: {len(runs)} run(s), {n_ok} analysed, {n_problems} without "
          f"kinematics; {len(strokes)} strokes, {len(events)} stick-slip/stall events "
          f"-> {out}", file=sys.stderr)
    for rec in runs[runs["status"] != "ok"].to_dict("records"):
        print(f"  {rec['run_id'] or rec['file']}: {rec['status']}: {rec['reason']}",
              file=sys.stderr)
    return EXIT_PARTIAL if n_problems and not args.exit_zero else EXIT_OK
