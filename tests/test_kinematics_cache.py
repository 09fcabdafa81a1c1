"""Per-run caching of `aircap kinematics` (the nightly job's "only what changed")."""
from pathlib import Path

import pytest

import pipeline.stages.kinematics as kin_stage
from pipeline.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ingested(tmp_path_factory):
    out = tmp_path_factory.mktemp("ing")
    files = [ROOT / "raw" / "emulated" / "emu-01_20261212T0302_cyclic_reservoir.mcap",
             *sorted((ROOT / "raw" / "emulated").glob("*step_ps4_pr[0-1]*.mcap"))]
    assert main(["ingest", *map(str, files), "--out", str(out), "--params",
                 str(ROOT / "params.yaml")]) == 0
    return out


def test_cached_kinematics_gives_the_same_outputs_without_recomputing(ingested, tmp_path,
                                                                      monkeypatch):
    args = ["kinematics", str(ingested), "--params", str(ROOT / "params.yaml"), "--cache",
            str(tmp_path / "cache")]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    calls = []
    original = kin_stage.kinematics_for_run
    monkeypatch.setattr(kin_stage, "kinematics_for_run",
                        lambda *a, **k: calls.append(1) or original(*a, **k))
    # "a" ran in two worker processes (the default); counting calls needs one process
    assert main(args + ["--out", str(tmp_path / "b"), "--workers", "1"]) == 0
    assert calls == []
    assert main(["kinematics", str(ingested), "--out", str(tmp_path / "c"), "--params",
                 str(ROOT / "params.yaml"), "--workers", "1"]) == 0
    assert len(calls) == len(list((ingested / "runs").glob("*.parquet")))
    for name in ("strokes.csv", "stick_slip.csv", "runs.csv"):
        a = (tmp_path / "a" / name).read_bytes()
        assert a == (tmp_path / "b" / name).read_bytes() == (tmp_path / "c" / name).read_bytes()
    for f in (tmp_path / "a" / "velocity").iterdir():
        assert f.read_bytes() == (tmp_path / "b" / "velocity" / f.name).read_bytes()
