"""The `fit:` block of params.yaml as one frozen object, below the stages (issue 28: the report's
provenance and the validation read it without importing a stage)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from pipeline.analysis.knee_params import KneeParams
from pipeline.analysis.stepfit import StepFitParams
from pipeline.errors import ParamsError
from pipeline.schema import KAPPA_AIR


@dataclass(frozen=True)
class FitParams:
    """The `fit:` block of params.yaml: `step` (StepFitParams), `knee` (KneeParams) and the
    heat capacity ratio `kappa` used for the critical pressure ratio of eq. 2."""

    step: StepFitParams = field(default_factory=StepFitParams)
    knee: KneeParams = field(default_factory=KneeParams)
    kappa: float = KAPPA_AIR

    def check(self, where: str) -> None:
        if not (math.isfinite(self.kappa) and self.kappa > 1):
            raise ParamsError(f"{where}.kappa = {self.kappa} must be above 1")
