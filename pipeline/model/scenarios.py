"""Scenarios: which runs to simulate, from params.yaml `simulate.scenarios`.

A scenario is a mapping of RunSpec fields; list values of `supply_gauge_pa` and
`reservoir_initial_gauge_pa` expand into one run per combination (the paper's step sweep).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

from pipeline.errors import ParamsError
from pipeline.params import block
from pipeline.schema import PA_PER_BAR

EXPERIMENTS = ("cyclic", "step")
EXHAUSTS = ("atmosphere", "reservoir")


@dataclass(frozen=True)
class RunSpec:
    """One simulated run. Pressures gauge (as the rig's metadata speaks); times in s.

    cyclic: the command is a square wave of `period_s`, first edge (0 -> 1) at t_first_edge_s.
    step: one 0 -> 1 edge at t_step_s. Before the first edge the piston rests retracted (x = 0)
    with chamber B at supply, chamber A at atmosphere and the reservoir at its preset pressure.
    """

    run_id: str
    scenario: str
    experiment: str
    exhaust: str
    supply_gauge_pa: float
    reservoir_initial_gauge_pa: float = 0.0
    t_end_s: float = 36.0
    period_s: float = 6.0
    t_first_edge_s: float = 0.2
    sample_rate_hz: float = 1000.0
    extra: tuple[tuple[str, str], ...] = field(default=())

    def __post_init__(self) -> None:
        where = f"scenario {self.scenario!r} run {self.run_id!r}"
        if self.experiment not in EXPERIMENTS:
            raise ParamsError(f"{where}: experiment {self.experiment!r}; expected {EXPERIMENTS}")
        if self.exhaust not in EXHAUSTS:
            raise ParamsError(f"{where}: exhaust {self.exhaust!r}; expected {EXHAUSTS}")
        for name in ("t_end_s", "period_s", "sample_rate_hz", "supply_gauge_pa"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParamsError(f"{where}: {name} = {v!r} must be positive")
        if not 0 <= self.t_first_edge_s < self.t_end_s:
            raise ParamsError(f"{where}: t_first_edge_s = {self.t_first_edge_s} must lie in "
                              f"[0, t_end_s = {self.t_end_s})")
        if self.reservoir_initial_gauge_pa < 0:
            raise ParamsError(f"{where}: reservoir_initial_gauge_pa must not be negative")

    @property
    def t_step_s(self) -> float:
        return self.t_first_edge_s

    def command_edges(self) -> list[tuple[float, int]]:
        """(time s, new valve state) of every command edge before t_end_s."""
        if self.experiment == "step":
            return [(self.t_first_edge_s, 1)]
        edges, half, n = [], self.period_s / 2.0, 0
        while True:
            t = self.t_first_edge_s + n * half
            if t >= self.t_end_s:
                return edges
            edges.append((t, 1 - n % 2))
            n += 1


_SPEC_KEYS = {"experiment", "exhaust", "supply_gauge_pa", "reservoir_initial_gauge_pa",
              "t_end_s", "period_s", "t_first_edge_s", "sample_rate_hz"}


def scenario_names(params: dict[str, Any]) -> list[str]:
    return list(block(block(params, "simulate"), "scenarios") if "simulate" in params else [])


def scenario_specs(params: dict[str, Any], name: str, *,
                   default_supply_gauge_pa: float = 5.0e5) -> list[RunSpec]:
    """The runs of scenario `name` (params.yaml simulate.scenarios.NAME)."""
    sim = block(params, "simulate")
    scenarios = block(sim, "scenarios")
    if name not in scenarios:
        raise ParamsError(f"unknown scenario {name!r}; known: {', '.join(scenarios)}")
    entry = dict(scenarios[name])
    unknown = set(entry) - _SPEC_KEYS
    if unknown:
        raise ParamsError(f"simulate.scenarios.{name}: unknown key(s) {', '.join(sorted(unknown))}")
    entry.setdefault("sample_rate_hz", sim.get("sample_rate_hz", 1000.0))
    supplies = entry.pop("supply_gauge_pa", default_supply_gauge_pa)
    presets = entry.pop("reservoir_initial_gauge_pa", 0.0)
    supplies = supplies if isinstance(supplies, list) else [supplies]
    presets = presets if isinstance(presets, list) else [presets]
    specs = []
    for ps, pr0 in itertools.product(supplies, presets):
        try:
            ps, pr0 = float(ps), float(pr0)
        except (TypeError, ValueError):
            raise ParamsError(f"simulate.scenarios.{name}: pressures must be numbers") from None
        run_id = f"sim_{name}_ps{ps / PA_PER_BAR:g}bar"
        if entry.get("experiment") == "step" or len(presets) > 1:
            run_id += f"_pr{pr0 / PA_PER_BAR:g}bar"
        try:
            specs.append(RunSpec(run_id=run_id, scenario=name, supply_gauge_pa=ps,
                                 reservoir_initial_gauge_pa=pr0,
                                 **{k: (float(v) if k not in ("experiment", "exhaust") else v)
                                    for k, v in entry.items()}))
        except TypeError as exc:
            raise ParamsError(f"simulate.scenarios.{name}: {exc}") from None
    return specs
