"""The compiled simulator (solver dopri5, numba) against its pure-Python reference
(dopri5-python: the same kernel uncompiled) and against the LSODA path (issue 18 part 1)."""
import dataclasses

import numpy as np
import pytest

from pipeline.errors import ParamsError
from pipeline.model.params import model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.model.simulate import simulate

FIELDS = ("x_m", "v_m_s", "p_a_pa", "p_b_pa", "p_r_pa", "m_a_kg", "m_b_kg", "m_r_kg",
          "m_supplied_kg", "m_vented_kg")


def _specs(params):
    """Every scenario: the cyclic ones cut to 12 s (four strokes, the reservoir past half the
    supply), every third run of the step sweep."""
    out = []
    for name in ("cyclic-atmosphere", "cyclic-reservoir"):
        out.append(dataclasses.replace(scenario_specs(params, name)[0], t_end_s=12.0))
    out += scenario_specs(params, "step-sweep")[::3]
    return out


def _max_rel(a, b, field):
    xa, xb = getattr(a, field), getattr(b, field)
    if np.isnan(xb).all():
        assert np.isnan(xa).all()
        return 0.0
    return float(np.max(np.abs(xa - xb)) / max(np.max(np.abs(xb)), 1e-300))


@pytest.mark.parametrize("set_name", ["table1", "paper-figures", "emulated", "emulated-stickslip"])
def test_compiled_equals_the_pure_python_reference(params, set_name):
    model = model_params(params, set_name)
    for spec in _specs(params):
        fast = simulate(model.replace(solver="dopri5"), spec, sample_rate_hz=100)
        ref = simulate(model.replace(solver="dopri5-python"), spec, sample_rate_hz=100)
        assert fast.stats == {**ref.stats, "solver": "dopri5"}, spec.run_id
        np.testing.assert_array_equal(fast.stuck, ref.stuck)
        for field in FIELDS:
            assert _max_rel(fast, ref, field) <= 1e-9, (spec.run_id, field)


def test_stick_slip_run_compiled_equals_reference_and_sticks(params):
    """The full 36 s capture run of emulated-stickslip: every stick and slip event the same."""
    model = model_params(params, "emulated-stickslip")
    spec = scenario_specs(params, "cyclic-reservoir")[0]
    fast = simulate(model.replace(solver="dopri5"), spec, sample_rate_hz=100)
    ref = simulate(model.replace(solver="dopri5-python"), spec, sample_rate_hz=100)
    assert fast.stats["events"] == ref.stats["events"] > 20
    assert fast.stuck.any()
    for field in FIELDS:
        assert _max_rel(fast, ref, field) <= 1e-9, field


@pytest.mark.parametrize("set_name", ["paper-figures", "emulated-stickslip"])
@pytest.mark.parametrize("scenario", ["cyclic-atmosphere", "cyclic-reservoir"])
def test_dopri5_agrees_with_lsoda_within_the_tolerance(params, set_name, scenario):
    """A different integrator at the same tolerances: positions within 0.05 mm (the rig's
    potentiometer noise is 0.2 mm rms), reservoir within 50 Pa, air mass kept to round-off.
    Stick-slip is sensitive to when each stick ends (0.095 mm, 7 mm/s measured): 0.2 mm."""
    dx_max, dv_max = (2e-4, 2e-2) if set_name == "emulated-stickslip" else (5e-5, 2e-3)
    model = model_params(params, set_name)
    spec = scenario_specs(params, scenario)[0]
    rk = simulate(model.replace(solver="dopri5"), spec, sample_rate_hz=200)
    ls = simulate(model, spec, sample_rate_hz=200)
    assert rk.stats["events"] == ls.stats["events"]
    assert np.max(np.abs(rk.x_m - ls.x_m)) < dx_max
    assert np.max(np.abs(rk.v_m_s - ls.v_m_s)) < dv_max
    if scenario == "cyclic-reservoir":
        assert np.max(np.abs(rk.p_r_pa - ls.p_r_pa)) < 50.0
    assert rk.mass_balance_error() < 1e-12


def test_energy_balance_compiled_equals_reference_and_is_near_lsoda(params):
    model = model_params(params, "emulated-structural")
    spec = dataclasses.replace(scenario_specs(params, "cyclic-reservoir")[0], t_end_s=7.0)
    fast = simulate(model.replace(solver="dopri5"), spec, sample_rate_hz=100)
    ref = simulate(model.replace(solver="dopri5-python"), spec, sample_rate_hz=100)
    assert fast.stats["solver"] == "dopri5" and fast.stats["steps"] == ref.stats["steps"]
    for field in FIELDS + ("T_a_K", "T_b_K", "T_r_K"):
        assert _max_rel(fast, ref, field) <= 1e-9, field
    for key in ("h_supplied", "h_vented", "work_piston", "heat_in"):
        np.testing.assert_allclose(fast.energy_J[key], ref.energy_J[key], rtol=1e-9, atol=1e-12)
    assert fast.energy_balance_error() < 1e-4 and fast.mass_balance_error() < 1e-12
    ls = simulate(model, spec, sample_rate_hz=100)
    assert np.max(np.abs(fast.x_m - ls.x_m)) < 5e-5
    assert np.max(np.abs(fast.p_r_pa - ls.p_r_pa)) < 50.0
    assert np.max(np.abs(fast.T_r_K - ls.T_r_K)) < 0.2


def test_unknown_solver_fails(params):
    with pytest.raises(ParamsError, match="solver"):
        model_params(params).replace(solver="euler")
