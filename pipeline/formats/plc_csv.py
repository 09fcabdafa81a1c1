"""The PLC data logger's CSV export (rig-log-format.md, section 3).

Text, UTF-8: ``# key=value`` metadata lines, one header row with units in square brackets,
one row per sample. Pressures are gauge. Time is written from the run's first sample.
The reader (`read_plc_csv`) returns the same normalized columns as the MCAP readers.
"""
from __future__ import annotations

from typing import TextIO

import numpy as np
import pandas as pd

from pipeline.schema import P_ATM_DEFAULT_PA

# logical column -> header name in the PLC export
HEADER_NAMES = {"t_ns": "Time", "x_m": "Position", "p_a_pa": "pA", "p_b_pa": "pB",
                "p_r_pa": "pR", "p_s_pa": "pS", "valve": "Valve"}
DEFAULT_ORDER = ("t_ns", "x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa", "valve")
PRESSURE_COLUMNS = ("p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")
# unit -> factor from the unit to SI (s, m, Pa)
TIME_UNITS = {"ms": 1e-3, "s": 1.0}
POSITION_UNITS = {"mm": 1e-3, "m": 1.0}
PRESSURE_UNITS = {"bar": 1e5, "kPa": 1e3, "Pa": 1.0, "MPa": 1e6}
SEPARATORS = (";", ",")
DECIMALS = (".", ",")


def write_plc_csv(text_stream: TextIO, meta: dict[str, str], columns: dict[str, np.ndarray], *,
                  sep: str = ";", decimal: str = ",", time_unit: str = "ms",
                  position_unit: str = "mm", pressure_unit: str = "bar",
                  column_order: tuple[str, ...] | list[str] | None = None) -> int:
    """Write one run as a PLC CSV export to a text stream; return the number of sample rows.

    meta: run metadata, one ``# key=value`` line each. columns: as for
    `pipeline.formats.mcap_block.write_block_mcap` (``t_ns`` int64 ns since the epoch, ``x_m``
    m, pressures absolute Pa, ``valve`` 0/1). Time is written relative to the first sample in
    `time_unit`; pressures as gauge (meta ``p_atm_pa``, default 101325 Pa) in `pressure_unit`;
    NaN values as empty fields. The ``pR`` column is left out when p_r_pa is NaN throughout.
    `column_order` lists the logical column names (keys of `columns`) in the order wanted.
    Values are written with the shortest repr that round-trips the converted float.

    Raises ValueError on an unknown unit/separator/decimal mark, ``,`` as both separator and
    decimal mark, a column order that is not a permutation of the columns, newlines or ``=``
    problems in metadata, or unequal column lengths.
    """
    if sep not in SEPARATORS:
        raise ValueError(f"sep={sep!r}; expected one of {SEPARATORS}")
    if decimal not in DECIMALS:
        raise ValueError(f"decimal={decimal!r}; expected one of {DECIMALS}")
    if sep == decimal:
        raise ValueError("with ',' as decimal mark the separator must be ';'")
    for unit, table, what in ((time_unit, TIME_UNITS, "time"), (position_unit, POSITION_UNITS,
                              "position"), (pressure_unit, PRESSURE_UNITS, "pressure")):
        if unit not in table:
            raise ValueError(f"{what} unit {unit!r}; expected one of {tuple(table)}")
    t_ns = np.asarray(columns["t_ns"], dtype=np.int64)
    n = t_ns.size
    p_atm_pa = float(meta.get("p_atm_pa", P_ATM_DEFAULT_PA) or P_ATM_DEFAULT_PA)
    present = [c for c in DEFAULT_ORDER
               if not (c == "p_r_pa" and np.all(np.isnan(np.asarray(columns[c], dtype=float))))]
    order = tuple(column_order) if column_order is not None else tuple(DEFAULT_ORDER)
    if sorted(order) != sorted(DEFAULT_ORDER):
        raise ValueError(f"column_order={order!r} is not a permutation of {DEFAULT_ORDER}")
    order = tuple(c for c in order if c in present)

    units = {"t_ns": time_unit, "x_m": position_unit, "valve": None,
             **{c: pressure_unit for c in PRESSURE_COLUMNS}}
    data = {}
    for c in order:
        arr = np.asarray(columns[c])
        if arr.shape != (n,):
            raise ValueError(f"column {c} has shape {arr.shape}; expected ({n},)")
        if c == "t_ns":
            rel_ns = t_ns - t_ns[0] if n else t_ns
            if time_unit == "ms":
                data[c] = rel_ns / 1e6
            else:
                data[c] = rel_ns / 1e9
        elif c == "x_m":
            data[c] = arr.astype(np.float64) * (1000.0 if position_unit == "mm" else 1.0)
        elif c == "valve":
            data[c] = arr.astype(np.int64)
        else:
            data[c] = (arr.astype(np.float64) - p_atm_pa) / PRESSURE_UNITS[pressure_unit]
    headers = [HEADER_NAMES[c] + (f" [{units[c]}]" if units[c] else "") for c in order]
    frame = pd.DataFrame({h: data[c] for h, c in zip(headers, order)})

    for key, value in meta.items():
        key, value = str(key), str(value)
        if "\n" in key + value or "\r" in key + value or "=" in key or not key.strip():
            raise ValueError(f"metadata {key!r}={value!r} cannot be written as a '# key=value' line")
        text_stream.write(f"# {key}={value}\n")
    frame.to_csv(text_stream, sep=sep, decimal=decimal, index=False, lineterminator="\n",
                 na_rep="")
    return n
