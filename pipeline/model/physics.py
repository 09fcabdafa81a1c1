"""Valve flow (eq. 1-2) and its regularization; pure functions of scalars.

Eq. 1 gives the mass flow through an orifice of effective area Cf*Av from p_u to p_d (p_u >= p_d):
choked (sonic) for p_d/p_u <= Cr, subsonic above. Its slope d(mdot)/d(p_d) is infinite as
p_d/p_u -> 1, which forces any integrator to crawl whenever a chamber approaches the pressure it
is connected to. `OrificeFlow` replaces eq. 1 above `linear_ratio` (0.999 by default: within
0.1 % of equal pressures) by the straight line through its value at `linear_ratio` and zero at
p_d = p_u. docs/model.md shows the effect on results is negligible.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


def critical_ratio(k: float) -> float:
    """Eq. 2: C_r = (2/(k+1))^(k/(k-1)); 0.5283 for air (k = 1.4)."""
    return (2.0 / (k + 1.0)) ** (k / (k - 1.0))


@dataclass(frozen=True)
class OrificeFlow:
    """Mass flow through one valve path, eq. 1, with the near-equilibrium regularization.

    Call `flow(p_u_pa, p_d_pa)` with p_u >= p_d (absolute Pa); returns kg/s >= 0.
    With `linear_ratio = 1` it is eq. 1 exactly (used by the unregularized baseline).
    """

    Cf: float
    area_m2: float
    R_J_kgK: float
    T_K: float
    k: float
    Cr: float
    linear_ratio: float = 0.999

    @property
    def choked_coeff(self) -> float:
        """Eq. 1 (sonic): mdot = choked_coeff * p_u, kg/(s Pa)."""
        k, RT = self.k, self.R_J_kgK * self.T_K
        return math.sqrt(k / RT * (2.0 / (k + 1.0)) ** ((k + 1.0) / (k - 1.0))) * self.Cf * self.area_m2

    @property
    def subsonic_coeff(self) -> float:
        """Eq. 1 (subsonic) prefactor: sqrt(2k/(RT(k-1))) * Cf * Av, kg/(s Pa)."""
        k, RT = self.k, self.R_J_kgK * self.T_K
        return math.sqrt(2.0 * k / (RT * (k - 1.0))) * self.Cf * self.area_m2

    @property
    def exponents(self) -> tuple[float, float]:
        """Eq. 1's exponents (e1, e2) = ((k - 1) / k, 1 / k)."""
        return (self.k - 1.0) / self.k, 1.0 / self.k

    @property
    def linear_conductance(self) -> float:
        """The linear segment's slope factor: above `linear_ratio` the flow is
        subsonic_coeff * p_u * linear_conductance * (1 - p_d / p_u), which meets eq. 1 at
        linear_ratio (0 when linear_ratio = 1: no segment)."""
        rl = self.linear_ratio
        e1, e2 = self.exponents
        return math.sqrt(max(0.0, 1.0 - rl ** e1)) * rl ** e2 / (1.0 - rl) if rl < 1 else 0.0

    def flow(self, p_u: float, p_d: float) -> float:
        """Eq. 1 with the linear segment above `linear_ratio`: the kernel's `orifice`
        (rk_kernel.py, the one home of the equation), for one pair of pressures."""
        from pipeline.model.compiled import kernel

        e1, e2 = self.exponents
        return kernel(False).orifice(self.choked_coeff, self.subsonic_coeff, p_u, p_d, self.Cr,
                                     self.linear_ratio, e1, e2, self.linear_conductance)

    def flow_exact(self, p_u: float, p_d: float) -> float:
        """Eq. 1 as printed (no regularization): `flow` with linear_ratio = 1."""
        from dataclasses import replace

        return replace(self, linear_ratio=1.0).flow(p_u, p_d)
