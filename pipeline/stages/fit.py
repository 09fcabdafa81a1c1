"""aircap fit INGEST_DIR --out DIR: first-order fits of every step run, the knee of tau_c(p_r0)
and C_re per supply pressure.

Reads INGEST_DIR/inventory.csv and INGEST_DIR/runs/<run_id>.parquet (as `aircap ingest` writes
them) and the `fit:` block of params.yaml. Writes DIR/steps.csv (one row per step run, with
status and reason; only "ok" rows enter the knee) and DIR/knee.csv (one row per nominal supply
pressure). Exit 0: every step run was fitted and used; 1: some runs were unreadable, rejected
at ingest or excluded from the knee (see their status; 0 with --exit-zero, for dvc repro);
2: could not run.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import pandas as pd

from pipeline import executor
from pipeline.formats import csvcells
from pipeline.ingest.inventory import read_inventory_table
from pipeline.analysis.fitparams import FitParams
from pipeline.analysis.knee import knee_tables
from pipeline.analysis.stepfit import STATUS_OK, StepFit, fit_step_run
from pipeline.cache.memo import no_memo
from pipeline.errors import AircapError
from pipeline.formats.atomic import atomic_open
from pipeline.formats.parquet import read_run, read_run_meta
from pipeline.params import add_params_argument, apply_overrides, block, build, load_params

EXIT_OK, EXIT_PARTIAL, EXIT_FAILED = 0, 1, 2
STATUS_UNREADABLE = "unreadable"
STATUS_INGEST_REJECTED = "ingest_rejected"

STEP_COLUMNS_FIRST = ("run_id", "p_s_gauge_pa", "p_r0_gauge_pa", "tau_c_s", "tau_c_lo_s",
                      "tau_c_hi_s", "tau_c_method", "tau_c_censored", "tau_c_lower_bound_s",
                      "knee_role", "status", "reason", "interval_method")


def fit_params(params: dict[str, Any]) -> FitParams:
    """FitParams from a params.yaml mapping (its `fit` block). Raises ParamsError."""
    return build(FitParams, block(params, "fit"), "fit")


def _read_inventory(ingest_dir: Path) -> pd.DataFrame:
    return read_inventory_table(ingest_dir)


#: _cached_fit(compute=False) for a step run the cache does not hold: it must be fitted
NOT_CACHED = "not cached"


def _cached_fit(cache, run_path: Path, params: FitParams, *, compute: bool = True):
    """fit_step_run for the run file at `run_path`, from `cache` when its content was fitted
    before with the same parameters and code (per-run caching for the nightly job); None for
    a run that is not a step run; with compute=False NOT_CACHED instead of fitting."""
    key = cache.key(run_path) if cache is not None else None
    if key is not None and cache.get_json(key, "done") is not None:
        hit = _cached_row(cache, key)
        if hit is not None:
            return hit
    # only step runs are fitted: the metadata (the file's footer) says which, so a long cyclic
    # log's samples are not read for nothing (0.38 s per log-hour, bench/bench_marginal.py)
    if read_run_meta(run_path).get("experiment") != "step":
        return None
    if not compute:
        return NOT_CACHED
    meta, samples = read_run(run_path)
    row = fit_step_run(meta, samples, params.step)
    if key is not None:
        cache.put_file(key, ROW_PART, _row_bytes(row))
        cache.put_json(key, {"run_id": row.get("run_id", "")}, "done")  # last: entry complete
    return row


#: a fitted row in the run cache: JSON of its (column, value) pairs in the row's order
ROW_PART = "row.json"


def _row_bytes(row: dict) -> bytes:
    """The cache's bytes of a fitted row: its values as a one-row table gives them (Python
    int, float, bool, str or None: the types a hit returned when the row was a Parquet file),
    as JSON pairs in the row's column order; floats exact (repr), NaN and infinities as
    JSON's NaN / Infinity. A hit then costs a JSON parse (~0.1 ms), not a Parquet read and a
    one-row DataFrame's to_dict (~10 ms; 54 step runs in the shipped data, every night)."""
    import json

    native = pd.DataFrame([row]).to_dict("records")[0]
    return json.dumps([[k, native[k]] for k in row]).encode("utf-8")


def _cached_row(cache, key: str) -> dict | None:
    """The fitted row of cache entry `key`, or None if its part is missing or damaged."""
    import json

    path = cache.file(key, ROW_PART)
    if path is None:
        return None
    try:
        pairs = json.loads(path.read_bytes())
        return {str(k): v for k, v in pairs}
    except (OSError, ValueError, TypeError):
        return None


def _fit_task(task: tuple, compute: bool = True) -> tuple:
    """One run, for a worker: (row or None when not a step run, None) or (None, why); with
    compute=False (NOT_CACHED, None) for a step run the cache does not hold."""
    cache, run_path, params = task
    try:
        return _cached_fit(cache, run_path, params, compute=compute), None
    except (AircapError, OSError) as exc:
        return None, str(exc)


def _map_uncached(mapper, tasks: list) -> list:
    """_fit_task over `tasks`: the runs the cache holds (and the ones that are not step runs)
    answered here, only the others through `mapper`, so that a stage whose runs are all known
    (a knee parameter changed: `dvc exp run`) starts no worker processes (~1 s)."""
    known = [_fit_task(t, compute=False) for t in tasks]
    todo = [t for t, (row, _) in zip(tasks, known) if row is NOT_CACHED]
    fitted = iter(mapper(_fit_task, todo))
    return [next(fitted) if row is NOT_CACHED else (row, why) for row, why in known]


def fit_ingest_dir(ingest_dir: str | Path, params: FitParams, *,
                   cache_dir: str | Path | None = None, knee_cache: str | Path | None = None,
                   mapper=map) -> tuple[pd.DataFrame, pd.DataFrame, int]:
    """Fit every step run of an ingest output folder; return (steps, knee, n_problems).

    steps has one row per step run (and per inventory row that could not be read, with status
    "unreadable" or "ingest_rejected"); knee has one row per nominal supply pressure.
    n_problems counts rows whose status is not "ok" (stalled and censored runs included: they
    still enter the knee, with knee_role "measured" or "censored"). Raises InputFileError if the inventory
    is missing or unreadable. For `aircap analyze`, which chains ingest -> kinematics -> fits.
    The runs go through `mapper` (map, or a pipeline.executor Executor; the same rows).
    knee_cache: the knee curves' folder shared with validate and trends (pipeline.cache.curves;
    the same tables without it).
    """
    ingest_dir = Path(ingest_dir)
    inv = _read_inventory(ingest_dir)
    cache = None
    if cache_dir is not None:
        from pipeline.cache.runcache import RunCache, fingerprint

        here = Path(__file__).resolve().parents[1]
        cache = RunCache(cache_dir, fingerprint(params.step, [
            here / "analysis" / "stepfit.py", here / "analysis" / "stepmeasure.py",
            here / "analysis" / "lm.py", here / "stages" / "fit.py",
            here / "formats" / "parquet.py"]))
    records = [rec for rec in inv.to_dict("records") if rec.get("experiment", "") in ("step", "")]
    tasks = [(cache, ingest_dir / (rec.get("run_file", "") or
                                   f"runs/{rec['run_id'] or rec.get('file', '')}.parquet"), params)
             for rec in records if rec["status"] != "rejected"]
    results = iter(_map_uncached(mapper, tasks) if cache is not None
                   else mapper(_fit_task, tasks))
    rows: list[dict] = []
    for rec in records:
        run_id = rec["run_id"] or rec.get("file", "")
        if rec["status"] == "rejected":
            # a rejected file whose experiment is unknown may have been a step run: keep a record
            rows.append({"run_id": run_id, "file": rec.get("file", ""), **StepFit(
                status=STATUS_INGEST_REJECTED,
                reason=f"rejected at ingest: {rec.get('reason', '')}").as_row()})
            continue
        row, why = next(results)
        if why is not None:
            rows.append({"run_id": run_id, "file": rec.get("file", ""),
                         **StepFit(status=STATUS_UNREADABLE, reason=why).as_row()})
            continue
        if row is None:
            continue
        row["file"] = rec.get("file", "")
        row["ingest_status"] = rec["status"]
        rows.append(row)
    steps = pd.DataFrame(rows)
    if steps.empty:
        steps = pd.DataFrame(columns=list(STEP_COLUMNS_FIRST))
    for col in ("p_s_gauge_pa", "p_r0_gauge_pa", "p_atm_pa"):
        if col not in steps.columns:
            steps[col] = math.nan
    first = [c for c in STEP_COLUMNS_FIRST if c in steps.columns]
    steps = steps[first + [c for c in steps.columns if c not in first]]
    fitted = steps[steps["p_s_gauge_pa"].notna()] if len(steps) else steps
    memo = no_memo
    if knee_cache is not None:
        from pipeline.cache.curves import knee_memo
        memo = knee_memo(knee_cache)
    knee, slowdown = knee_tables(fitted, params.knee, params.knee.seed, params.kappa, memo=memo)
    n_problems = int((steps["status"] != STATUS_OK).sum()) if len(steps) else 0
    knee.attrs["slowdown"] = slowdown      # knee_slowdown.csv (write_tables)
    return steps, knee, n_problems


def write_tables(out_dir: str | Path, steps: pd.DataFrame, knee: pd.DataFrame,
                 slowdown: pd.DataFrame | None = None) -> None:
    """Write DIR/steps.csv, DIR/knee.csv and DIR/knee_slowdown.csv (C_re at every slowdown
    of fit.knee.slowdowns; from knee.attrs["slowdown"] when not given) atomically."""
    from pipeline.analysis.knee import SLOWDOWN_COLUMNS

    out_dir = Path(out_dir)
    if slowdown is None:
        slowdown = knee.attrs.get("slowdown", pd.DataFrame(columns=list(SLOWDOWN_COLUMNS)))
    for name, table in (("steps.csv", steps), ("knee.csv", knee),
                        ("knee_slowdown.csv", slowdown)):
        with atomic_open(out_dir / name, "w", encoding="utf-8", newline="") as fh:
            csvcells.write_csv(fh, table)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("ingest_dir", metavar="INGEST_DIR", help="output folder of aircap ingest")
    parser.add_argument("--out", required=True, metavar="DIR", help="folder for steps.csv, knee.csv")
    add_params_argument(parser, "fit, parallel")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a parameter, e.g. fit.knee.confidence=0.9")
    parser.add_argument("--cache", default=None, metavar="DIR",
                        help="per-run result cache: a run whose file, parameters and code are "
                             "unchanged is not fitted again")
    parser.add_argument("--knee-cache", default=None, metavar="DIR",
                        help="knee curves kept here by their inputs, shared with validate and "
                             "trends (a curve fitted once is read by the others)")
    executor.add_arguments(parser)
    parser.add_argument("--exit-zero", action="store_true",
                        help="exit 0 even if some step runs were excluded (they are still "
                             "listed in steps.csv with their reason), for dvc repro")


def run(args: argparse.Namespace) -> int:
    raw = apply_overrides(load_params(args.params), args.set)
    params = fit_params(raw)
    with executor.open_executor(executor.parallel_params(raw), scheduler=args.scheduler) as mapper:
        steps, knee, n_problems = fit_ingest_dir(args.ingest_dir, params, cache_dir=args.cache,
                                                 knee_cache=args.knee_cache, mapper=mapper)
    write_tables(args.out, steps, knee)
    n_ok = len(steps) - n_problems
    roles = steps["knee_role"] if "knee_role" in steps.columns else steps["status"]
    print(f"aircap fit: {len(steps)} step runs, {n_ok} ok, {n_problems} not ok; in the knee "
          f"curves {int((roles == 'measured').sum())} measured, "
          f"{int((roles == 'censored').sum())} censored (tau_c above T); "
          f"{int((knee['status'] == 'ok').sum())} of {len(knee)} supply pressures with a knee "
          f"-> {args.out}", file=sys.stderr)
    for rec in steps[steps["status"] != STATUS_OK].to_dict("records"):
        print(f"  {rec['run_id']}: {rec['status']}: {rec['reason']}", file=sys.stderr)
    for rec in knee[knee["status"] != "ok"].to_dict("records"):
        print(f"  supply {rec['p_s_gauge_pa']:.0f} Pa gauge: {rec['status']}: {rec['reason']}",
              file=sys.stderr)
    return EXIT_PARTIAL if n_problems and not args.exit_zero else EXIT_OK
