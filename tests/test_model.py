"""The paper's model: what issue 2 says it must show, with the default parameter set."""
import math

import numpy as np
import pytest

from pipeline.errors import ParamsError
from pipeline.model.params import model_params
from pipeline.model.physics import OrificeFlow, critical_ratio
from pipeline.model.scenarios import scenario_specs
from pipeline.model.simulate import simulate
from pipeline.model.truth import truth_strokes
from pipeline.schema import strokes_before_stall

P_ATM = 101325.0


@pytest.fixture(scope="module")
def default(params):
    return model_params(params)


@pytest.fixture(scope="module")
def atm_run(params, default):
    return simulate(default, scenario_specs(params, "cyclic-atmosphere")[0])


@pytest.fixture(scope="module")
def res_run(params, default):
    return simulate(default, scenario_specs(params, "cyclic-reservoir")[0])


# --- eq. 1-2 ----------------------------------------------------------------------------------

def flow(ratio=0.999):
    return OrificeFlow(Cf=0.65, area_m2=2.5e-6, R_J_kgK=287.0, T_K=293.0, k=1.4, Cr=0.528,
                       linear_ratio=ratio)


def test_critical_ratio_of_air():
    assert critical_ratio(1.4) == pytest.approx(0.5283, abs=1e-4)


def test_orifice_choked_flow_is_linear_in_upstream_pressure():
    f = flow()
    assert f.flow(6e5, 1e5) == pytest.approx(2 * f.flow(3e5, 0.5e5), rel=1e-12)
    # Table 1 values: sqrt(k/RT (2/(k+1))^((k+1)/(k-1))) Cf Av p_u
    expected = math.sqrt(1.4 / (287 * 293) * (2 / 2.4) ** 6) * 0.65 * 2.5e-6 * 6e5
    assert f.flow(6e5, 1e5) == pytest.approx(expected, rel=1e-12)


def test_orifice_is_continuous_at_the_regime_changes_and_zero_at_equal_pressure():
    f = flow()
    p_u = 6e5
    below, above = f.flow(p_u, 0.528 * p_u * (1 - 1e-12)), f.flow(p_u, 0.528 * p_u * (1 + 1e-12))
    assert above == pytest.approx(below, rel=1e-4)  # Table 1's Cr = 0.528 vs eq. 2's 0.52828
    lo, hi = f.flow(p_u, 0.999 * p_u * (1 - 1e-12)), f.flow(p_u, 0.999 * p_u * (1 + 1e-12))
    assert hi == pytest.approx(lo, rel=1e-9)
    assert f.flow(p_u, p_u) == 0.0
    # regularized slope is finite; the exact one grows without bound near p_d = p_u
    assert f.flow(p_u, p_u * (1 - 1e-6)) < f.flow_exact(p_u, p_u * (1 - 1e-6))


# --- without capture ------------------------------------------------------------------------

def test_without_capture_the_piston_keeps_cycling_at_0_40_m_s(atm_run):
    strokes = truth_strokes(atm_run)
    assert len(strokes) == 12 and strokes["full"].all()
    assert strokes["peak_v_m_s"].max() == pytest.approx(0.40, abs=0.02)
    assert strokes["peak_v_m_s"].min() == pytest.approx(strokes["peak_v_m_s"].max(), rel=0.01)
    assert np.isnan(atm_run.p_r_pa).all()


def test_end_stops_are_hard(atm_run, res_run):
    for run in (atm_run, res_run):
        assert run.x_m.min() >= -1e-9 and run.x_m.max() <= run.model.stroke_m + 1e-9


# --- with capture ---------------------------------------------------------------------------

def test_with_capture_speed_holds_below_half_supply_then_falls(res_run, atm_run):
    strokes = truth_strokes(res_run)
    v_ref = truth_strokes(atm_run)["peak_v_m_s"].max()
    p_s_gauge = res_run.p_s_pa[0] - P_ATM
    ratio = (strokes["p_r_at_peak_pa"] - P_ATM) / p_s_gauge
    held = strokes[ratio < 0.5]
    assert len(held) >= 3
    assert (held["peak_v_m_s"] >= 0.95 * v_ref).all()
    beyond = strokes[(ratio > 0.6) & (ratio < 0.95)]
    assert len(beyond) >= 2
    assert (beyond["peak_v_m_s"] < 0.9 * v_ref).all()
    assert np.all(np.diff(beyond["peak_v_m_s"]) < 0)


def test_with_capture_full_strokes_end_after_8_plus_minus_2(res_run):
    n = strokes_before_stall(truth_strokes(res_run))[0]
    assert 6 <= n <= 10


def test_with_capture_reservoir_near_2_6_bar_gauge_at_8_s(res_run):
    k = np.searchsorted(res_run.t_s, 8.0)
    assert (res_run.p_r_pa[k] - P_ATM) / 1e5 == pytest.approx(2.6, abs=0.3)


def test_with_capture_the_piston_stops_when_the_reservoir_reaches_supply(res_run):
    end = res_run.t_s > 30.0
    assert np.abs(res_run.v_m_s[end]).max() < 1e-3
    assert res_run.p_r_pa[-1] == pytest.approx(res_run.p_s_pa[-1], rel=0.01)


def test_literal_table1_set_gives_the_numbers_docs_model_md_states(params):
    """docs/model.md: literal Table 1 gives 5 full strokes (paper: 8) and 2.57 bar at 8 s."""
    literal = model_params(params, "table1")
    run = simulate(literal, scenario_specs(params, "cyclic-reservoir")[0])
    strokes = truth_strokes(run)
    assert strokes_before_stall(strokes)[0] == 5
    k = np.searchsorted(run.t_s, 8.0)
    assert (run.p_r_pa[k] - P_ATM) / 1e5 == pytest.approx(2.57, abs=0.02)
    assert strokes["peak_v_m_s"].max() == pytest.approx(0.403, abs=0.002)


# --- mass --------------------------------------------------------------------------------------

@pytest.mark.parametrize("set_name", ["table1", "paper-figures", "emulated"])
@pytest.mark.parametrize("scenario", ["cyclic-atmosphere", "cyclic-reservoir"])
def test_air_mass_is_conserved(params, set_name, scenario):
    run = simulate(model_params(params, set_name), scenario_specs(params, scenario)[0],
                   sample_rate_hz=200)
    assert run.mass_balance_error() < 1e-6
    # and independently of the state bookkeeping: chamber masses from the logged pressures
    m = run.model
    RT = m.R_J_kgK * m.T_K
    m_a = run.p_a_pa * (m.A_m2 * run.x_m + m.dead_volume_a_m3) / RT
    np.testing.assert_allclose(m_a, run.m_a_kg, rtol=1e-12)
    if scenario == "cyclic-reservoir":
        captured = run.m_r_kg[-1] - run.m_r_kg[0]
        assert captured == pytest.approx((run.p_r_pa[-1] - run.p_r_pa[0]) * m.reservoir_volume_m3 / RT,
                                         rel=1e-12)
        assert abs(run.m_vented_kg).max() == 0.0
    else:
        assert run.m_vented_kg[-1] > 0


def test_polytropic_refinement_conserves_mass_and_changes_dynamics(params, default):
    spec = scenario_specs(params, "cyclic-reservoir")[0]
    iso = simulate(default, spec, sample_rate_hz=200)
    poly = simulate(default.replace(polytropic_n=1.2), spec, sample_rate_hz=200)
    assert poly.mass_balance_error() < 1e-6
    assert np.max(np.abs(poly.x_m - iso.x_m)) > 1e-3


# --- step responses -------------------------------------------------------------------------

def t63(run):
    x, t = run.x_m, run.t_s
    final = x[-1]
    if final < 0.5 * run.model.stroke_m:
        return math.inf
    k = int(np.argmax(x >= 0.632 * final))
    return t[k] - run.spec.t_first_edge_s


def test_step_t63_is_flat_for_small_preset_and_rises_beyond_half_supply(params, default):
    by_supply = {}
    for spec in scenario_specs(params, "step-sweep"):
        run = simulate(default, spec, sample_rate_hz=1000)
        by_supply.setdefault(spec.supply_gauge_pa, []).append(
            (spec.reservoir_initial_gauge_pa, t63(run)))
    assert sorted(by_supply) == [4e5, 5e5, 6e5]
    for p_s, rows in by_supply.items():
        rows = dict(rows)
        base = rows[0.0]
        assert 0.3 < base < 1.5
        for p_r0, value in rows.items():
            if p_r0 <= 0.3 * p_s:
                assert value == pytest.approx(base, rel=0.02), (p_s, p_r0)
        beyond = [v for p_r0, v in rows.items() if p_r0 >= 0.65 * p_s]
        assert beyond and min(beyond) > 1.15 * base, (p_s, rows)
        assert all(np.diff([rows[k] for k in sorted(rows)]) >= -1e-3)  # monotone


# --- numerics -----------------------------------------------------------------------------------

def test_regularization_effect_is_negligible(params, default):
    spec = scenario_specs(params, "cyclic-reservoir")[0]
    fine = simulate(default.replace(orifice_linear_ratio=0.99999, rtol=1e-7), spec,
                    sample_rate_hz=200)
    ours = simulate(default, spec, sample_rate_hz=200)
    a, b = truth_strokes(fine), truth_strokes(ours)
    np.testing.assert_allclose(b["peak_v_m_s"], a["peak_v_m_s"], atol=2e-3)
    np.testing.assert_allclose(b["p_r_end_pa"], a["p_r_end_pa"], rtol=2e-3)
    assert strokes_before_stall(a) == strokes_before_stall(b)


def test_simulation_is_deterministic(params, default):
    spec = scenario_specs(params, "step-sweep")[5]
    a, b = simulate(default, spec), simulate(default, spec)
    for name in ("x_m", "v_m_s", "p_a_pa", "p_b_pa", "p_r_pa"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_unregularized_orifice_still_integrates(params, default):
    spec = scenario_specs(params, "step-sweep")[0]
    run = simulate(default, spec, regularized=False)
    assert run.x_m[-1] == pytest.approx(default.stroke_m)


# --- refinements ------------------------------------------------------------------------------

def test_friction_asymmetry_gives_the_experiment_peak_speeds(params):
    emu = model_params(params, "emulated")
    run = simulate(emu, scenario_specs(params, "cyclic-atmosphere")[0], sample_rate_hz=500)
    s = truth_strokes(run)
    assert s[s.direction > 0]["peak_v_m_s"].mean() == pytest.approx(0.34, abs=0.01)
    assert s[s.direction < 0]["peak_v_m_s"].mean() == pytest.approx(0.30, abs=0.01)
    assert not run.stuck[(run.x_m > 0.02) & (run.x_m < 0.33)].any()


def test_static_friction_sticks_mid_stroke_under_capture(params):
    emu = model_params(params, "emulated")
    run = simulate(emu, scenario_specs(params, "cyclic-reservoir")[0], sample_rate_hz=500)
    mid = (run.x_m > 0.05 * 0.35) & (run.x_m < 0.95 * 0.35)
    assert (run.stuck & mid).any()
    # a stuck piston does not move
    assert np.abs(run.v_m_s[run.stuck]).max() == 0.0


def test_valve_delay_shifts_the_motion(params, default):
    spec = scenario_specs(params, "step-sweep")[0]
    a = simulate(default, spec, sample_rate_hz=10000)
    b = simulate(default.replace(valve_delay_s=0.01), spec, sample_rate_hz=10000)
    onset = lambda r: r.t_s[np.argmax(r.x_m > 1e-4)]
    assert onset(b) - onset(a) == pytest.approx(0.01, abs=2e-4)
    np.testing.assert_array_equal(a.valve, b.valve)  # the log holds the command, not the valve


# --- parameters ------------------------------------------------------------------------------

def test_parameter_errors_are_specific(params):
    bad = {**params, "model": {**params["model"], "sets": {"x": {"dead_volume_a_m3": -1.0}}}}
    with pytest.raises(ParamsError, match=r"model.sets.x.dead_volume_a_m3 = -1.0 must be a positive"):
        model_params(bad, "x")
    with pytest.raises(ParamsError, match="parameter set 'nope' is not in model.sets"):
        model_params(params, "nope")
    loop = {**params, "model": {"sets": {"a": {"base": "b"}, "b": {"base": "a"}}}}
    with pytest.raises(ParamsError, match="base cycle a -> b -> a"):
        model_params(loop, "a")
    with pytest.raises(ParamsError, match="unknown parameter"):
        model_params({**params, "model": {"sets": {"y": {"B_kg": 3}}}}, "y")
    with pytest.raises(ParamsError, match="unknown scenario 'nope'"):
        scenario_specs(params, "nope")


def test_table1_set_holds_table1(params):
    t1 = model_params(params, "table1")
    assert (t1.R_J_kgK, t1.T_K, t1.Cr, t1.Av_m2, t1.A_m2, t1.M_kg, t1.Ps_pa, t1.Vr_m3, t1.B_kg_s,
            t1.Cf, t1.k) == (287, 293, 0.528, 2.5e-6, 8e-4, 0.790, 5e5, 2e-3, 20, 0.65, 1.4)
    assert t1.supply_area_m2 == t1.Av_m2 and t1.hose_volume_r_m3 == 0 and not t1.friction


# --- issue 15 part 5: rod annulus, energy balance, cracking pressure --------------------------

def _reservoir_at_edges(run):
    """Reservoir gauge pressure (bar) at each command edge: the rise of each stroke between."""
    k = np.searchsorted(run.t_s, [t for t, _ in run.spec.command_edges()])
    return (run.p_r_pa[k] - run.model.p_atm_pa) / 1e5


def test_rod_annulus_is_chamber_b_area_in_volume_and_force(params, default):
    from pipeline.model.simulate import Dynamics
    spec = scenario_specs(params, "cyclic-reservoir")[0]
    rod = default.replace(rod_diameter_m=0.012)
    a_b = 8.0e-4 - math.pi / 4 * 0.012 ** 2
    assert rod.area_b_m2 == pytest.approx(a_b, rel=1e-15) and default.area_b_m2 == 8.0e-4
    dyn = Dynamics(rod, spec)
    y = np.array(dyn.initial_state())
    y[0] = 0.1
    p_a, p_b, _ = dyn.pressures(y)
    assert p_b == pytest.approx(y[3] * dyn.RT / (a_b * (0.35 - 0.1) + rod.dead_volume_b_m3), rel=1e-14)
    assert dyn.pressure_force(y) == pytest.approx(p_a * 8.0e-4 - p_b * a_b, rel=1e-12)
    # the rod side holds less air: the strokes that exhaust chamber B (extending, the 1st,
    # 3rd, ...) raise the reservoir by about A_b / A of what the bore side's strokes do
    run = simulate(rod, spec, sample_rate_hz=200)
    rise = np.diff(_reservoir_at_edges(run))[:4]
    assert rise[0] / rise[1] == pytest.approx(a_b / 8.0e-4, abs=0.03)
    assert run.mass_balance_error() < 1e-12
    ref = np.diff(_reservoir_at_edges(simulate(default, spec, sample_rate_hz=200)))[:4]
    assert rise[1] == pytest.approx(ref[1], abs=0.02) and rise[0] < ref[0] - 0.08


def test_rod_that_leaves_no_annulus_fails(default):
    with pytest.raises(ParamsError, match="rod_diameter_m"):
        default.replace(rod_diameter_m=0.033)


def _closed_chamber_run(default, params, t_end_s):
    """The energy-balance right-hand side with every valve path shut (areas 1e-30 m2), no
    viscous or wall losses, the piston launched at 4 m/s from mid-stroke,
    both chambers at 1 bar abs: both chambers are
    closed, so each must follow p V^k = const and the air + piston energy must stay."""
    from pipeline.model.integrate import integrate_piece
    from pipeline.model.simulate import FREE_POS, Dynamics
    shut = default.replace(energy_balance=True, supply_Av_m2=1e-30, exhaust_Av_a_m2=1e-30,
                           exhaust_Av_b_m2=1e-30, B_kg_s=0.0, rod_diameter_m=0.012)
    dyn = Dynamics(shut, scenario_specs(params, "cyclic-atmosphere")[0])
    y0 = np.array(dyn.initial_state())
    y0[0], y0[1] = 0.175, 4.0
    y0[2] = 1e5 * (shut.A_m2 * 0.175 + shut.dead_volume_a_m3) / (shut.R_J_kgK * shut.T_K)
    y0[3] = 1e5 * (shut.area_b_m2 * 0.175 + shut.dead_volume_b_m3) / (shut.R_J_kgK * shut.T_K)
    t = np.linspace(0.0, t_end_s, 201)
    res = integrate_piece(dyn.rhs_factory(1, FREE_POS), 0.0, t_end_s, y0, [], t, rtol=1e-10,
                          atol=np.full(14, 1e-13), max_step=1e-3)
    return shut, dyn, res.y_out


def test_energy_balance_closed_chamber_compression_is_adiabatic(default, params):
    shut, dyn, Y = _closed_chamber_run(default, params, 0.05)
    k = shut.k
    x = Y[:, 0]
    V_a = shut.A_m2 * x + shut.dead_volume_a_m3
    V_b = shut.area_b_m2 * (shut.stroke_m - x) + shut.dead_volume_b_m3
    p_a, p_b, _ = dyn.pressures(Y)
    assert V_b.min() < 0.8 * V_b[0]  # chamber B is compressed by over 20 %
    np.testing.assert_allclose(p_b * V_b ** k, p_b[0] * V_b[0] ** k, rtol=1e-7)
    np.testing.assert_allclose(p_a * V_a ** k, p_a[0] * V_a[0] ** k, rtol=1e-7)
    np.testing.assert_allclose(Y[:, 8] * V_b ** (k - 1), Y[0, 8] * V_b[0] ** (k - 1), rtol=1e-7)
    # isothermal compression would give p V = const: far from it
    assert abs(p_b[-1] * V_b[-1] / (p_b[0] * V_b[0]) - 1) > 0.1 or abs(
        p_b[np.argmin(V_b)] * V_b.min() / (p_b[0] * V_b[0]) - 1) > 0.1
    # energy: internal energy of the air + kinetic energy of the piston is constant
    cv = shut.R_J_kgK / (k - 1)
    U = cv * (Y[:, 2] * Y[:, 7] + Y[:, 3] * Y[:, 8])
    E = U + 0.5 * shut.M_kg * Y[:, 1] ** 2
    np.testing.assert_allclose(E, E[0], rtol=1e-8)
    np.testing.assert_allclose(Y[:, 12], -(U - U[0]), rtol=1e-6, atol=1e-9)  # work = -dU


@pytest.mark.parametrize("scenario", ["cyclic-atmosphere", "cyclic-reservoir"])
def test_energy_balance_run_holds_mass_and_energy(params, scenario):
    model = model_params(params, "emulated-structural")
    run = simulate(model, scenario_specs(params, scenario)[0], sample_rate_hz=200)
    assert run.mass_balance_error() < 1e-12
    assert run.energy_balance_error() < 1e-4
    R = model.R_J_kgK
    V_a = model.A_m2 * run.x_m + model.dead_volume_a_m3
    np.testing.assert_allclose(run.p_a_pa, run.m_a_kg * R * run.T_a_K / V_a, rtol=1e-12)
    V_b = model.area_b_m2 * (model.stroke_m - run.x_m) + model.dead_volume_b_m3
    np.testing.assert_allclose(run.p_b_pa, run.m_b_kg * R * run.T_b_K / V_b, rtol=1e-12)
    # the exhausting chamber cools as it expands out, the supplied one heats as it fills
    assert run.T_a_K.max() > model.T_K + 30 and run.T_a_K.min() < model.T_K - 20
    if scenario == "cyclic-reservoir":
        assert run.T_r_K.max() > model.T_K + 20      # hot air captured, then the tank cools
        assert run.T_r_K[-1] < run.T_r_K.max() - 5
    else:
        assert run.m_vented_kg[-1] > 0 and np.all(run.T_r_K == model.T_K)


def test_energy_balance_with_strong_wall_heat_tends_to_the_isothermal_model(params, default):
    spec = scenario_specs(params, "cyclic-reservoir")[0]
    iso = simulate(default, spec, sample_rate_hz=200)
    adiabatic = simulate(default.replace(energy_balance=True), spec, sample_rate_hz=200)
    walled = simulate(default.replace(energy_balance=True, chamber_heat_w_k=30.0,
                                      reservoir_heat_w_k=30.0), spec, sample_rate_hz=200)
    d_adiabatic = np.max(np.abs(adiabatic.p_r_pa - iso.p_r_pa))
    d_walled = np.max(np.abs(walled.p_r_pa - iso.p_r_pa))
    assert d_adiabatic > 0.5e5 and d_walled < 0.1 * d_adiabatic
    assert np.max(np.abs(walled.T_r_K - default.T_K)) < 10.0 < np.max(adiabatic.T_r_K - default.T_K)


def test_energy_balance_and_polytropic_are_exclusive(default):
    with pytest.raises(ParamsError, match="two chamber models"):
        default.replace(energy_balance=True, polytropic_n=1.3)
    with pytest.raises(ParamsError, match="need energy_balance"):
        default.replace(chamber_heat_w_k=1.0)


def test_check_valve_cracking_pressure_holds_reservoir_below_supply(params, default):
    spec = scenario_specs(params, "cyclic-reservoir")[0]
    ideal = simulate(default, spec, sample_rate_hz=200)
    cracking = simulate(default.replace(check_valve_cracking_pa=0.2e5), spec, sample_rate_hz=200)
    p_s = default.supply_abs_pa()
    assert ideal.p_r_pa[-1] == pytest.approx(p_s, abs=500)
    assert cracking.p_r_pa[-1] == pytest.approx(p_s - 0.2e5, abs=500)
    assert cracking.mass_balance_error() < 1e-12


def test_emulated_structural_set_differs_from_emulated_in_structure(params):
    em, st = model_params(params, "emulated"), model_params(params, "emulated-structural")
    assert not em.energy_balance and em.rod_diameter_m == 0 and em.check_valve_cracking_pa == 0
    assert st.energy_balance and st.rod_diameter_m > 0 and st.check_valve_cracking_pa == 0.2e5
    assert st.exhaust_Av_b_m2 == em.exhaust_Av_b_m2 and st.static_extend_n == em.static_extend_n


def test_energy_balance_inflow_at_supply_and_outflow_at_chamber_temperature(default, params):
    """Piston held at x = 0, chamber A filling from the supply, chamber B blowing down to the
    atmosphere, no wall heat. Closed-form checks of an adiabatic rigid volume:
    filling from T_s: m - m0 = (p - p0) V / (k R T_s) (the inflow brings c_p T_s);
    blowdown with outflow at the chamber's own T: T / T0 = (p / p0)^((k-1)/k) (isentropic)."""
    from pipeline.model.integrate import integrate_piece
    from pipeline.model.simulate import STOP_LO, Dynamics
    model = default.replace(energy_balance=True)
    dyn = Dynamics(model, scenario_specs(params, "cyclic-atmosphere")[0])
    y0 = np.array(dyn.initial_state())
    t = np.linspace(0.0, 1.5, 151)
    Y = integrate_piece(dyn.rhs_factory(1, STOP_LO), 0.0, 1.5, y0, [], t, rtol=1e-10,
                        atol=np.full(14, 1e-14), max_step=1e-3).y_out
    p_a, p_b, _ = dyn.pressures(Y)
    k, R, T0 = model.k, model.R_J_kgK, model.T_K
    V_a, V_b = model.dead_volume_a_m3, model.area_b_m2 * model.stroke_m + model.dead_volume_b_m3
    assert p_a[-1] > 0.99 * dyn.p_s and Y[-1, 7] > T0 + 50        # filled, and hot
    np.testing.assert_allclose(Y[:, 2] - Y[0, 2], (p_a - p_a[0]) * V_a / (k * R * T0),
                               rtol=1e-6, atol=1e-12)
    blowing = p_b > 1.3 * model.p_atm_pa
    assert blowing.sum() > 10 and p_b[blowing].min() < 0.5 * p_b[0]
    np.testing.assert_allclose(Y[blowing, 8], T0 * (p_b[blowing] / p_b[0]) ** ((k - 1) / k),
                               rtol=1e-6)


# The model as it was before the rod, energy balance and solver options (main at 286c700), at
# 100 Hz: x (mm) and p_r (kPa abs) at samples 150, 450, 750, 1050, 1800, 3599, peak speeds (m/s).
# Recorded from LSODA, whose bytes then matched that model's sha256 fingerprints; held to
# tolerances far above any machine's last bits (BLAS kernel, solver) and far below a change of
# the model: 0.05 mm, 50 Pa, 1 mm/s (the two solvers differ by <= 0.016 mm, 5 Pa, 0.53 mm/s).
BEFORE_ISSUE_15 = {
    ("emulated", "cyclic-atmosphere"): ([350.0, 0.0, 350.0, 0.0, 0.0, 0.0], None,
                                        0.3388, -0.29998),
    ("emulated", "cyclic-reservoir"): ([350.0, 0.0, 350.0, 17.2619, 41.1487, 89.9005],
                                       [183.554, 261.707, 344.709, 418.352, 569.922, 588.712],
                                       0.3388, -0.29998),
    ("paper-figures", "cyclic-atmosphere"): ([350.0, 0.0, 350.0, 0.0, 0.0, 0.0], None,
                                             0.40333, -0.40333),
    ("paper-figures", "cyclic-reservoir"): ([350.0, 0.0, 350.0, 0.0, 0.0, 104.8225],
                                            [183.554, 264.677, 344.709, 423.664, 578.401, 601.325],
                                            0.40333, -0.40333),
}


@pytest.mark.parametrize("solver", ["dopri5", "lsoda"])
@pytest.mark.parametrize("key", sorted(BEFORE_ISSUE_15))
def test_with_the_new_options_off_the_results_are_the_old_ones(params, key, solver):
    set_name, scenario = key
    model = model_params(params, set_name).replace(rod_diameter_m=0.0, energy_balance=False,
                                                  solver=solver)
    run = simulate(model, scenario_specs(params, scenario)[0], sample_rate_hz=100)
    x_mm, p_r_kpa, v_max, v_min = BEFORE_ISSUE_15[key]
    idx = [150, 450, 750, 1050, 1800, 3599]
    np.testing.assert_allclose(run.x_m[idx] * 1e3, x_mm, rtol=0, atol=0.05)
    if p_r_kpa is None:
        assert np.isnan(run.p_r_pa).all()
    else:
        np.testing.assert_allclose(run.p_r_pa[idx] / 1e3, p_r_kpa, rtol=0, atol=0.05)
    assert run.v_m_s.max() == pytest.approx(v_max, abs=1e-3)
    assert run.v_m_s.min() == pytest.approx(v_min, abs=1e-3)
