"""The knee table (knee.py): the threshold knee of the levels, the curve knee C_re is read from,
C_re and C_r, the fit stage; the hinge and Kneedle cross-checks have tests/test_knee_methods.py."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.analysis import knee as kn
from pipeline.analysis import knee_methods as km
from pipeline.analysis import knee_params as kp
from pipeline.analysis import knee_threshold as kt
from pipeline.errors import AnalysisError, ParamsError
from pipeline.params import build

P_ATM = 101325.0
FAST = build(kp.KneeParams, {"null_draws": 199}, "fit.knee")


def test_critical_pressure_ratio_eq2():
    assert kn.critical_pressure_ratio(1.4) == pytest.approx(0.528282, abs=1e-6)
    with pytest.raises(AnalysisError, match="must be above 1"):
        kn.critical_pressure_ratio(1.0)


def test_c_re_gauge_and_absolute():
    f = kn.KneeFit(kp.STATUS_OK, "", 9, 9, knee_pa=P_ATM + 2.5e5, knee_lo_pa=P_ATM + 2.0e5,
                   knee_hi_pa=P_ATM + 3.0e5)
    c = kn.c_re(f, P_ATM + 5e5, P_ATM)
    assert c.c_re == pytest.approx(0.5)
    assert (c.c_re_lo, c.c_re_hi) == (pytest.approx(0.4), pytest.approx(0.6))
    assert c.c_re_abs == pytest.approx((P_ATM + 2.5e5) / (P_ATM + 5e5))
    assert c.c_r == pytest.approx(0.528282, abs=1e-6)
    assert c.c_r_in_interval          # 0.5 .. 0.67 absolute
    assert c.c_re_abs_minus_c_r == pytest.approx(c.c_re_abs - c.c_r)
    bad = kn.KneeFit(kp.STATUS_NO_KNEE, "straight", 9, 9)
    with pytest.raises(AnalysisError, match="status 'no_knee'"):
        kn.c_re(bad, P_ATM + 5e5, P_ATM)


# --- the stage: aircap fit INGEST_DIR --out DIR ----------------------------------------------

def _write_ingest_dir(root, rng, *, problems: bool):
    """An ingest output folder of synthetic step runs whose tau_c follows a known hinge."""
    import pandas as pd

    from pipeline.analysis.stepfit import fopdt
    from pipeline.formats.parquet import write_run
    from pipeline.schema import samples_frame

    inv = []
    knees = {4e5: 1.6e5, 6e5: 2.7e5}
    for p_s, knee_g in knees.items():
        for p_r0 in np.arange(9) * 0.5e5:
            tau_c = float(km.hinge(p_r0, knee_g, 0.25, 0.0, 0.2 / 1e5))
            theta = 0.04
            run_id = f"syn_ps{p_s / 1e5:g}_pr{p_r0 / 1e5:g}"
            t = np.arange(0.0, 6.0, 2e-3)     # settled at the end stop (14 tau_c)
            x = fopdt(t, 0.0, 0.35, theta, tau_c - theta, t_step_s=0.2)
            x = x + rng.normal(0, 2e-4, t.size)
            n = t.size
            valve = (t >= 0.2).astype(np.int8)
            meta = {"run_id": run_id, "experiment": "step",
                    "exhaust": "atmosphere" if p_r0 == 0 else "reservoir",
                    "supply_gauge_pa": f"{p_s:g}", "reservoir_initial_gauge_pa": f"{p_r0:g}",
                    "stroke_m": "0.35", "p_atm_pa": "101325", "source": "emulated"}
            write_run(root / "runs" / f"{run_id}.parquet", meta,
                      samples_frame(t, x, np.full(n, 2e5), np.full(n, 2e5), np.full(n, 2e5),
                                    np.full(n, p_s + 101325), valve))
            inv.append({"file": f"raw/{run_id}.mcap", "run_id": run_id, "status": "ok",
                        "reason": "", "experiment": "step", "exhaust": meta["exhaust"]})
    if problems:
        t = np.arange(0.0, 3.0, 2e-3)
        x = fopdt(t, 0.0, 0.10, 0.04, 0.3, t_step_s=0.2)        # stalls at 0.10 of 0.35 m
        n = t.size
        meta = {"run_id": "syn_stalled", "experiment": "step", "exhaust": "reservoir",
                "supply_gauge_pa": "400000", "reservoir_initial_gauge_pa": "380000",
                "stroke_m": "0.35", "source": "emulated"}
        write_run(root / "runs" / "syn_stalled.parquet", meta,
                  samples_frame(t, x, *(np.full(n, 2e5),) * 4, (t >= 0.2).astype(np.int8)))
        inv += [{"file": "raw/syn_stalled.mcap", "run_id": "syn_stalled", "status": "ok",
                 "reason": "", "experiment": "step", "exhaust": "reservoir"},
                {"file": "raw/bad.csv", "run_id": "bad", "status": "rejected",
                 "reason": "unknown unit [psi]", "experiment": "step", "exhaust": "reservoir"},
                {"file": "raw/gone.mcap", "run_id": "gone", "status": "ok", "reason": "",
                 "experiment": "step", "exhaust": "reservoir"},
                {"file": "raw/cyc.mcap", "run_id": "cyc", "status": "ok", "reason": "",
                 "experiment": "cyclic", "exhaust": "reservoir"}]
    pd.DataFrame(inv).to_csv(root / "inventory.csv", index=False)
    return knees


def _run_stage(ingest, out, *overrides, exit_zero=False):
    import argparse

    from pipeline.stages import fit as stage

    parser = argparse.ArgumentParser()
    stage.add_arguments(parser)
    args = parser.parse_args([str(ingest), "--out", str(out), "--params", _params_file(out),
                              *[a for o in overrides for a in ("--set", o)],
                              *(["--exit-zero"] if exit_zero else [])])
    return stage.run(args)


def _params_file(root):
    import yaml

    root.mkdir(parents=True, exist_ok=True)
    path = root.parent / "params.yaml"
    parallel = yaml.safe_load(open("params.yaml", encoding="utf-8"))["parallel"]
    path.write_text(yaml.safe_dump({"fit": {"step": {}, "knee": {"null_draws": 199}},
                                    "parallel": parallel}))
    return str(path)


def test_stage_writes_steps_and_knee(tmp_path):
    import pandas as pd

    ingest, out = tmp_path / "ingest", tmp_path / "fit"
    (ingest / "runs").mkdir(parents=True)
    knees = _write_ingest_dir(ingest, np.random.default_rng(21), problems=True)
    assert _run_stage(ingest, out) == 1                  # some runs excluded
    assert _run_stage(ingest, out, exit_zero=True) == 0
    steps = pd.read_csv(out / "steps.csv")
    knee = pd.read_csv(out / "knee.csv")
    for col in ("run_id", "p_s_gauge_pa", "p_r0_gauge_pa", "tau_c_s", "tau_c_lo_s",
                "tau_c_hi_s", "se_tau_c_s", "tau_c_method", "interval_method", "tau_c_censored",
                "tau_c_lower_bound_s", "knee_role", "t63_s", "t10_s", "t90_s", "rise_10_90_s",
                "cruise_speed_m_s", "noise_m", "x0_m", "x_stop_m", "stop_source",
                "model_tau_c_s", "model_theta_s", "model_tau_s", "model_v_m_s",
                "model_decel_m_s2", "model_rms_m", "model_misfit_ratio", "model_t63_rel_diff",
                "r2", "status", "reason", "flags", "travel_m"):
        assert col in steps.columns, col
    for col in kn.KNEE_COLUMNS:
        assert col in knee.columns, col
    by_id = steps.set_index("run_id")
    assert by_id.loc["syn_stalled", "status"] == "stalled"
    assert by_id.loc["syn_stalled", "knee_role"] == "censored"      # tau_c above the record
    assert by_id.loc["syn_stalled", "tau_c_lower_bound_s"] > 2.5
    assert by_id.loc["bad", "status"] == "ingest_rejected"
    assert "unknown unit" in by_id.loc["bad", "reason"]
    assert by_id.loc["gone", "status"] == "unreadable"
    assert "cyc" not in by_id.index
    ok = steps[steps["status"] == "ok"]
    assert len(ok) == 18
    true_tc = km.hinge(ok["p_r0_gauge_pa"], ok["p_s_gauge_pa"].map(knees), 0.25, 0.0, 0.2 / 1e5)
    np.testing.assert_allclose(ok["tau_c_s"], true_tc, rtol=0.01)
    assert (ok["tau_c_lo_s"] > 0).all()
    assert list(knee["p_s_gauge_pa"]) == [4e5, 6e5]
    assert list(knee["status"]) == ["ok", "ok"]
    for rec in knee.to_dict("records"):
        # the design knee: where the levels' true tau_c, linearly interpolated, first
        # exceeds 1.05 x the flat 0.25 s (knee_design_gauge_pa) ...
        lv = np.arange(9) * 0.5e5
        tt = km.hinge(lv, knees[rec["p_s_gauge_pa"]], 0.25, 0.0, 0.2 / 1e5)
        j = int(np.argmax(tt > 0.2625))
        design = lv[j - 1] + (0.2625 - tt[j - 1]) / (tt[j] - tt[j - 1]) * 0.5e5
        assert abs(rec["knee_design_gauge_pa"] - design) < 0.05e5
        # ... and the knee of the curve itself (knee_gauge_pa, c_re): the true hinge crosses
        # 0.2625 s at knee + 0.0125 s / slope; its interval covers that
        # (a sharp hinge between two levels is the worst case for a smooth curve: 0.1 bar)
        true = knees[rec["p_s_gauge_pa"]] + 0.0125 / (0.2 / 1e5)
        assert abs(rec["knee_gauge_pa"] - true) < 0.1e5
        assert rec["knee_lo_gauge_pa"] <= true <= rec["knee_hi_gauge_pa"]
        assert abs(rec["knee_hinge_gauge_pa"] - knees[rec["p_s_gauge_pa"]]) < 0.3e5
        assert rec["c_re"] == pytest.approx(rec["knee_gauge_pa"] / rec["p_s_gauge_pa"])
        assert rec["c_re_abs"] == pytest.approx((rec["knee_gauge_pa"] + P_ATM)
                                                / (rec["p_s_gauge_pa"] + P_ATM))
    # the stalled run stays in the curve as censored; the others are listed with their reason
    assert knee.loc[0, "n_runs"] == 10 and knee.loc[0, "n_used"] == 10
    assert knee.loc[0, "n_censored"] == 1


def test_stage_clean_exit_and_errors(tmp_path):
    from pipeline.errors import InputFileError

    ingest, out = tmp_path / "ingest", tmp_path / "fit"
    (ingest / "runs").mkdir(parents=True)
    _write_ingest_dir(ingest, np.random.default_rng(22), problems=False)
    assert _run_stage(ingest, out) == 0
    with pytest.raises(ParamsError, match="fit.knee.confidence"):
        _run_stage(ingest, out, "fit.knee.confidence=2")
    with pytest.raises(InputFileError, match="no inventory"):
        _run_stage(tmp_path / "nowhere", out)


# --- the simulator's step sweeps ----------------------------------------------------------------

def test_simulator_step_sweep_knee_and_c_re():
    """The paper's model, scenario step-sweep (27 runs at 500 Hz): a knee and C_re for 4, 5, 6 bar."""
    from pathlib import Path

    import pandas as pd

    from pipeline.analysis.stepfit import fit_step_run
    from pipeline.model.params import model_params
    from pipeline.model.scenarios import scenario_specs
    from pipeline.model.simulate import simulate
    from pipeline.params import load_params
    from pipeline.schema import samples_frame
    from pipeline.stages.fit import fit_params

    params = load_params(Path(__file__).resolve().parents[1] / "params.yaml")
    model = model_params(params)
    fp = fit_params(params)
    rows = []
    for spec in scenario_specs(params, "step-sweep"):
        sim = simulate(model, spec, sample_rate_hz=500.0)
        samples = samples_frame(sim.t_s, sim.x_m, sim.p_a_pa, sim.p_b_pa, sim.p_r_pa, sim.p_s_pa,
                                sim.valve)
        rows.append(fit_step_run(sim.meta, samples, fp.step))
    steps = pd.DataFrame(rows)
    assert len(steps) == 27
    ok = steps[steps["status"] == "ok"]
    # every ok run is a full stroke whose model tau_c agrees with the measured t63 (5 %)
    assert (ok["travel_m"] > 0.9 * model.stroke_m).all()
    assert ((ok["model_tau_c_s"] - ok["tau_c_s"]).abs() <= 0.05 * ok["tau_c_s"]).all()
    # a run whose piston never moves is "stalled": censored, tau_c above the record
    rec = steps.set_index("run_id").loc["sim_step-sweep_ps4bar_pr4bar"]
    assert rec["status"] == "stalled" and rec["knee_role"] == "censored"
    # deterministic runs carry no sampling interval, and say why
    assert steps["tau_c_lo_s"].isna().all()
    assert steps.loc[steps["knee_role"] == "measured", "interval_method"].str.contains(
        "deterministic").all()
    for p_s, grp in ok.groupby("p_s_gauge_pa"):
        grp = grp.sort_values("p_r0_gauge_pa")
        assert grp["tau_c_s"].iloc[-1] > 1.1 * grp["tau_c_s"].iloc[0]
    knee = kn.knee_table(steps, fp.knee, fp.knee.seed, fp.kappa)
    assert list(knee["p_s_gauge_pa"]) == [4e5, 5e5, 6e5]
    assert list(knee["status"]) == ["ok"] * 3, knee[["status", "reason"]].to_string()
    # C_re by the threshold: rises with the supply as the 6 bar curve lies below the 5 bar one
    assert list(knee["c_re"]) == sorted(knee["c_re"])
    for rec in knee.to_dict("records"):
        assert math.isnan(rec["knee_lo_gauge_pa"]) and "deterministic" in rec["interval_method"]
        assert 0 < rec["knee_gauge_pa"] < 4e5
        assert 0.4 < rec["c_re"] < 0.6
        # beside it the absolute ratio and its distance to eq. 2's critical ratio
        assert rec["c_re_abs"] == pytest.approx((rec["knee_gauge_pa"] + P_ATM)
                                                / (rec["p_s_gauge_pa"] + P_ATM))
        assert rec["c_r"] == pytest.approx(0.528282, abs=1e-6)
        assert rec["c_re_abs_minus_c_r"] == pytest.approx(rec["c_re_abs"] - rec["c_r"])
        assert 0.3 < rec["c_re_abs"] < 0.9
        assert rec["p_value"] <= fp.knee.test_alpha


def test_knee_table_keeps_sources_apart():
    """The same supply on two sources (different cylinders) gives two curves, two knees."""
    import pandas as pd

    rows = []
    for source, knee_g in (("sim", 1.5e5), ("rig", 3.0e5)):
        for p_r0 in np.arange(9) * 0.5e5:
            tau = float(km.hinge(p_r0, knee_g, 0.3, 0.0, 2e-6)) + 1e-4 * (-1) ** int(p_r0 / 0.5e5)
            rows.append({"source": source, "rig_id": "r1", "p_s_gauge_pa": 5e5,
                         "p_r0_gauge_pa": p_r0, "p_atm_pa": P_ATM, "tau_c_s": tau,
                         "se_tau_c_s": 1e-3, "status": "ok"})
    rows.append({**rows[0], "status": "stalled", "tau_c_s": 99.0})    # never enters
    table = kn.knee_table(pd.DataFrame(rows), FAST, seed=1)
    assert list(table["source"]) == ["rig", "sim"]
    assert list(table["status"]) == ["ok", "ok"]
    # where each hinge crosses 1.05 x 0.3 s: hinge + 0.015 s / 2e-6 s/Pa
    assert table["knee_gauge_pa"].tolist() == [pytest.approx(3.075e5, abs=0.1e5),
                                               pytest.approx(1.575e5, abs=0.1e5)]
    assert table.loc[1, "n_runs"] == 10 and table.loc[1, "n_used"] == 9


# --- aircap analyze PATH... --out DIR -------------------------------------------------------------

def test_analyze_chains_ingest_kinematics_fit(tmp_path):
    """The shipped synthetic logs (raw/emulated): the 5 bar step sweep (PLC CSV), one cyclic
    MCAP and one CSV with an unknown unit -> all tables, one knee, exit 1 (a file rejected)."""
    import argparse
    from pathlib import Path

    import pandas as pd

    from pipeline.stages import analyze

    root = Path(__file__).resolve().parents[1]
    raw = root / "raw" / "emulated"
    files = sorted(raw.glob("emu-01_*_step_ps5_*.csv"))
    assert len(files) == 9
    files += [raw / "emu-01_20261212T0300_cyclic_atmosphere.mcap",
              raw / "emu-01_20261212T0400_cyclic_atmosphere_unknown-unit.csv"]
    parser = argparse.ArgumentParser()
    analyze.add_arguments(parser)
    out = tmp_path / "an"
    args = parser.parse_args([*map(str, files), "--out", str(out),
                              "--params", str(root / "params.yaml"),
                              "--set", "fit.knee.null_draws=199"])
    assert analyze.run(args) == 1
    inv = pd.read_csv(out / "inventory.csv")
    assert len(inv) == 11 and (inv["status"] == "rejected").sum() == 1
    strokes = pd.read_csv(out / "strokes.csv")
    for col in ("run_id", "stroke", "direction", "full", "peak_v_m_s", "stick_slip_s", "stalled"):
        assert col in strokes.columns
    assert strokes["run_id"].str.contains("cyclic_atmosphere").sum() >= 10
    steps = pd.read_csv(out / "steps.csv")
    assert (steps["status"] == "ingest_rejected").sum() == 1
    assert len(steps[steps["p_s_gauge_pa"] == 5e5]) == 9
    knee = pd.read_csv(out / "knee.csv")
    assert list(knee["p_s_gauge_pa"]) == [5e5] and knee.loc[0, "status"] == "ok"
    assert 0.3 < knee.loc[0, "c_re"] < 0.8
    assert knee.loc[0, "c_re_lo"] <= knee.loc[0, "c_re"] <= knee.loc[0, "c_re_hi"]


def test_knee_table_of_no_step_runs_is_empty_not_an_error():
    import pandas as pd

    from pipeline.analysis.knee import KNEE_COLUMNS, KneeParams, knee_table

    out = knee_table(pd.DataFrame(), KneeParams(), seed=1)
    assert out.empty and list(out.columns) == list(KNEE_COLUMNS)


# --- the threshold knee (C_re's definition) ------------------------------------------------------

def _levels(p_pa, tau_s, se_s=None, censored=None):
    p = np.asarray(p_pa, float)
    se = np.zeros(p.size) if se_s is None else np.asarray(se_s, float)
    cen = np.zeros(p.size, bool) if censored is None else np.asarray(censored, bool)
    return kt.levels_of(p, np.asarray(tau_s, float), se, cen)


def _tk(lv, p_s=4e5, deterministic=True, params=FAST):
    return kt.threshold_knee(lv, p_s, params, np.random.default_rng(1),
                             deterministic=deterministic)


def test_threshold_knee_interpolates_between_levels():
    p = np.arange(9) * 0.5e5
    tau = np.array([0.6, 0.6, 0.6, 0.6, 0.61, 0.65, 0.75, 0.9, 1.2])
    tk = _tk(_levels(p, tau))
    assert tk.status == kp.STATUS_OK
    assert tk.tau_flat_s == pytest.approx(0.6) and tk.tau_threshold_s == pytest.approx(0.63)
    # 0.63 s lies between 2.0 bar (0.61) and 2.5 bar (0.65): halfway
    assert tk.knee_pa == pytest.approx(2.25e5)


def test_straight_line_flat_curve_and_overlapping_points_have_no_knee():
    p = np.arange(9) * 0.5e5
    rng = np.random.default_rng(4)
    line = 0.2 + 0.1 * p / 1e5 + rng.normal(0, 0.005, p.size)
    assert _tk(_levels(p, line, np.full(9, 0.005)), deterministic=False).status \
        == kp.STATUS_RISE_FROM_FIRST
    flat = 0.2 + rng.normal(0, 0.001, p.size)
    assert _tk(_levels(p, flat, np.full(9, 0.001)), deterministic=False).status \
        == kp.STATUS_NO_RISE
    # a 6 % rise at the top, but every point's interval (+-5 %) overlaps the flat level:
    # no knee is quoted from points that do not differ
    tau = np.array([0.6] * 8 + [0.64])
    tk = _tk(_levels(p, tau, np.full(9, 0.03)), deterministic=False)
    assert tk.status == kp.STATUS_WITHIN_NOISE


def test_censored_levels_stay_in_the_curve():
    p = np.arange(9) * 0.5e5
    tau = np.array([0.6, 0.6, 0.6, 0.6, 0.61, 0.62, 0.62, 3.0, 3.0])
    cen = np.array([False] * 7 + [True, True])        # stalled: tau_c above 3 s
    tk = _tk(_levels(p, tau, np.full(9, 1e-3), cen), deterministic=False)
    assert tk.status == kp.STATUS_OK and tk.from_censored and tk.interval_open
    assert 3.0e5 < tk.knee_pa < 3.5e5 and tk.n_censored_levels == 2
    # without them the curve never passes the threshold
    keep = ~cen
    assert _tk(_levels(p[keep], tau[keep]), deterministic=True).status == kp.STATUS_NO_RISE


def test_repeated_levels_use_the_spread_of_repeats():
    lv = kt.levels_of(np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.60, 0.62, 0.64, 0.7]),
                      np.array([1e-4, 1e-4, 1e-4, 1e-4]), np.zeros(4, bool))
    assert lv.value_s[0] == pytest.approx(0.62) and lv.n[0] == 3
    assert lv.se_s[0] == pytest.approx(0.02 / math.sqrt(3))     # spread, not the runs' 0.1 ms


def test_emulated_sweep_c_re_is_stable_under_cut_refinement_and_flags():
    """Emulated 5 bar and 4 bar sweeps (seeded noise): C_re moves <= 0.02 when the top is cut
    from 4.0 to 3.5 bar, when the step is refined from 0.5 to 0.25 bar, and when the flagged
    (not ok) runs are left out; the hinge cross-check is reported beside it."""
    import pandas as pd

    from pipeline.analysis import steptrials as st
    from pipeline.stages.fit import fit_params
    from pathlib import Path
    from pipeline.params import load_params

    fp = fit_params(load_params(Path(__file__).resolve().parents[1] / "params.yaml"))
    knp = build(kp.KneeParams, {"null_draws": 199}, "fit.knee")

    def c_re(steps):
        rec = kn.knee_table(steps, knp, 1).iloc[0]
        assert rec["status"] == "ok", rec["reason"]
        return rec["c_re"]

    for p_s in (4e5, 5e5):
        coarse = st.sweep_steps("emulated", p_s, np.arange(9) * 0.5e5, 500.0, fp.step, 11)
        fine = st.sweep_steps("emulated", p_s, np.arange(17) * 0.25e5, 500.0, fp.step, 12)
        base = c_re(coarse)
        assert abs(c_re(coarse[coarse["p_r0_gauge_pa"] <= 3.5e5]) - base) <= 0.02
        assert abs(c_re(fine) - base) <= 0.02
        flagged = coarse["status"] != "ok"
        if p_s == 4e5:
            assert flagged.sum() >= 1          # the stalled runs at the top
        assert abs(c_re(coarse[~flagged]) - base) <= 0.02
        assert abs(c_re(pd.concat([coarse, coarse[flagged]])) - base) <= 0.02
        assert 0.4 < base < 0.6


def test_emulated_knee_interval_covers_the_noise_free_truth():
    """20 seeded emulated 5 bar sweeps (bench/trials_fit.py runs 100+): the C_re interval
    covers the same definition on the noise-free runs in >= 90 %."""
    from pathlib import Path

    from pipeline.analysis import steptrials as st
    from pipeline.params import load_params
    from pipeline.stages.fit import fit_params

    fp = fit_params(load_params(Path(__file__).resolve().parents[1] / "params.yaml"))
    knp = build(kp.KneeParams, {"null_draws": 99}, "fit.knee")
    levels = np.arange(9) * 0.5e5
    truth = kn.knee_table(st.sweep_steps("emulated", 5e5, levels, 500.0, fp.step, None), knp,
                          1).iloc[0]
    assert truth["status"] == "ok" and math.isnan(truth["c_re_lo"])   # deterministic
    hits = 0
    for seed in range(20):
        rec = kn.knee_table(st.sweep_steps("emulated", 5e5, levels, 500.0, fp.step, 500 + seed),
                            knp, 1).iloc[0]
        assert rec["status"] == "ok"
        hits += rec["c_re_lo"] <= truth["c_re"] <= rec["c_re_hi"]
    assert hits >= 18, hits


# --- issue 25: the knee of the curve, C_re(s), design advice, rounding -------------------------

def _smooth_curve_steps(step_bar: float, seed: int, noise_s: float = 2e-4):
    """A smooth convex tau_c(p_r0) (flat 0.3 s, then exponential growth), 5 bar supply,
    levels every step_bar; noise noise_s per level; measured p_r0 with 30 Pa se."""
    import pandas as pd

    rng = np.random.default_rng(seed)
    rows = []
    for p in np.arange(0.0, 4.0e5 + 1.0, step_bar * 1e5):
        tau = 0.3 * (1.0 + 0.01 * math.exp((p - 2.0e5) / 0.5e5))
        rows.append({"source": "emulated", "rig_id": "r", "p_s_gauge_pa": 5e5,
                     "p_r0_gauge_pa": p, "p_atm_pa": P_ATM,
                     "tau_c_s": tau + rng.normal(0, noise_s), "se_tau_c_s": noise_s,
                     "status": "ok", "knee_role": "measured",
                     "p_r0_measured_gauge_pa": p + rng.normal(0, 30.0), "se_p_r0_pa": 30.0})
    return pd.DataFrame(rows)


def _smooth_truth(s: float) -> float:
    """Knee of the curve above at slowdown s (the flat level: the exact mean of the curve over
    the 0.5-bar flat levels 0..1.5 bar is 0.3 (1 + 0.01 mean(exp)), tiny; solved numerically)."""
    flat = np.mean([0.3 * (1.0 + 0.01 * math.exp((p - 2.0e5) / 0.5e5))
                    for p in np.arange(0.0, 1.5e5 + 1.0, 0.5e5)])
    thr = flat * (1 + s)
    return 2.0e5 + 0.5e5 * math.log((thr / 0.3 - 1.0) / 0.01)


def test_curve_knee_interval_covers_the_curve_not_the_design():
    """The C_re interval covers the knee of the smooth curve (between two 0.5-bar levels), where
    the design knee's noise-only interval (linear interpolation) does not; the design knee is
    kept beside it (c_re_design)."""
    truth = _smooth_truth(0.05) / 5e5
    hits = design_hits = 0
    one = build(kp.KneeParams, {"null_draws": 99, "slowdowns": [0.05], "interval_draws": 200},
                "fit.knee")
    for seed in range(6):
        knee, slow = kn.knee_tables(_smooth_curve_steps(0.5, seed), one, seed)
        r = knee.iloc[0]
        assert r["status"] == "ok"
        hits += r["c_re_lo"] <= truth <= r["c_re_hi"]
        # the old interval: noise only around the chord
        steps = _smooth_curve_steps(0.5, seed)
        lv = kt.levels_of(steps["p_r0_gauge_pa"], steps["tau_c_s"], steps["se_tau_c_s"],
                          np.zeros(len(steps), bool))
        tk = kt.threshold_knee(lv, 5e5, FAST, np.random.default_rng(seed))
        design_hits += tk.knee_lo_pa / 5e5 <= truth <= tk.knee_hi_pa / 5e5
        assert r["c_re_design"] == pytest.approx(tk.knee_pa / 5e5, abs=1e-9)
        assert abs(r["c_re"] - truth) < abs(r["c_re_design"] - truth)
    assert hits >= 5
    assert design_hits <= 1


def test_c_re_of_slowdown_rises_with_s_and_names_the_primary():
    knee, slow = kn.knee_tables(_smooth_curve_steps(0.25, 3), FAST, 3)
    assert list(slow["slowdown"]) == [0.02, 0.05, 0.10, 0.20]
    assert list(slow["primary"]) == [False, True, False, False]
    assert (slow["status"] == "ok").all()
    assert np.all(np.diff(slow["c_re"]) > 0)
    for rec in slow.to_dict("records"):
        assert rec["c_re_lo"] <= _smooth_truth(rec["slowdown"]) / 5e5 <= rec["c_re_hi"]
    prim = slow[slow["primary"]].iloc[0]
    assert prim["c_re"] == pytest.approx(knee.iloc[0]["c_re"])
    assert knee.iloc[0]["rise_fraction"] == FAST.rise_fraction
    # the definitional spread: hinge and Kneedle beside C_re, the spread spans all three
    r = knee.iloc[0]
    vals = [r["c_re"], r["c_re_hinge"], r["c_re_kneedle"]]
    assert r["c_re_spread_lo"] == pytest.approx(min(v for v in vals if np.isfinite(v)))
    assert r["c_re_spread_hi"] == pytest.approx(max(v for v in vals if np.isfinite(v)))


def test_design_advice_names_levels_when_the_design_is_too_coarse():
    coarse = _smooth_curve_steps(1.0, 1)
    knee, slow = kn.knee_tables(coarse, FAST, 1)
    r = knee.iloc[0]
    assert r["interp_half_width_pa"] / 5e5 > FAST.max_interp_c_re
    assert "add p_r0 =" in r["design_advice"]
    prim = slow[slow["primary"]].iloc[0]
    added = [float(x) for x in prim["add_levels_gauge_pa"].split(";")]
    k = prim["knee_gauge_pa"]
    lo_lvl, hi_lvl = math.floor(k / 1e5) * 1e5, math.ceil(k / 1e5) * 1e5
    assert all(lo_lvl < a < hi_lvl for a in added)
    fine_knee, _ = kn.knee_tables(_smooth_curve_steps(0.25, 1), FAST, 1)
    assert not str(fine_knee.iloc[0]["design_advice"]).strip() or \
        str(fine_knee.iloc[0]["design_advice"]) == "nan"


def test_measured_p_r0_is_the_abscissa_with_its_error():
    """Errors in variables: the levels sit at the measured p_r0; a systematic offset of the
    measured reservoir pressure moves the knee by it, and its se widens the interval."""
    base = _smooth_curve_steps(0.5, 2)
    shifted = base.copy()
    shifted["p_r0_measured_gauge_pa"] += 2000.0
    k0 = kn.knee_table(base, FAST, 2).iloc[0]
    k1 = kn.knee_table(shifted, FAST, 2).iloc[0]
    assert k1["knee_gauge_pa"] - k0["knee_gauge_pa"] == pytest.approx(2000.0, abs=50.0)
    wide = base.copy()
    wide["se_p_r0_pa"] = 5000.0
    k2 = kn.knee_table(wide, FAST, 2).iloc[0]
    assert (k2["knee_hi_gauge_pa"] - k2["knee_lo_gauge_pa"]) > \
        (k0["knee_hi_gauge_pa"] - k0["knee_lo_gauge_pa"]) + 5000.0


def test_rounding_to_the_uncertainty():
    from pipeline.analysis.rounding import decimals_for, format_interval, format_value

    assert format_interval(0.51042, 0.47, 0.55) == "0.51 [0.47, 0.55]"
    assert format_interval(0.51042, 0.5101, 0.5108) == "0.5104 [0.5101, 0.5108]"
    assert format_value(0.51042, 0.5, 0.52) == "0.51"
    assert decimals_for(math.nan, 0.5) == 2
    assert format_interval(0.5, math.nan, math.nan) == "0.50"
    assert format_value(math.nan) == "n/a"


def test_monotone_curve_pieces_match_scipy():
    """The knee curve's own PAVA and PCHIP (fast, per Monte Carlo draw) equal scipy's."""
    from scipy.interpolate import PchipInterpolator
    from scipy.optimize import isotonic_regression

    from pipeline.analysis import kneecurve as kc

    rng = np.random.default_rng(0)
    for _ in range(50):
        x = np.unique(rng.uniform(0, 10, 8))
        y = np.cumsum(rng.uniform(-0.2, 1, x.size))
        w = rng.uniform(0.5, 2, x.size)
        np.testing.assert_allclose(kc.isotonic(y, w), isotonic_regression(y, weights=w).x)
        yi = kc.isotonic(y, w)
        f = PchipInterpolator(x, yi)
        d = kc.pchip_slopes(x, yi)
        np.testing.assert_allclose(f.derivative()(x), d, atol=1e-12)
        j = int(np.argmax(yi > yi[0])) or 1
        if yi[j] > yi[j - 1]:
            thr = 0.5 * (yi[j - 1] + yi[j])
            r = kc._hermite_root(x[j - 1], x[j], yi[j - 1], yi[j], d[j - 1], d[j], thr)
            assert float(f(r)) == pytest.approx(thr, abs=1e-9)



# --- issue 28.5: tests that kill the mutants the targeted tests let through ---------------------

def _sim_steps(tau_by_bar: dict, p_s: float = 5e5):
    """A deterministic (source sim) steps table: one run per level, tau_c given per bar."""
    import pandas as pd

    return pd.DataFrame([{"source": "sim", "rig_id": "sim", "p_s_gauge_pa": p_s,
                          "p_r0_gauge_pa": b * 1e5, "p_atm_pa": P_ATM, "tau_c_s": tau,
                          "se_tau_c_s": 0.0, "status": "ok", "knee_role": "measured"}
                         for b, tau in tau_by_bar.items()])


def test_the_flat_region_is_every_level_up_to_its_fraction_of_the_supply():
    """fit.knee.flat_fraction_of_supply 0.3 of 5 bar: the levels 0 .. 1.5 bar are the flat
    region (four), not a part of it. Their tau_c differ, so a flat region of any other size
    gives another flat level, threshold and knee (in the table, the slowdown table and
    deterministic_knee alike)."""
    tau = {0.0: 0.60, 0.5: 0.60, 1.0: 0.62, 1.5: 0.62, 2.0: 0.63, 2.5: 0.66, 3.0: 0.75,
           3.5: 0.90, 4.0: 1.20}
    flat = np.mean([0.60, 0.60, 0.62, 0.62])                   # 0.61 s; halved region: 0.60
    thr = flat * (1 + FAST.rise_fraction)                      # 0.6405 s
    knee, slow = kn.knee_tables(_sim_steps(tau), FAST, 1)
    r = knee.iloc[0]
    assert r["status"] == "ok"
    assert r["tau_flat_s"] == pytest.approx(flat, rel=1e-12)
    assert r["tau_threshold_s"] == pytest.approx(thr, rel=1e-12)
    # the design knee: the chord between 2.0 bar (0.63) and 2.5 bar (0.66)
    assert r["knee_design_gauge_pa"] == pytest.approx(2.0e5 + (thr - 0.63) / 0.03 * 0.5e5,
                                                      rel=1e-12)
    assert 2.0e5 < r["knee_gauge_pa"] < 2.5e5
    for rec in slow.to_dict("records"):
        assert rec["tau_flat_s"] == pytest.approx(flat, rel=1e-12)
        assert rec["tau_threshold_s"] == pytest.approx(flat * (1 + rec["slowdown"]), rel=1e-12)
    lv = kt.levels_of(np.array(list(tau)) * 1e5, np.array(list(tau.values())), np.zeros(9),
                      np.zeros(9, bool))
    assert kn.deterministic_knee(lv, 5e5, FAST) == pytest.approx(r["knee_gauge_pa"], rel=1e-12)


def test_c_r_in_interval_needs_both_bounds():
    """c_r_in_interval is lo <= C_r <= hi in absolute ratios: an interval wholly below or
    wholly above C_r (0.528) does not contain it."""
    p_s = P_ATM + 5e5

    def knee_at(lo_abs, mid_abs, hi_abs):
        return kn.KneeFit(kp.STATUS_OK, "", 9, 9, knee_pa=mid_abs * p_s, knee_lo_pa=lo_abs * p_s,
                          knee_hi_pa=hi_abs * p_s)

    assert kn.c_re(knee_at(0.50, 0.52, 0.54), p_s, P_ATM).c_r_in_interval
    assert not kn.c_re(knee_at(0.40, 0.45, 0.50), p_s, P_ATM).c_r_in_interval    # below
    assert not kn.c_re(knee_at(0.55, 0.60, 0.65), p_s, P_ATM).c_r_in_interval    # above
    cr = kn.critical_pressure_ratio()
    assert kn.c_re(knee_at(cr, 0.60, 0.65), p_s, P_ATM).c_r_in_interval          # bounds count
    assert kn.c_re(knee_at(0.40, 0.45, cr), p_s, P_ATM).c_r_in_interval


def test_c_re_refuses_a_supply_not_above_ambient_or_no_ambient():
    f = kn.KneeFit(kp.STATUS_OK, "", 9, 9, knee_pa=P_ATM + 2.5e5, knee_lo_pa=P_ATM + 2.0e5,
                   knee_hi_pa=P_ATM + 3.0e5)
    for p_s, p_atm in ((P_ATM, P_ATM), (P_ATM - 1.0, P_ATM), (5e5, 0.0), (5e5, -1.0)):
        with pytest.raises(AnalysisError, match="must exceed ambient"):
            kn.c_re(f, p_s, p_atm)
    assert kn.c_re(f, P_ATM + 1.0, P_ATM).c_re == pytest.approx(2.5e5)       # just above: fine


def test_cross_check_columns_are_the_hinge_and_kneedle_of_the_levels():
    """knee_hinge_* / c_re_hinge* / knee_kneedle_gauge_pa / c_re_kneedle are fit_knee and
    kneedle on the curve's measured levels (absolute Pa in, gauge out), with the table's rng
    stream [seed, supply, 1] and the se floor; c_re_* of them over the gauge supply."""
    steps = _smooth_curve_steps(0.25, 4)
    r = kn.knee_table(steps, FAST, 4).iloc[0]
    lv = kt.levels_of(steps["p_r0_gauge_pa"], steps["tau_c_s"], steps["se_tau_c_s"],
                      np.zeros(len(steps), bool))
    hf = km.fit_knee(lv.p_pa + P_ATM, lv.value_s, np.maximum(lv.se_s, kn.SE_FLOOR_S), FAST,
                     np.random.default_rng([4, 500000, 1]))
    assert hf.ok and r["hinge_status"] == "ok"
    assert r["knee_hinge_gauge_pa"] == pytest.approx(hf.knee_pa - P_ATM, rel=1e-12)
    assert r["knee_hinge_lo_gauge_pa"] == pytest.approx(hf.knee_lo_pa - P_ATM, rel=1e-12)
    assert r["knee_hinge_hi_gauge_pa"] == pytest.approx(hf.knee_hi_pa - P_ATM, rel=1e-12)
    assert r["c_re_hinge"] == pytest.approx((hf.knee_pa - P_ATM) / 5e5, rel=1e-12)
    assert r["c_re_hinge_lo"] == pytest.approx((hf.knee_lo_pa - P_ATM) / 5e5, rel=1e-12)
    assert r["c_re_hinge_hi"] == pytest.approx((hf.knee_hi_pa - P_ATM) / 5e5, rel=1e-12)
    assert r["p_value"] == hf.p_value and r["sup_f"] == hf.sup_f
    assert r["knee_candidate_gauge_pa"] == pytest.approx(hf.knee_candidate_pa - P_ATM, rel=1e-12)
    kd = km.kneedle(lv.p_pa, lv.value_s)
    assert r["knee_kneedle_gauge_pa"] == pytest.approx(kd, rel=1e-9)
    assert r["c_re_kneedle"] == pytest.approx(kd / 5e5, rel=1e-9)


def test_level_abscissae_mean_and_se_of_the_measured_p_r0():
    """Per level: the mean measured p_r0 and its se, the larger of the runs' own se / sqrt(n)
    and the spread of repeats / sqrt(n); a run without se counts 0; a level without a
    measurement keeps its nominal p_r0 with se 0; measured values out of order: nominal."""
    import pandas as pd

    use = pd.DataFrame({
        "p_r0_gauge_pa": [0.0, 0.0, 0.0, 1e5, 1e5, 2e5, 3e5],
        "p_r0_measured_gauge_pa": [20.0, 20.5, 21.0, 1e5, 1e5 + 30.0, 2e5 + 5.0, np.nan],
        "se_p_r0_pa": [6.0, 6.0, 6.0, 1.0, 1.0, np.nan, 4.0]})
    lv = kt.levels_of(use["p_r0_gauge_pa"], np.ones(7), np.ones(7), np.zeros(7, bool))
    p, se = kn._level_abscissae(use, lv)
    np.testing.assert_allclose(p, [20.5, 1e5 + 15.0, 2e5 + 5.0, 3e5], rtol=1e-15)
    np.testing.assert_allclose(se, [math.sqrt(36.0 / 3), np.std([0.0, 30.0], ddof=1) / math.sqrt(2),
                                    0.0, 0.0], rtol=1e-12)
    swapped = use.assign(p_r0_measured_gauge_pa=[1.5e5] * 3 + [1e5, 1e5, 2e5, np.nan])
    p2, _ = kn._level_abscissae(swapped, lv)
    np.testing.assert_array_equal(p2, lv.p_pa)
    bare = use.drop(columns=["p_r0_measured_gauge_pa", "se_p_r0_pa"])
    p3, se3 = kn._level_abscissae(bare, lv)
    np.testing.assert_array_equal(p3, lv.p_pa)
    np.testing.assert_array_equal(se3, np.zeros(4))


def test_slowdown_rows_are_curve_knee_per_slowdown_with_unit_se_scale_when_no_design_knee():
    """Where the design knee finds none (here: a rise within the intervals) its Birge scale is
    unknown and the curve knees of the slowdown table run with se_scale 1: each row is
    kneecurve.curve_knee of the levels at that slowdown, drawn from the table's rng stream
    [seed, supply, 2] in slowdown order."""
    import pandas as pd

    from pipeline.analysis import kneecurve as kc

    p = np.arange(9) * 0.5e5
    tau = np.array([0.6] * 8 + [0.64])
    steps = pd.DataFrame({"source": "emulated", "rig_id": "r", "p_s_gauge_pa": 4e5,
                          "p_r0_gauge_pa": p, "p_atm_pa": P_ATM, "tau_c_s": tau,
                          "se_tau_c_s": 0.03, "status": "ok", "knee_role": "measured"})
    knee, slow = kn.knee_tables(steps, FAST, 7)
    assert knee.iloc[0]["status"] == kp.STATUS_WITHIN_NOISE
    lv = kt.levels_of(p, tau, np.full(9, 0.03), np.zeros(9, bool))
    flat = lv.p_pa <= FAST.flat_fraction_of_supply * 4e5
    rng = np.random.default_rng([7, 400000, 2])
    n_ok = 0
    for rec in slow.to_dict("records"):
        ck = kc.curve_knee(lv.p_pa, lv.value_s, lv.se_s, lv.censored, np.zeros(9), flat, 4e5,
                           rec["slowdown"], draws=FAST.interval_draws,
                           confidence=FAST.confidence, se_scale=1.0,
                           max_interp_c_re=FAST.max_interp_c_re, rng=rng)
        assert rec["status"] == ck.status
        for col, want in (("knee_gauge_pa", ck.knee_pa), ("knee_lo_gauge_pa", ck.knee_lo_pa),
                          ("knee_hi_gauge_pa", ck.knee_hi_pa)):
            assert rec[col] == pytest.approx(want, rel=1e-12, nan_ok=True), col
        n_ok += ck.status == kp.STATUS_OK and np.isfinite(ck.knee_lo_pa)
    assert n_ok >= 1


def test_censored_only_level_has_its_smallest_bound_and_no_se():
    lv = kt.levels_of(np.array([0.0, 1.0, 1.0]), np.array([0.6, 3.0, 2.5]),
                      np.array([1e-3, np.nan, np.nan]), np.array([False, True, True]))
    assert lv.censored.tolist() == [False, True]
    assert lv.value_s.tolist() == [0.6, 2.5] and lv.se_s.tolist() == [1e-3 / 1.0, 0.0]
    assert lv.n.tolist() == [1, 2]


def test_a_knee_not_found_is_not_an_open_interval():
    p = np.arange(9) * 0.5e5
    tk = _tk(_levels(p, np.full(9, 0.6)))
    assert tk.status == kp.STATUS_NO_RISE and tk.interval_open is False
    assert tk.from_censored is False and math.isnan(tk.knee_pa)


def test_a_censored_first_level_above_the_threshold_is_a_rise_from_the_first_point():
    """Level 0 stalled (censored, lower bound far above), levels 0.5 and 1.0 bar flat: tau_c
    is above the threshold from the first level on, whatever the flat region says."""
    p = np.arange(9) * 0.5e5
    tau = np.array([3.0, 0.6, 0.6, 0.6, 0.6, 0.7, 0.8, 0.9, 1.0])
    cen = np.zeros(9, bool)
    cen[0] = True
    tk = _tk(_levels(p, tau, np.full(9, 1e-3), cen))
    assert tk.status == kp.STATUS_RISE_FROM_FIRST


def test_design_knee_interval_is_the_central_quantiles_of_the_level_draws():
    """The design knee's interval: the (1 - confidence) / 2 and 1 - (1 - confidence) / 2
    quantiles of the knee over interval_draws draws of the levels from N(value, se) (flat
    scatter within its se: Birge scale 1), widened to hold the knee itself."""
    p = np.arange(9) * 0.5e5
    tau = np.array([0.6, 0.6005, 0.5995, 0.6, 0.61, 0.65, 0.75, 0.9, 1.2])
    se = np.full(9, 3e-3)
    lv = _levels(p, tau, se)
    tk = _tk(lv, deterministic=False)
    assert tk.status == kp.STATUS_OK and tk.se_scale == 1.0
    rng = np.random.default_rng(1)
    draws = rng.standard_normal((FAST.interval_draws, 9)) * se + tau
    flat = p <= FAST.flat_fraction_of_supply * 4e5
    ks = np.array([kt._threshold_crossing(p, d, np.zeros(9, bool), flat, FAST.rise_fraction)[0]
                   for d in draws])
    ks = np.where(np.isfinite(ks), ks, p[-1])
    a = 1 - FAST.confidence
    lo, hi = np.quantile(ks, [a / 2, 1 - a / 2])
    assert tk.knee_lo_pa == pytest.approx(min(lo, tk.knee_pa), rel=1e-12)
    assert tk.knee_hi_pa == pytest.approx(max(hi, tk.knee_pa), rel=1e-12)
    assert tk.interval_open is False


def _direct_curve_knee(p_pa, v_s, *, max_interp_c_re: float, p_s: float = 5e5):
    from pipeline.analysis.kneecurve import curve_knee

    p, v = np.asarray(p_pa, float), np.asarray(v_s, float)
    flat = p <= 0.3 * p_s
    return curve_knee(p, v, np.full(p.size, 1e-3), np.zeros(p.size, bool), np.zeros(p.size),
                      flat, p_s, 0.05, draws=50, confidence=0.95, se_scale=1.0,
                      max_interp_c_re=max_interp_c_re, rng=None, deterministic=True)


def test_design_advice_for_a_fine_design_is_the_one_midpoint_for_a_coarse_one_the_quarters():
    """Where the interpolation between the two levels around the crossing is too wide, the
    advice names the midpoint of a gap of at most 5 % of P_s and the three quarter points of a
    wider gap (kneecurve.curve_knee)."""
    fine_p = [0.0, 0.5e5, 1.0e5, 1.5e5, 2.0e5, 2.2e5, 3.0e5]     # gap 2.0-2.2 bar = 4 % of P_s
    fine = _direct_curve_knee(fine_p, [0.20, 0.20, 0.20, 0.20, 0.20, 0.25, 0.40],
                              max_interp_c_re=0.0)
    assert fine.status == kp.STATUS_OK
    assert fine.add_levels_pa == (2.1e5,)
    coarse_p = [0.0, 0.5e5, 1.0e5, 1.5e5, 2.0e5, 3.0e5, 4.0e5]   # gap 2-3 bar = 20 % of P_s
    coarse = _direct_curve_knee(coarse_p, [0.20, 0.20, 0.20, 0.20, 0.20, 0.30, 0.40],
                                max_interp_c_re=0.0)
    assert coarse.add_levels_pa == (2.25e5, 2.5e5, 2.75e5)
    none = _direct_curve_knee(coarse_p, [0.20, 0.20, 0.20, 0.20, 0.20, 0.30, 0.40],
                              max_interp_c_re=1.0)
    assert none.add_levels_pa == () and none.design_advice == ""


def test_design_knee_is_the_first_level_when_its_raw_value_is_already_above_the_threshold():
    """The chord (design) knee follows the raw level values: when the first raw value is above
    the threshold while the monotone fit pools it below, the design knee is the first level."""
    p = [0.0, 0.5e5, 1.0e5, 1.5e5, 3.0e5]
    ck = _direct_curve_knee(p, [0.24, 0.18, 0.20, 0.20, 0.40], max_interp_c_re=1.0)
    assert ck.status == kp.STATUS_OK
    assert ck.knee_design_pa == 0.0
    assert 1.5e5 < ck.knee_pa < 3.0e5
