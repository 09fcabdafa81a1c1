"""Tests for the mutations that survived the targeted tests in issue 28 (item 5).

Each test names the mutation it is there to kill; each was checked to fail with that mutation
applied by hand (docs/mutation.md).
"""
from __future__ import annotations

import io
import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from pipeline.analysis.calibrate import block_bootstrap
from pipeline.analysis.validate.common import Tolerance
from pipeline.analysis.validate.paper import judge
from pipeline.formats.atomic import atomic_open, atomic_write_bytes
from pipeline.formats.plc_csv import read_plc_csv
from pipeline.nightly.intake import readiness
from pipeline.nightly.lock import JobLock


# --- atomic.py: the temporary file must not be renamed into place when the writer fails ---

def test_atomic_open_leaves_the_old_file_and_no_temporary_on_error(tmp_path):
    target = tmp_path / "out.json"
    atomic_write_bytes(target, b"old")
    with pytest.raises(RuntimeError, match="half-way"):
        with atomic_open(target, "wb") as fh:
            fh.write(b"new, partial")
            raise RuntimeError("half-way")
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_atomic_open_creates_nothing_on_error_when_there_was_no_file(tmp_path):
    target = tmp_path / "new.bin"
    with pytest.raises(KeyboardInterrupt):
        with atomic_open(target, "wb") as fh:
            fh.write(b"x")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


# --- nightly lock.py: a dead job's child group is stopped by the next job ---

def test_dead_holders_dvc_group_is_stopped_and_counted(tmp_path):
    """A stand-in for `dvc repro` left by a kill -9 of the nightly job (its own session, 'dvc'
    in its command line): the next job stops it (SIGTERM) and counts it before it goes on."""
    path = tmp_path / "job.lock"
    orphan = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)", "dvc",
                               "repro"], start_new_session=True)
    try:
        path.write_text(json.dumps({"pid": 999999999, "started_at": "x",
                                    "child_pgid": orphan.pid}))
        with JobLock(path) as lock:
            assert lock.leftover_processes == 1
            assert orphan.poll() is not None           # stopped before the job goes on
            assert json.loads(path.read_text())["child_pgid"] is None
        assert orphan.returncode == -15
    finally:
        if orphan.poll() is None:
            orphan.kill()
            orphan.wait()


# --- calibrate.py: the bootstrap's small-sample correction sqrt(nb / (nb - strata)) ---

def test_block_bootstrap_variance_carries_the_small_sample_correction():
    """One parameter, one point per block, jac = 1: the estimate's shift is -(1/nb) sum w_b r_b
    with multinomial counts within each stratum, so its variance is exactly
    (1/nb^2) sum_s n_s var_s (population variances); the correction multiplies it by
    nb / (nb - strata). 3 strokes per direction: the factor is 6/4 = 1.5 in variance, far
    outside the Monte Carlo error of 3 000 draws (a few % in variance)."""
    r = np.array([0.3, -1.2, 0.9, 2.0, -0.4, -1.6])       # residuals of strokes 1..6
    blocks = np.arange(1, 7)                              # odd strokes extend, even retract
    draws = block_bootstrap(np.ones((6, 1)), r, blocks, np.ones(1), 3000,
                            np.random.default_rng(3))
    ext, ret = r[0::2], r[1::2]
    nb, strata = 6, 2
    var_exact = (ext.size * ext.var() + ret.size * ret.var()) / nb ** 2
    expected = var_exact * nb / (nb - strata)
    assert draws[:, 0].var() == pytest.approx(expected, rel=0.12)
    assert abs(draws[:, 0].var() - var_exact) > 0.3 * var_exact   # the correction is visible


def test_block_bootstrap_scales_by_the_parameter_ranges():
    r = np.array([0.3, -1.2, 0.9, 2.0, -0.4, -1.6])
    a = block_bootstrap(np.ones((6, 1)), r, np.arange(1, 7), np.ones(1), 200,
                        np.random.default_rng(3))
    # a column scaled by 1/ranges and the output by ranges: the same shifts in the knob's unit
    b = block_bootstrap(np.full((6, 1), 0.5), r, np.arange(1, 7), np.full(1, 2.0), 200,
                        np.random.default_rng(3))
    np.testing.assert_allclose(b, 2.0 * a, rtol=1e-12)


# --- plc_csv.py: the kPa factor (a CSV written by hand, as rig-log-format.md section 3) ---

_HAND_CSV_KPA = (
    "# rig_id=rig-01\n"
    "# run_id=rig-01_20261212T0312_step_p250\n"
    "# experiment=step\n"
    "# exhaust=reservoir\n"
    "# supply_gauge_pa=500000\n"
    "# reservoir_initial_gauge_pa=250000\n"
    "# p_atm_pa=100000\n"
    "Time [ms];Position [mm];pA [kPa];pB [kPa];pR [kPa];pS [kPa];Valve\n"
    "0;0,12;0,00;501,0;250,0;502,5;0\n"
    "2;0,12;12,5;498,0;250,5;502,0;1\n"
    "4;0,50;40,0;470,25;251,0;501,0;1\n"
)


def test_plc_csv_kpa_columns_become_absolute_pascal():
    run = read_plc_csv(io.BytesIO(_HAND_CSV_KPA.encode()), "hand.csv")
    p_atm = 100000.0
    np.testing.assert_allclose(run.signals["p_a_pa"], [p_atm, p_atm + 12500.0, p_atm + 40000.0])
    np.testing.assert_allclose(run.signals["p_b_pa"], [p_atm + 501000.0, p_atm + 498000.0,
                                                       p_atm + 470250.0])
    np.testing.assert_allclose(run.signals["p_r_pa"], [p_atm + 250000.0, p_atm + 250500.0,
                                                       p_atm + 251000.0])
    np.testing.assert_allclose(run.signals["p_s_pa"], [p_atm + 502500.0, p_atm + 502000.0,
                                                       p_atm + 501000.0])
    np.testing.assert_allclose(run.signals["x_m"], [0.12e-3, 0.12e-3, 0.5e-3])
    assert run.t_ns.tolist() == [0, 2_000_000, 4_000_000]


def test_plc_csv_the_same_run_in_bar_mpa_and_pa_reads_alike():
    """One run, by hand, in each of the four pressure units of the spec (comma separators and
    a point decimal mark for the Pa one): the same absolute pascal."""
    head = "# run_id=r1\n# p_atm_pa=101325\n"
    texts = {
        "bar": "Time [s];Position [m];pA [bar];pB [bar];pS [bar];Valve\n0;0,1;1,25;3,5;6;1\n",
        "kPa": "Time [s];Position [m];pA [kPa];pB [kPa];pS [kPa];Valve\n0;0,1;125;350;600;1\n",
        "MPa": "Time [s];Position [m];pA [MPa];pB [MPa];pS [MPa];Valve\n0;0,1;0,125;0,35;0,6;1\n",
        "Pa": "Time [s],Position [m],pA [Pa],pB [Pa],pS [Pa],Valve\n0,0.1,125000,350000,600000,1\n",
    }
    for unit, body in texts.items():
        run = read_plc_csv(io.BytesIO((head + body).encode()), f"{unit}.csv")
        got = [run.signals[c][0] for c in ("p_a_pa", "p_b_pa", "p_s_pa")]
        np.testing.assert_allclose(got, [226325.0, 451325.0, 701325.0], rtol=1e-12,
                                   err_msg=unit)
        assert np.isnan(run.signals["p_r_pa"]).all()      # no pR column: no reservoir sensor


# --- nightly intake.py: the minimum age before a drop file is taken in ---

def test_readiness_waits_until_the_minimum_age(tmp_path):
    f = tmp_path / "run.csv"
    f.write_text("x")
    mtime = 1_000_000.0
    os.utime(f, (mtime, mtime))
    min_age_s = 600.0
    for age_s in (0.0, 59.0, 61.0, 300.0, 599.0):
        why = readiness(f, mtime + age_s, min_age_s, footer_grace_s=86400.0)
        assert why.startswith(f"modified {age_s:.0f} s ago (< 600 s)"), (age_s, why)
    assert readiness(f, mtime + 600.0, min_age_s, 86400.0) == ""
    assert readiness(f, mtime + 601.0, min_age_s, 86400.0) == ""


def test_take_in_leaves_a_file_younger_than_the_minimum_age_in_the_drop_folder(tmp_path):
    """A log modified 5 minutes ago with a 10-minute minimum age waits in the drop folder with
    its reason; the same log at 11 minutes is taken into raw/."""
    from pipeline.nightly.intake import take_in

    drop, raw = tmp_path / "drop", tmp_path / "raw"
    drop.mkdir()
    f = drop / "run.csv"
    f.write_text("# run_id=r1\n")
    now = 2_000_000.0
    os.utime(f, (now - 300.0, now - 300.0))
    args = dict(suffixes=(".csv",), min_age_s=600.0, footer_grace_s=86400.0)
    (item,) = take_in(drop, raw, now_s=now, **args)
    assert item.action == "waiting" and "300 s ago (< 600 s)" in item.reason
    assert f.exists() and not (raw / "run.csv").exists()
    (item,) = take_in(drop, raw, now_s=now + 360.0, **args)
    assert item.raw_path and (raw / "run.csv").read_text() == "# run_id=r1\n"
    assert not f.exists()


# --- validate/paper.py: the paper's number inside our interval, both bounds ---

@pytest.mark.parametrize("paper, expected", [
    (1.0, "pass"), (0.5, "pass"), (1.5, "pass"),
    (1.54, "pass"),                   # inside the upper bound widened by the tolerance (0.05)
    (1.56, "fail"), (3.0, "fail"),    # above our interval: must fail
    (0.46, "pass"), (0.44, "fail"), (-3.0, "fail"),
])
def test_paper_verdict_uses_both_bounds_of_our_interval(paper, expected):
    tol = Tolerance(abs=0.05, rel=0.0, reason="test")
    assert judge(paper, 1.0, tol, interval=(0.5, 1.5)) == expected
    assert judge(paper, 1.0, tol, interval=(1.5, 0.5)) == expected   # either order


def test_paper_verdict_without_interval_is_the_tolerance():
    tol = Tolerance(abs=0.05, rel=0.1, reason="test")
    assert judge(2.0, 2.2, tol) == "pass"            # 0.2 <= 0.05 + 0.2
    assert judge(2.0, 2.3, tol) == "fail"
    assert judge(2.0, 2.3, tol, interval=(float("nan"), 3.0)) == "fail"   # no usable interval
    assert judge(2.0, math.nan, tol) == "n/a"
