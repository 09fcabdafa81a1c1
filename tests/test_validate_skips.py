"""A validation part that cannot run is one row of validation.json "skipped" with its rig,
source, part and reason, never a stop (issue 23, item 2): the stage exits 1 for direct use and
0 with --exit-zero (dvc.yaml)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.errors import AnalysisError
from pipeline.params import load_params

ROOT = Path(__file__).resolve().parents[1]
CYC = "emu-01_20261212T0302_cyclic_reservoir"


@pytest.fixture(scope="module")
def ingested(tmp_path_factory):
    from pipeline.stages.ingest import ingest

    out = tmp_path_factory.mktemp("skips") / "ingest"
    ingest([ROOT / "raw/emulated" / f"{CYC}.mcap"], out, load_params(ROOT / "params.yaml"))
    return out


def _validate(ingested: Path, out: Path, *extra: str) -> int:
    from pipeline.cli import main

    return main(["validate", str(ingested), "--out", str(out),
                 "--params", str(ROOT / "params.yaml"),
                 "--reference", str(ROOT / "reference/paper-reference.yaml"),
                 "--set", "validate.calibration.max_nfev=3",
                 "--set", "validate.calibration.max_duration_s=6.0",
                 "--set", "validate.decision.whatif_volumes_m3=[]",
                 "--set", "validate.decision.whatif_supply_area_factors=[]",
                 "--set", "parallel.workers=1", *extra])


def test_a_calibration_that_cannot_run_is_a_skipped_row(ingested, tmp_path, monkeypatch):
    import pipeline.analysis.validate.insample as insample

    def broken(*a, **k):
        raise AnalysisError("calibration cannot run (test)")
    monkeypatch.setattr(insample, "calibrate", broken)
    assert _validate(ingested, tmp_path / "direct") == 1          # direct use: 1, with a row
    assert _validate(ingested, tmp_path / "dvc", "--exit-zero") == 0
    v = json.loads((tmp_path / "dvc/validation.json").read_text())
    rows = [s for s in v["skipped"] if s["part"] == "calibration"]
    assert rows == [{"run_id": "", "rig_id": "emu-01", "source": "emulated",
                     "part": "calibration", "reason": "calibration cannot run (test)"}]
    assert v["calibrations"]["emu-01"]["message"].startswith(
        "not calibrated: calibration cannot run (test)")
    assert v["comparisons"]["after"]["traces"]        # compared with the start model instead
    assert v["decision"]                               # and the later parts still ran


def test_a_decision_part_that_cannot_run_is_a_skipped_row(ingested, tmp_path, monkeypatch):
    import pipeline.analysis.validate.report as report

    def broken(*a, **k):
        raise AnalysisError("no capture-stop run (test)")
    monkeypatch.setattr(report, "capture_stop_run", broken)
    assert _validate(ingested, tmp_path / "v", "--exit-zero") == 0
    v = json.loads((tmp_path / "v/validation.json").read_text())
    rows = [s for s in v["skipped"] if s["part"].startswith("decision run")]
    assert rows and all(r["rig_id"] == "emu-01" and r["source"] == "emulated" and
                        r["reason"] == "no capture-stop run (test)" for r in rows)
