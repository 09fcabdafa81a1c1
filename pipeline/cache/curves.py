"""The knee curves' cache, one folder for every stage that fits knees (issue 29.3).

`aircap fit`, `aircap validate` and `aircap nightly --trends-only` fit the knee of the same
tau_c(p_r0) curves (the experiment's step runs: the fit stage's knee table, validate's
experiment knees before and after calibration and per left-out supply, the trend of the
night); `pipeline.analysis.knee.knee_tables` asks its memo for each curve ("knee_curve"),
keyed by exactly what the curve reads (knee.curve_inputs, the knee parameters, seed, kappa),
and inside a curve for its hinge cross-check and Kneedle ("knee_hinge"), keyed by the
measured levels and only the knee parameters the hinge reads.
With `--knee-cache DIR` (dvc.yaml: processed/cache/knee) the stages keep those results in one
folder, so a curve fitted once is read by the others, and a knee parameter changed by
`dvc exp run` fits each distinct curve once. The code part of the key is the fingerprint of
exactly the knee's code (pipeline.analysis.knee and what it imports, pipeline.cache.codeprint):
a change of that code misses, a change elsewhere does not.
"""
from __future__ import annotations

from pathlib import Path

#: the module whose code (with what it imports) computes a knee curve
KNEE_MODULE = "pipeline.analysis.knee"
#: the memo's name of one curve's result (knee.knee_tables)
KNEE_CURVE = "knee_curve"
#: the memo's name of one curve's hinge cross-check and Kneedle (knee._curve_rows): keyed by
#: the knee parameters the hinge reads only (knee_methods.HingeParams), so a change of
#: rise_fraction, which misses every curve, still finds them (and imports no lmfit)
KNEE_HINGE = "knee_hinge"
#: the knee folder's result names: the same code fingerprint, the same folder
KNEE_NAMES = (KNEE_CURVE, KNEE_HINGE)
#: the folder under nightly.cache_root that dvc.yaml's stages pass as --knee-cache, and the
#: stages that use it (the nightly job prunes it after a night in which all of them ran)
KNEE_FOLDER = "knee"
KNEE_USERS = ("fit", "validate", "trends")


def knee_code(package_dir: str | Path | None = None) -> str:
    """The fingerprint of the knee's code (closure of KNEE_MODULE) and the numeric libraries."""
    from pipeline.cache.codeprint import PACKAGE_DIR, closure_files, code_fingerprint

    pkg = Path(package_dir) if package_dir else PACKAGE_DIR
    return code_fingerprint(closure_files(KNEE_MODULE, pkg), package_dir=pkg)


def knee_memo(cache_dir: str | Path, package_dir: str | Path | None = None):
    """A DiskMemo holding only knee curves, in `cache_dir` (for a stage that has no memo of
    its own: fit, trends)."""
    from pipeline.cache.runcache import DiskMemo

    code = knee_code(package_dir)
    return DiskMemo(cache_dir, code, code=dict.fromkeys(KNEE_NAMES, code),
                    roots=dict.fromkeys(KNEE_NAMES, cache_dir))


def knee_parts(cache_dir: str | Path | None, package_dir: str | Path | None = None
               ) -> tuple[dict, dict]:
    """(code, roots) to add to a stage's own DiskMemo: the knee curves and their hinges under
    the knee's code fingerprint, in `cache_dir` when given (else in the stage's folder)."""
    code = dict.fromkeys(KNEE_NAMES, knee_code(package_dir))
    return code, (dict.fromkeys(KNEE_NAMES, cache_dir) if cache_dir else {})
