"""An incremental validate (every calibration kept: a night's new runs, a knee parameter's
`dvc exp run`) runs serially (issue 29): DiskMemo.has tells whether an entry is kept without
reading or counting it, and insample.calibrations_cached asks it for exactly the entry
calibration_work reads."""
from __future__ import annotations

from pipeline.analysis.validate import insample
from pipeline.cache.memo import no_memo
from pipeline.cache.runcache import DiskMemo


def test_has_tells_a_kept_entry_without_counting_it(tmp_path):
    memo = DiskMemo(tmp_path, "fp")
    assert not memo.has("r", (1, "a"))
    assert memo("r", (1, "a"), lambda: 5) == 5
    assert memo.has("r", (1, "a"))
    assert not memo.has("r", (2, "a")) and not memo.has("other", (1, "a"))
    assert not DiskMemo(tmp_path, "another code").has("r", (1, "a"))
    assert memo.hits == {} and memo.misses == {"r": 1}
    for entry in tmp_path.rglob("*.pkl"):        # its folder left, the entry gone
        entry.unlink()
    assert not memo.has("r", (1, "a"))


def test_calibrations_cached_probes_the_entry_calibration_work_reads(tmp_path, monkeypatch):
    task, other = ("start", ("runs",), "cp"), ("start", ("runs",), "cp2")
    memo = DiskMemo(tmp_path, "fp")
    assert not insample.calibrations_cached(memo, [task])
    memo("calibrate", insample.calibration_key(task), lambda: "kept")

    def boom(*a):
        raise AssertionError("a kept calibration was computed again")
    monkeypatch.setattr(insample, "calibrate", boom)
    assert insample.calibration_work(task, memo=memo)["result"] == "kept"
    assert insample.calibrations_cached(memo, [task])
    assert not insample.calibrations_cached(memo, [task, other])
    assert not insample.calibrations_cached(memo, [])
    assert not insample.calibrations_cached(no_memo, [task])


def test_incremental_needs_the_calibrations_and_the_table1_scalars_kept(tmp_path, monkeypatch):
    """report.incremental: every calibration and both table1 scalars kept (the entries
    calibration_work and table1_scalars read); a run after a change of the analysis code
    (another fingerprint: the scalars are not found) is not incremental."""
    from pipeline.analysis.kinematics import KinematicsParams
    from pipeline.analysis.validate import report
    from pipeline.model.params import ModelParams

    t1, kin, specs = ModelParams("table1"), KinematicsParams(), {"atmosphere": "sa",
                                                                  "reservoir": "sr"}
    task = ("start", ("runs",), "cp")
    memo = DiskMemo(tmp_path, "fp")
    memo("calibrate", insample.calibration_key(task), lambda: "kept")
    assert not report.incremental(memo, [task], t1, specs, kin, 0.1)
    memo("t1_scalars", report._t1_key(t1, "sa", kin, 0.1), lambda: {"s": 1})
    assert not report.incremental(memo, [task], t1, specs, kin, 0.1)
    memo("t1_scalars", report._t1_key(t1, "sr", kin, 0.1), lambda: {"s": 2})

    def boom(*a):
        raise AssertionError("kept table1 scalars were computed again")
    monkeypatch.setattr(report, "sim_run", boom)
    assert report.table1_scalars(t1, "sr", kin, 0.1, memo) == {"s": 2}
    assert report.incremental(memo, [task], t1, specs, kin, 0.1)
    assert not report.incremental(memo, [task], t1, specs, kin, 0.2)
    assert not report.incremental(DiskMemo(tmp_path, "other code"), [task], t1, specs, kin, 0.1)
    assert not report.incremental(no_memo, [task], t1, specs, kin, 0.1)
