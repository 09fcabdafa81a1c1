"""The simulator's hot loop as plain scalar code: right-hand side, events and an explicit
Dormand-Prince 5(4) integrator with dense output and event location, for one piece of constant
valve state and piston mode.

This file is the one home of the model's equations (eq. 1 `orifice`, eq. 4 `pressures` and
`outputs`, the mass and force balances `rhs`, the energy balance `rhs_energy`): every solver
runs them. dopri5 runs them compiled, dopri5-python and LSODA (simulate.Dynamics.rhs_factory)
uncompiled, and physics.OrificeFlow.flow calls `orifice`.

Written in the subset of Python that numba compiles. `pipeline.model.compiled` loads this file
twice: once as it is (pure Python, the reference) and once with every function passed through
`numba.njit(cache=True)`. Both run the same operations in the same order, so they agree to
round-off (tests/test_model_compiled.py). The parameters travel in one float array `P` (indices
below, filled by `compiled.pack`), the state in a float array laid out as in simulate.py.

Why an explicit method suffices: the stiffest part of the model is a small chamber relaxing
towards the pressure it is connected to through the regularized orifice (linear above
p_d/p_u = 0.999). Its rate is R T g / V with g the linear segment's conductance: about 1.7e3 1/s
for a 30 cm3 dead volume and the 6e-6 m2 supply path, so Dormand-Prince is stable with steps
below about 2 ms: mildly stiff, and cheap once compiled.
"""
import math

import numpy as np

try:  # the compiled copy is executed with `_AIRCAP_JIT` set (pipeline.model.compiled)
    JIT = _AIRCAP_JIT  # noqa: F821
except NameError:
    def JIT(f):
        return f

# indices into P
P_A, P_AB, P_BETA, P_M, P_B, P_L, P_VDA, P_VDB, P_RT, P_VR, P_PS, P_PATM, P_CRACK = range(13)
P_TO_RES, P_POLY, P_NPOLY, P_CV, P_SV, P_CEA, P_SEA, P_CEB, P_SEB = range(13, 22)
P_CR, P_RL, P_E1, P_E2, P_GLIN, P_FRIC, P_FCE, P_FCR, P_FSE, P_FSR, P_VS = range(22, 33)
# energy balance (rhs_energy has the equations)
P_ENERGY, P_R, P_T0, P_CVH, P_CPH, P_HC, P_HR = range(33, 40)
N_P = 40
# piston modes (simulate.py names them free+, free-, stop_lo, stop_hi, stuck)
M_FREE_POS, M_FREE_NEG, M_STOP_LO, M_STOP_HI, M_STUCK = range(5)
# events
E_NONE, E_HIT_LO, E_HIT_HI, E_V_ZERO, E_LEAVE, E_BREAK_E, E_BREAK_R = -1, 0, 1, 2, 3, 4, 5

# Dormand-Prince 5(4): Butcher tableau, error weights, dense-output polynomial (as scipy's RK45)
RK_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0])
RK_A = np.array([
    [0.0, 0.0, 0.0, 0.0, 0.0],
    [1 / 5, 0.0, 0.0, 0.0, 0.0],
    [3 / 40, 9 / 40, 0.0, 0.0, 0.0],
    [44 / 45, -56 / 15, 32 / 9, 0.0, 0.0],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0.0],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656]])
RK_B = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84])
RK_E = np.array([-71 / 57600, 0.0, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40])
RK_P = np.array([
    [1.0, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
    [0.0, 0.0, 0.0, 0.0],
    [0.0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799],
    [0.0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
    [0.0, 127303824393 / 49829197408, -318862633887 / 49829197408,
     701980252875 / 199316789632],
    [0.0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
    [0.0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423]])


@JIT
def orifice(c_choked, c_sub, p_u, p_d, Cr, rl, e1, e2, g_lin):
    """Eq. 1 with the linear segment above rl, from p_u to p_d (p_u >= p_d), kg/s."""
    r = p_d / p_u
    if r <= Cr:
        return c_choked * p_u
    if r <= rl:
        re1 = r ** e1
        return c_sub * p_u * math.sqrt(1.0 - re1) * (r / re1)  # r^e2 = r / r^e1: e1 + e2 = 1
    return c_sub * p_u * g_lin * (1.0 - r)


@JIT
def pressures(y, P):
    """(p_a, p_b, p_r), Pa abs, of state y."""
    x = y[0]
    L = P[P_L]
    xc = 0.0 if x < 0.0 else (L if x > L else x)
    if P[P_ENERGY] != 0.0:
        R = P[P_R]
        return (y[2] * (R * y[7]) / (P[P_A] * xc + P[P_VDA]),
                y[3] * (R * y[8]) / (P[P_AB] * (L - xc) + P[P_VDB]),
                y[4] * (R * y[9]) / P[P_VR])
    if P[P_POLY] != 0.0:
        p_a, p_b = y[7], y[8]
    else:
        p_a = y[2] * P[P_RT] / (P[P_A] * xc + P[P_VDA])
        p_b = y[3] * P[P_RT] / (P[P_AB] * (L - xc) + P[P_VDB])
    return p_a, p_b, y[4] * P[P_RT] / P[P_VR]


@JIT
def orifice_t(c_choked, c_sub, p_u, p_d, T_u, P):
    """Eq. 1 from p_u at temperature T_u to p_d, 0 unless p_u > p_d (energy balance)."""
    if p_u <= p_d:
        return 0.0
    q = orifice(c_choked, c_sub, p_u, p_d, P[P_CR], P[P_RL], P[P_E1], P[P_E2], P[P_GLIN])
    return q * math.sqrt(P[P_T0] / T_u)


@JIT
def rhs_energy(y, valve, mode, P, dy):
    """dy/dt with the chambers' and the reservoir's energy balance (energy_balance: true).

    Each control volume (chamber a, chamber b, reservoir) has mass m and temperature T, ideal
    gas p = m R T / V, no kinetic energy of the air, a wall at T_K with conductance h (W/K):
        dm/dt = sum(q_in) - sum(q_out)
        m c_v dT/dt = sum(q_in (c_p T_in - c_v T)) - sum(q_out) R T - p dV/dt + h (T_K - T)
    which is dU/dt = sum(q_in c_p T_in) - sum(q_out) c_p T - p dV/dt + Q for U = m c_v T.
    Inflow arrives at its source's temperature (supply and atmosphere at T_K, the reservoir's
    inflow at the exhausting chamber's temperature); outflow leaves at the volume's own
    temperature. Eq. 1's mass flow uses the upstream temperature: its coefficients scale
    with sqrt(T_K / T_u) (orifice_t). The reservoir keeps its state when not connected.
    """
    A, Ab, beta, M, B, L = P[P_A], P[P_AB], P[P_BETA], P[P_M], P[P_B], P[P_L]
    R, T0, p_s, p_atm, crack = P[P_R], P[P_T0], P[P_PS], P[P_PATM], P[P_CRACK]
    cv, cp, h_c, h_r = P[P_CVH], P[P_CPH], P[P_HC], P[P_HR]
    to_reservoir = P[P_TO_RES] != 0.0
    moving = mode == M_FREE_POS or mode == M_FREE_NEG
    m_a, m_b, m_r, T_a, T_b, T_r = y[2], y[3], y[4], y[7], y[8], y[9]
    p_a, p_b, p_r = pressures(y, P)
    v = y[1]
    dx = v if moving else 0.0
    dVa, dVb = A * dx, -Ab * dx
    if valve:
        p_sc, T_sc, p_ec, T_ec = p_a, T_a, p_b, T_b
        ce, se = P[P_CEB], P[P_SEB]
    else:
        p_sc, T_sc, p_ec, T_ec = p_b, T_b, p_a, T_a
        ce, se = P[P_CEA], P[P_SEA]
    q_in_s = orifice_t(P[P_CV], P[P_SV], p_s, p_sc, T0, P)
    q_out_s = orifice_t(P[P_CV], P[P_SV], p_sc, p_s, T_sc, P)
    q_res = 0.0
    q_vent_out = 0.0
    q_vent_in = 0.0
    if to_reservoir:
        q_res = orifice_t(ce, se, p_ec, p_r + crack, T_ec, P)
    else:
        q_vent_out = orifice_t(ce, se, p_ec, p_atm, T_ec, P)
        q_vent_in = orifice_t(ce, se, p_atm, p_ec, T0, P)
    Q_s = h_c * (T0 - T_sc)
    Q_e = h_c * (T0 - T_ec)
    if valve:
        dV_s, dV_e, m_sc, m_ec = dVa, dVb, m_a, m_b
    else:
        dV_s, dV_e, m_sc, m_ec = dVb, dVa, m_b, m_a
    dm_s = q_in_s - q_out_s
    dT_s = (q_in_s * (cp * T0 - cv * T_sc) - q_out_s * R * T_sc - p_sc * dV_s + Q_s) / (m_sc * cv)
    dm_e = q_vent_in - q_res - q_vent_out
    dT_e = (q_vent_in * (cp * T0 - cv * T_ec) - (q_res + q_vent_out) * R * T_ec
            - p_ec * dV_e + Q_e) / (m_ec * cv)
    Q_r = h_r * (T0 - T_r)
    dT_r = (q_res * (cp * T_ec - cv * T_r) + Q_r) / (m_r * cv) if to_reservoir else 0.0
    if moving:
        force = (p_a - beta * p_b) * A - B * v
        if P[P_FRIC] != 0.0:
            fc_e, fc_r, fs_e, fs_r, vs = P[P_FCE], P[P_FCR], P[P_FSE], P[P_FSR], P[P_VS]
            if mode == M_FREE_POS:
                force -= fc_e + (fs_e - fc_e) * math.exp(-(v / vs) ** 2)
            else:
                force += fc_r + (fs_r - fc_r) * math.exp(-(v / vs) ** 2)
        dv = force / M
    else:
        dv = 0.0
    dy[0] = dx
    dy[1] = dv
    if valve:
        dy[2], dy[7], dy[3], dy[8] = dm_s, dT_s, dm_e, dT_e
    else:
        dy[2], dy[7], dy[3], dy[8] = dm_e, dT_e, dm_s, dT_s
    dy[4] = q_res
    dy[5] = q_in_s - q_out_s
    dy[6] = q_vent_out - q_vent_in
    dy[9] = dT_r
    dy[10] = cp * (q_in_s * T0 - q_out_s * T_sc)
    dy[11] = cp * (q_vent_out * T_ec - q_vent_in * T0)
    dy[12] = p_a * dVa + p_b * dVb
    dy[13] = Q_s + Q_e + (Q_r if to_reservoir else 0.0)


@JIT
def rhs(y, valve, mode, P, dy):
    """dy/dt into dy for valve state `valve` (1: A supplied) and piston mode `mode`."""
    if P[P_ENERGY] != 0.0:
        rhs_energy(y, valve, mode, P, dy)
        return
    A, Ab, beta, M, B, L = P[P_A], P[P_AB], P[P_BETA], P[P_M], P[P_B], P[P_L]
    Vda, Vdb, RT = P[P_VDA], P[P_VDB], P[P_RT]
    p_s, p_atm, crack = P[P_PS], P[P_PATM], P[P_CRACK]
    Cr, rl, e1, e2, g_lin = P[P_CR], P[P_RL], P[P_E1], P[P_E2], P[P_GLIN]
    polytropic = P[P_POLY] != 0.0
    x, v = y[0], y[1]
    xc = 0.0 if x < 0.0 else (L if x > L else x)
    p_a, p_b, p_r = pressures(y, P)
    if valve:
        p_sup_c, p_exh_c = p_a, p_b
        ce, se = P[P_CEB], P[P_SEB]
    else:
        p_sup_c, p_exh_c = p_b, p_a
        ce, se = P[P_CEA], P[P_SEA]
    if p_s >= p_sup_c:
        q_sup = orifice(P[P_CV], P[P_SV], p_s, p_sup_c, Cr, rl, e1, e2, g_lin)
    else:
        q_sup = -orifice(P[P_CV], P[P_SV], p_sup_c, p_s, Cr, rl, e1, e2, g_lin)
    q_res = 0.0
    q_vent = 0.0
    if P[P_TO_RES] != 0.0:
        if p_exh_c > p_r + crack:
            q_res = orifice(ce, se, p_exh_c, p_r + crack, Cr, rl, e1, e2, g_lin)
    elif p_exh_c > p_atm:
        q_vent = orifice(ce, se, p_exh_c, p_atm, Cr, rl, e1, e2, g_lin)
    elif p_atm > p_exh_c:
        q_vent = -orifice(ce, se, p_atm, p_exh_c, Cr, rl, e1, e2, g_lin)
    q_out = q_res + q_vent
    if valve:
        dma, dmb = q_sup, -q_out
    else:
        dma, dmb = -q_out, q_sup
    if mode == M_FREE_POS or mode == M_FREE_NEG:
        force = (p_a - beta * p_b) * A - B * v
        if P[P_FRIC] != 0.0:
            fc_e, fc_r, fs_e, fs_r, vs = P[P_FCE], P[P_FCR], P[P_FSE], P[P_FSR], P[P_VS]
            if mode == M_FREE_POS:
                force -= fc_e + (fs_e - fc_e) * math.exp(-(v / vs) ** 2)
            else:
                force += fc_r + (fs_r - fc_r) * math.exp(-(v / vs) ** 2)
        dx, dv = v, force / M
    else:
        dx, dv = 0.0, 0.0
    dy[0] = dx
    dy[1] = dv
    dy[2] = dma
    dy[3] = dmb
    dy[4] = q_res
    dy[5] = q_sup
    dy[6] = q_vent
    if polytropic:
        n_poly = P[P_NPOLY]
        dy[7] = n_poly * (RT * dma - p_a * A * dx) / (A * xc + Vda)
        dy[8] = n_poly * (RT * dmb + p_b * Ab * dx) / (Ab * (L - xc) + Vdb)


@JIT
def events(y, mode, P, g, ids, dirs):
    """Event functions of `mode` at state y into g; their ids and directions; returns how many."""
    if mode == M_FREE_POS or mode == M_FREE_NEG:
        g[0], ids[0], dirs[0] = y[0], E_HIT_LO, -1
        g[1], ids[1], dirs[1] = y[0] - P[P_L], E_HIT_HI, 1
        if P[P_FRIC] != 0.0:
            g[2], ids[2] = y[1], E_V_ZERO
            dirs[2] = -1 if mode == M_FREE_POS else 1
            return 3
        return 2
    p_a, p_b, _ = pressures(y, P)
    force = (p_a - P[P_BETA] * p_b) * P[P_A]
    if mode == M_STOP_LO:
        g[0], ids[0], dirs[0] = force - P[P_FSE], E_LEAVE, 1
        return 1
    if mode == M_STOP_HI:
        g[0], ids[0], dirs[0] = force + P[P_FSR], E_LEAVE, -1
        return 1
    g[0], ids[0], dirs[0] = force - P[P_FSE], E_BREAK_E, 1
    g[1], ids[1], dirs[1] = force + P[P_FSR], E_BREAK_R, -1
    return 2


@JIT
def crossed(a, b, direction):
    """Sign change from a to b in `direction` (strict on the far side, as integrate._crossed)."""
    rising = a <= 0.0 and b > 0.0
    falling = a >= 0.0 and b < 0.0
    if direction > 0:
        return rising
    if direction < 0:
        return falling
    return rising or falling


@JIT
def dense_coefficients(K, Q):
    """Q = K^T P: the step's continuous extension as a polynomial in theta (n x 4)."""
    n = K.shape[1]
    for i in range(n):
        for c in range(4):
            s = 0.0
            for j in range(7):
                s += K[j, i] * RK_P[j, c]
            Q[i, c] = s


@JIT
def dense(y_old, Q, h, theta, out):
    """Dormand-Prince continuous extension at t_old + theta h into out."""
    n = y_old.shape[0]
    for i in range(n):
        out[i] = y_old[i] + h * theta * (Q[i, 0] + theta * (Q[i, 1] + theta * (Q[i, 2]
                                                                               + theta * Q[i, 3])))


@JIT
def dense_row(y_old, Q, h, theta, out, k):
    """`dense` into row k of the 2-d array out (no row view: those cost reference counting)."""
    n = y_old.shape[0]
    for i in range(n):
        out[k, i] = y_old[i] + h * theta * (Q[i, 0] + theta * (Q[i, 1] + theta * (
            Q[i, 2] + theta * Q[i, 3])))


@JIT
def piece(t0, t1, y0, valve, mode, P, atol, rtol, max_step, h0, t_samples, k0, n_s, y_out,
          y_end, stats):
    """Integrate from t0 to t1 or to the first event of `mode`.

    Writes the states at t_samples[k0:n_s] (those before the event, or all) into the same rows
    of y_out and the state at the end or at the event into y_end. Returns (the next sample row,
    t_end, event id or E_NONE, the last accepted step); -1 as the row on step size underflow.
    stats[0] += steps, stats[1] += right-hand-side calls.
    """
    n = y0.shape[0]
    y = y0.copy()
    y_new = np.empty(n)
    yt = np.empty(n)
    ytmp = np.empty(n)
    K = np.empty((7, n))
    Q = np.empty((n, 4))
    g_old = np.empty(3)
    g_new = np.empty(3)
    g_t = np.empty(3)
    ids = np.empty(3, dtype=np.int64)
    dirs = np.empty(3, dtype=np.int64)
    k_out = k0
    t = t0
    h = min(h0, max_step, t1 - t0)
    rhs(y, valve, mode, P, K[0])
    calls = 1
    steps = 0
    n_ev = events(y, mode, P, g_old, ids, dirs)
    while k_out < n_s and t_samples[k_out] <= t:  # samples at the start of the piece
        for i in range(n):
            y_out[k_out, i] = y[i]
        k_out += 1
    if t1 - t0 <= 0.0:
        y_end[:] = y
        return k_out, t, E_NONE, h
    while True:
        last = t + 1.01 * h >= t1  # stretch a step that would leave a sliver before t1
        if last:
            h = t1 - t
        # stages
        for s in range(1, 6):
            for i in range(n):
                acc = 0.0
                for j in range(s):
                    acc += RK_A[s, j] * K[j, i]
                ytmp[i] = y[i] + h * acc
            rhs(ytmp, valve, mode, P, K[s])
        for i in range(n):
            acc = 0.0
            for j in range(6):
                acc += RK_B[j] * K[j, i]
            y_new[i] = y[i] + h * acc
        rhs(y_new, valve, mode, P, K[6])
        calls += 6
        err = 0.0
        for i in range(n):
            acc = 0.0
            for j in range(7):
                acc += RK_E[j] * K[j, i]
            sc = atol[i] + rtol * max(abs(y[i]), abs(y_new[i]))
            e = h * acc / sc
            err += e * e
        err = math.sqrt(err / n)
        if err > 1.0:
            h *= max(0.2, 0.9 * err ** -0.2)
            if h < 1e-14:
                return -1, t, E_NONE, h  # step size underflow: the caller raises
            continue
        steps += 1
        t_new = t1 if last else t + h
        # events: the first crossing within the step, located on the dense output
        hit = -1
        t_hit = t_new
        dense_coefficients(K, Q)
        if n_ev:
            events(y_new, mode, P, g_new, ids, dirs)
            for k in range(n_ev):
                if crossed(g_old[k], g_new[k], dirs[k]):
                    lo, hi, glo, ghi = 0.0, 1.0, g_old[k], g_new[k]
                    for _ in range(100):
                        th = lo - glo * (hi - lo) / (ghi - glo) if ghi != glo else 0.5 * (lo + hi)
                        th = min(max(th, lo + 1e-3 * (hi - lo)), hi - 1e-3 * (hi - lo))
                        dense(y, Q, h, th, yt)
                        events(yt, mode, P, g_t, ids, dirs)
                        if crossed(glo, g_t[k], dirs[k]):
                            hi, ghi = th, g_t[k]
                        else:
                            lo, glo = th, g_t[k]
                        if (hi - lo) * h < 1e-12:
                            break
                    if t + hi * h < t_hit or hit < 0:
                        hit, t_hit = k, t + hi * h
        # samples up to the end of the step (or before the event)
        while k_out < n_s and (t_samples[k_out] < t_hit if hit >= 0 else t_samples[k_out] <= t_new):
            dense_row(y, Q, h, (t_samples[k_out] - t) / h, y_out, k_out)
            k_out += 1
        if hit >= 0:
            dense(y, Q, h, (t_hit - t) / h, y_end)
            stats[0] += steps
            stats[1] += calls
            return k_out, t_hit, ids[hit], h
        y[:] = y_new
        K[0, :] = K[6, :]
        for k in range(n_ev):
            g_old[k] = g_new[k]
        t = t_new
        if last:
            y_end[:] = y
            stats[0] += steps
            stats[1] += calls
            return k_out, t, E_NONE, h
        h = min(max_step, h * min(10.0, 0.9 * err ** -0.2) if err > 0.0 else h * 10.0)


@JIT
def outputs(y_out, P, p_a, p_b, p_r):
    """Chamber and reservoir pressures of every sample row of y_out, as `pressures` computes
    them (written out: a row view per sample costs reference counting)."""
    A, Ab, L, Vda, Vdb, Vr, RT, R = P[P_A], P[P_AB], P[P_L], P[P_VDA], P[P_VDB], P[P_VR], \
        P[P_RT], P[P_R]
    energy, poly = P[P_ENERGY] != 0.0, P[P_POLY] != 0.0
    for k in range(y_out.shape[0]):
        x = y_out[k, 0]
        xc = 0.0 if x < 0.0 else (L if x > L else x)
        if energy:
            p_a[k] = y_out[k, 2] * (R * y_out[k, 7]) / (A * xc + Vda)
            p_b[k] = y_out[k, 3] * (R * y_out[k, 8]) / (Ab * (L - xc) + Vdb)
            p_r[k] = y_out[k, 4] * (R * y_out[k, 9]) / Vr
            continue
        if poly:
            p_a[k], p_b[k] = y_out[k, 7], y_out[k, 8]
        else:
            p_a[k] = y_out[k, 2] * RT / (A * xc + Vda)
            p_b[k] = y_out[k, 3] * RT / (Ab * (L - xc) + Vdb)
        p_r[k] = y_out[k, 4] * RT / Vr
