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
