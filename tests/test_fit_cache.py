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
            str(tmp_path / "cache"), "--set", "parallel.workers=1"]   # calls counted here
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


def test_runs_the_cache_holds_start_no_workers(ingested, tmp_path, monkeypatch):
    """A second fit with every run in the cache (a knee parameter changed: dvc exp run) gives
    its runs to no worker: the mapper gets no task, so no process pool starts (~1 s); a run
    not in the cache still goes to the mapper; and the tables are those of a fit without
    any cache, at the new knee parameter too."""
    import pipeline.executor as executor

    mapped = []
    real = executor.Executor.__call__

    def counting(self, fn, tasks):
        tasks = list(tasks)
        mapped.append(len(tasks))
        return real(self, fn, tasks)

    monkeypatch.setattr(executor.Executor, "__call__", counting)
    cache = str(tmp_path / "cache")
    base = ["fit", str(ingested), "--params", str(ROOT / "params.yaml")]
    assert main(base + ["--cache", cache, "--out", str(tmp_path / "a")]) == 0
    n_runs = len(pd.read_csv(tmp_path / "a" / "steps.csv"))
    assert mapped == [n_runs]
    mapped.clear()
    knee = ["--set", "fit.knee.rise_fraction=0.06"]
    assert main(base + ["--cache", cache, "--out", str(tmp_path / "b")] + knee) == 0
    assert mapped == [0]
    assert main(base + ["--out", str(tmp_path / "c")] + knee) == 0     # no cache at all
    for name in ("steps.csv", "knee.csv", "knee_slowdown.csv"):
        assert (tmp_path / "b" / name).read_bytes() == (tmp_path / "c" / name).read_bytes()
    # one entry gone: only that run is fitted through the mapper
    entry = next(p for p in Path(cache).rglob("*.done.json"))
    entry.unlink()
    mapped.clear()
    assert main(base + ["--cache", cache, "--out", str(tmp_path / "d")] + knee) == 0
    assert mapped == [1]
    assert (tmp_path / "d" / "steps.csv").read_bytes() == (tmp_path / "c" / "steps.csv").read_bytes()


def test_a_cache_hit_reads_no_parquet_and_returns_the_row_a_miss_returned(ingested, tmp_path,
                                                                          monkeypatch):
    """A hit is one small JSON file (issue 29: 54 step runs read back every night), not a
    Parquet read and a one-row DataFrame's to_dict (~10 ms each); the row it returns has the
    miss's columns in the miss's order and the same values (NaN where the miss had NaN, ints
    as ints, strings as strings)."""
    import math

    from pipeline.cache.runcache import RunCache
    from pipeline.params import load_params

    params = fit_stage.fit_params(load_params(ROOT / "params.yaml"))
    cache = RunCache(tmp_path / "cache", "test")
    run = sorted((ingested / "runs").glob("*.parquet"))[0]
    missed = fit_stage._cached_fit(cache, run, params)
    assert isinstance(missed, dict) and missed
    monkeypatch.setattr(pd, "read_parquet", lambda *a, **k: pytest.fail("a hit read Parquet"))
    monkeypatch.setattr(fit_stage, "fit_step_run", lambda *a, **k: pytest.fail("a hit fitted"))
    hit = fit_stage._cached_fit(cache, run, params)
    assert list(hit) == list(missed)
    for col, value in missed.items():
        got = hit[col]
        if isinstance(value, float) and math.isnan(value):
            assert isinstance(got, float) and math.isnan(got), col
        else:
            assert got == value and type(got) is type(pd.DataFrame([missed])[col].tolist()[0]), col


def test_a_damaged_row_in_the_cache_is_fitted_again(ingested, tmp_path):
    from pipeline.cache.runcache import RunCache
    from pipeline.params import load_params

    params = fit_stage.fit_params(load_params(ROOT / "params.yaml"))
    cache = RunCache(tmp_path / "cache", "test")
    run = sorted((ingested / "runs").glob("*.parquet"))[0]
    missed = fit_stage._cached_fit(cache, run, params)
    part = cache.file(cache.key(run), fit_stage.ROW_PART)
    part.write_bytes(b"[[\"run_id\", ")          # cut short
    again = fit_stage._cached_fit(cache, run, params)
    assert list(again) == list(missed)
