"""The knee curves' cache, one folder for every stage that fits knees (issue 29.3).

`aircap fit`, `aircap validate` and `aircap nightly --trends-only` fit the knee of the same
tau_c(p_r0) curves (the experiment's step runs: the fit stage's knee table, validate's
experiment knees before and after calibration and per left-out supply, the trend of the
night); `pipeline.analysis.knee.knee_tables` asks its memo for each curve ("knee_curve"),
keyed by exactly what the curve reads (knee.curve_inputs, the knee parameters, seed, kappa).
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
    return DiskMemo(cache_dir, code, code={KNEE_CURVE: code}, roots={KNEE_CURVE: cache_dir})


def knee_parts(cache_dir: str | Path | None, package_dir: str | Path | None = None
               ) -> tuple[dict, dict]:
    """(code, roots) to add to a stage's own DiskMemo: the knee curves under the knee's code
    fingerprint, in `cache_dir` when given (else in the stage's folder)."""
    code = {KNEE_CURVE: knee_code(package_dir)}
    return code, ({KNEE_CURVE: cache_dir} if cache_dir else {})
