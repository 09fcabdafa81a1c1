"""Stage start-up (issue 29): a stage process imports only what its stage uses. Each stage
module is imported in a fresh process and the heavy libraries it pulled in are checked: no
stage but the report imports matplotlib, WeasyPrint, jinja2, lmfit or pipeline.report, and
scipy is imported only by the stages that compute with it (the simulator's default solver
dopri5 needs no scipy.integrate).

One interpreter imports what every stage needs anyway (numpy, pandas, pyarrow, yaml: none of
them imports a checked library) and forks one child per stage, which imports the stage's
module and reports its sys.modules: the test pays pandas' import once, not once per stage."""
from __future__ import annotations

import json
import subprocess
import sys

from pipeline.cli import COMMANDS

REPORT_ONLY = ("matplotlib", "weasyprint", "jinja2", "lmfit", "pipeline.report")
SCIPY = ("scipy", "scipy.integrate", "scipy.optimize", "scipy.stats", "scipy.linalg",
         "scipy.signal", "scipy.interpolate")
# stage -> what its module must not import besides REPORT_ONLY
NOT_IMPORTED = {
    "simulate": SCIPY,
    "emulate": SCIPY,
    "ingest": SCIPY,
    "nightly": SCIPY,
    "analyze": SCIPY,
    # the stages that read an ingest folder do not import its log readers (ingest/__init__.py)
    # and no stage imports scipy before it computes with it: the velocity filter's design in
    # numpy (velocity_design.py), the step fit's and the hinge's scipy.optimize and the
    # quantiles' scipy.special (analysis/quantiles.py) at their first use
    "kinematics": SCIPY + ("scipy.special", "pipeline.ingest.api"),
    "fit": SCIPY + ("scipy.special", "pipeline.ingest.api"),
    "validate": SCIPY + ("scipy.special",),
    "code": SCIPY + ("numba",),   # an import scan (and tests/test_dvc_deps.py: no numpy or pandas)
}
PRELOADED = ("numpy", "pandas", "pyarrow", "pyarrow.parquet", "yaml")

PROBE = """
import importlib, json, os, sys
for m in {preloaded!r}:
    importlib.import_module(m)
checks = {checks!r}
out = {{"preloaded": sorted(n for names in checks.values() for n in names if n in sys.modules)}}
for label, (module, names) in checks.items():
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        try:
            importlib.import_module(module)
            found = sorted(n for n in names if n in sys.modules)
        except BaseException as exc:
            found = ["error: " + repr(exc)]
        os.write(w, json.dumps(found).encode())
        os._exit(0)
    os.close(w)
    with os.fdopen(r) as fh:
        out[label] = json.loads(fh.read())
    os.waitpid(pid, 0)
print(json.dumps(out))
"""


def imported(checks: dict[str, tuple[str, tuple[str, ...]]]) -> dict[str, list[str]]:
    """{label: (module, names)} -> {label: the names in sys.modules after importing module
    in a fresh process}, plus "preloaded": checked names the preloading itself imported."""
    code = PROBE.format(preloaded=PRELOADED, checks=checks)
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True).stdout
    return json.loads(out.splitlines()[-1])


def test_every_non_report_stage_is_listed():
    assert set(NOT_IMPORTED) == set(COMMANDS) - {"report"}


def test_stage_modules_import_only_what_they_use():
    stages = tuple(m for m, _ in COMMANDS.values())
    checks = {stage: (COMMANDS[stage][0], REPORT_ONLY + names)
              for stage, names in NOT_IMPORTED.items()}
    # the command line itself imports no stage (and so none of their libraries) until it
    # dispatches to one
    checks["cli"] = ("pipeline.cli", stages + REPORT_ONLY + ("scipy",))
    # the probe can fail: the report stage does import matplotlib
    checks["report"] = (COMMANDS["report"][0], ("matplotlib",))
    found = imported(checks)
    assert found.pop("preloaded") == []
    assert found.pop("report") == ["matplotlib"]
    assert found == {label: [] for label in found}


KNEE_FIT = """
import sys
import numpy as np
from pipeline.analysis import knee_methods as kn
from pipeline.analysis.knee_params import KneeParams
from pipeline.params import build
p = 101325.0 + np.arange(9) * 0.5e5
y = kn.hinge(p, 101325.0 + 2.2e5, 0.20, 0.005 / 1e5, 0.15 / 1e5)
f = kn.fit_knee(p, y, np.full(9, 1e-3), build(KneeParams, {"null_draws": 199}, "fit.knee"),
                np.random.default_rng(0))
assert f.ok, f.reason
used = sorted(m for m in ("lmfit", "matplotlib") if m in sys.modules)
import matplotlib            # still importable afterwards (a report in the same process)
print(used, f.knee_pa)
"""


def test_a_knee_fit_uses_lmfit_without_importing_matplotlib():
    """The fit, validate and trends stages fit knees with lmfit at run time; lmfit imports
    matplotlib only to offer plots, which aircap never asks of it (knee_params.lmfit_module)."""
    out = subprocess.run([sys.executable, "-c", KNEE_FIT], check=True, capture_output=True,
                         text=True).stdout.split("]")
    assert out[0] + "]" == "['lmfit']"
    assert abs(float(out[1]) - (101325.0 + 2.2e5)) < 50.0
