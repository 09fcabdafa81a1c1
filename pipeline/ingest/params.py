"""The `ingest:` block of params.yaml as a typed, frozen object."""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass

from pipeline.analysis.sampling import GAP_FACTOR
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
    max_run_id_chars : longer run ids are rejected (runs/<run_id>.parquet and the temporary
        names beside it must fit the filesystem's 255-byte names; at most
        pipeline.schema.RUN_ID_MAX_CHARS).
    max_duration_s : a run whose times span more than this is rejected (a wrong timestamp,
        e.g. 2^63-1 ns, not a pause); it also bounds the interval arithmetic in int64.
    min_supply_gauge_pa, max_supply_gauge_pa : metadata supply_gauge_pa outside this range
        is rejected as implausible (wrong unit, 1e308).
    metadata_pressure_tolerance_pa, metadata_pressure_tolerance_rel : metadata
        supply_gauge_pa and reservoir_initial_gauge_pa must agree with the measured p_s / p_r
        before the first valve change (the step) within tolerance_pa + tolerance_rel x the
        value, or the run is rejected naming both values (bar written as Pa, 3.5 for 3.5e5).
    """

    position_tolerance_m: float = 0.01
    position_limit_m: float = 2.0
    max_abs_pressure_pa: float = 5.0e6
    gauge_check_fraction: float = 0.5
    gap_factor: float = GAP_FACTOR    # pipeline/analysis/sampling.py: shared with kinematics
    max_dropout_fraction: float = 0.05
    min_samples: int = 50
    min_duration_s: float = 0.5
    threads: int = 2
    mcap_max_chunk_bytes: int = McapLimits.max_chunk_bytes
    mcap_max_decompressed_ratio: float = McapLimits.max_decompressed_ratio
    max_run_id_chars: int = 128
    max_duration_s: float = 86400.0
    min_supply_gauge_pa: float = 0.5e5
    max_supply_gauge_pa: float = 1.2e6
    metadata_pressure_tolerance_pa: float = 0.2e5
    metadata_pressure_tolerance_rel: float = 0.1

    def check(self, where: str) -> None:
        """Raise ParamsError naming the parameter if a value is out of its range."""
        import math

        for f in dataclasses.fields(self):   # .inf / .nan pass every comparison below
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ParamsError(f"{where}.{f.name}={value!r} must be a finite number")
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
        from pipeline.schema import RUN_ID_MAX_CHARS

        if not 1 <= self.max_run_id_chars <= RUN_ID_MAX_CHARS:
            raise ParamsError(f"{where}.max_run_id_chars={self.max_run_id_chars!r} must be in "
                              f"1..{RUN_ID_MAX_CHARS} (file names)")
        if not 0 < self.max_duration_s <= 9.0e9:  # int64 ns hold +-292 years
            raise ParamsError(f"{where}.max_duration_s={self.max_duration_s!r} must be in "
                              "(0, 9e9]")
        if not 0 <= self.min_supply_gauge_pa < self.max_supply_gauge_pa:
            raise ParamsError(f"{where}: min_supply_gauge_pa={self.min_supply_gauge_pa!r} and "
                              f"max_supply_gauge_pa={self.max_supply_gauge_pa!r} must satisfy "
                              "0 <= min < max")
        if self.metadata_pressure_tolerance_pa < 0 or self.metadata_pressure_tolerance_rel < 0:
            raise ParamsError(f"{where}.metadata_pressure_tolerance_pa/_rel must be >= 0")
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
