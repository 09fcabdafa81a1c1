"""Checks and normalization of one `LogRun` into a schema sample table (pure: no files).

`normalize(run, params, where)` returns a `Normalized`: the verdict (`ok`, `recovered`,
`rejected`), the reasons, the findings that go into the inventory (sample rate, gaps,
dropouts, duplicates), and, unless rejected, the run metadata and the sample table exactly per
pipeline.schema (t_s from the run's first sample, SI units, absolute pressures, valve int8).

Every problem is a line in `reasons` (rejections and salvage) or `notes` (remarks that do not
change the verdict), naming the column, the count, the first sample and its value.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime

import numpy as np
import pandas as pd

from pipeline.analysis.sampling import gap_steps, median_step
from pipeline.errors import SchemaError
from pipeline.formats.logrun import SIGNALS, LogRun
from pipeline.ingest.params import IngestParams
from pipeline.schema import (NS_PER_S, P_ATM_DEFAULT_PA, SAMPLE_COLUMNS, check_metadata, meta_float,
                            validate_samples)

PRESSURES = ("p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")
OK, RECOVERED, REJECTED = "ok", "recovered", "rejected"


@dataclass
class Normalized:
    """Result of checking one run. `samples` and `meta` are None when rejected."""

    status: str
    reasons: list[str]
    notes: list[str]
    findings: dict
    meta: dict[str, str] | None = None
    samples: pd.DataFrame | None = field(default=None, repr=False)


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _float_meta(meta: dict[str, str], key: str) -> float | None:
    """A finite number of the metadata, else None (check_metadata reports a bad one)."""
    return meta_float(meta, key, None, finite=True, lenient=True)


def time_findings(t_ns: np.ndarray, gap_factor: float, *, dt: np.ndarray | None = None) -> dict:
    """Sample-interval statistics of strictly increasing int64 times (ns).

    Returns sample_rate_hz (1 / median interval), dt_jitter_s (standard deviation of the
    intervals that are not gaps), n_gaps (intervals > gap_factor x median), longest_gap_s and
    duration_s. Empty values (NaN, 0) for fewer than two samples. `dt` may pass in
    np.diff(t_ns) when the caller has it already (it is not modified).
    """
    out = {"duration_s": 0.0, "sample_rate_hz": float("nan"), "dt_jitter_s": float("nan"),
           "n_gaps": 0, "longest_gap_s": 0.0}
    if t_ns.size < 2:
        return out
    if dt is None:
        dt = np.diff(t_ns)
    med = median_step(dt)
    gaps = gap_steps(dt, med, gap_factor)     # the one gap rule (pipeline/analysis/sampling.py)
    n_gaps = int(np.count_nonzero(gaps))
    regular = dt[~gaps] if n_gaps else dt  # no copy in the common case without gaps
    out["duration_s"] = (int(t_ns[-1]) - int(t_ns[0])) / NS_PER_S
    out["sample_rate_hz"] = NS_PER_S / med if med > 0 else float("nan")
    out["dt_jitter_s"] = float(np.std(regular)) / NS_PER_S if regular.size else float("nan")
    out["n_gaps"] = n_gaps
    out["longest_gap_s"] = float(dt[gaps].max()) / NS_PER_S if n_gaps else 0.0
    return out


def _duplicates(run: LogRun) -> np.ndarray:
    """Boolean mask of samples that repeat an earlier sample exactly (same time, same values)."""
    frame = pd.DataFrame({"t_ns": run.t_ns, **run.signals, "valve": run.valve})
    return frame.duplicated(keep="first").to_numpy()


def normalize(run: LogRun, params: IngestParams, where: str) -> Normalized:
    """Check one run and build its schema sample table. Never raises for bad data.

    where: the file name, used in messages. Rejections: missing/invalid metadata or run_id,
    time not increasing (after removing exact duplicates), non-finite time, infinite values,
    too many dropouts, negative or impossible pressures, gauge/absolute confusion, position far
    outside the stroke, valve other than 0/1, a run shorter than min_samples/min_duration_s.
    Recovered: damage skipped by the reader, or exact duplicate samples removed.
    """
    notes: list[str] = list(run.notes)
    rejected: list[str] = []
    time_increasing = True     # a flag, not a test on the message text (issue 28)
    recovered: list[str] = []
    meta = dict(run.meta)
    findings: dict = {"n_samples_read": run.n_samples, "n_duplicates_removed": 0,
                      "n_dropouts": 0, "recovered_fraction": run.recovered_fraction,
                      "t0_ns": None}

    # --- metadata
    try:
        check_metadata(meta, max_run_id_chars=params.max_run_id_chars)
    except SchemaError as exc:
        rejected.append(f"metadata: {exc}")
    rejected.extend(_metadata_ranges(meta, params))
    if not str(meta.get("source", "")).strip():
        notes.append("metadata has no source; assumed 'rig'")
        meta["source"] = "rig"
    started = str(meta.get("started_at", "")).strip()
    if started:
        try:
            stamp = datetime.fromisoformat(started)
            if stamp.tzinfo is None:
                notes.append(f"started_at={started!r} has no UTC offset")
        except ValueError:
            notes.append(f"started_at={started!r} is not ISO 8601")
    else:
        notes.append("metadata has no started_at")

    # --- damage found by the reader
    if run.damage:
        recovered.append(f"damaged file, kept {run.n_samples} sample(s), about "
                         f"{100 * run.recovered_fraction:.1f}% of what it held: "
                         + "; ".join(run.damage))

    t_ns, signals, valve = run.t_ns, dict(run.signals), run.valve
    n = t_ns.size
    dt = None  # np.diff of the final t_ns, reused by time_findings
    if n == 0:
        rejected.append("no samples")
    # --- time: span first (python ints: np.diff could overflow int64 beyond it), then order
    span_ok = True
    if n > 1:
        lo, hi = int(t_ns.min()), int(t_ns.max())
        if hi - lo > params.max_duration_s * NS_PER_S:
            span_ok = False
            k = int(np.argmax(t_ns)) if hi - int(t_ns[0]) >= int(t_ns[0]) - lo else \
                int(np.argmin(t_ns))
            rejected.append(f"time spans {(hi - lo) / NS_PER_S:.6g} s, more than max_duration_s="
                            f"{params.max_duration_s:g}: a wrong timestamp (sample {k}, t_ns "
                            f"{int(t_ns[k])})")
    if n > 1 and span_ok:
        dt = np.diff(t_ns)
        if not np.all(dt > 0):
            dup = _duplicates(run)
            if dup.any():
                keep = ~dup
                t_ns, valve = t_ns[keep], valve[keep]
                signals = {k: v[keep] for k, v in signals.items()}
                findings["n_duplicates_removed"] = int(dup.sum())
                recovered.append(f"removed {int(dup.sum())} duplicated sample(s) (same time and "
                                 f"values), first at sample {_first(dup)}")
                dt = np.diff(t_ns)
            if not np.all(dt > 0):
                repeated, backward = dt == 0, dt < 0
                k = _first(dt <= 0)
                time_increasing = False
                rejected.append(f"time not increasing: {int(repeated.sum())} repeated and "
                                f"{int(backward.sum())} backward step(s), first at sample "
                                f"{k + 1} (t_ns {int(t_ns[k])} -> {int(t_ns[k + 1])})")
    n = t_ns.size

    # --- values
    if n:
        if valve.min() < 0 or valve.max() > 1:
            bad = (valve < 0) | (valve > 1)
            k = _first(bad)
            rejected.append(f"column valve: {int(bad.sum())} value(s) other than 0/1, first at "
                            f"sample {k} (value {int(valve[k])})")
        n_dropouts = 0
        for name in SIGNALS:
            col = signals[name]
            with np.errstate(over="ignore", invalid="ignore"):
                total = np.add.reduce(col)
            if np.isfinite(total):  # the common case, one pass: NaN or inf make the sum so
                continue  # (a sum that overflows falls through to the exact checks below)
            inf = np.isinf(col)
            if inf.any():
                k = _first(inf)
                rejected.append(f"column {name}: {int(inf.sum())} infinite value(s), first at "
                                f"sample {k} ({float(col[k])})")
            nan = np.isnan(col)
            n_nan = int(nan.sum())
            if n_nan == n:
                if name == "x_m":
                    rejected.append("column x_m: no position values at all")
                elif name == "p_r_pa" and meta.get("exhaust") == "reservoir":
                    notes.append("exhaust=reservoir but the file has no reservoir pressure")
                elif name != "p_r_pa":
                    notes.append(f"column {name}: no values at all")
                continue
            if n_nan:
                n_dropouts += n_nan
                frac = n_nan / n
                msg = (f"column {name}: {n_nan} missing value(s) ({100 * frac:.2f}%), first at "
                       f"sample {_first(nan)}")
                if frac > params.max_dropout_fraction:
                    rejected.append(msg + f"; more than max_dropout_fraction="
                                          f"{params.max_dropout_fraction}")
                else:
                    notes.append(msg)
        findings["n_dropouts"] = n_dropouts
        rejected.extend(_physical_checks(signals, meta, params, valve))

    # --- length
    tf = (time_findings(t_ns, params.gap_factor, dt=dt) if time_increasing and span_ok
          else time_findings(np.sort(t_ns), params.gap_factor) if span_ok
          else time_findings(t_ns[:1], params.gap_factor))
    findings.update(tf)
    if n and (n < params.min_samples or tf["duration_s"] < params.min_duration_s):
        rejected.append(f"run too short: {n} sample(s) over {tf['duration_s']:.3g} s; at least "
                        f"min_samples={params.min_samples} over min_duration_s="
                        f"{params.min_duration_s} s needed")
    if tf["n_gaps"]:
        notes.append(f"{tf['n_gaps']} gap(s) longer than {params.gap_factor} x the median "
                     f"interval, longest {tf['longest_gap_s']:.6g} s")
    findings["n_samples"] = int(n)
    if n and run.t_absolute:
        findings["t0_ns"] = int(t_ns[0])

    if rejected:
        return Normalized(REJECTED, rejected + recovered, notes, findings)
    t_rel = np.empty(n, dtype=np.float64)  # (t_ns - t_ns[0]) / NS_PER_S, exact int64 difference
    np.subtract(t_ns, t_ns[0], out=t_rel, casting="unsafe")
    t_rel /= NS_PER_S
    cols = {"t_s": t_rel, **signals, "valve": valve}
    samples = pd.DataFrame({c.name: np.asarray(cols[c.name]).astype(c.dtype, copy=False)
                            for c in SAMPLE_COLUMNS}, copy=False)
    try:
        validate_samples(samples, where=where)
    except SchemaError as exc:  # a check above missed something: still a clean rejection
        return Normalized(REJECTED, [str(exc)] + recovered, notes, findings)
    return Normalized(RECOVERED if recovered else OK, recovered, notes, findings, meta, samples)


_MEDIAN_SAMPLES = 100_000


def _metadata_ranges(meta: dict[str, str], params: IngestParams) -> list[str]:
    """Metadata pressures that cannot be right whatever was measured."""
    out = []
    supply = _float_meta(meta, "supply_gauge_pa")
    if supply is not None and not (params.min_supply_gauge_pa <= supply
                                   <= params.max_supply_gauge_pa):
        out.append(f"metadata: supply_gauge_pa={supply:.6g} Pa is outside "
                   f"[{params.min_supply_gauge_pa:g}, {params.max_supply_gauge_pa:g}] Pa "
                   "(min/max_supply_gauge_pa): wrong unit?")
    p_r0 = _float_meta(meta, "reservoir_initial_gauge_pa")
    if p_r0 is not None:
        tol = params.metadata_pressure_tolerance_pa
        top = (supply if supply is not None else params.max_supply_gauge_pa) + tol
        if not -tol <= p_r0 <= top:
            out.append(f"metadata: reservoir_initial_gauge_pa={p_r0:.6g} Pa is outside "
                       f"[{-tol:g}, {top:.6g}] Pa (between atmosphere and the supply, "
                       "+- metadata_pressure_tolerance_pa): wrong unit?")
    return out


def _before_step(valve: np.ndarray) -> slice:
    """The samples before the first valve change (the step), at least the first one."""
    if valve.size == 0:
        return slice(0, 0)
    change = np.flatnonzero(valve != valve[0])
    end = int(change[0]) if change.size else valve.size
    return slice(max(0, end - _MEDIAN_SAMPLES), max(end, 1))


def _metadata_vs_measured(signals: dict[str, np.ndarray], valve: np.ndarray,
                          meta: dict[str, str], params: IngestParams, p_atm: float,
                          skip: set[str]) -> list[str]:
    """Metadata supply and initial reservoir pressure against the sensors before the step."""
    out = []
    window = _before_step(valve)
    for key, col in (("supply_gauge_pa", "p_s_pa"), ("reservoir_initial_gauge_pa", "p_r_pa")):
        nominal = _float_meta(meta, key)
        if nominal is None or col in skip:
            continue
        values = signals[col][window]
        if not np.isfinite(values).any():
            continue  # no sensor (or only dropouts) there: nothing to compare with
        measured = float(np.nanmedian(values)) - p_atm
        tol = (params.metadata_pressure_tolerance_pa
               + params.metadata_pressure_tolerance_rel * abs(nominal))
        if abs(measured - nominal) > tol:
            out.append(f"metadata {key}={nominal:.6g} Pa disagrees with the measured {col} "
                       f"before the step ({measured:.6g} Pa gauge, median of samples "
                       f"{window.start}-{window.stop - 1}) by more than {tol:.6g} Pa "
                       "(metadata_pressure_tolerance_pa/_rel)")
    return out


def _subsample(col: np.ndarray) -> np.ndarray:
    """Every k-th value, at most about 100 000: enough for the medians of the gauge checks."""
    step = max(1, col.size // _MEDIAN_SAMPLES)
    return col[::step]


def _physical_checks(signals: dict[str, np.ndarray], meta: dict[str, str],
                     params: IngestParams, valve: np.ndarray) -> list[str]:
    """Impossible values and gauge/absolute confusion; one message per problem found."""
    out = []
    for name in PRESSURES:
        col = signals[name]
        # fmin/fmax reductions skip NaN: one cheap pass each, masks only when needed
        if not (np.fmin.reduce(col) < 0 or np.fmax.reduce(col) > params.max_abs_pressure_pa):
            continue
        with np.errstate(invalid="ignore"):
            neg = col < 0
            high = col > params.max_abs_pressure_pa
        if neg.any():
            k = _first(neg)
            out.append(f"column {name}: {int(neg.sum())} negative absolute pressure(s), first at "
                       f"sample {k} ({col[k]:.6g} Pa): gauge values taken as absolute?")
        if high.any():
            k = _first(high)
            out.append(f"column {name}: {int(high.sum())} value(s) above max_abs_pressure_pa="
                       f"{params.max_abs_pressure_pa:g}, first at sample {k} ({col[k]:.6g} Pa): "
                       "wrong unit?")
    p_atm = _float_meta(meta, "p_atm_pa") or P_ATM_DEFAULT_PA
    # Gauge/absolute: the supply sensor should read the nominal supply + p_atm.
    supply_gauge = _float_meta(meta, "supply_gauge_pa")
    p_s = _subsample(signals["p_s_pa"])
    if supply_gauge is not None and np.isfinite(p_s).any():
        med = float(np.nanmedian(p_s))
        expected = supply_gauge + p_atm
        if abs(med - (expected - p_atm)) < abs(med - expected) and supply_gauge > p_atm:
            out.append(f"column p_s_pa: median {med:.6g} Pa is the nominal supply as gauge "
                       f"({supply_gauge:.6g} Pa), not absolute ({expected:.6g} Pa): gauge values "
                       "labelled absolute")
        elif abs(med - (expected + p_atm)) < abs(med - expected):
            out.append(f"column p_s_pa: median {med:.6g} Pa is near nominal supply + 2 p_atm "
                       f"({expected + p_atm:.6g} Pa): absolute values labelled gauge")
    flagged = {name for name in PRESSURES if any(m.startswith(f"column {name}") for m in out)}
    if not any(m.startswith("metadata") for m in _metadata_ranges(meta, params)):
        out.extend(_metadata_vs_measured(signals, valve, meta, params, p_atm, flagged))
    # The lower chamber is vented to atmosphere (or the reservoir): never near 0 Pa absolute.
    low = np.fmin(_subsample(signals["p_a_pa"]), _subsample(signals["p_b_pa"]))
    if np.isfinite(low).any():
        med_low = float(np.nanmedian(low))
        if med_low < params.gauge_check_fraction * p_atm:
            out.append(f"columns p_a_pa/p_b_pa: the vented chamber's median pressure is "
                       f"{med_low:.6g} Pa, below {params.gauge_check_fraction} x p_atm: gauge "
                       "values labelled absolute")
    x = signals["x_m"]
    stroke = _float_meta(meta, "stroke_m")
    tol = params.position_tolerance_m
    lo, hi = (-tol, stroke + tol) if stroke is not None else (-params.position_limit_m,
                                                              params.position_limit_m)
    if x.size and (np.fmin.reduce(x) < lo or np.fmax.reduce(x) > hi):
        with np.errstate(invalid="ignore"):
            outside = (x < lo) | (x > hi)
        k = _first(outside)
        what = (f"[0, stroke_m={stroke:g}] +- {tol:g} m" if stroke is not None
                else f"+-position_limit_m={params.position_limit_m:g} m (no stroke_m)")
        out.append(f"column x_m: {int(outside.sum())} value(s) outside {what}, first at "
                   f"sample {k} ({x[k]:.6g} m): wrong unit or sensor fault?")
    return out
