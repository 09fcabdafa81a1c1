"""`LogRun`: what every rig-log reader returns, before ingest checks and normalizes it.

One representation for all formats: run metadata (str -> str), sample times in integer ns,
the signal columns in SI units with absolute pressures (NaN = no value), the valve command, and
what the reader had to do to get them (damage found, fraction recovered).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.errors import InputFileError, SchemaError
from pipeline.schema import p_atm_pa

SIGNALS = ("x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")


@dataclass
class LogRun:
    """One run as read from a log file.

    Attributes
    ----------
    format : 'mcap-block', 'mcap-sample' or 'plc-csv'.
    meta : run metadata as found in the file (values are strings).
    t_ns : int64 sample times in file order, ns; since the Unix epoch when `t_absolute`,
        otherwise from the run's first sample (CSV exports).
    signals : float64 arrays keyed by SIGNALS: x_m in m, pressures absolute in Pa; NaN where
        the file holds no value (a dropout, or no reservoir sensor).
    valve : integer command values as found (uint8 or int64; ingest checks they are 0 or 1).
    damage : one line per damaged or missing part of the file that was skipped.
    samples_lost_estimate : samples estimated to be in the damaged parts (0 if none).
    notes : other remarks from the reader (unknown channels, extra fields, ...).
    gauge_fields : the signals the file held as gauge, made absolute with `gauge_p_atm_pa`
        (so that a p_atm_pa from a sidecar or profile can be applied after the read).
    """

    format: str
    meta: dict[str, str]
    t_ns: np.ndarray
    t_absolute: bool
    signals: dict[str, np.ndarray]
    valve: np.ndarray
    damage: list[str] = field(default_factory=list)
    samples_lost_estimate: int = 0
    notes: list[str] = field(default_factory=list)
    gauge_fields: tuple[str, ...] = ()
    gauge_p_atm_pa: float | None = None

    @property
    def n_samples(self) -> int:
        return int(self.t_ns.size)

    @property
    def recovered_fraction(self) -> float:
        """Samples read / (samples read + estimated samples in damaged parts); 1.0 if intact."""
        total = self.n_samples + self.samples_lost_estimate
        if not self.damage:
            return 1.0
        return self.n_samples / total if total else 0.0


def p_atm_from_meta(meta: dict[str, str], path: str) -> float:
    """Ambient pressure in Pa from run metadata (schema.p_atm_pa: ``p_atm_pa``, default
    P_ATM_DEFAULT_PA). Raises InputFileError naming `path` if it is not an ambient pressure."""
    try:
        return p_atm_pa(meta)
    except SchemaError as exc:
        raise InputFileError(path, str(exc)) from None
