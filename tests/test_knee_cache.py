"""The knee curves' cache (issue 29.3, pipeline.cache.curves): knee_tables through a memo gives
the same tables, hits on the same curve, and misses when anything the curve reads changes
(every column of its rows, every knee parameter, the seed, kappa, the knee's code); the
what-if sweeps' step fits through the active memo (validate.pairs.steps_table)."""
from __future__ import annotations

import dataclasses
import math
import shutil

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis import knee as kn
from pipeline.analysis import knee_params as kp
from pipeline.cache.memo import memo_scope, no_memo
from pipeline.cache.runcache import DiskMemo
from pipeline.params import build

P_ATM = 101325.0
# few draws: the tests compare tables, not intervals
QUICK = build(kp.KneeParams, {"null_draws": 99, "interval_draws": 100}, "fit.knee")


def _steps() -> pd.DataFrame:
    """One emulated curve (5 bar: flat, then rising; a censored top level, an excluded run, a
    run of another rig) and one deterministic sim curve, as a steps table has them."""
    rng = np.random.default_rng(7)
    rows = []
    for src, rig in (("emulated", "r"), ("sim", "")):
        for i, p in enumerate(np.arange(0.0, 4.0e5 + 1.0, 0.5e5)):
            tau = 0.3 * (1.0 + 0.01 * math.exp((p - 2.0e5) / 0.5e5))
            noise = 2e-4 if src == "emulated" else 0.0
            rows.append({"source": src, "rig_id": rig, "p_s_gauge_pa": 5e5, "file": f"f{i}",
                         "run_id": f"{src}_pr{i}", "p_r0_gauge_pa": p, "p_atm_pa": P_ATM,
                         "tau_c_s": tau + rng.normal(0, noise), "se_tau_c_s": noise,
                         "tau_c_lower_bound_s": math.nan, "status": "ok",
                         "knee_role": "measured",
                         "p_r0_measured_gauge_pa": p + rng.normal(0, 30.0 if noise else 0.0),
                         "se_p_r0_pa": 30.0 if noise else 0.0})
    rows[8].update(knee_role="censored", status="censored", tau_c_lower_bound_s=0.9,
                   tau_c_s=math.nan)
    rows.append({**rows[3], "run_id": "emulated_bad", "status": "no_step",
                 "knee_role": "excluded", "tau_c_s": math.nan})
    rows.append({**rows[2], "rig_id": "other"})
    return pd.DataFrame(rows)


def _tables(steps, memo=no_memo, params=QUICK, seed=3, kappa=1.4):
    knee, slow = kn.knee_tables(steps, params, seed, kappa, memo=memo)
    return knee, slow


def _same(a, b) -> None:
    for x, y in zip(a, b):
        pd.testing.assert_frame_equal(x, y)
        assert x.to_csv(index=False) == y.to_csv(index=False)


def test_a_hit_gives_the_same_tables_and_computes_nothing(tmp_path, monkeypatch):
    steps = _steps()
    fresh = _tables(steps)
    memo = DiskMemo(tmp_path, "fp")
    first = _tables(steps, memo)
    assert memo.misses == {"knee_curve": 3, "knee_hinge": 2} and memo.hits == {}
    _same(first, fresh)

    def boom(*a, **k):
        raise AssertionError("a cached curve was computed again")
    monkeypatch.setattr(kn, "_curve_rows", boom)
    again = DiskMemo(tmp_path, "fp")            # a new process: read from disk
    _same(_tables(steps, again), fresh)
    assert again.hits == {"knee_curve": 3} and again.misses == {}


EMULATED = [*range(9), 18]      # the rows of the emulated curve of rig r in _steps()


def _perturbed(steps: pd.DataFrame, column: str) -> pd.DataFrame:
    """`steps` with `column` changed where it matters to the emulated curve (a rising level,
    the censored run, the excluded run)."""
    s = steps.copy()
    if column in ("run_id", "status"):
        s.loc[18, column] = s.loc[18, column] + "_x"      # the excluded run (in "excluded")
    elif column == "knee_role":
        s.loc[6, column] = "excluded"
    elif column == "tau_c_lower_bound_s":
        s.loc[8, column] = 1.2                            # the censored level
    elif column in ("se_tau_c_s", "se_p_r0_pa"):
        s.loc[EMULATED, column] = s.loc[EMULATED, column] * 40.0
    elif column == "p_atm_pa":
        s.loc[EMULATED, column] = P_ATM + 3000.0
    elif column in ("source", "rig_id"):
        s.loc[EMULATED, column] = s.loc[EMULATED, column] + "2"
    elif pd.api.types.is_numeric_dtype(s[column]):
        s.loc[6, column] = s.loc[6, column] + (0.004 if column.startswith("tau") else 9000.0)
    else:
        s.loc[6, column] = str(s.loc[6, column]) + "_x"
    return s


@pytest.mark.parametrize("column", list(_steps().columns))
def test_every_column_a_curve_reads_is_in_its_key(tmp_path, column):
    """A column changed: the cached result is the recomputed one (a key without that column
    would hit the stale entry). Columns the knee reads must change the tables."""
    steps = _steps()
    memo = DiskMemo(tmp_path, "fp")
    base = _tables(steps, memo)
    changed = _perturbed(steps, column)
    fresh = _tables(changed)
    _same(_tables(changed, memo), fresh)
    if column != "file":          # not read by the knee: a hit, and the same tables
        assert not all(x.equals(y) for x, y in zip(base, fresh)), column
        assert memo.misses["knee_curve"] > 3


@pytest.mark.parametrize("change", [
    {"rise_fraction": 0.06}, {"flat_fraction_of_supply": 0.35}, {"interval_draws": 101},
    {"confidence": 0.9}, {"slowdowns": (0.02, 0.1)}, {"max_interp_c_re": 0.001},
    {"seed": 4}, {"kappa": 1.3}])
def test_parameters_seed_and_kappa_are_in_the_key(tmp_path, change):
    steps = _steps()
    memo = DiskMemo(tmp_path, "fp")
    _tables(steps, memo)
    seed, kappa = change.pop("seed", 3), change.pop("kappa", 1.4)
    params = dataclasses.replace(QUICK, **change)
    fresh = _tables(steps, params=params, seed=seed, kappa=kappa)
    _same(_tables(steps, memo, params=params, seed=seed, kappa=kappa), fresh)
    assert memo.misses["knee_curve"] > 3


def test_knee_code_fingerprint_follows_exactly_the_knee_code(tmp_path):
    from pipeline.cache import curves
    from pipeline.cache.codeprint import PACKAGE_DIR

    pkg = tmp_path / "pipeline"
    shutil.copytree(PACKAGE_DIR, pkg, ignore=shutil.ignore_patterns("__pycache__"))
    fp = curves.knee_code(pkg)
    (pkg / "report" / "figures.py").write_text("# another part of the code\n", encoding="utf-8")
    assert curves.knee_code(pkg) == fp
    with open(pkg / "analysis" / "kneecurve.py", "a", encoding="utf-8") as fh:
        fh.write("\n# changed\n")
    assert curves.knee_code(pkg) != fp
    memo = curves.knee_memo(tmp_path / "k", pkg)
    assert memo.code == {"knee_curve": curves.knee_code(pkg), "knee_hinge": curves.knee_code(pkg)}


def test_whatif_step_fits_go_through_the_active_memo(tmp_path):
    """validate's what-if sweeps fit their step runs through the memo decision_work lends
    (memo_scope): the same rows from the cache, a changed run misses."""
    from pipeline.analysis.fitparams import FitParams
    from pipeline.analysis.validate.common import Run
    from pipeline.analysis.validate.matching import sim_run
    from pipeline.analysis.validate.pairs import steps_table
    from pipeline.model.params import ModelParams
    from pipeline.model.scenarios import RunSpec

    spec = RunSpec(run_id="w_pr0", scenario="whatif", experiment="step", exhaust="reservoir",
                   supply_gauge_pa=5e5, reservoir_initial_gauge_pa=0.0, t_end_s=1.5,
                   sample_rate_hz=200.0)
    runs = [Run(*sim_run(ModelParams("test"), spec))]
    step = FitParams().step
    fresh = steps_table(runs, step)
    memo = DiskMemo(tmp_path, "fp")
    with memo_scope(memo):
        first = steps_table(runs, step)
        again = steps_table(runs, step)
        changed = [Run(runs[0].meta, runs[0].samples.assign(x_m=runs[0].samples["x_m"] * 0.99))]
        other = steps_table(changed, step)
    assert memo.hits == {"step_fit": 1} and memo.misses == {"step_fit": 2}
    pd.testing.assert_frame_equal(first, fresh)
    pd.testing.assert_frame_equal(again, fresh)
    pd.testing.assert_frame_equal(other, steps_table(changed, step))
    assert steps_table(runs, step).equals(fresh)          # outside the scope: no memo
    assert memo.hits == {"step_fit": 1}



def _sweep(memo=None, change=None):
    """A small what-if sweep (supply 5 bar, p_r0 0 and 2.5 bar, 200 Hz) through `memo`."""
    from pipeline.analysis.fitparams import FitParams
    from pipeline.analysis.validate import decision
    from pipeline.analysis.validate.params import DecisionParams
    from pipeline.model.params import ModelParams

    c = dict(change or {})
    model = dataclasses.replace(ModelParams("test"), **c.pop("model", {}))
    dp = dataclasses.replace(DecisionParams(p_r0_step_gauge_pa=2.5e5, t_end_s=1.5,
                                            step_sample_rate_hz=200.0), **c.pop("dp", {}))
    fit = FitParams()
    fit = dataclasses.replace(fit, step=dataclasses.replace(fit.step, **c.pop("step", {})))
    args = (model, 5e5, dp, fit, c.pop("tag", "t"))
    if memo is None:
        return decision.sweep_curve(*args)
    with memo_scope(memo):
        return decision.sweep_curve(*args)


@pytest.mark.parametrize("change", [{"model": {"B_kg_s": 40.0}},
                                    {"dp": {"p_r0_step_gauge_pa": 2.0e5}},
                                    {"step": {"crossing_window_fraction": 0.3}}, {"tag": "u"}])
def test_whatif_sweeps_are_kept_by_what_they_are_simulated_from(tmp_path, monkeypatch, change):
    """A what-if sweep's step-fit table through the active memo ("sweep_steps"): read back
    without simulating (a knee parameter change), the same table and levels; a change of the
    model, the decision parameters, fit.step or the run-id tag simulates again and gives
    what a sweep without any cache gives."""
    from pipeline.analysis.validate import decision

    fresh = _sweep()
    _same([_sweep(DiskMemo(tmp_path, "fp"))[0]], [fresh[0]])
    changed = _sweep(change=change)
    assert not changed[0].equals(fresh[0])
    real = decision.sim_run

    def boom(*a, **k):
        raise AssertionError("a cached sweep was simulated again")
    monkeypatch.setattr(decision, "sim_run", boom)
    memo = DiskMemo(tmp_path, "fp")
    again = _sweep(memo)
    _same([again[0]], [fresh[0]])
    assert np.array_equal(again[1].value_s, fresh[1].value_s)
    assert memo.hits == {"sweep_steps": 1} and memo.misses == {}
    monkeypatch.setattr(decision, "sim_run", real)
    memo = DiskMemo(tmp_path, "fp")
    _same([_sweep(memo, change)[0]], [changed[0]])
    assert memo.misses["sweep_steps"] == 1 and "sweep_steps" not in memo.hits

def test_the_nightly_job_prunes_the_knee_folder_only_after_all_its_users_ran(tmp_path):
    import os
    import time
    from datetime import datetime, timezone
    from types import SimpleNamespace

    from pipeline.cache.curves import KNEE_FOLDER
    from pipeline.nightly import job

    old = tmp_path / KNEE_FOLDER / "knee_curve" / "ab" / "ab-old.pkl"
    old.parent.mkdir(parents=True)
    old.write_bytes(b"x")
    long_ago = time.time() - 60 * 86400
    os.utime(old, (long_ago, long_ago))
    ctx = SimpleNamespace(nightly=SimpleNamespace(cache_max_age_days=30.0),
                          paths=SimpleNamespace(cache_root=tmp_path),
                          started=datetime.now(timezone.utc))
    log = SimpleNamespace(log=lambda msg: None)
    job._prune_caches(ctx, SimpleNamespace(stages_run=["ingest", "fit", "validate"]), log, {})
    assert old.exists()                      # trends did not run: it may still need it
    job._prune_caches(ctx, SimpleNamespace(stages_run=["fit", "validate", "trends"]), log, {})
    assert not old.exists()


#: knee parameters the hinge cross-check does not read (knee_methods.HingeParams)
NOT_HINGE = [{"rise_fraction": 0.06}, {"flat_fraction_of_supply": 0.35},
             {"interval_draws": 101}, {"slowdowns": (0.02, 0.1)}, {"max_interp_c_re": 0.001}]


@pytest.mark.parametrize("change", NOT_HINGE)
def test_a_knee_parameter_the_hinge_does_not_read_finds_its_hinge(tmp_path, monkeypatch, change):
    """A rise_fraction change (dvc exp run) misses every curve but no hinge: the same tables
    as computed afresh, fit_knee and kneedle never called."""
    steps = _steps()
    _tables(steps, DiskMemo(tmp_path, "fp"))
    params = dataclasses.replace(QUICK, **change)
    fresh = _tables(steps, params=params)

    def boom(*a, **k):
        raise AssertionError("a cached hinge was fitted again")
    monkeypatch.setattr(kn, "fit_knee", boom)
    monkeypatch.setattr(kn, "kneedle", boom)
    memo = DiskMemo(tmp_path, "fp")
    _same(_tables(steps, memo, params=params), fresh)
    assert memo.hits == {"knee_hinge": 2} and memo.misses == {"knee_curve": 3}


@pytest.mark.parametrize("change", [
    {"min_points": 10}, {"grid_step_pa": 5000.0}, {"confidence": 0.9}, {"test_alpha": 0.001},
    {"null_draws": 101}, {"seed": 4}])
def test_each_parameter_the_hinge_reads_and_its_seed_miss(tmp_path, change):
    """A hinge parameter or the seed changed: the hinges are fitted again (a key without it
    would give the stale hinge: tables unlike the recomputed ones)."""
    steps = _steps()
    memo = DiskMemo(tmp_path, "fp")
    base = _tables(steps, memo)
    seed = change.pop("seed", 3)
    params = dataclasses.replace(QUICK, **change)
    fresh = _tables(steps, params=params, seed=seed)
    assert not all(x.equals(y) for x, y in zip(base, fresh))
    memo = DiskMemo(tmp_path, "fp")
    _same(_tables(steps, memo, params=params, seed=seed), fresh)
    assert memo.misses["knee_hinge"] == 2 and "knee_hinge" not in memo.hits


def test_the_hinge_reads_no_other_knee_parameter():
    """fit_knee given HingeParams (as knee.py gives it) reads only those fields: a field it
    read besides them would raise AttributeError, not hide behind a stale cache key."""
    from pipeline.analysis.knee_methods import HingeParams

    names = {f.name for f in dataclasses.fields(HingeParams)}
    assert names == {"min_points", "grid_step_pa", "confidence", "test_alpha", "null_draws"}
    hp = HingeParams.of(QUICK)
    assert all(getattr(hp, n) == getattr(QUICK, n) for n in names)
    with pytest.raises(AttributeError):
        hp.rise_fraction  # noqa: B018


def test_a_warm_hinge_cache_imports_neither_lmfit_nor_scipy_stats(tmp_path):
    """The start-up saving itself: in a fresh process, knee tables at a new rise_fraction from
    a warm knee folder import neither lmfit nor scipy.stats (~2 s of CPU in each of fit,
    validate and trends); a cold folder does (the hinge is fitted). Two hinges: the third curve has one run."""
    import json
    import subprocess
    import sys

    from pipeline.cache.curves import knee_memo

    steps = _steps()
    steps.to_pickle(tmp_path / "steps.pkl")
    kn.knee_tables(steps, QUICK, 3, 1.4, memo=knee_memo(tmp_path / "warm"))
    probe = (
        "import dataclasses, json, sys, pandas as pd\n"
        "from pipeline.analysis import knee as kn\n"
        "from pipeline.cache.curves import knee_memo\n"
        "from tests.test_knee_cache import QUICK\n"
        f"s = pd.read_pickle({str(tmp_path / 'steps.pkl')!r})\n"
        "kn.knee_tables(s, dataclasses.replace(QUICK, rise_fraction=0.06), 3, 1.4,\n"
        "               memo=knee_memo(sys.argv[1]))\n"
        "print(json.dumps(sorted(m for m in ('lmfit', 'scipy.stats') if m in sys.modules)))\n")
    seen = {}
    for name in ("warm", "cold"):
        out = subprocess.run([sys.executable, "-c", probe, str(tmp_path / name)],
                             capture_output=True, text=True, check=True).stdout
        seen[name] = json.loads(out.strip().splitlines()[-1])
    assert seen == {"warm": [], "cold": ["lmfit", "scipy.stats"]}
