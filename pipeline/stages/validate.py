"""aircap validate INGEST_DIR --out DIR: simulation against experiment and against the paper,
with model calibration.

Reads INGEST_DIR (as `aircap ingest` writes it: experiment runs of source rig/emulated and
simulated runs of source sim), the paper's numbers (--reference) and the params.yaml blocks
`validate` (tolerances, calibration bounds, what-if grid), `model` (parameter sets),
`kinematics` and `fit` (the same velocity, stroke, step-fit and knee settings as those stages).
Writes DIR/validation.json (every comparison and verdict, the paper table, the calibration,
the what-if table), DIR/metrics.json (headline numbers for `dvc metrics`) and DIR/plots/*.csv
(tau_c.csv, traces.csv for `dvc plots`). Runs of source emulated are SYNTHETIC and every row
computed from them says so (synthetic: true).

Exit 0: ran and wrote everything (fails are verdicts, not errors); 1: some experiment run could
not be compared or some rig not calibrated (each one row in validation.json "skipped", with its
rig, source and reason; 0 with --exit-zero, for dvc repro); 2: could not run.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import yaml

from pipeline import executor
from pipeline.formats import csvcells
from pipeline.analysis.kinematics import kinematics_params
from pipeline.analysis.validate import ValidateParams, validation_report
from pipeline.errors import InputFileError
from pipeline.formats.atomic import atomic_open, atomic_write_text
from pipeline.ingest.api import stored_runs
from pipeline.cache.memo import no_memo
from pipeline.model.params import model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.params import (add_params_argument, apply_overrides, block, build, load_params,
                             load_yaml)
from pipeline.schema import EXPERIMENT_SOURCES
from pipeline.stages.fit import fit_params
from pipeline.formats.precision import round_json

EXIT_OK, EXIT_PARTIAL, EXIT_FAILED = 0, 1, 2


def validate_params(params: dict[str, Any]) -> ValidateParams:
    """ValidateParams from a params.yaml mapping (its `validate` block). Raises ParamsError."""
    return build(ValidateParams, block(params, "validate"), "validate")


def read_reference(path: str | Path) -> dict:
    """The paper's numbers (reference/paper-reference.yaml). Raises InputFileError."""
    try:
        ref = load_yaml(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputFileError(path, "no such reference file") from None
    except yaml.YAMLError as exc:
        raise InputFileError(path, f"not valid YAML ({exc})") from None
    if not isinstance(ref, dict) or not {"simulation", "experiment"} <= set(ref):
        raise InputFileError(path, "needs top-level keys simulation and experiment")
    return ref


def write_outputs(out_dir: str | Path, validation: dict, metrics: dict, plots: dict) -> None:
    """Write DIR/validation.json, DIR/metrics.json and DIR/plots/*.csv atomically."""
    out = Path(out_dir)
    atomic_write_text(out / "validation.json", json.dumps(round_json(validation), indent=1, allow_nan=False) + "\n")
    atomic_write_text(out / "metrics.json", json.dumps(round_json(metrics), indent=1, allow_nan=False) + "\n")
    for name, table in plots.items():
        with atomic_open(out / "plots" / name, "w", encoding="utf-8", newline="") as fh:
            csvcells.write_csv(fh, table)


#: the module whose code (with what it imports) computes a cached calibration
CALIBRATION_MODULE = "pipeline.analysis.calibrate"


def validation_memo(cache_dir: str | Path, package_dir: str | Path | None = None,
                    knee_cache: str | Path | None = None):
    """The on-disk memo of validate: keyed by content, with a fingerprint of the analysis and
    model code (the parameters are part of every key). The calibration has a fingerprint of
    exactly its own code (calibrate.py and what it imports: the model, lm.py; and the numeric
    libraries' versions): its key is that, the rig's start model, the resampled runs it fits
    and the calibration parameters, so a night whose calibration runs did not change skips
    it whatever else changed. The knee curves have the fingerprint of exactly the knee's code
    and live in `knee_cache` when given (the folder fit and trends share,
    pipeline.cache.curves). `package_dir`: the code read (default: this package; a copy of
    it in the tests)."""
    from pipeline.cache.codeprint import closure_files, code_fingerprint
    from pipeline.cache.curves import knee_parts
    from pipeline.cache.runcache import DiskMemo, fingerprint

    pkg = Path(package_dir) if package_dir else Path(__file__).resolve().parents[1]
    code = sorted([*(pkg / "analysis").rglob("*.py"), *(pkg / "model").glob("*.py"),
                   pkg / "cache" / "memo.py", pkg / "schema.py"])
    knee_code, knee_roots = knee_parts(knee_cache, pkg)
    return DiskMemo(cache_dir, fingerprint({"stage": "validate"}, code),
                    code={"calibrate": code_fingerprint(closure_files(CALIBRATION_MODULE, pkg),
                                                        package_dir=pkg), **knee_code},
                    roots=knee_roots)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("ingest_dir", metavar="INGEST_DIR", help="output folder of aircap ingest")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="folder for validation.json, metrics.json, plots/")
    parser.add_argument("--reference", default="reference/paper-reference.yaml",
                        help="the paper's numbers (default: %(default)s)")
    add_params_argument(parser, "validate, model, simulate, kinematics, fit, parallel")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a parameter, e.g. validate.calibration.max_nfev=20")
    parser.add_argument("--cache", metavar="DIR",
                        help="keep the per-run work (simulations, comparisons, step fits) and "
                             "the calibration here, keyed by content, parameters and code, so "
                             "known runs are not worked again (the nightly job)")
    parser.add_argument("--knee-cache", metavar="DIR",
                        help="knee curves kept here by their inputs, shared with fit and trends")
    parser.add_argument("--exit-zero", action="store_true",
                        help="exit 0 even when some runs could not be compared (they are still "
                             "listed in validation.json \"skipped\"; for dvc repro)")
    executor.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    params = apply_overrides(load_params(args.params), args.set)
    vp = validate_params(params)
    reference = read_reference(args.reference)
    runs = stored_runs(args.ingest_dir)     # samples read when used, not held: memory stays
                                            # about one run pair, however many runs there are
    if not any(r.meta.get("source") in EXPERIMENT_SOURCES for r in runs):
        raise InputFileError(Path(args.ingest_dir) / "inventory.csv",
                             "no experiment run (source rig or emulated) to validate")
    if args.cache:
        memo = validation_memo(args.cache, knee_cache=args.knee_cache)
    elif args.knee_cache:
        from pipeline.cache.curves import knee_memo
        memo = knee_memo(args.knee_cache)
    else:
        memo = no_memo
    with executor.open_executor(executor.parallel_params(params),
                                scheduler=args.scheduler) as mapper:
        validation, metrics, plots = validation_report(
            runs, vp=vp, kin=kinematics_params(params), fit=fit_params(params),
            start=model_params(params, vp.model_set), table1=model_params(params, "table1"),
            table1_specs={ex: scenario_specs(params, f"cyclic-{ex}")[0]
                          for ex in ("atmosphere", "reservoir")},
            reference=reference, memo=memo, mapper=mapper)
    write_outputs(args.out, validation, metrics, plots)
    b, a = validation["comparisons"]["before"]["counts"], validation["comparisons"]["after"]["counts"]
    cal = validation["calibration"]
    print(f"aircap validate: {len(validation['matches'])} experiment runs"
          f"{' (SYNTHETIC)' if validation['synthetic'] else ''}; {vp.model_set}: {b['pass']} pass, "
          f"{b['fail']} fail, {b['n/a']} n/a; calibrated: {a['pass']} pass, {a['fail']} fail, "
          f"{a['n/a']} n/a; calibration {cal['nfev']} evaluations"
          f"{' (from the cache)' if args.cache and memo.hits.get('calibrate') else ''} "
          f"-> {args.out}", file=sys.stderr)
    if args.cache or args.knee_cache:
        print(f"  cache {args.cache or args.knee_cache}: {memo.counts()}", file=sys.stderr)
    for s in validation["skipped"]:
        print(f"  {s['run_id'] or s['rig_id']}: {s['part']}: skipped: {s['reason']}",
              file=sys.stderr)
    return EXIT_PARTIAL if validation["skipped"] and not args.exit_zero else EXIT_OK
