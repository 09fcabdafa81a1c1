"""Per-run caching of `aircap fit` (the nightly job's "only what changed is recomputed")."""
from pathlib import Path

import pandas as pd
import pytest

import pipeline.stages.fit as fit_stage
from pipeline.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ingested(tmp_path_factory):
    out = tmp_path_factory.mktemp("ing")
    files = sorted((ROOT / "raw" / "emulated").glob("*step_ps6_pr[0-2]*.mcap"))
    assert len(files) >= 4
    assert main(["ingest", *map(str, files), "--out", str(out), "--params",
                 str(ROOT / "params.yaml")]) == 0
    return out


def test_cached_fit_gives_the_same_tables_without_fitting_again(ingested, tmp_path, monkeypatch):
    args = ["fit", str(ingested), "--params", str(ROOT / "params.yaml"), "--cache",
            str(tmp_path / "cache")]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    calls = []
    original = fit_stage.fit_step_run
    monkeypatch.setattr(fit_stage, "fit_step_run", lambda *a, **k: calls.append(1) or original(*a, **k))
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    assert calls == []
    for name in ("steps.csv", "knee.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    # without the cache the same tables come out
    assert main(["fit", str(ingested), "--out", str(tmp_path / "c"), "--params",
                 str(ROOT / "params.yaml")]) == 0
    assert (tmp_path / "a" / "steps.csv").read_bytes() == (tmp_path / "c" / "steps.csv").read_bytes()
    # a changed parameter misses the cache
    calls.clear()
    assert main(args + ["--out", str(tmp_path / "d"), "--set", "fit.step.model_misfit_ratio_max=1.9"]) == 0
    assert len(calls) == len(pd.read_csv(tmp_path / "a" / "steps.csv"))
