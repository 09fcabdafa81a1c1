"""Model parameters: the frozen `ModelParams` and the named parameter sets of params.yaml.

A named set may name a `base` set and override some of its values, so the literal Table 1 set
stays available while the default set changes only what the paper leaves open. See
docs/model.md for every parameter, its default and the reason for it.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from pipeline.errors import ParamsError
from pipeline.params import block, build
from pipeline.schema import KAPPA_AIR, P_ATM_DEFAULT_PA, R_AIR_J_KG_K, T_AIR_K


# dopri5: Dormand-Prince 5(4) compiled with numba, no fast-math, a fixed operation order and no
# BLAS: the same bytes on every x86-64 machine (the default; docs/model.md "Same bytes");
# dopri5-python: the same code uncompiled; lsoda: scipy's LSODA with the Python right-hand side
# (its LINPACK calls go through the BLAS, so its last bits follow the OpenBLAS kernel)
SOLVERS = ("lsoda", "dopri5", "dopri5-python")


@dataclass(frozen=True)
class ModelParams:
    """One parameter set of the model. Pressures absolute unless the name says gauge."""

    name: str
    # Table 1 of the paper
    R_J_kgK: float = R_AIR_J_KG_K
    T_K: float = T_AIR_K
    Cr: float = 0.528
    Av_m2: float = 2.5e-6
    A_m2: float = 8.0e-4
    M_kg: float = 0.790
    Ps_pa: float = 5.0e5            # Table 1 "working pressure"; see supply_reference
    Vr_m3: float = 2.0e-3
    B_kg_s: float = 20.0
    Cf: float = 0.65
    k: float = KAPPA_AIR
    # what the paper leaves open (docs/model.md)
    supply_reference: str = "gauge"       # how Ps_pa (and scenario supply) is read: gauge|absolute
    p_atm_pa: float = P_ATM_DEFAULT_PA
    stroke_m: float = 0.35
    dead_volume_a_m3: float = 1.0e-5      # chamber A volume at x = 0 (cushion + port + hose)
    dead_volume_b_m3: float = 1.0e-5      # chamber B volume at x = stroke
    hose_volume_r_m3: float = 0.0         # reservoir-side hose volume, added to Vr
    supply_Av_m2: float = -1.0            # supply-path effective area; < 0 means Av_m2
    exhaust_Av_a_m2: float = -1.0         # chamber A's exhaust path (retracting); < 0: Av_m2
    exhaust_Av_b_m2: float = -1.0         # chamber B's exhaust path (extending); < 0: Av_m2
    check_valve_cracking_pa: float = 0.0  # non-return valve opening pressure difference
    rod_diameter_m: float = 0.0           # piston rod on chamber B's side; 0: through rod, A_b = A
    # optional refinements (off by default)
    coulomb_extend_n: float = 0.0         # kinetic (Coulomb) friction, extending (v > 0)
    coulomb_retract_n: float = 0.0        # kinetic (Coulomb) friction, retracting (v < 0)
    static_extend_n: float = 0.0          # breakaway (static) friction, extending
    static_retract_n: float = 0.0         # breakaway (static) friction, retracting
    stribeck_velocity_m_s: float = 0.01   # Stribeck decay velocity of static -> Coulomb
    polytropic_n: float = 1.0             # 1 = isothermal chambers (eq. 5)
    energy_balance: bool = False          # chamber and reservoir temperatures as states
    chamber_heat_w_k: float = 0.0         # with energy_balance: wall heat conductance per chamber
    reservoir_heat_w_k: float = 0.0       # with energy_balance: the reservoir's wall conductance
    valve_delay_s: float = 0.0            # command edge -> valve switch
    # numerics
    solver: str = "dopri5"                # dopri5 (numba-compiled) | dopri5-python | lsoda
    orifice_linear_ratio: float = 0.999   # p_d/p_u above which eq. 1 is linearized in p_u - p_d
    rtol: float = 1e-5
    atol_x_m: float = 1e-7
    max_step_s: float = 0.5
    first_chunk_s: float = 0.05          # first LSODA chunk of a piece (events are found per chunk)
    event_check_dt_s: float = 1e-3       # grid on which event functions are checked

    def check(self, where: str) -> None:
        positive = ("R_J_kgK", "T_K", "Av_m2", "A_m2", "M_kg", "Ps_pa", "Vr_m3", "Cf", "p_atm_pa",
                    "stroke_m", "dead_volume_a_m3", "dead_volume_b_m3", "rtol", "atol_x_m", "max_step_s",
                    "first_chunk_s", "event_check_dt_s",
                    "stribeck_velocity_m_s")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ParamsError(f"{where}.{name} = {value!r} must be a positive number")
        non_negative = ("B_kg_s", "hose_volume_r_m3", "check_valve_cracking_pa", "rod_diameter_m",
                        "chamber_heat_w_k", "reservoir_heat_w_k",
                        "coulomb_extend_n", "coulomb_retract_n", "static_extend_n",
                        "static_retract_n", "valve_delay_s")
        for name in non_negative:
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ParamsError(f"{where}.{name} = {value!r} must be zero or positive")
        if self.k <= 1:
            raise ParamsError(f"{where}.k = {self.k} must be above 1")
        if not 0 < self.Cr < 1:
            raise ParamsError(f"{where}.Cr = {self.Cr} must lie between 0 and 1")
        if not 1.0 <= self.polytropic_n <= self.k:
            raise ParamsError(f"{where}.polytropic_n = {self.polytropic_n} must lie in [1, k]")
        if self.energy_balance and self.polytropic_n != 1.0:
            raise ParamsError(f"{where}: energy_balance and polytropic_n = {self.polytropic_n} "
                              f"are two chamber models; choose one (polytropic_n = 1 with it)")
        if not self.energy_balance and (self.chamber_heat_w_k or self.reservoir_heat_w_k):
            raise ParamsError(f"{where}: chamber_heat_w_k / reservoir_heat_w_k need "
                              f"energy_balance: true")
        if not self.area_b_m2 > 0:
            raise ParamsError(f"{where}.rod_diameter_m = {self.rod_diameter_m} leaves no annulus "
                              f"(bore area A_m2 = {self.A_m2})")
        if not self.Cr < self.orifice_linear_ratio < 1:
            raise ParamsError(f"{where}.orifice_linear_ratio = {self.orifice_linear_ratio} "
                              f"must lie between Cr and 1")
        if self.solver not in SOLVERS:
            raise ParamsError(f"{where}.solver = {self.solver!r}; expected one of "
                              f"{', '.join(SOLVERS)}")
        if self.supply_reference not in ("gauge", "absolute"):
            raise ParamsError(f"{where}.supply_reference = {self.supply_reference!r}; "
                              f"expected gauge or absolute")
        for side in ("extend", "retract"):
            c, s = getattr(self, f"coulomb_{side}_n"), getattr(self, f"static_{side}_n")
            if s and s < c:
                raise ParamsError(f"{where}.static_{side}_n = {s} is below "
                                  f"coulomb_{side}_n = {c}")

    @property
    def friction(self) -> bool:
        return any((self.coulomb_extend_n, self.coulomb_retract_n, self.static_extend_n,
                    self.static_retract_n))

    @property
    def area_b_m2(self) -> float:
        """Chamber B's piston area: the annulus A - pi/4 d_rod^2 (= A with a through rod)."""
        return self.A_m2 - math.pi / 4.0 * self.rod_diameter_m * self.rod_diameter_m

    @property
    def supply_area_m2(self) -> float:
        return self.Av_m2 if self.supply_Av_m2 < 0 else self.supply_Av_m2

    def exhaust_area_m2(self, chamber: str) -> float:
        value = self.exhaust_Av_a_m2 if chamber == "a" else self.exhaust_Av_b_m2
        return self.Av_m2 if value < 0 else value

    @property
    def reservoir_volume_m3(self) -> float:
        return self.Vr_m3 + self.hose_volume_r_m3

    def supply_abs_pa(self, supply_pa: float | None = None) -> float:
        """Absolute supply pressure for a nominal value read per `supply_reference`."""
        value = self.Ps_pa if supply_pa is None else supply_pa
        return value + self.p_atm_pa if self.supply_reference == "gauge" else value

    def replace(self, **changes: Any) -> "ModelParams":
        """A copy with `changes`, checked like params.yaml (unknown keys and bad values raise)."""
        return build(ModelParams, {**dataclasses.asdict(self), **changes},
                     f"model.sets.{self.name}")


def model_params(params: dict[str, Any], name: str | None = None) -> ModelParams:
    """The parameter set `name` (default: model.parameter_set) of a params.yaml mapping.

    Sets inherit from their `base` set; cycles and unknown names raise ParamsError.
    """
    model = block(params, "model")
    sets = model.get("sets")
    if not isinstance(sets, dict) or not sets:
        raise ParamsError("params.yaml model.sets must name at least one parameter set")
    name = name or model.get("parameter_set")
    if name not in sets:
        raise ParamsError(f"model parameter set {name!r} is not in model.sets "
                          f"(known: {', '.join(sets)})")
    chain, merged, current = [], {}, name
    while current is not None:
        if current in chain:
            raise ParamsError(f"model.sets: base cycle {' -> '.join(chain + [current])}")
        if current not in sets:
            raise ParamsError(f"model.sets.{chain[-1]}.base = {current!r} is not a set")
        chain.append(current)
        entry = dict(sets[current] or {})
        base = entry.pop("base", None)
        merged = {**entry, **merged}
        current = base
    return build(ModelParams, {"name": name, **merged}, f"model.sets.{name}")
