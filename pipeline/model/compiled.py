"""The Dormand-Prince solver of `rk_kernel.py`, pure Python or compiled with numba.

`kernel(compiled)` returns the module `rk_kernel.py` executed as it is (compiled=False: the
reference) or with every function passed through `numba.njit(cache=True)` (compiled=True). The
compiled machine code is cached on disk by numba: in NUMBA_CACHE_DIR when that is set, else in
pipeline/model/__pycache__ beside the source when that folder is writable, else in the user's
cache folder (~/.cache/numba). A fresh process loads it from there instead of compiling
(docs/model.md gives the costs). Where no cache folder can be written at all the kernel is
compiled in memory, once per process.

`pack(dyn)` lays out one run's parameters in the float array the kernel reads.
"""
from __future__ import annotations

import importlib.util
import sys
import warnings
from pathlib import Path

import numpy as np

from pipeline.errors import ModelError

_KERNEL_PATH = Path(__file__).with_name("rk_kernel.py")
_kernels: dict[bool, object] = {}


def kernel(compiled: bool):
    """The rk_kernel module, compiled with numba (cached on disk) or as plain Python."""
    if compiled not in _kernels:
        _kernels[compiled] = _load(compiled)
    return _kernels[compiled]


def _load(compiled: bool):
    name = "pipeline.model._rk_kernel_" + ("numba" if compiled else "python")
    spec = importlib.util.spec_from_file_location(name, _KERNEL_PATH)
    module = importlib.util.module_from_spec(spec)
    if compiled:
        try:
            import numba
        except ImportError as exc:  # pragma: no cover - numba is a dependency
            raise ModelError("solver dopri5 needs numba (pip install numba); "
                             "solver dopri5-python runs the same code uncompiled") from exc

        def jit(f):
            try:
                return numba.njit(cache=True, error_model="numpy")(f)
            except RuntimeError as exc:  # no writable cache folder anywhere
                warnings.warn(f"numba cannot cache {f.__name__} ({exc}); compiling in memory")
                return numba.njit(cache=False, error_model="numpy")(f)

        module._AIRCAP_JIT = jit
    # numba's cache finds the module of a cached function by name when it loads it
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def pack(dyn) -> np.ndarray:
    """The kernel's parameter array P for a simulate.Dynamics (indices in rk_kernel)."""
    k = kernel(False)  # index constants only
    m = dyn.model
    P = np.zeros(k.N_P)
    fv, fa, fb = dyn.valve_flow, dyn.exhaust_flow["a"], dyn.exhaust_flow["b"]
    rl = fv.linear_ratio
    e1, e2 = fv.exponents
    values = {
        k.P_A: m.A_m2, k.P_AB: dyn.A_b, k.P_BETA: dyn.beta, k.P_M: m.M_kg, k.P_B: m.B_kg_s,
        k.P_L: m.stroke_m, k.P_VDA: m.dead_volume_a_m3, k.P_VDB: m.dead_volume_b_m3,
        k.P_RT: dyn.RT, k.P_VR: dyn.Vr, k.P_PS: dyn.p_s, k.P_PATM: dyn.p_atm,
        k.P_CRACK: m.check_valve_cracking_pa,
        k.P_TO_RES: 1.0 if dyn.spec.exhaust == "reservoir" else 0.0,
        k.P_POLY: 1.0 if dyn.polytropic else 0.0, k.P_NPOLY: m.polytropic_n,
        k.P_CV: fv.choked_coeff, k.P_SV: fv.subsonic_coeff,
        k.P_CEA: fa.choked_coeff, k.P_SEA: fa.subsonic_coeff,
        k.P_CEB: fb.choked_coeff, k.P_SEB: fb.subsonic_coeff,
        k.P_CR: m.Cr, k.P_RL: rl, k.P_E1: e1, k.P_E2: e2,
        k.P_GLIN: fv.linear_conductance,
        k.P_FRIC: 1.0 if m.friction else 0.0,
        k.P_FCE: m.coulomb_extend_n, k.P_FCR: m.coulomb_retract_n,
        k.P_FSE: m.static_extend_n, k.P_FSR: m.static_retract_n, k.P_VS: m.stribeck_velocity_m_s,
        k.P_ENERGY: 1.0 if dyn.energy else 0.0, k.P_R: m.R_J_kgK, k.P_T0: m.T_K,
        k.P_CVH: m.R_J_kgK / (m.k - 1.0), k.P_CPH: m.k * m.R_J_kgK / (m.k - 1.0),
        k.P_HC: m.chamber_heat_w_k, k.P_HR: m.reservoir_heat_w_k,
    }
    for i, v in values.items():
        P[i] = v
    return P
