"""pipeline/executor.py: the stages' per-run work gives the same bytes in-process, in the local
process pool and on a dask cluster (a LocalCluster with 2 workers, reached by its tcp://
address as a remote one is); a worker that dies mid-task has the task run elsewhere and the
stage completes; errors come back, never a hang."""
from __future__ import annotations

import functools
import json
import os
from pathlib import Path

import pytest

from pipeline import executor as E
from pipeline.cli import main
from pipeline.errors import ParamsError
from pipeline.params import load_params

ROOT = Path(__file__).resolve().parents[1]
PARAMS = load_params(ROOT / "params.yaml")
PP = E.parallel_params(PARAMS)


@pytest.fixture(scope="module")
def cluster():
    """A LocalCluster of 2 one-thread workers started by the executor's own local-cluster
    path; yields (its executor, its tcp:// address) and is closed at the end of the module."""
    ex = E.Executor(PP, E.LOCAL_CLUSTER)
    client = ex._connect()
    client.wait_for_workers(2, timeout=60)
    yield ex, ex._cluster.scheduler_address
    ex.close()


@pytest.fixture(scope="module")
def ingested(tmp_path_factory):
    """Step runs (fit and validate) and two cyclic runs (kinematics), 500 Hz and 1 kHz."""
    out = tmp_path_factory.mktemp("ing")
    raw = ROOT / "raw" / "emulated"
    files = [raw / f"emu-0{name}.mcap" for name in (
        "1_20261212T0340_step_ps6_pr0", "1_20261212T0342_step_ps6_pr0.5",
        "1_20261212T0344_step_ps6_pr1", "1_20261212T0300_cyclic_atmosphere",
        # at 1 kHz: its noise floor differs in the last bit with other BLAS thread counts
        "2_20261212T0402_cyclic_reservoir")]
    assert main(["ingest", *map(str, files), "--out", str(out), "--params",
                 str(ROOT / "params.yaml")]) == 0
    return out


@pytest.fixture(scope="module")
def with_broken(ingested, tmp_path_factory):
    """The same folder with one run file that cannot be read (a per-run error)."""
    import shutil

    out = tmp_path_factory.mktemp("broken") / "ing"
    shutil.copytree(ingested, out)
    (out / "runs" / "emu-01_20261212T0344_step_ps6_pr1.parquet").write_bytes(b"not parquet")
    return out


def _outputs(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _stages(ingested: Path, out: Path, *extra: str) -> dict[str, bytes]:
    for stage in ("kinematics", "fit"):
        rc = main([stage, str(ingested), "--out", str(out / stage), "--params",
                   str(ROOT / "params.yaml"), "--exit-zero", *extra])
        assert rc == 0
    return _outputs(out)


def test_stage_outputs_are_byte_identical_serial_pool_and_cluster(with_broken, tmp_path,
                                                                  cluster):
    _, address = cluster
    serial = _stages(with_broken, tmp_path / "serial", "--set", "parallel.workers=1")
    pool = _stages(with_broken, tmp_path / "pool", "--set", "parallel.workers=2")
    dask_ = _stages(with_broken, tmp_path / "dask", "--scheduler", address)
    assert {k for k in serial if k.startswith("kinematics/velocity/")} and "fit/steps.csv" in serial
    assert pool == serial
    assert dask_ == serial
    # the unreadable run is that run's row in both tables, with the same reason
    assert b"unreadable" in serial["fit/steps.csv"] and b"failed" in serial["kinematics/runs.csv"]


def test_validate_pairs_are_identical_serial_pool_and_cluster(ingested, cluster):
    from pipeline.analysis.kinematics import KinematicsParams
    from pipeline.analysis.validate import OnDemand, compare_variant
    from pipeline.ingest.api import stored_runs
    from pipeline.model.params import model_params
    from pipeline.stages.fit import fit_params
    from pipeline.stages.validate import validate_params

    ex, _ = cluster
    runs = [r for r in stored_runs(ingested) if r.meta.get("experiment") == "step"]
    assert len(runs) >= 2
    model = model_params(PARAMS, "paper-figures")
    vp, fit = validate_params(PARAMS), fit_params(PARAMS)

    def rows(mapper):
        res = compare_variant(runs, [OnDemand(model)] * len(runs), params=vp,
                              kin=KinematicsParams(), fit=fit, variant="v", mapper=mapper)
        return json.dumps([res["traces"], res["steps"], res["skipped"]], sort_keys=True,
                          default=str)

    serial = rows(map)
    with E.open_executor(PP, scheduler=E.PROCESSES) as pool:
        assert rows(pool) == serial
    assert rows(ex) == serial


def test_report_run_figures_are_identical_serial_pool_and_cluster(ingested, cluster, tmp_path):
    """The report's per-run figures drawn in-process, in the pool and on dask workers (each
    from its files, by path and sha256): the same SVG bytes; an unreadable velocity file is
    that run's problem, not a failed report."""
    from pipeline.report.build import run_sections
    from pipeline.report.data import load_inputs
    from pipeline.report.params import report_params

    import shutil

    ing, kin = tmp_path / "ing", tmp_path / "kin"
    shutil.copytree(ingested, ing)
    assert main(["kinematics", str(ing), "--out", str(kin), "--params",
                 str(ROOT / "params.yaml"), "--exit-zero"]) == 0
    inputs = load_inputs(ing, kin, None, None)
    # damaged after the report's inputs were listed: found by the worker that reads it
    (ing / "runs" / "emu-01_20261212T0300_cyclic_atmosphere.parquet").write_bytes(b"damaged")
    rp = report_params(PARAMS)
    ex, _ = cluster

    def figures(mapper):
        return [(s["run_id"], s["figure"], s["problem"])
                for s in run_sections(inputs, rp, mapper=mapper)]

    serial = figures(map)
    drawn = [f for f in serial if f[1]]
    assert [r for r, _, _ in drawn] == ["emu-02_20261212T0402_cyclic_reservoir"]
    assert drawn[0][1].lstrip().startswith("<svg")
    bad = next(f for f in serial if f[0] == "emu-01_20261212T0300_cyclic_atmosphere")
    assert bad[1] is None and "figure not drawn" in bad[2] and "Parquet" in bad[2]
    with E.open_executor(PP, scheduler=E.PROCESSES) as pool:
        assert figures(pool) == serial
    assert figures(ex) == serial


def test_report_registry_figures_are_identical_serial_pool_and_cluster(ingested, cluster,
                                                                       tmp_path):
    """The registry's figures go to the workers with the inputs (which travel without the
    tables they have read): the same figures, SVG bytes and captions, in every mapper."""
    from pipeline.report.build import build_context
    from pipeline.report.data import load_inputs
    from pipeline.report.params import report_params

    kin = tmp_path / "kin"
    assert main(["kinematics", str(ingested), "--out", str(kin), "--params",
                 str(ROOT / "params.yaml"), "--exit-zero"]) == 0
    inputs = load_inputs(ingested, kin, None, None)
    rp = report_params(PARAMS)
    prov = {"commit": "0" * 40, "dirty": False, "built": "2026-12-13T00:00:00Z",
            "built_from": "test", "data_span": "test", "command": "pytest", "platform": "t",
            "params_path": "params.yaml", "params_sha256": "ab" * 32, "params_diffs": [],
            "params_other_blocks": [], "files": [], "raw_files": [], "packages": []}

    def figures(mapper):
        ctx = build_context(inputs, rp, prov, {}, mapper=mapper)
        return [(f.id, f.number, f.caption, f.svg, f.absent) for f in ctx["figures"]]

    serial = figures(map)
    assert sum(f[3] is not None for f in serial) >= 3          # some are drawn, not absent
    with E.open_executor(PP, scheduler=E.PROCESSES) as pool:
        assert figures(pool) == serial
    assert figures(cluster[0]) == serial


def _square(x: int) -> int:
    return x * x


def _dies_first_time(marker: str, fn, arg):
    """fn(arg), but the first call of all (across processes: the marker file) kills its
    worker process mid-task, as a segfault or the OOM killer would."""
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return fn(arg)
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    os._exit(13)


def test_a_worker_that_dies_mid_task_has_the_task_retried_and_the_stage_completes(
        ingested, tmp_path, cluster):
    from pipeline.stages.kinematics import kinematics_ingest_dir, kinematics_params

    ex, _ = cluster
    marker = tmp_path / "died"
    params = kinematics_params(PARAMS)

    def dying(fn, tasks):
        return ex(functools.partial(_dies_first_time, str(marker), fn), tasks)

    s1, e1, r1, n1 = kinematics_ingest_dir(ingested, tmp_path / "a", params, mapper=map)
    s2, e2, r2, n2 = kinematics_ingest_dir(ingested, tmp_path / "b", params, mapper=dying)
    assert marker.exists()                       # a worker did die (pid in the file)
    assert int(marker.read_text()) != os.getpid()
    assert s2.equals(s1) and e2.equals(e1) and r2.equals(r1) and n2 == n1
    assert _outputs(tmp_path / "b") == _outputs(tmp_path / "a")
    # and the cluster is still usable afterwards (the nanny restarted the worker)
    assert list(ex(_square, range(5))) == [0, 1, 4, 9, 16]


def _raises(x: int) -> int:
    if x == 2:
        raise ZeroDivisionError(f"task {x} failed")
    return x


def test_an_error_in_a_task_comes_back_raised_not_a_hang(cluster):
    ex, _ = cluster
    with pytest.raises(ZeroDivisionError, match="task 2 failed"):
        list(ex(_raises, range(4)))
    with E.open_executor(PP, scheduler=E.PROCESSES) as pool:
        with pytest.raises(ZeroDivisionError, match="task 2 failed"):
            list(pool(_raises, range(4)))


def _exit_in_pool(x: int) -> int:
    if x == 1:
        os._exit(3)
    return x


def test_a_dead_process_of_the_local_pool_is_a_loud_executor_error():
    with E.open_executor(PP, scheduler=E.PROCESSES) as pool:
        with pytest.raises(E.ExecutorError, match="worker process died"):
            list(pool(_exit_in_pool, range(4)))


def test_a_worker_with_other_code_or_without_the_project_refuses(tmp_path):
    with pytest.raises(E.ExecutorError, match="other aircap code"):
        E._remote_call(_square, 3, os.getcwd(), "0" * 64)
    with pytest.raises(E.ExecutorError, match="same path"):
        E._remote_call(_square, 3, str(tmp_path / "absent"), E.code_fingerprint())
    assert E._remote_call(_square, 3, os.getcwd(), E.code_fingerprint()) == 9


def test_scheduler_choice_and_its_errors(monkeypatch):
    monkeypatch.delenv(E.SCHEDULER_ENV, raising=False)
    assert E.resolve_scheduler(PP) == PARAMS["parallel"]["scheduler"]
    monkeypatch.setenv(E.SCHEDULER_ENV, "tcp://10.0.0.5:8786")
    assert E.resolve_scheduler(PP) == "tcp://10.0.0.5:8786"
    assert E.resolve_scheduler(PP, "local-cluster") == "local-cluster"
    for bad in ("10.0.0.5:8786", "tcp://", "dask"):
        with pytest.raises(ParamsError, match="scheduler"):
            E.resolve_scheduler(PP, bad)
    monkeypatch.setenv(E.SCHEDULER_ENV, "nonsense")
    with pytest.raises(ParamsError, match=E.SCHEDULER_ENV):
        E.resolve_scheduler(PP)
    for key, value in (("scheduler", "threads"), ("workers", 0), ("retries", -1)):
        with pytest.raises(ParamsError, match=f"parallel.{key}"):
            E.parallel_params({"parallel": {**PARAMS["parallel"], key: value}})


def test_an_unreachable_scheduler_fails_within_the_timeout():
    import dataclasses
    import time

    pp = dataclasses.replace(PP, connect_timeout_s=1.0)
    t0 = time.monotonic()
    with E.open_executor(pp, scheduler="tcp://127.0.0.1:9") as ex:
        with pytest.raises(E.ExecutorError, match="no scheduler"):
            list(ex(_square, range(3)))
    assert time.monotonic() - t0 < 15


def test_nightly_passes_its_scheduler_to_the_stage_commands(tmp_path, monkeypatch, capsys):
    import types

    import pipeline.stages.nightly as stage
    from pipeline.nightly.dvcrun import child_env

    seen = []

    def fake_run_night(project, drop, params, **kw):      # where dvc repro would start
        seen.append(child_env().get(E.SCHEDULER_ENV))
        return types.SimpleNamespace(summary=None, paths={}, exit_status=0, message="ok")

    monkeypatch.setattr(stage, "run_night", fake_run_night)
    monkeypatch.setenv(E.SCHEDULER_ENV, "")     # so that the job's setting is undone after
    monkeypatch.delenv(E.SCHEDULER_ENV)
    args = ["nightly", "--drop", str(tmp_path), "--project", str(ROOT)]
    assert main(args) == 0
    assert main(args + ["--scheduler", "tcp://sched:8786"]) == 0
    assert seen == [None, "tcp://sched:8786"]
    assert main(args + ["--scheduler", "sched:8786"]) == 2             # before anything runs
    assert len(seen) == 2 and "expected processes, local-cluster" in capsys.readouterr().err
    assert os.environ.get(E.SCHEDULER_ENV) == "tcp://sched:8786"   # (undone after the test)
