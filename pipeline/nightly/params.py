"""The `nightly:` block of params.yaml as a frozen dataclass."""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from pipeline.errors import ParamsError
from pipeline.params import block, build

#: quantities of the trend table and their default drift limits (relative to the baseline)
DEFAULT_DRIFT_LIMITS = {
    "tau_c_p0_s": 0.15,          # step time constant at p_r0 = 0
    "knee_gauge_pa": 0.15,       # knee of tau_c(p_r0)
    "c_re": 0.15,                # knee / supply, gauge ratio (the paper's C_re)
    "peak_v_m_s": 0.15,          # median peak speed of full strokes, per direction
    "strokes_to_stall": 0.25,    # full strokes before the first stalled stroke (reservoir)
}


@dataclass(frozen=True)
class NightlyParams:
    """params.yaml `nightly`.

    Times in minutes or seconds as named; paths relative to the project folder.
    """

    raw_subdir: str = "raw/nightly"      # taken-in logs go to <raw_subdir>/<night>/<name>
    min_age_minutes: float = 10.0        # a file modified more recently is still being written
    footer_grace_hours: float = 24.0     # an MCAP without footer older than this is taken
                                         # in anyway (crashed logger; ingest recovers it)
    suffixes: tuple[str, ...] = (".mcap", ".csv")   # what the drop folder may hold
    history_dir: str = "processed/history"          # outside DVC outs: survives dvc repro
    summary_json: str = "reports/nightly.json"
    lock_file: str = ".aircap-nightly.lock"
    ingest_dir: str = "processed/ingest"            # where the DVC pipeline puts its tables
    ingest_cache: str = "processed/cache/ingest"
    cache_root: str = "processed/cache"             # the stages' content-hash caches
    cache_max_age_days: float = 30.0     # after a good night, cache entries not used for
                                         # this long are removed (0: never)
    fit_dir: str = "processed/fit"
    kinematics_dir: str = "processed/kinematics"
    prewarm_workers: int = 0             # processes reading new files into the ingest cache
                                         # before dvc (0: none; no gain measured on 2 cores)
    dvc_timeout_s: float = 21600.0       # a dvc repro running longer than this is stopped
    night_rollover_hour: int = 12        # a job started before this local hour belongs to
                                         # the previous day's night
    baseline_nights: int = 3             # the first nights of a rig/quantity form its baseline
    p0_tolerance_pa: float = 1000.0      # |p_r0_gauge| below this counts as p_r0 = 0
    drift_limits_rel: dict[str, float] = field(
        default_factory=lambda: MappingProxyType(dict(DEFAULT_DRIFT_LIMITS)))

    def check(self, where: str) -> None:
        if not (math.isfinite(self.min_age_minutes) and self.min_age_minutes >= 0):
            raise ParamsError(f"{where}.min_age_minutes = {self.min_age_minutes} must be >= 0")
        if not (math.isfinite(self.footer_grace_hours) and self.footer_grace_hours >= 0):
            raise ParamsError(f"{where}.footer_grace_hours = {self.footer_grace_hours} "
                              f"must be >= 0")
        if not self.suffixes or any(not re.fullmatch(r"\.[A-Za-z0-9]+", s) for s in self.suffixes):
            raise ParamsError(f"{where}.suffixes = {list(self.suffixes)}: each must look "
                              f"like '.mcap'")
        if not (math.isfinite(self.cache_max_age_days) and self.cache_max_age_days >= 0):
            raise ParamsError(f"{where}.cache_max_age_days = {self.cache_max_age_days} must be "
                              f">= 0 (0: never remove cache entries)")
        if self.prewarm_workers < 0:
            raise ParamsError(f"{where}.prewarm_workers = {self.prewarm_workers} must be >= 0")
        if not (self.dvc_timeout_s > 0):
            raise ParamsError(f"{where}.dvc_timeout_s = {self.dvc_timeout_s} must be > 0")
        if not 0 <= self.night_rollover_hour <= 23:
            raise ParamsError(f"{where}.night_rollover_hour = {self.night_rollover_hour} "
                              f"must be in 0..23")
        if self.baseline_nights < 1:
            raise ParamsError(f"{where}.baseline_nights = {self.baseline_nights} must be >= 1")
        if not (self.p0_tolerance_pa >= 0):
            raise ParamsError(f"{where}.p0_tolerance_pa = {self.p0_tolerance_pa} must be >= 0")
        for name in ("raw_subdir", "history_dir", "summary_json", "lock_file", "ingest_dir",
                     "ingest_cache", "cache_root", "fit_dir", "kinematics_dir"):
            value = getattr(self, name)
            if not value or value.startswith("/") or ".." in value.split("/"):
                raise ParamsError(f"{where}.{name} = {value!r} must be a relative path "
                                  f"inside the project")
        if not self.raw_subdir.startswith("raw/"):
            raise ParamsError(f"{where}.raw_subdir = {self.raw_subdir!r} must lie under raw/")
        unknown = sorted(set(self.drift_limits_rel) - set(DEFAULT_DRIFT_LIMITS))
        if unknown:
            raise ParamsError(f"{where}.drift_limits_rel: unknown quantity {', '.join(unknown)}; "
                              f"known: {', '.join(DEFAULT_DRIFT_LIMITS)}")
        for k, v in self.drift_limits_rel.items():
            if not (math.isfinite(v) and v > 0):
                raise ParamsError(f"{where}.drift_limits_rel.{k} = {v} must be > 0")

    def drift_limit(self, quantity: str) -> float:
        """Relative drift limit of `quantity` (the block's value, else the default)."""
        return float(self.drift_limits_rel.get(quantity, DEFAULT_DRIFT_LIMITS[quantity]))


def nightly_params(params: dict[str, Any]) -> NightlyParams:
    """NightlyParams from the whole params.yaml mapping. Raises ParamsError."""
    return build(NightlyParams, block(params, "nightly"), "nightly")
