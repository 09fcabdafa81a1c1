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


def test_a_cache_hit_reads_no_parquet_and_returns_the_miss_frames(ingested, tmp_path,
                                                                  monkeypatch):
    """A hit reads three Arrow IPC files and one JSON summary (issue 29: every run of the
    project is read back every night), not four Parquet files and a one-row to_dict; what it
    returns equals what the miss returned, dtypes and column order included."""
    import pandas as pd

    from pipeline.cache.runcache import RunCache
    from pipeline.params import load_params

    params = kin_stage.kinematics_params(load_params(ROOT / "params.yaml"))
    cache = RunCache(tmp_path / "cache", "test")
    run = sorted((ingested / "runs").glob("*.parquet"))[0]
    missed = kin_stage._cached_run(cache, run, tmp_path / "v1.parquet", params)
    monkeypatch.setattr(pd, "read_parquet", lambda *a, **k: pytest.fail("a hit read Parquet"))
    monkeypatch.setattr(kin_stage, "kinematics_for_run",
                        lambda *a, **k: pytest.fail("a hit recomputed"))
    hit = kin_stage._cached_run(cache, run, tmp_path / "v2.parquet", params)
    for got, want in ((hit[0], missed[0]), (hit[1], missed[1]), (hit[3], missed[3])):
        pd.testing.assert_frame_equal(got, want, check_exact=True)
        assert list(got.dtypes) == list(want.dtypes)
    assert list(hit[2]) == list(missed[2])
    assert hit[2] == pytest.approx(pd.DataFrame([missed[2]]).to_dict("records")[0], nan_ok=True)
    assert (tmp_path / "v2.parquet").read_bytes() == (tmp_path / "v1.parquet").read_bytes()


def test_a_damaged_part_is_analysed_again(ingested, tmp_path):
    from pipeline.cache.runcache import RunCache
    from pipeline.params import load_params

    params = kin_stage.kinematics_params(load_params(ROOT / "params.yaml"))
    cache = RunCache(tmp_path / "cache", "test")
    run = sorted((ingested / "runs").glob("*.parquet"))[0]
    missed = kin_stage._cached_run(cache, run, tmp_path / "v1.parquet", params)
    part = cache.file(cache.key(run), "strokes" + kin_stage.FRAME_SUFFIX)
    part.write_bytes(part.read_bytes()[:40])
    again = kin_stage._cached_run(cache, run, tmp_path / "v2.parquet", params)
    assert again[0].equals(missed[0])


def test_only_the_runs_to_analyse_go_to_the_mapper(ingested, tmp_path):
    """The cache hits are read in the stage process; the mapper (a pool or a cluster) gets
    only the runs without a complete entry: one new run among analysed ones is one task,
    which the executor runs in this process instead of starting workers for it."""
    from pipeline.params import load_params

    params = kin_stage.kinematics_params(load_params(ROOT / "params.yaml"))
    given = []

    def mapper(fn, tasks):
        tasks = list(tasks)
        given.append([t[1] for t in tasks])
        return map(fn, tasks)

    cache = tmp_path / "cache"
    first = kin_stage.kinematics_ingest_dir(ingested, tmp_path / "a", params, cache_dir=cache,
                                            mapper=mapper)
    run_ids = [p.stem for p in sorted((ingested / "runs").glob("*.parquet"))]
    assert sorted(given[0]) == run_ids
    # one run's entry not complete: the next stage has one run to analyse
    dones = sorted(cache.rglob("*.done.json"))
    assert len(dones) == len(run_ids)
    dones[0].unlink()
    again = kin_stage.kinematics_ingest_dir(ingested, tmp_path / "b", params, cache_dir=cache,
                                            mapper=mapper)
    assert len(given) == 2 and len(given[1]) == 1
    for got, want in zip(again[:3], first[:3]):
        assert got.equals(want)
    for f in (tmp_path / "a" / "velocity").iterdir():
        assert f.read_bytes() == (tmp_path / "b" / "velocity" / f.name).read_bytes()
