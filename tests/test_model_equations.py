"""One source of the model's equations (issue 28.4): the right-hand side LSODA integrates
(simulate.Dynamics.rhs_factory) and the compiled kernel's (rk_kernel.rhs, numba) agree to
1e-12 relative on random states of every parameter set in params.yaml, both exhausts, both
valve states and every piston mode. Since rhs_factory runs the kernel's own functions
uncompiled this holds by construction; a second, hand-written copy of the equations that
drifts from the kernel by one term fails here."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.model.compiled import kernel, pack
from pipeline.model.params import model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.model.simulate import FREE_NEG, FREE_POS, STOP_HI, STOP_LO, STUCK, Dynamics

MODES = {FREE_POS: 0, FREE_NEG: 1, STOP_LO: 2, STOP_HI: 3, STUCK: 4}   # rk_kernel.M_*
N_STATES = 60          # random states per (set, exhaust, regularization)
REL = 1e-12


def _random_state(dyn: Dynamics, rng: np.random.Generator) -> np.ndarray:
    """A state with the piston anywhere (a little past the stops too: event location goes
    there), velocity either way, chamber pressures from below ambient to above supply, the
    reservoir around its range; temperatures 250-380 K with energy_balance."""
    m = dyn.model
    L = m.stroke_m
    x = rng.uniform(-0.02 * L, 1.02 * L)
    xc = min(max(x, 0.0), L)
    v = rng.uniform(-1.5, 1.5)
    p_a, p_b = rng.uniform(0.5 * dyn.p_atm, 1.2 * dyn.p_s, 2)
    p_r = rng.uniform(0.9 * dyn.p_atm, 1.1 * dyn.p_s)
    if rng.uniform() < 0.15:      # on the branch edges: equal pressures, choked, linear segment
        p_a = dyn.p_s * rng.choice([1.0, m.Cr, 0.9995, 1.0 / 0.9995])
        p_b = dyn.p_atm * rng.choice([1.0, 1.0 / m.Cr, 1.0005])
    V_a, V_b = m.A_m2 * xc + m.dead_volume_a_m3, dyn.A_b * (L - xc) + m.dead_volume_b_m3
    T = rng.uniform(250.0, 380.0, 3) if dyn.energy else np.full(3, m.T_K)
    R = m.R_J_kgK
    y = [x, v, p_a * V_a / (R * T[0]), p_b * V_b / (R * T[1]), p_r * dyn.Vr / (R * T[2]),
         rng.uniform(0, 1e-3), rng.uniform(0, 1e-3)]
    if dyn.polytropic:
        y += [p_a, p_b]
    if dyn.energy:
        y += [*T, *rng.uniform(-50.0, 50.0, 4)]
    return np.array(y)


def _cases(params):
    specs = {name: scenario_specs(params, name)[0]
             for name in ("cyclic-atmosphere", "cyclic-reservoir")}
    for set_name in params["model"]["sets"]:
        model = model_params(params, set_name)
        for spec_name, spec in specs.items():
            for regularized in (True, False):
                yield set_name, spec_name, regularized, Dynamics(model, spec,
                                                                 regularized=regularized)
    # no shipped set is polytropic: the chamber-pressure states of polytropic_n != 1 too
    poly = model_params(params, "emulated").replace(polytropic_n=1.2)
    for spec_name, spec in specs.items():
        yield "emulated, polytropic_n 1.2", spec_name, True, Dynamics(poly, spec)


def test_every_parameter_set_is_sampled(params):
    cases = list(_cases(params))
    assert {c[0] for c in cases} >= set(params["model"]["sets"])
    assert any(c[3].energy for c in cases) and any(c[3].polytropic for c in cases)
    assert any(c[3].model.friction for c in cases)
    assert {c[3].spec.exhaust for c in cases} == {"atmosphere", "reservoir"}
    assert len(params["model"]["sets"]) >= 5


@pytest.mark.parametrize("valve", [0, 1])
def test_lsoda_rhs_equals_the_compiled_kernel_on_random_states(params, valve):
    rk = kernel(True)
    rng = np.random.default_rng(28 + valve)
    checked = 0
    for set_name, spec_name, regularized, dyn in _cases(params):
        P = pack(dyn)
        for mode, code in MODES.items():
            f = dyn.rhs_factory(valve, mode)
            ys = [_random_state(dyn, rng) for _ in range(N_STATES // len(MODES))]
            py = np.array([f(0.0, y) for y in ys])
            comp = np.empty_like(py)
            for i, y in enumerate(ys):
                rk.rhs(y, valve, code, P, comp[i])
            scale = np.max(np.abs(comp), axis=0)          # per component, over the states
            err = np.abs(py - comp)
            bad = err > REL * np.maximum(np.abs(comp), np.abs(py)) + REL * scale
            assert not bad.any(), (
                f"{set_name} {spec_name} regularized={regularized} valve={valve} mode={mode}: "
                f"components {sorted(set(np.nonzero(bad)[1].tolist()))} differ, worst "
                f"{float(np.max(err / np.maximum(np.abs(comp), 1e-300))):.3g} relative")
            checked += len(ys)
    assert checked >= (5 * 2 * 2 + 2) * len(MODES) * (N_STATES // len(MODES))


# rk_kernel's event ids -> the names simulate.Dynamics.events gives them
EVENT_NAMES = {0: "hit_lo", 1: "hit_hi", 2: "v_zero", 3: "leave", 4: "break_e", 5: "break_r"}


def test_lsoda_events_equal_the_compiled_kernel_events_on_random_states(params):
    """The event functions exist twice: vectorized over state rows for LSODA
    (Dynamics.events) and scalar in the compiled kernel (rk_kernel.events). Same names, same
    directions and the same values (1e-12 relative) on random states of every set and mode, so
    an edit to one (a breakaway threshold, a stop position, a direction) that is not made in the
    other fails here."""
    rk = kernel(True)
    rng = np.random.default_rng(2804)
    checked = 0
    for set_name, spec_name, regularized, dyn in _cases(params):
        P = pack(dyn)
        for mode, code in MODES.items():
            ys = np.array([_random_state(dyn, rng) for _ in range(8)])
            lsoda = dyn.events(mode)
            g = np.empty(4)
            ids = np.empty(4, dtype=np.int64)
            dirs = np.empty(4, dtype=np.int64)
            where = f"{set_name} {spec_name} regularized={regularized} mode={mode}"
            for y in ys:
                n = rk.events(y, code, P, g, ids, dirs)
                assert [EVENT_NAMES[int(i)] for i in ids[:n]] == [e[0] for e in lsoda], where
                assert [int(d) for d in dirs[:n]] == [e[2] for e in lsoda], where
                py = np.array([float(np.asarray(e[1](y[None, :])).ravel()[0]) for e in lsoda])
                scale = max(1.0, float(np.max(np.abs(g[:n]))))
                assert np.allclose(py, g[:n], rtol=REL, atol=REL * scale), (where, py, g[:n])
                checked += 1
    assert checked >= (5 * 2 * 2 + 2) * len(MODES) * 8
