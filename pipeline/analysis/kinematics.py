"""Kinematics of one run: velocity, strokes, stick-slip. Pure; the library entry for stages.

    from pipeline.analysis.kinematics import kinematics_params, kinematics_for_run
    kp = kinematics_params(params_dict)            # params.yaml block `kinematics`
    rk = kinematics_for_run(meta, samples, kp)     # -> RunKinematics

`meta` is the run metadata (strings, pipeline/schema.py), `samples` the normalized sample table.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pipeline.analysis.stickslip import (StickSlipParams, per_stroke_totals, rig_threshold,
                                         stick_slip_events)
from pipeline.analysis.strokes import StrokeParams, rest_offset, stroke_table
from pipeline.analysis.velocity import (FLAG_STILL, METHOD_NAME, VelocityParams, noise_floor,
                                        segmented_velocity)
from pipeline.errors import AnalysisError, ParamsError
from pipeline.params import block, build
from pipeline.schema import meta_float

RUN_COLUMNS = ("run_id", "source", "experiment", "exhaust", "samples", "sample_rate_hz",
               "duration_s", "gaps", "dropouts", "irregular_steps", "breaks", "method",
               "cutoff_hz", "v_noise_floor_m_s", "x_noise_m", "still_s", "strokes",
               "full_strokes", "stalled_strokes", "strokes_spanning_gaps", "stick_slip_events",
               "stick_slip_s", "stall_events", "peak_v_extend_m_s", "peak_v_retract_m_s",
               "stroke_speed_m_s", "threshold_m_s", "threshold_basis", "x_rest_m", "x_span_m",
               "position_note")


@dataclass(frozen=True)
class KinematicsParams:
    """params.yaml `kinematics`: three sub-blocks."""

    velocity: VelocityParams = field(default_factory=VelocityParams)
    strokes: StrokeParams = field(default_factory=StrokeParams)
    stick_slip: StickSlipParams = field(default_factory=StickSlipParams)
    # the velocity filter's cut-offs at which the capture runs' events are counted again
    # (cutoff_effect.csv: the count depends on the cut-off); () for none
    cutoff_effect_hz: tuple[float, ...] = (6.0, 8.0, 10.0, 12.0, 15.0)

    def check(self, where: str = "kinematics") -> None:
        for i, f in enumerate(self.cutoff_effect_hz):
            if not (math.isfinite(f) and f > 0):
                raise ParamsError(f"{where}.cutoff_effect_hz[{i}] = {f!r} must be a positive "
                                  f"number (Hz)")


def kinematics_params(params: dict[str, Any]) -> KinematicsParams:
    """Build and check the `kinematics` block of a params.yaml mapping (ParamsError if bad).

    The gap rule's factor is `ingest.gap_factor` (one rule for the inventory's gap count and
    the kinematics' cuts, pipeline/analysis/sampling.py); kinematics.velocity has no own one.
    """
    kin = build(KinematicsParams, block(params, "kinematics"), "kinematics")
    ingest = params.get("ingest")
    if isinstance(ingest, dict) and "gap_factor" in ingest:
        vel = build(VelocityParams, {**block(params, "kinematics").get("velocity", {}),
                                     "gap_factor": ingest["gap_factor"]},
                    "kinematics.velocity (gap_factor from ingest.gap_factor)")
        kin = dataclasses.replace(kin, velocity=vel)
    return kin


@dataclass(frozen=True)
class RunKinematics:
    """Result of `kinematics_for_run`.

    velocity: DataFrame t_s, x_hat_m, v_m_s, flags (uint8, velocity.FLAG_*);
    strokes: the stroke table (strokes.STROKE_COLUMNS + stick_slip_n, stick_slip_s,
    stall_event); events: stick-slip/stall events (stickslip.EVENT_COLUMNS);
    summary: one row of runs.csv as a dict (RUN_COLUMNS).
    """

    run_id: str
    velocity: pd.DataFrame
    strokes: pd.DataFrame
    events: pd.DataFrame
    summary: dict


USED_SAMPLE_COLUMNS = ("t_s", "x_m", "p_r_pa", "valve")   # what kinematics_for_run reads


def kinematics_for_run(meta: dict[str, str], samples: pd.DataFrame,
                       params: KinematicsParams) -> RunKinematics:
    """Velocity, strokes and stick-slip events of one normalized run.

    Needs metadata stroke_m (m); reservoir_volume_m3 is optional (m_captured_kg NaN without).
    Raises AnalysisError (no stroke_m, too few samples) or ParamsError (a window that does not
    fit the run's sample rate or duration).
    """
    run_id = str(meta.get("run_id", ""))
    stroke_m = meta_float(meta, "stroke_m", error=AnalysisError)
    if not (math.isfinite(stroke_m) and stroke_m > 0):
        raise AnalysisError(f"run {run_id}: metadata stroke_m is missing or not positive "
                            f"({meta.get('stroke_m')!r}); strokes cannot be judged")
    v_r = meta_float(meta, "reservoir_volume_m3", error=AnalysisError)
    t = samples["t_s"].to_numpy(dtype=float)
    x = samples["x_m"].to_numpy(dtype=float)
    valve = samples["valve"].to_numpy()
    p_r = samples["p_r_pa"].to_numpy(dtype=float)
    vel = segmented_velocity(t, x, params.velocity)
    params.stick_slip.check_for(vel.dt_s, float(t[-1] - t[0] + vel.dt_s))
    # positions from the rig's own retracted end, so a sensor offset cannot flip a flag
    x_rest, x_span, position_note = rest_offset(vel.x_hat_m, stroke_m, params.strokes)
    x_rel = vel.x_hat_m - (x_rest if math.isfinite(x_rest) else 0.0)
    strokes = stroke_table(t, x_rel, vel.v_m_s, valve, p_r, stroke_m=stroke_m,
                           reservoir_volume_m3=v_r, params=params.strokes, run_id=run_id,
                           gap_steps=vel.gap_steps)
    # the motion threshold scales with the rig (a slow rig's strokes never clear the paper's)
    full = strokes.loc[strokes["full"] & strokes["reached_end"], "peak_v_m_s"].dropna()
    stroke_speed = float(full.median()) if full.size else math.nan
    floor, still_s, x_noise = vel.noise_floor_m_s, vel.still_s, vel.x_noise_m
    flags = vel.flags
    rt = rig_threshold(params.stick_slip, stroke_speed)
    if rt.scale != 1.0:
        # the still periods of the noise floor scale with the rig too (0.02 m/s is the
        # cruise speed of a slow rig), then the threshold is held above the floor
        flags = flags & np.uint8(~FLAG_STILL & 0xFF)
        floor, still_s, x_noise = noise_floor(
            t, x, vel.x_hat_m, vel.v_m_s, params.velocity.still_v_m_s * rt.scale,
            params.velocity.still_min_s, flags, dt_s=vel.dt_s)
        rt = rig_threshold(params.stick_slip, stroke_speed, floor)
    ssp = dataclasses.replace(params.stick_slip, threshold_m_s=rt.threshold_m_s,
                              hysteresis_m_s=rt.hysteresis_m_s)
    events = stick_slip_events(t, x_rel, vel.v_m_s, strokes, stroke_m=stroke_m,
                               params=ssp, run_id=run_id)
    totals = per_stroke_totals(events, len(strokes))
    strokes = strokes.merge(totals, on="stroke", how="left")
    ss = events[events["kind"] == "stick-slip"]

    def peak(direction: str) -> float:
        sel = strokes.loc[strokes["direction"] == direction, "peak_v_m_s"]
        return float(sel.max()) if sel.notna().any() else math.nan

    summary = {
        "run_id": run_id, "source": meta.get("source", ""),
        "experiment": meta.get("experiment", ""), "exhaust": meta.get("exhaust", ""),
        "samples": int(t.size), "sample_rate_hz": 1.0 / vel.dt_s,
        "duration_s": float(t[-1] - t[0]), "gaps": vel.gaps,
        "dropouts": int(np.isnan(x).sum()), "irregular_steps": vel.irregular_steps,
        "breaks": int(vel.breaks.size),
        "method": f"{METHOD_NAME} (cutoff {params.velocity.cutoff_hz:g} Hz)",
        "cutoff_hz": params.velocity.cutoff_hz,
        "v_noise_floor_m_s": floor, "x_noise_m": x_noise,
        "still_s": still_s, "strokes": int(len(strokes)),
        "full_strokes": int(strokes["full"].sum()),
        "stalled_strokes": int(strokes["stalled"].sum()),
        "strokes_spanning_gaps": int((strokes["gaps"] > 0).sum()),
        "stick_slip_events": int(len(ss)), "stick_slip_s": float(ss["duration_s"].sum()),
        "stall_events": int((events["kind"] == "stall").sum()),
        "peak_v_extend_m_s": peak("extend"), "peak_v_retract_m_s": peak("retract"),
        "stroke_speed_m_s": stroke_speed,
        "threshold_m_s": rt.threshold_m_s, "threshold_basis": rt.basis,
        "x_rest_m": x_rest, "x_span_m": x_span, "position_note": position_note,
    }
    # copy=False: the arrays become the columns as they are (by default pandas copies the
    # floats into one block: 86 MB for a one-hour 1 kHz run, for nothing)
    velocity = pd.DataFrame({"t_s": t, "x_hat_m": vel.x_hat_m, "v_m_s": vel.v_m_s,
                             "flags": flags}, copy=False)
    return RunKinematics(run_id=run_id, velocity=velocity, strokes=strokes, events=events,
                         summary=summary)


CUTOFF_COLUMNS = ("run_id", "cutoff_hz", "configured", "stick_slip_events", "stall_events",
                  "stick_slip_s", "threshold_m_s", "note")


def wants_cutoff_effect(meta: dict[str, str]) -> bool:
    """The runs whose events are counted at every cut-off: cyclic capture runs (exhaust to the
    reservoir), where the piston slows, sticks and slips."""
    return (str(meta.get("experiment", "")) == "cyclic"
            and str(meta.get("exhaust", "")) == "reservoir")


def cutoff_effect(meta: dict[str, str], samples: pd.DataFrame, params: KinematicsParams,
                  rk: RunKinematics | None = None) -> pd.DataFrame:
    """Stick-slip and stall event counts of one run at each of params.cutoff_effect_hz.

    The rest of the settings as given; `rk` (the run at the configured cut-off) is reused for
    that row. A cut-off the run's sample rate cannot take is a row with its reason in `note`.
    Columns CUTOFF_COLUMNS.
    """
    rows = []
    for f in params.cutoff_effect_hz:
        configured = f == params.velocity.cutoff_hz
        try:
            r = rk if (configured and rk is not None) else kinematics_for_run(
                meta, samples, dataclasses.replace(
                    params, velocity=dataclasses.replace(params.velocity, cutoff_hz=f)))
        except (AnalysisError, ParamsError) as exc:
            rows.append((str(meta.get("run_id", "")), f, configured, None, None, math.nan,
                         math.nan, str(exc)))
            continue
        sm = r.summary
        rows.append((sm["run_id"], f, configured, sm["stick_slip_events"], sm["stall_events"],
                     sm["stick_slip_s"], sm["threshold_m_s"], ""))
    df = pd.DataFrame(rows, columns=list(CUTOFF_COLUMNS))
    return df.astype({"stick_slip_events": "Int64", "stall_events": "Int64"})
