"""The calibration cached across nights (issue 29): validate's memo keeps a rig's calibration
under a key of exactly its inputs: the start model, the resampled runs it fits, the
calibration parameters and a fingerprint of the code that computes it (calibrate.py and what
it imports, model/rk_kernel.py loaded by path included; the numeric libraries' versions).
A hit returns the same result; a change of any of these misses; a change of other code
(the knee, the report) does not."""
from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis.calibrate import CalibrationParams, calibration_run
from pipeline.analysis.validate import spec_for_run
from pipeline.analysis.validate import insample
from pipeline.cache.memo import content_key
from pipeline.cache.codeprint import closure_files, code_fingerprint
from pipeline.model.emulate import SensorParams, measure
from pipeline.model.params import model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.model.simulate import simulate
from pipeline.params import build, load_params
from pipeline.stages.validate import CALIBRATION_MODULE, validation_memo

ROOT = Path(__file__).resolve().parent.parent
PARAMS = load_params(ROOT / "params.yaml")
START = model_params(PARAMS, "paper-figures")


def _runs(model, t_end_s=2.0):
    spec = dataclasses.replace(scenario_specs(PARAMS, "cyclic-reservoir")[0], t_end_s=t_end_s,
                               sample_rate_hz=200.0)
    sim = simulate(model, spec)
    samples = pd.DataFrame({"t_s": sim.t_s,
                            **measure(sim, SensorParams(), np.random.default_rng(29))})
    meta = {**sim.meta, "source": "emulated", "run_id": "emu_cal"}
    return [calibration_run(meta, samples, spec_for_run(meta, samples), 50.0)]


def _cp(**kw):
    return build(CalibrationParams, {"parameters": {"Cf": {"min": 0.3, "max": 1.0,
                                                           "initial": 0.65}},
                                     "channels": ["x_m", "p_r_pa"], "max_nfev": 4, **kw},
                 "validate.calibration")


def test_closure_is_the_calibration_code_only():
    names = {f.relative_to(ROOT / "pipeline").as_posix()
             for f in closure_files(CALIBRATION_MODULE)}
    assert {"analysis/calibrate.py", "analysis/lm.py", "model/simulate.py",
            "model/rk_kernel.py", "model/compiled.py", "schema.py", "__init__.py"} <= names
    assert not names & {"analysis/knee.py", "analysis/velocity.py", "analysis/validate/report.py",
                        "stages/validate.py"}
    assert not any(n.startswith("report/") for n in names)
    with pytest.raises(ValueError, match="not a module"):
        closure_files("pipeline.no_such_module")


def test_a_real_calibration_is_read_back_the_same_the_next_night(tmp_path):
    task = (START, _runs(START), _cp())
    first = insample.calibration_work(task, memo=validation_memo(tmp_path))
    assert first["memo"] == ({}, {"calibrate": 1})
    night2 = insample.calibration_work(task, memo=validation_memo(tmp_path))
    assert night2["memo"] == ({"calibrate": 1}, {})
    # the same content, floats to the bit (content_key: every field, arrays by their bytes)
    assert content_key(night2["result"]) == content_key(first["result"])
    assert night2["result"].nfev == first["result"].nfev > 0


@pytest.fixture()
def counted(monkeypatch):
    """insample.calibrate replaced by a counter (the key, not the fit, is under test)."""
    calls = []

    def fake(start, runs, cp):
        calls.append(1)
        return {"n": len(calls), "start": start.name}

    monkeypatch.setattr(insample, "calibrate", fake)
    return calls


def _copy_package(dst: Path) -> Path:
    shutil.copytree(ROOT / "pipeline", dst, ignore=shutil.ignore_patterns("__pycache__"))
    return dst


def test_every_input_of_the_key_counts(tmp_path, counted):
    pkg = _copy_package(tmp_path / "pipeline")
    cache = tmp_path / "cache"
    runs = _runs(START)
    task = (START, runs, _cp())

    def work(t, package=pkg):
        return insample.calibration_work(t, memo=validation_memo(cache, package))

    assert work(task)["result"]["n"] == 1
    assert work(task)["result"]["n"] == 1 and len(counted) == 1       # hit
    # code elsewhere changed (the knee, the report): the stage's other results miss, the
    # calibration does not
    for other in ("analysis/knee.py", "report/__init__.py"):
        (pkg / other).write_text((pkg / other).read_text() + "\n# changed\n")
    assert validation_memo(cache, pkg).fingerprint != validation_memo(cache, ROOT / "pipeline").fingerprint
    assert work(task)["result"]["n"] == 1 and len(counted) == 1
    # each input of the key: one sample of a fitted run, the start model, the parameters,
    # the calibration's code (calibrate.py, lm.py, the kernel loaded by path)
    moved = dataclasses.replace(runs[0], **{
        f.name: np.where(np.arange(len(v)) == 7, v + 1e-9, v)
        for f in dataclasses.fields(runs[0])
        if isinstance(v := getattr(runs[0], f.name), np.ndarray) and v.dtype.kind == "f"
        and v.ndim == 1 and len(v) > 7})
    changed = [
        (START, [moved], _cp()),
        (dataclasses.replace(START, Cf=START.Cf * 1.01), runs, _cp()),
        (START, runs, _cp(max_nfev=5)),
    ]
    for n, t in enumerate(changed, start=2):
        assert work(t)["result"]["n"] == n, t
    for n, code in enumerate(("analysis/calibrate.py", "analysis/lm.py", "model/rk_kernel.py"),
                             start=len(changed) + 2):
        (pkg / code).write_text((pkg / code).read_text() + "\n# changed\n")
        assert work(task)["result"]["n"] == n, code


def test_code_fingerprint_covers_bytes_and_library_versions(tmp_path, monkeypatch):
    f = tmp_path / "a.py"
    f.write_text("x = 1\n")
    one = code_fingerprint([f])
    assert code_fingerprint([f]) == one
    f.write_text("x = 2\n")
    assert code_fingerprint([f]) != one
    from pipeline.cache import codeprint

    two = code_fingerprint([f])
    monkeypatch.setattr(codeprint.metadata, "version", lambda lib: "0.0-other")
    assert code_fingerprint([f]) != two
