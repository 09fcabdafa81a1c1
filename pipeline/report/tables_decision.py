"""The report's tables of the decision validation.json derives from the calibrated models,
each a `Table` of named `Column`s (cells.Column; rows added by column name): where to stop
capturing, leave one supply out, and the what-if of reservoir volume and supply path area."""
from __future__ import annotations

import re

from pipeline.report.cells import (DASH, Column, Table, bar, fmt, fmt_interval, is_num,
                                   natural_key, num, param_label, status_cls,
                                   status_cls_verdict, text)
from pipeline.report.data import Absent, Inputs
from pipeline.report.summary import stop_value_text
from pipeline.report.tables_validation import _verdict_counts, or_dash, status_text


DECISION_COLUMNS = [
    Column("rig", "rig", 8, or_dash), Column("p_s_bar", "P_s (bar)", 6, bar),
    Column("stop", "stop capture at p_r (bar gauge) [interval]", 17),
    Column("source", "from", 17, or_dash),
    Column("exergy", "stored exergy share [interval]", 15),
    Column("strokes", "strokes captured / run", 9),
    Column("peak_speed", "worst peak-speed drop (check)", 14),
    Column("mass_balance", "mass balance error (check)", 14)]



def _validation_rows(inputs: Inputs, key: str, t: Table, what: str) -> list | None:
    """validation.json's list `key`, or None with `t.absent` saying why there is none."""
    v = inputs.validation
    rows = v.get(key) if isinstance(v, dict) else None
    if not isinstance(rows, list) or not rows:
        t.absent = (v.reason if isinstance(v, Absent)
                    else f"validation.json holds no {what} rows")
        return None
    return rows

def decision_table(inputs: Inputs) -> Table:
    """validation.json `decision`: per rig and supply where to stop capturing, the stored
    share of the supplied air's exergy there, and the checks of a run stopped there."""
    t = Table("tab-decision", "Decision: where to stop capturing, per rig and supply pressure",
              DECISION_COLUMNS)
    rows = _validation_rows(inputs, "decision", t, "decision")
    if rows is None:
        return t
    for r in sorted((r for r in rows if isinstance(r, dict)),
                    key=lambda r: (natural_key(text(r.get("rig_id"))), num(r.get("p_s_gauge_pa")))):
        sc, mc = text(r.get("peak_speed_check")), text(r.get("mass_balance_check"))
        drop = (f"{fmt(100 * num(r.get('peak_speed_worst_drop')), '.1f')} % of the first "
                f"(≤ {fmt(100 * num(r.get('peak_speed_tolerance')), '.0f')} %): {sc or DASH}")
        # the error is at the floating-point floor: shown as the bound it is below
        err, tol = num(r.get("mass_balance_error")), num(r.get("mass_balance_tolerance"))
        mass = (f"{'< 1e-12' if is_num(err) and abs(err) < 1e-12 else fmt(err, '.0e')} (allowed "
                f"{fmt(tol, 'g')}): {mc or DASH}")
        t.add({"rig": r.get("rig_id"), "p_s_bar": r.get("p_s_gauge_pa"),
               "stop": stop_value_text(r), "source": r.get("stop_source"),
               "exergy": fmt_interval(r.get("exergy_stored_share"),
                                      r.get("exergy_stored_share_lo"),
                                      r.get("exergy_stored_share_hi")),
               "strokes": f"{fmt(r.get('strokes_captured'), '.0f')} / {fmt(r.get('strokes'), '.0f')}",
               "peak_speed": drop, "mass_balance": mass},
              cls={"peak_speed": status_cls_verdict(sc), "mass_balance": status_cls_verdict(mc)})
    after = (inputs.validation.get("comparisons") or {}).get("after") or {}
    t.note = ("Simulated with each rig's calibrated model: a cyclic run that captures until the "
              "stop pressure, then vents. Exergy relative to the atmosphere, as a share of the "
              "supplied air's flow exergy. Validation verdicts after calibration, out of sample: "
              f"{_verdict_counts(after.get('counts'))}; in sample (fit quality, not validation): "
              f"{_verdict_counts(after.get('counts_in_sample'))}. Experiment values of "
              "source=emulated runs are SYNTHETIC.")
    return t


LOSO_COLUMNS = [
    Column("rig", "rig", 8, or_dash), Column("held_out_bar", "held-out P_s (bar)", 9, bar),
    Column("trained_on_bar", "calibrated on (bar)", 11),
    Column("c_re_experiment", "C_re experiment", 11, lambda v: fmt(v, ".3f")),
    Column("c_re_predicted", "C_re predicted", 11, lambda v: fmt(v, ".3f")),
    Column("difference", "difference (allowed)", 16),
    Column("verdict", "verdict", 8, or_dash, status_cls_verdict),
    Column("tau_c", "τ_c of the held-out runs", 26, _verdict_counts)]


def loso_table(inputs: Inputs) -> Table:
    """validation.json `leave_one_supply_out`: calibrate on two supplies, predict the third's
    knee and C_re (every row out of sample)."""
    t = Table("tab-loso", "Leave one supply out: C_re of a supply the calibration never saw",
              LOSO_COLUMNS)
    v = inputs.validation
    loso = v.get("leave_one_supply_out") if isinstance(v, dict) else None
    folds = loso.get("folds") if isinstance(loso, dict) else None
    if not isinstance(folds, list) or not folds:
        t.absent = (inputs.validation.reason if isinstance(v, Absent)
                    else "validation.json holds no leave-one-supply-out folds (it needs step "
                         "sweeps at three or more supplies on one rig)")
        return t
    for f in folds:
        if not isinstance(f, dict):
            continue
        c = next((k for k in f.get("knee") or [] if k.get("quantity") == "c_re"), {})
        taus = [x for x in f.get("tau_c") or [] if isinstance(x, dict)]
        t.add({"rig": f.get("rig_id"), "held_out_bar": f.get("held_out_supply_gauge_pa"),
               "trained_on_bar": ", ".join(bar(p) for p in f.get("trained_on_supply_gauge_pa") or []),
               "c_re_experiment": c.get("experiment"), "c_re_predicted": c.get("simulation"),
               "difference": f"{fmt(c.get('difference'), '+.3f')} (±{fmt(c.get('allowed'), '.2f')})",
               "verdict": text(c.get("verdict")),
               "tau_c": {k: sum(1 for x in taus if x.get("verdict") == k)
                         for k in ("pass", "fail", "n/a")}})
    t.note = ("Per rig with step sweeps at three or more supplies: the model calibrated on the "
              "step runs of the other supplies predicts the held-out supply's τ_c of every step "
              "run and its knee and C_re; every row is out of sample.")
    return t


def _param_list(names: str) -> str:
    """'B_kg_s, hose_volume_r_m3' (comma or semicolon separated) -> human labels."""
    return ", ".join(param_label(n.strip()) for n in re.split(r"[;,]", names) if n.strip())


WHATIF_COLUMNS = [
    Column("rig", "rig", 8, or_dash), Column("p_s_bar", "P_s (bar)", 6, bar),
    Column("volume_l", "reservoir volume (L)", 12),
    Column("area_mm2", "supply path area (mm²)", 10, lambda a: fmt(num(a) * 1e6, ".3g")),
    Column("area_factor", "× calibrated area", 9, lambda f: fmt(f, ".2g")),
    Column("c_re", "C_re [interval]", 25), Column("draws", "draws used / failed", 10),
    Column("knee_bar", "knee p_r0 (bar)", 9, bar),
    Column("status", "status", 11, lambda st: status_text(st) if st else DASH, status_cls)]


def whatif_table(inputs: Inputs) -> Table:
    """validation.json `whatif`: C_re of the calibrated model over reservoir volume and supply
    path area, per rig and supply pressure, each with its interval from the calibration's
    parameter draws (draws used / failed). Rows: as calibrated, the volumes, the areas."""
    t = Table("tab-whatif", "What-if: C_re against reservoir volume and supply path area "
              "(calibrated model, interval from the calibration's uncertainty)", WHATIF_COLUMNS)
    rows = _validation_rows(inputs, "whatif", t, "what-if")
    if rows is None:
        return t
    rows = [r for r in rows if isinstance(r, dict)]
    for r in sorted(rows, key=lambda r: (text(r.get("rig_id")), num(r.get("p_s_gauge_pa")),
                                         not r.get("as_calibrated"),
                                         num(r.get("supply_area_factor")) != 1.0,
                                         num(r.get("supply_area_factor")),
                                         num(r.get("reservoir_volume_m3")))):
        vol = fmt(num(r.get("reservoir_volume_m3")) * 1e3, ".2g")
        t.add({"rig": r.get("rig_id"), "p_s_bar": r.get("p_s_gauge_pa"),
               "volume_l": f"{vol} (as calibrated)" if r.get("as_calibrated") else vol,
               "area_mm2": r.get("supply_area_m2"), "area_factor": r.get("supply_area_factor"),
               "c_re": ("withheld" if r.get("withheld") else
                        fmt_interval(r.get("c_re"), r.get("c_re_lo"), r.get("c_re_hi"))),
               "draws": f"{fmt(r.get('draws'), '.0f')} / {fmt(r.get('draws_failed'), '.0f')}",
               "knee_bar": r.get("knee_gauge_pa"), "status": text(r.get("status"))})
    rigs: dict[str, list[dict]] = {}
    for r in rows:
        rigs.setdefault(text(r.get("rig_id")) or DASH, []).append(r)
    parts = []
    for rig, rr in sorted(rigs.items()):
        held = next((text(r.get("withheld_reason")) for r in rr if r.get("withheld")), "")
        if held:        # the calibration cannot carry a prediction: as c_re_predicted
            parts.append(f"{rig}: withheld, as its predicted C_re ({held})")
            continue
        if not any(is_num(r.get("c_re_lo")) for r in rr):
            why = next((text(r.get("interval_reason")) for r in rr if r.get("interval_reason")),
                       "")
            parts.append(f"{rig}: no interval ({why or 'not given'})")
            continue
        weak = next((text(r.get("knobs_not_identifiable")) for r in rr
                     if r.get("knobs_not_identifiable")), "")
        shared = any(r.get("jacobian") == "shared" for r in rr)
        parts.append(f"{rig}: {'one linearization per supply' if shared else 'one per row'}"
                     + (f"; not identifiable: {_param_list(weak)} (propagated linearly: "
                        "the interval may be too narrow)" if weak else ""))
    t.note = ("Step sweeps simulated with each rig's calibrated model (noise-free), the knee "
              "found as for the measured sweeps. Interval (95 %): the calibration's parameter "
              "draws propagated to C_re (τ_c linearized in the fitted parameters, the knee "
              "found for each draw's curve; a draw without a knee counts as failed). "
              + "; ".join(parts) + ". Synthetic where the calibration runs are.")
    return t
