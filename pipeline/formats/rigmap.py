"""Signals read through a rig profile -> a `LogRun`: units, scale and offset, gauge/absolute,
the valve (a column, a digital channel with a threshold, or derived from motion), and signals
with their own time bases joined on time within a stated tolerance.

The readers of the profile dialects (pipeline.formats.dialects for CSV, pipeline.formats.topics
for MCAP) hand over one `Channel` per rig field; `build_logrun` does the rest. Pure: arrays in,
a LogRun out; errors name the file, the source column/topic and the profile key.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.errors import InputFileError
from pipeline.formats.logrun import SIGNALS, LogRun, p_atm_from_meta
from pipeline.formats.profile import (PRESSURE_FIELDS, PROFILE_POSITION_UNITS,
                                      PROFILE_PRESSURE_UNITS, PROFILE_TIME_UNITS,
                                      REQUIRED_FIELDS, ColumnSpec, Profile)
from pipeline.schema import NS_PER_S

#: the valve derived from motion switches when the position has moved this fraction of the
#: run's position range away from its last extreme (hysteresis against sensor noise)
DERIVE_HYSTERESIS_FRACTION = 0.1
#: ... and at the last sample before that within this fraction of the range of the extreme
#: (where the motion began, not where the extreme's noise peaked)
DERIVE_ONSET_FRACTION = 0.02
DERIVED_VALVE_KEY = "valve_source"
DERIVED_VALVE_VALUE = "derived-from-motion"


@dataclass
class Channel:
    """One rig field as read: values in the source's unit and its own times (ns), or
    t_ns None when it shares the file's single time column."""

    spec: ColumnSpec
    values: np.ndarray
    t_ns: np.ndarray | None = None


def time_to_ns(values: np.ndarray, unit: str) -> np.ndarray:
    """Times in `unit` (a key of PROFILE_TIME_UNITS) -> int64 ns, rounded."""
    factor_ns = PROFILE_TIME_UNITS[unit] * NS_PER_S
    return np.rint(np.asarray(values, dtype=np.float64) * factor_ns).astype(np.int64)


def _unit_factor(spec: ColumnSpec, path: str, key: str) -> float:
    table = PROFILE_POSITION_UNITS if spec.rig_field == "x_m" else PROFILE_PRESSURE_UNITS
    if spec.unit is None:
        raise InputFileError(path, f"{spec.rig_field} ({spec.source()!r}) has no unit: write "
                                   f"{key}.unit in the profile (one of {', '.join(table)})")
    if spec.unit not in table:
        raise InputFileError(path, f"{spec.rig_field} ({spec.source()!r}) has unknown unit "
                                   f"{spec.unit!r}: write {key}.unit in the profile "
                                   f"(one of {', '.join(table)})")
    return table[spec.unit]


def to_si(spec: ColumnSpec, values: np.ndarray, p_atm_pa: float, path: str) -> np.ndarray:
    """Position in m or absolute pressure in Pa from the source's values:
    (value x scale + offset) x unit factor, plus p_atm for a gauge pressure."""
    key = f"columns.{spec.rig_field}"
    factor = _unit_factor(spec, path, key)
    out = (np.asarray(values, dtype=np.float64) * spec.scale + spec.offset) * factor
    if spec.rig_field in PRESSURE_FIELDS:
        if spec.reference is None:
            raise InputFileError(path, f"{spec.rig_field} ({spec.source()!r}): gauge or "
                                       f"absolute? write {key}.reference: gauge|absolute")
        if spec.reference == "gauge":
            out = out + p_atm_pa
    return out


def valve_command(spec: ColumnSpec, values: np.ndarray, path: str) -> np.ndarray:
    """0/1 command from a valve column: as written (1/0, TRUE/FALSE already 1/0), or an analog
    or digital signal above `threshold` = extend. A value that is neither 0 nor 1 without a
    threshold is an error naming the column, the value and the key that would map it."""
    v = np.asarray(values, dtype=np.float64)
    if np.isnan(v).any():
        i = int(np.flatnonzero(np.isnan(v))[0])
        raise InputFileError(path, f"valve ({spec.source()!r}) has no value at sample {i}")
    if spec.threshold is not None:
        cmd = (v > spec.threshold).astype(np.int8)
    else:
        bad = ~np.isin(v, (0.0, 1.0))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputFileError(path, f"valve ({spec.source()!r}) holds {v[i]!r} at sample {i}, "
                                       "not 0/1: for an analog or digital signal write "
                                       "columns.valve.threshold (above = extend)")
        cmd = v.astype(np.int8)
    return (1 - cmd).astype(np.int8) if spec.invert else cmd


def derive_valve_from_motion(x_m: np.ndarray) -> np.ndarray:
    """The command a run must have had, from its position: 1 (extend) once the piston has
    risen by DERIVE_HYSTERESIS_FRACTION x the position range from its minimum, 0 (retract)
    once it has fallen by as much from its maximum. NaN positions keep the state. The command
    switches where the motion began, not where the
    hysteresis was crossed: at the last sample within DERIVE_ONSET_FRACTION of the range of the
    extreme. Before the first motion the command is the opposite of it."""
    x = np.asarray(x_m, dtype=np.float64)
    n = x.size
    cmd = np.zeros(n, np.int8)
    finite = np.flatnonzero(np.isfinite(x))
    if finite.size < 2:
        return cmd
    span = float(np.nanmax(x) - np.nanmin(x))
    if span <= 0:
        return cmd
    h = DERIVE_HYSTERESIS_FRACTION * span
    band = DERIVE_ONSET_FRACTION * span
    state = None
    lo_i = hi_i = int(finite[0])
    switches: list[tuple[int, int]] = []
    for i in finite.tolist():
        xi = x[i]
        if xi < x[lo_i]:
            lo_i = i
        if xi > x[hi_i]:
            hi_i = i
        if state != 1 and xi - x[lo_i] > h:
            switches.append((_onset(x, lo_i, i, x[lo_i] + band, below=True), 1))
            state, hi_i = 1, i
        elif state != 0 and x[hi_i] - xi > h:
            switches.append((_onset(x, hi_i, i, x[hi_i] - band, below=False), 0))
            state, lo_i = 0, i
    if not switches:
        return cmd
    cmd[:] = 1 - switches[0][1]
    for at, value in switches:
        cmd[at:] = value
    return cmd


def _onset(x: np.ndarray, start: int, stop: int, level: float, *, below: bool) -> int:
    """The last index in [start, stop] where x is still at or beyond `level` on the extreme's
    side (NaN never is): where the motion away from the extreme began."""
    seg = x[start:stop + 1]
    near = np.flatnonzero(seg <= level if below else seg >= level)
    return start + int(near[-1]) if near.size else start


def join_on_time(base_t_ns: np.ndarray, t_ns: np.ndarray, values: np.ndarray,
                 tolerance_ns: int) -> tuple[np.ndarray, int]:
    """Values of a signal with its own times at the base times: the nearest sample within
    `tolerance_ns`, NaN where none is that close. Returns (values, samples left unmatched)."""
    base = np.asarray(base_t_ns, dtype=np.int64)
    t = np.asarray(t_ns, dtype=np.int64)
    v = np.asarray(values, dtype=np.float64)
    out = np.full(base.size, np.nan)
    if t.size == 0 or base.size == 0:
        return out, int(base.size)
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    j = np.clip(np.searchsorted(t, base), 1, t.size - 1) if t.size > 1 else np.zeros(
        base.size, np.int64)
    if t.size > 1:
        left_closer = np.abs(base - t[j - 1]) <= np.abs(t[j] - base)
        j = np.where(left_closer, j - 1, j)
    dist = np.abs(base - t[j])
    ok = dist <= tolerance_ns
    out[ok] = v[j[ok]]
    return out, int((~ok).sum())


def hold_on_time(base_t_ns: np.ndarray, t_ns: np.ndarray, values: np.ndarray) -> np.ndarray:
    """A command at the base times: the last value at or before each time (a command holds
    until the next one; loggers publish it on change). NaN before the first command."""
    t = np.asarray(t_ns, dtype=np.int64)
    v = np.asarray(values, dtype=np.float64)
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    j = np.searchsorted(t, np.asarray(base_t_ns, dtype=np.int64), side="right") - 1
    out = np.full(j.size, np.nan)
    ok = j >= 0
    out[ok] = v[j[ok]]
    return out


def missing_fields_message(profile: Profile, found: list[str], what: str) -> str | None:
    """Which required rig fields the profile does not map, with the keys that would map
    them and what the file holds; None when all are mapped."""
    missing = [f for f in REQUIRED_FIELDS if f not in profile.columns]
    if not missing:
        return None
    example = "{topic: ..., field: ...}" if profile.is_mcap else "{name: ..., unit: ...}"
    hints = []
    for f in missing:
        if f == "valve":
            hints.append("columns.valve: " + example + " or {derive: motion}")
        elif f in PRESSURE_FIELDS:
            hints.append(f"columns.{f}: " + example[:-1] + ", reference: gauge|absolute}")
        else:
            hints.append(f"columns.{f}: " + example)
    return (f"the profile ({profile.path}) maps no source to {', '.join(missing)} (required: "
            f"{', '.join(REQUIRED_FIELDS)}); {what}: {', '.join(found) or 'none'}; write "
            + "; ".join(hints))


def build_logrun(path: str, profile: Profile, meta: dict[str, str], channels: dict[str, Channel],
                 t_ns: np.ndarray | None, *, t_absolute: bool, fmt: str,
                 notes: list[str] | None = None) -> LogRun:
    """The LogRun of a profile-read file. `t_ns`: the single time column (ns), or None when
    every channel has its own times (then they are joined on the times of the
    `join.base` field within `join.tolerance_ms`)."""
    notes = list(notes or [])
    p_atm_pa = p_atm_from_meta(meta, path)
    if t_ns is None:
        base_field = profile.join_base if profile.join_base in channels else "x_m"
        if base_field not in channels or channels[base_field].t_ns is None:
            raise InputFileError(path, f"no time base: join.base {profile.join_base!r} is not "
                                       "a mapped signal with its own times")
        t_ns = channels[base_field].t_ns
        tol_ns = int(round(profile.join_tolerance_ms * 1e6))
        joined = {}
        for name, ch in channels.items():
            if ch.t_ns is None:
                joined[name] = ch.values
                continue
            if name == base_field:
                joined[name] = np.asarray(ch.values, dtype=np.float64)
                continue
            if name == "valve":
                joined[name] = hold_on_time(t_ns, ch.t_ns, ch.values)
                continue
            vals, unmatched = join_on_time(t_ns, ch.t_ns, ch.values, tol_ns)
            if unmatched:
                notes.append(f"{name} ({ch.spec.source()}): {unmatched} of {t_ns.size} samples "
                             f"have no value within join.tolerance_ms={profile.join_tolerance_ms}"
                             f" of the {base_field} times (left empty)")
            joined[name] = vals
        values = joined
        if "valve" in values and channels["valve"].t_ns is not None:
            before = int(np.isnan(values["valve"]).sum())  # NaN only before the first command
            if before:
                if before == t_ns.size:
                    raise InputFileError(path, f"valve ({channels['valve'].spec.source()}): no "
                                               "command at or before any sample")
                notes.append(f"{before} samples before the first valve command "
                             f"({channels['valve'].spec.source()}) dropped")
                t_ns = t_ns[before:]
                values = {k: v[before:] for k, v in values.items()}
    else:
        values = {name: ch.values for name, ch in channels.items()}
    signals = {}
    for name in SIGNALS:
        if name in channels:
            signals[name] = to_si(channels[name].spec, values[name], p_atm_pa, path)
        else:
            signals[name] = np.full(t_ns.size, np.nan)
    vspec = profile.columns.get("valve")
    meta = dict(meta)
    if vspec is not None and vspec.derive == "motion":
        valve = derive_valve_from_motion(signals["x_m"])
        meta[DERIVED_VALVE_KEY] = DERIVED_VALVE_VALUE
        notes.append("valve command derived from the motion (profile columns.valve.derive: "
                     "motion), not measured")
    else:
        valve = valve_command(vspec, values["valve"], path)
        meta.setdefault(DERIVED_VALVE_KEY, "measured")
    gauge = tuple(n for n in SIGNALS if n in channels and channels[n].spec.reference == "gauge")
    return LogRun(fmt, meta, np.asarray(t_ns, dtype=np.int64), t_absolute, signals, valve,
                  notes=notes, gauge_fields=gauge, gauge_p_atm_pa=p_atm_pa if gauge else None)
