"""The paper's model (eq. 1-9) integrated piece by piece between command edges.

State y = [x_m, v_m_s, m_a_kg, m_b_kg, m_r_kg, m_supplied_kg, m_vented_kg] (+ [p_a_pa, p_b_pa]
when polytropic_n != 1; + [T_a_K, T_b_K, T_r_K] and four energy accumulators, J, with
energy_balance). `model.solver` picks the integrator: the Dormand-Prince kernel (rk_kernel.py,
compiled with numba: the default, the same bytes on every x86-64 machine; or uncompiled) or
LSODA pieces (integrate.py; its last bits follow the BLAS kernel; docs/model.md). Chamber pressures follow from the masses, p = m R T / V (eq. 4): for an
isothermal chamber this is eq. 5 integrated exactly, and it makes the air mass balance
(supplied = chambers + reservoir + vented) hold to round-off, since every flow enters two states
with opposite signs and Runge-Kutta steps keep linear invariants.

The piston follows the force balance of eq. 6, M x'' + B x' = p_a A_a - p_b A_b (+ friction when
enabled), A_a = A and A_b = A - pi/4 d_rod^2 (= A with a through rod, rod_diameter_m = 0). Eqs. 7-8 as printed differentiate the right-hand side only (x'' against pressure
*derivatives*), which is dimensionally inconsistent (N/s on one side, N on the other); we
integrate eq. 6 itself, as the paper's own Fig. 1 block diagram does.

End stops are hard and inelastic: the piston stops at x = 0 and x = stroke and stays there while
the pressure force pushes it into the stop. With static friction the piston sticks when its
velocity reaches zero and the pressure force stays below breakaway. Each mode change is an event
located within the step, so no stiff contact spring or smoothed friction is needed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pipeline.errors import ModelError
from pipeline.model.compiled import kernel, pack
from pipeline.model.integrate import PieceResult, integrate_piece
from pipeline.model.params import ModelParams
from pipeline.model.physics import OrificeFlow
from pipeline.model.scenarios import RunSpec
from pipeline.schema import NS_PER_S

# piston modes: sliding forward / backward (friction direction fixed within the mode, so the
# right-hand side stays smooth and v = 0 is an event), resting at an end stop, stuck mid-stroke
FREE_POS, FREE_NEG, STOP_LO, STOP_HI, STUCK = "free+", "free-", "stop_lo", "stop_hi", "stuck"
MOVING = (FREE_POS, FREE_NEG)
IX, IV, IMA, IMB, IMR, ISUP, IVENT, IPA, IPB = range(9)
# energy balance (energy_balance: true): temperatures, then energy accumulators (J): enthalpy in
# from the supply, enthalpy out to the atmosphere, work done by the air on the piston, wall heat in
ITA, ITB, ITR, IHSUP, IHVENT, IWORK, IHEAT = range(7, 14)


@dataclass(frozen=True)
class SimResult:
    """A simulated run sampled at the spec's sample rate. Pressures absolute, Pa."""

    spec: RunSpec
    model: ModelParams
    t_s: np.ndarray
    x_m: np.ndarray
    v_m_s: np.ndarray
    p_a_pa: np.ndarray
    p_b_pa: np.ndarray
    p_r_pa: np.ndarray
    p_s_pa: np.ndarray
    valve: np.ndarray
    stuck: np.ndarray
    m_a_kg: np.ndarray
    m_b_kg: np.ndarray
    m_r_kg: np.ndarray
    m_supplied_kg: np.ndarray
    m_vented_kg: np.ndarray
    stats: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    # energy_balance only (else None): temperatures, K, and the energy accumulators, J
    T_a_K: np.ndarray | None = None
    T_b_K: np.ndarray | None = None
    T_r_K: np.ndarray | None = None
    energy_J: dict | None = None

    def log_columns(self, start_ns: int) -> dict[str, np.ndarray]:
        """The rig-log columns (t_ns since the epoch from `start_ns`, SI, absolute)."""
        return {"t_ns": start_ns + np.round(self.t_s * NS_PER_S).astype(np.int64), "x_m": self.x_m,
                "p_a_pa": self.p_a_pa, "p_b_pa": self.p_b_pa, "p_r_pa": self.p_r_pa,
                "p_s_pa": self.p_s_pa, "valve": self.valve}

    def energy_balance_error(self) -> float:
        """max |U - U0 - (H_supplied - H_vented - W_piston + Q_wall)| / H_supplied total.

        energy_balance runs only: U = c_v (m_a T_a + m_b T_b + m_r T_r) the air's internal energy.
        """
        if self.energy_J is None:
            raise ModelError("energy_balance_error needs a run with energy_balance: true")
        m = self.model
        cv = m.R_J_kgK / (m.k - 1.0)
        U = cv * (self.m_a_kg * self.T_a_K + self.m_b_kg * self.T_b_K + self.m_r_kg * self.T_r_K)
        e = self.energy_J
        residual = (U - U[0]) - (e["h_supplied"] - e["h_vented"] - e["work_piston"] + e["heat_in"])
        return float(np.max(np.abs(residual)) / max(abs(e["h_supplied"][-1]), 1e-30))

    def mass_balance_error(self) -> float:
        """max |supplied - (chambers + reservoir + vented - initial)| / supplied total."""
        held = self.m_a_kg + self.m_b_kg + self.m_r_kg + self.m_vented_kg
        residual = (held - held[0]) - (self.m_supplied_kg - self.m_supplied_kg[0])
        scale = max(abs(self.m_supplied_kg[-1] - self.m_supplied_kg[0]), 1e-30)
        return float(np.max(np.abs(residual)) / scale)


class Dynamics:
    """Right-hand sides of the model for one parameter set and run (pure scalar maths)."""

    def __init__(self, model: ModelParams, spec: RunSpec, *, regularized: bool = True):
        self.model = model
        self.spec = spec
        self.p_s = model.supply_abs_pa(spec.supply_gauge_pa)
        self.p_atm = model.p_atm_pa
        self.RT = model.R_J_kgK * model.T_K
        self.Vr = model.reservoir_volume_m3
        ratio = model.orifice_linear_ratio if regularized else 1.0
        # Table 1's A_v is the "surface expiration": the exhaust path. The supply path defaults
        # to the same area (one valve type) unless supply_Av_m2 says otherwise.
        self.valve_flow = OrificeFlow(model.Cf, model.supply_area_m2, model.R_J_kgK, model.T_K,
                                      model.k, model.Cr, ratio)
        self.exhaust_flow = {c: OrificeFlow(model.Cf, model.exhaust_area_m2(c), model.R_J_kgK,
                                            model.T_K, model.k, model.Cr, ratio) for c in "ab"}
        self.polytropic = model.polytropic_n != 1.0
        self.energy = model.energy_balance
        self.n_states = 14 if self.energy else (9 if self.polytropic else 7)
        self.A_b = model.area_b_m2
        # p_b A_b = beta p_b A: beta = 1.0 exactly with a through rod, so the force is computed
        # with the same floating-point operations as before the rod existed
        self.beta = self.A_b / model.A_m2
        self._kernel_params: list[float] | None = None

    def initial_state(self) -> list[float]:
        m = self.model
        Va, Vb = m.dead_volume_a_m3, self.A_b * m.stroke_m + m.dead_volume_b_m3
        p_r0 = self.p_atm + self.spec.reservoir_initial_gauge_pa
        y = [0.0, 0.0, self.p_atm * Va / self.RT, self.p_s * Vb / self.RT,
             p_r0 * self.Vr / self.RT, 0.0, 0.0]
        if self.polytropic:
            y += [self.p_atm, self.p_s]
        if self.energy:
            y += [m.T_K, m.T_K, m.T_K, 0.0, 0.0, 0.0, 0.0]
        return y

    @property
    def kernel_params(self) -> list[float]:
        """The kernel's parameter array (compiled.pack) as Python floats, for the Python-side
        calls of the kernel's equations (LSODA's right-hand side, pressures, forces)."""
        if self._kernel_params is None:
            self._kernel_params = pack(self).tolist()
        return self._kernel_params

    def pressures(self, y):
        """(p_a, p_b, p_r) in Pa abs from a state vector or an (n, states) array of them: the
        kernel's `outputs` (eq. 4, p = m R T / V; the chamber states when polytropic)."""
        y = np.asarray(y, dtype=float)
        rows = np.ascontiguousarray(y.reshape(-1, y.shape[-1]))
        out = [np.empty(rows.shape[0]) for _ in range(3)]
        kernel(False).outputs(rows, np.asarray(self.kernel_params), *out)
        shape = y.shape[:-1]
        return tuple(o.reshape(shape) if shape else float(o[0]) for o in out)

    def pressure_force(self, y):
        """p_a A - p_b A_b in N, for a state vector or an array of them."""
        p_a, p_b, _ = self.pressures(y)
        return (p_a - self.beta * p_b) * self.model.A_m2

    def rhs_factory(self, valve: int, mode: str):
        """Return f(t, y) -> dy/dt for valve state `valve` (1: A supplied) and piston `mode`.

        The kernel's right-hand side (rk_kernel.rhs, with rhs_energy for energy_balance: the
        one home of the model's equations), run as plain Python on Python floats for LSODA."""
        rhs_kernel = kernel(False).rhs
        P = self.kernel_params
        code = _MODE_CODES[mode]
        n = self.n_states

        def rhs(t, y):
            dy = [0.0] * n
            rhs_kernel(y.tolist(), valve, code, P, dy)
            return dy

        return rhs

    def next_chunk(self, mode: str):
        """How long the next integration chunk of `mode` should be (None: double the last).

        Sliding: just past the predicted impact. At an end stop the only event, leaving it,
        comes within the first tenths of a second after an edge or not at all: the rest of the
        piece in one chunk. Stuck: breakaway may come at any time, so chunks double.
        """
        if mode in MOVING:
            return self.impact_horizon
        if mode in (STOP_LO, STOP_HI):
            return lambda y: float("inf")
        return None

    def impact_horizon(self, y) -> float | None:
        """A chunk length that just covers the coming end-stop impact of a sliding piston.

        From the current position and velocity (the piston moves at a nearly constant speed
        once under way); None while it is still too slow to tell.
        """
        x, v = float(y[IX]), float(y[IV])
        if abs(v) < 0.05:
            return None
        distance = (self.model.stroke_m - x) if v > 0 else x
        return min(1.0, 1.1 * distance / abs(v) + 0.02)

    def events(self, mode: str):
        """Event functions for `mode`: (name, g, direction), g vectorized over state rows."""
        m = self.model
        L = m.stroke_m
        if mode in MOVING:
            ev = [("hit_lo", lambda Y: Y[:, IX], -1), ("hit_hi", lambda Y: Y[:, IX] - L, +1)]
            if m.friction:
                ev.append(("v_zero", lambda Y: Y[:, IV], -1 if mode == FREE_POS else +1))
            return ev
        fs_e, fs_r = m.static_extend_n, m.static_retract_n
        force = self.pressure_force
        if mode == STOP_LO:
            return [("leave", lambda Y: force(Y) - fs_e, +1)]
        if mode == STOP_HI:
            return [("leave", lambda Y: force(Y) + fs_r, -1)]
        return [("break_e", lambda Y: force(Y) - fs_e, +1),  # STUCK
                ("break_r", lambda Y: force(Y) + fs_r, -1)]

    def next_mode(self, event: str, y) -> tuple[str, list[float]]:
        """Mode after `event` and the state with the impact or sticking applied."""
        y = np.array(y, dtype=float)
        m = self.model
        if event == "hit_lo":
            y[IX], y[IV] = 0.0, 0.0
            return STOP_LO, y
        if event == "hit_hi":
            y[IX], y[IV] = m.stroke_m, 0.0
            return STOP_HI, y
        y[IV] = 0.0
        if event in ("leave", "break_e", "break_r"):
            # the event is the pressure force crossing breakaway: the direction is known
            return (FREE_POS if event == "break_e" or (event == "leave" and y[IX] < m.stroke_m / 2)
                    else FREE_NEG), y
        return self._rest_or_slide(y), y

    def _rest_or_slide(self, y) -> str:
        """Mode of a piston with v = 0 at y[IX], from the pressure force and static friction."""
        m = self.model
        fp = self.pressure_force(y)
        if y[IX] <= 0.0 and fp <= m.static_extend_n:
            return STOP_LO
        if y[IX] >= m.stroke_m and fp >= -m.static_retract_n:
            return STOP_HI
        if fp > m.static_extend_n:
            return FREE_POS
        if fp < -m.static_retract_n:
            return FREE_NEG
        # |fp| within breakaway: stuck with friction; frictionless, fp = 0 exactly: either way
        return STUCK if m.friction else (FREE_POS if fp >= 0 else FREE_NEG)

    def start_mode(self, y, valve: int) -> str:
        """Mode at the start of a piece (t = 0 or a command edge) for state y."""
        if y[IV] > 0.0:
            return FREE_POS
        if y[IV] < 0.0:
            return FREE_NEG
        return self._rest_or_slide(y)


def simulate(model: ModelParams, spec: RunSpec, *, sample_rate_hz: float | None = None,
             regularized: bool = True, max_events: int = 10000) -> SimResult:
    """Simulate one run; return it sampled at `sample_rate_hz` (default: the spec's).

    Integrates piece by piece between command edges (shifted by valve_delay_s), with events for
    end stops and, with friction, sticking. Deterministic: no randomness, fixed tolerances.
    Raises ModelError if the integration fails.
    """
    dyn = Dynamics(model, spec, regularized=regularized)
    solver = model.solver
    rk, P = kernel(solver == "dopri5"), pack(dyn)
    atol = _atol(model, dyn)
    t_out, t_stop = output_grid(spec.t_end_s, float(sample_rate_hz or spec.sample_rate_hz))
    n = t_out.size
    edges = [(t + model.valve_delay_s, u) for t, u in spec.command_edges()]
    # time boundaries of pieces with a constant valve state
    bounds = [0.0] + [t for t, _ in edges if t < spec.t_end_s] + [t_stop]
    states = [0] + [u for t, u in edges if t < spec.t_end_s]
    y = np.array(dyn.initial_state())
    mode = dyn.start_mode(y, 0)
    y_out = np.empty((n, dyn.n_states))
    stuck_out = np.zeros(n, dtype=bool)
    mode_out = []
    stats = {"steps": 0, "rhs_calls": 0, "events": 0, "solver": solver}
    k_out = 0
    for i, valve in enumerate(states):
        t0, t1 = bounds[i], bounds[i + 1]
        if i > 0:
            mode = dyn.start_mode(y, valve)
        t = t0
        while True:
            k_end = int(np.searchsorted(t_out, t1, side="left" if i < len(states) - 1 else "right"))
            if solver == "lsoda":
                res = integrate_piece(dyn.rhs_factory(valve, mode), t, t1, y, dyn.events(mode),
                                      t_out[k_out:k_end], rtol=model.rtol, atol=atol,
                                      max_step=model.max_step_s, first_chunk_s=model.first_chunk_s,
                                      check_dt_s=model.event_check_dt_s,
                                      next_chunk=dyn.next_chunk(mode))
            else:  # writes its samples straight into y_out
                res = _rk_piece(rk, P, valve, mode, t, t1, y, t_out, k_out, k_end, y_out, atol,
                                model, spec.run_id)
            stats["steps"] += res.steps
            stats["rhs_calls"] += res.rhs_calls
            if res.n_out and res.y_out is not None:
                y_out[k_out:k_out + res.n_out] = res.y_out
            stuck_out[k_out:k_out + res.n_out] = mode == STUCK
            mode_out.append((t, mode))
            k_out += res.n_out
            t, y = res.t_end, res.y_end
            if res.event is None:
                break
            stats["events"] += 1
            if stats["events"] > max_events:
                raise ModelError(f"{spec.run_id}: more than {max_events} mode changes; "
                                 f"the piston chatters (check friction parameters)")
            mode, y = dyn.next_mode(res.event, y)
    if k_out != n:
        raise ModelError(f"{spec.run_id}: integration produced {k_out} of {n} samples")
    x = y_out[:, IX]
    energy = {}
    if dyn.energy:
        energy = {"T_a_K": y_out[:, ITA], "T_b_K": y_out[:, ITB], "T_r_K": y_out[:, ITR],
                  "energy_J": {"h_supplied": y_out[:, IHSUP], "h_vented": y_out[:, IHVENT],
                               "work_piston": y_out[:, IWORK], "heat_in": y_out[:, IHEAT]}}
    # the kernel's own pressures, in one loop (compiled unless the solver is Python)
    p_a, p_b, p_r = np.empty(n), np.empty(n), np.empty(n)
    rk.outputs(y_out, P, p_a, p_b, p_r)
    if spec.exhaust != "reservoir":
        p_r[:] = np.nan
    valve_out = np.zeros(n, dtype=np.int8)
    for t_edge, u in spec.command_edges():  # the logged command, not the delayed valve
        valve_out[t_out >= t_edge] = u
    return SimResult(
        spec=spec, model=model, t_s=t_out, x_m=x, v_m_s=y_out[:, IV], p_a_pa=p_a, p_b_pa=p_b,
        p_r_pa=p_r, p_s_pa=np.full(n, dyn.p_s), valve=valve_out, stuck=stuck_out,
        m_a_kg=y_out[:, IMA], m_b_kg=y_out[:, IMB], m_r_kg=y_out[:, IMR],
        m_supplied_kg=y_out[:, ISUP], m_vented_kg=y_out[:, IVENT], stats=stats,
        meta=run_metadata(model, spec, dyn.p_s), **energy)


# a sample this close past t_end (in sample intervals) is kept: a log's stamps rounded to the ns
# put its last sample up to 0.5 ns (2.5e-6 intervals at 5 kHz) before k / fs
GRID_TOLERANCE_SAMPLES = 1e-3


def output_grid(t_end_s: float, fs_hz: float) -> tuple[np.ndarray, float]:
    """The sample times k / fs_hz, k = 0 .. n-1, of a run of t_end_s, and the time to integrate to.

    n counts the samples up to t_end_s, a sample within GRID_TOLERANCE_SAMPLES of an interval
    past t_end_s included: a duration read from a log (t_end_s = its last stamp, rounded to the
    ns) and a rate a few ulps off (as a median interval gives) yield the log's own count. The
    integration then runs to t_stop = max(t_end_s, last sample time), so every sample of the
    grid is produced.
    """
    if not (math.isfinite(fs_hz) and fs_hz > 0 and math.isfinite(t_end_s) and t_end_s >= 0):
        raise ModelError(f"output grid: sample rate {fs_hz!r} Hz and duration {t_end_s!r} s "
                         f"must be positive and finite")
    n = int(math.floor(t_end_s * fs_hz + GRID_TOLERANCE_SAMPLES)) + 1
    t_out = np.arange(n) / fs_hz
    return t_out, max(float(t_end_s), float(t_out[-1]))


_MODE_CODES = {FREE_POS: 0, FREE_NEG: 1, STOP_LO: 2, STOP_HI: 3, STUCK: 4}
_EVENT_NAMES = ("hit_lo", "hit_hi", "v_zero", "leave", "break_e", "break_r")
RK_FIRST_STEP_S = 1e-5  # first trial step of each piece (a command edge changes every flow)


def _rk_piece(rk, P, valve, mode, t0, t1, y0, t_out, k0, k_end, y_out, atol, model,
              run_id) -> PieceResult:
    """One piece by the Dormand-Prince kernel (rk_kernel.piece), as integrate_piece returns it,
    except that the samples t_out[k0:k_end] go straight into the rows of y_out (y_out=None)."""
    y_end = np.empty(y_out.shape[1])
    counts = np.zeros(2, dtype=np.int64)
    k, t_end, event, _ = rk.piece(float(t0), float(t1), np.asarray(y0, dtype=float), valve,
                                  _MODE_CODES[mode], P, atol, model.rtol, model.max_step_s,
                                  RK_FIRST_STEP_S, t_out, k0, k_end, y_out, y_end, counts)
    if k < 0:
        raise ModelError(f"{run_id}: Dormand-Prince step size underflow at t = {t_end:.6g} s "
                         f"(mode {mode})")
    name = _EVENT_NAMES[event] if event >= 0 else None
    return PieceResult(None, int(k - k0), float(t_end), y_end, name, int(counts[0]),
                       int(counts[1]))


def _atol(model: ModelParams, dyn: Dynamics) -> np.ndarray:
    m_scale = dyn.p_s * model.A_m2 * model.stroke_m / dyn.RT  # a chamber full at supply, kg
    # accumulators (supplied, vented) feed nothing back: loose tolerance, exact bookkeeping
    atol = [model.atol_x_m, model.atol_x_m * 10, m_scale * 1e-7, m_scale * 1e-7,
            m_scale * 1e-7, 1.0, 1.0]
    if dyn.polytropic:
        atol += [1.0, 1.0]
    if dyn.energy:
        # temperatures feed back (1e-4 K); the accumulators do not, but the energy balance check
        # reads them, so they are held to 1 mJ (a stroke moves some 100 J)
        atol += [1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3, 1e-3]
    return np.array(atol)


def run_metadata(model: ModelParams, spec: RunSpec, p_s_abs_pa: float) -> dict[str, str]:
    """Run metadata of the rig-log spec for a simulated run (values are strings)."""
    meta = {
        "rig_id": "sim",
        "run_id": spec.run_id,
        "experiment": spec.experiment,
        "exhaust": spec.exhaust,
        "supply_gauge_pa": f"{p_s_abs_pa - model.p_atm_pa:.6g}",
        "reservoir_volume_m3": f"{model.reservoir_volume_m3:.6g}",
        "stroke_m": f"{model.stroke_m:.6g}",
        "bore_m": f"{math.sqrt(4 * model.A_m2 / math.pi):.6g}",
        "p_atm_pa": f"{model.p_atm_pa:.6g}",
        "source": "sim",
        "model_parameter_set": model.name,
        "scenario": spec.scenario,
        "sample_rate_hz": f"{spec.sample_rate_hz:g}",
        "first_edge_s": f"{spec.t_first_edge_s:g}",
    }
    if spec.experiment == "cyclic":
        meta["period_s"] = f"{spec.period_s:g}"
    if spec.exhaust == "reservoir":
        meta["reservoir_initial_gauge_pa"] = f"{spec.reservoir_initial_gauge_pa:.6g}"
    meta.update(dict(spec.extra))
    return meta
