"""The `ingest:` block of params.yaml as a typed, frozen object."""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass

from pipeline.errors import ParamsError
from pipeline.formats.mcap_read import McapLimits


@dataclass(frozen=True)
class IngestParams:
    """Thresholds of the ingest checks (units in the names).

    position_tolerance_m : how far x_m may lie outside [0, stroke_m] (sensor offset, end caps).
    position_limit_m : |x_m| beyond this is impossible when the run has no stroke_m.
    max_abs_pressure_pa : absolute pressures above this are impossible for the rig.
    gauge_check_fraction : chamber pressures look gauge if the median of the lower chamber
        pressure is below this fraction of p_atm (absolute data never go near 0 Pa).
    gap_factor : a sample interval longer than gap_factor x the median interval is a gap.
    max_dropout_fraction : more missing values than this fraction in a signal column rejects
        the run (a column that is missing throughout, like p_r_pa without a reservoir sensor,
        is allowed except for x_m).
    min_samples, min_duration_s : a run shorter than this is rejected ("shorter than one
        stroke": at the paper's 0.3-0.4 m/s a full stroke takes about a second).
    threads : threads for decompressing MCAP chunks and for parsing the slices of a PLC CSV.
    mcap_max_chunk_bytes, mcap_max_decompressed_ratio : bounds of MCAP decompression
        (pipeline.formats.mcap_read.McapLimits, which holds their defaults).
    """

    position_tolerance_m: float = 0.01
    position_limit_m: float = 2.0
    max_abs_pressure_pa: float = 5.0e6
    gauge_check_fraction: float = 0.5
    gap_factor: float = 3.0
    max_dropout_fraction: float = 0.05
    min_samples: int = 50
    min_duration_s: float = 0.5
    threads: int = 2
    mcap_max_chunk_bytes: int = McapLimits.max_chunk_bytes
    mcap_max_decompressed_ratio: float = McapLimits.max_decompressed_ratio

    def check(self, where: str) -> None:
        """Raise ParamsError naming the parameter if a value is out of its range."""
        positive = ("position_limit_m", "max_abs_pressure_pa", "gap_factor")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ParamsError(f"{where}.{name}={getattr(self, name)!r} must be > 0")
        if self.gap_factor <= 1:
            raise ParamsError(f"{where}.gap_factor={self.gap_factor!r} must be > 1")
        if self.position_tolerance_m < 0:
            raise ParamsError(f"{where}.position_tolerance_m={self.position_tolerance_m!r} "
                              "must be >= 0")
        if not 0 < self.gauge_check_fraction < 1:
            raise ParamsError(f"{where}.gauge_check_fraction={self.gauge_check_fraction!r} "
                              "must be in (0, 1)")
        if not 0 <= self.max_dropout_fraction <= 1:
            raise ParamsError(f"{where}.max_dropout_fraction={self.max_dropout_fraction!r} "
                              "must be in [0, 1]")
        if self.min_samples < 2:
            raise ParamsError(f"{where}.min_samples={self.min_samples!r} must be >= 2")
        if self.min_duration_s < 0:
            raise ParamsError(f"{where}.min_duration_s={self.min_duration_s!r} must be >= 0")
        if not 1 <= self.threads <= 64:
            raise ParamsError(f"{where}.threads={self.threads!r} must be in 1..64")
        if self.mcap_max_chunk_bytes < 1 or not self.mcap_max_decompressed_ratio >= 1:
            raise ParamsError(f"{where}.mcap_max_chunk_bytes={self.mcap_max_chunk_bytes!r} must "
                              f"be >= 1 and .mcap_max_decompressed_ratio="
                              f"{self.mcap_max_decompressed_ratio!r} >= 1")

    def mcap_limits(self) -> McapLimits:
        return McapLimits(self.mcap_max_chunk_bytes, self.mcap_max_decompressed_ratio)

    def fingerprint(self) -> str:
        """Hex digest of the values that change ingest results (threads excluded)."""
        values = {k: v for k, v in dataclasses.asdict(self).items() if k != "threads"}
        return hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()[:16]
