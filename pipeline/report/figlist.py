"""The report's figures as a registry: one `FigureSpec` per figure (id, title, caption, where
it goes, builder). A builder draws from `Inputs` and returns the matplotlib Figure (and an
optional sentence appended to the caption), or raises `NotAvailable(reason)`;
`draw_figure_task` draws one (a worker's task, `registry_figure_task`), numbered in registry
order, as a `FigureOut` (inline SVG).

Adding a figure: write `def build_x(inputs, params, reference) -> Figure | (Figure, str)` here
and append `FigureSpec("fig-x", "title", "caption", build_x)` to FIGURES (docs/reports.md).
"""
from __future__ import annotations

import contextlib
import gc
import math
import pickle
import re
from dataclasses import dataclass
from typing import Callable

import matplotlib
import matplotlib.ticker
import numpy as np
import pandas as pd

from pipeline.cache.memo import (Memo, active_memo, memo_counts, memo_scope, no_memo,
                                 worker_memo)
from pipeline.report import figures as F
from pipeline.report.cells import (PA_PER_BAR, FigureOut, comparison_label, frame_or, is_num,
                                   natural_key, num, text)
from pipeline.report.data import Absent, Inputs, paper_rows, step_table
from pipeline.report.params import ReportParams
from pipeline.report.selection import (events, knee_rows, meta_float, most_events_run, no_runs,
                                    p_atm, pair, ref, residual_rows, rigs, run_source, step_runs,
                                    threshold_m_s)


class NotAvailable(Exception):
    """A figure cannot be drawn from these inputs; the message says why."""


@dataclass(frozen=True)
class FigureSpec:
    id: str
    title: str
    caption: str                       # what to see; the builder may append a sentence
    build: Callable
    section: str = "main"              # "main" (results) or "appendix"


def _fig(params: ReportParams, height_scale: float = 1.0, nrows: int = 1, ncols: int = 1,
         **kw):
    fig = F.new_figure(params.figure_width_in, params.figure_height_in * height_scale,
                       params.font_size_pt)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def _bar(samples: pd.DataFrame, col: str, pa0: float) -> np.ndarray:
    return (samples[col].to_numpy(dtype=float) - pa0) / PA_PER_BAR


def _origin(inputs: Inputs, run_id: str) -> tuple[str, str]:
    """(source, rig_id) of a run."""
    return run_source(inputs, run_id), str(inputs.meta.get(run_id, {}).get("rig_id", "") or "")


def _rig_index(inputs: Inputs, source: str, rig: str) -> int:
    """0 for the first rig of its source, 1 for the second, ... (its line style)."""
    same = [r for s, r in rigs(inputs) if s == source]
    return same.index(rig) if rig in same else 0


def _lab(inputs: Inputs, run_id: str) -> str:
    """Legend text of a run's origin, naming its rig."""
    src, rig = _origin(inputs, run_id)
    return F.source_label(src, "" if src == "sim" else rig)


def _sty(inputs: Inputs, run_id: str) -> dict:
    src, rig = _origin(inputs, run_id)
    return F.source_style(src, _rig_index(inputs, src, rig))


def _knee_of(inputs: Inputs, source: str, supply_pa: float, rig: str | None = None):
    k = knee_rows(inputs)
    if k is None or not is_num(supply_pa):
        return None
    m = (k["source"].fillna("") == source) & np.isclose(pd.to_numeric(k["p_s_gauge_pa"],
                                                                      errors="coerce"), supply_pa)
    if rig is not None and source != "sim" and "rig_id" in k.columns:
        m &= k["rig_id"].fillna("").astype(str) == rig
    m &= k["status"] == "ok"
    return k[m].iloc[0] if m.any() else None


# --------------------------------------------------------------------------- builders

def build_tau(inputs: Inputs, params: ReportParams, reference: dict):
    steps = step_table(inputs)
    if isinstance(steps, Absent):
        raise NotAvailable(steps.reason)
    steps = steps[steps["p_s_gauge_pa"].notna() & steps["tau_c_plot_s"].notna()]
    if steps.empty:
        raise NotAvailable("steps.csv has no fitted step run")
    supplies = sorted(steps["p_s_gauge_pa"].unique())
    ratio = ref(reference, "experiment", "step", "tau_c_flat_until_ratio")
    fig, axes = _fig(params, 0.8, 1, len(supplies))     # each supply its own τ_c range
    steps = steps.assign(_rig=steps["rig_id"].fillna("").astype(str).where(
        steps["source"] != "sim", ""))
    origins = sorted(set(zip(steps["source"].fillna(""), steps["_rig"])),
                     key=lambda o: (o[0] != "sim", natural_key(o[1]), o[0]))
    styles = {o: F.source_style(o[0], _rig_index(inputs, *o)) for o in origins}
    labels = {o: F.source_label(*o) for o in origins}
    for ax, ps in zip(axes[0], supplies):
        series = []
        for src, rig in origins:
            g = steps[(steps["source"].fillna("") == src) & (steps["_rig"] == rig) &
                      (steps["p_s_gauge_pa"] == ps)]
            if g.empty:
                continue
            cens = (g["censored"] == True).to_numpy()  # noqa: E712
            s = {"source": src, "label": labels[(src, rig)], "style": styles[(src, rig)],
                 "p_r0_bar": g["p_r0_gauge_pa"].to_numpy() / PA_PER_BAR,
                 "tau_c_s": g["tau_c_plot_s"].to_numpy(), "lo_s": g["tau_c_lo_s"].to_numpy(),
                 "hi_s": g["tau_c_hi_s"].to_numpy(), "used": g["in_knee"].to_numpy(dtype=bool),
                 "censored": cens, "hinge_tau_s": None, "knee_bar": math.nan}
            k = _knee_of(inputs, src, ps, rig)
            if k is not None and is_num(num(k.get("knee_gauge_pa"))):
                # the curve the knee is read from (the fit's monotone curve through the
                # levels), not a flat-then-straight guide
                p = np.linspace(0, g["p_r0_gauge_pa"].max(), 300)
                s.update(knee_bar=num(k["knee_gauge_pa"]) / PA_PER_BAR,
                         knee_lo_bar=num(k.get("knee_lo_gauge_pa")) / PA_PER_BAR,
                         knee_hi_bar=num(k.get("knee_hi_gauge_pa")) / PA_PER_BAR,
                         hinge_p_bar=p / PA_PER_BAR, hinge_tau_s=knee_curve_of(g, p))
            series.append(s)
        F.plot_tau_facet(ax, series, font_size_pt=params.font_size_pt,
                         title=f"supply P_s = {ps / PA_PER_BAR:g} bar", paper_ratio=ratio,
                         supply_bar=ps / PA_PER_BAR)
        if ax is not axes[0, len(supplies) // 2]:
            ax.set_xlabel("")
        else:
            ax.set_xlabel("initial reservoir pressure p_r0 (bar gauge)")
        if ax is not axes[0, 0]:
            ax.set_ylabel("")
    any_excluded = bool((~steps["in_knee"].astype(bool) & ~(steps["censored"] == True)).any())  # noqa: E712
    F.tau_legend(fig, excluded=any_excluded, censored=bool((steps["censored"] == True).any()),  # noqa: E712
                 sources=[(o[0], labels[o], styles[o]) for o in origins], paper_ratio=ratio,
                 font_size_pt=params.font_size_pt)
    n_cens = int((steps["censored"] == True).sum())  # noqa: E712
    note = (f" {n_cens} censored point(s): τ_c above the record, drawn at its lower bound."
            if steps["censored"].notna().any() else
            " Censored points: not available yet (steps.csv has no tau_c_censored column).")
    return fig, note


#: the memo's name of a knee curve drawn in Figure 1 (build_tau)
FIG_KNEE_CURVE = "fig_knee_curve"


def knee_curve_of(group: pd.DataFrame, grid_pa: np.ndarray) -> np.ndarray:
    """knee.knee_curve(group, grid_pa) through the memo of the figure being drawn
    (`active_memo`: draw_first lends it), keyed by the group's and grid's content and the
    knee code's fingerprint (pipeline.cache.curves.knee_code): when a knee parameter changes
    (`dvc exp run -S fit.knee.rise_fraction=...`) Figure 1 is drawn again (its knees moved)
    but its curves, which the steps table alone gives, come from the cache, and the worker
    imports neither scipy nor the compiled knee kernels (~0.8 s of CPU before the PDF can
    start)."""
    memo = active_memo()

    def compute() -> np.ndarray:
        from pipeline.analysis.knee import knee_curve

        return knee_curve(group, grid_pa)
    if memo is no_memo:
        return compute()
    from pipeline.cache.curves import knee_code

    return memo(FIG_KNEE_CURVE, (knee_code(), group, np.asarray(grid_pa, float)), compute)


def build_cycle(inputs: Inputs, params: ReportParams, reference: dict):
    runs = pair(inputs, "cyclic", "reservoir")
    if not runs:
        raise NotAvailable(no_runs("cyclic reservoir"))
    fig, axes = _fig(params, 1.5, 2, 1, sharex=True, height_ratios=[1.2, 1])
    ax_p, ax_v = axes[0, 0], axes[1, 0]
    notes = []
    for r in runs:
        s, src = inputs.samples[r], run_source(inputs, r)
        meta = inputs.meta[r]
        pa0, ps = p_atm(meta), meta_float(meta, "supply_gauge_pa")
        st, lab = _sty(inputs, r), _lab(inputs, r)
        t = s["t_s"].to_numpy()
        x, y = F.envelope(t, _bar(s, "p_r_pa", pa0), params.max_trace_points)
        ax_p.plot(x, y, label=f"reservoir p_r, {lab}", linewidth=1.0, **st)
        if r in inputs.velocity:
            v = inputs.velocity[r]
            x, y = F.envelope(v["t_s"].to_numpy(), v["v_m_s"].to_numpy(), params.max_trace_points)
            ax_v.plot(x, y, linewidth=0.9, label=f"velocity, {lab}", **st)
        k = _knee_of(inputs, src, ps, _origin(inputs, r)[1])
        if k is not None:
            # the knees of the origins lie a few hundredths of a bar apart: horizontal lines
            # merge, so each knee is a marker where its own trace reaches it (value in the
            # legend) and a vertical line at that time in both panels
            kb = num(k["knee_gauge_pa"]) / PA_PER_BAR
            y_pr = _bar(s, "p_r_pa", pa0)
            above = np.nonzero(y_pr >= kb)[0]
            if above.size:
                tk = float(t[above[0]])
                ax_p.plot([tk], [kb], marker=KNEE_MARKERS[len(notes) % len(KNEE_MARKERS)],
                          color=st["color"], markersize=7, markerfacecolor="white",
                          markeredgewidth=1.4, linestyle="none", zorder=5,
                          label=f"knee {kb:.2f} bar reached at t = {tk:.1f} s, {lab}")
                for ax in (ax_p, ax_v):
                    ax.axvline(tk, color=st["color"], linestyle="-.", linewidth=0.7)
                notes.append(f"{lab[0].upper() + lab[1:]} reaches its knee ({kb:.2f} bar) at "
                             f"t = {tk:.1f} s")
    ps_all = {meta_float(inputs.meta[r], "supply_gauge_pa") for r in runs}
    for ps in sorted(p for p in ps_all if is_num(p)):
        ax_p.axhline(0.5 * ps / PA_PER_BAR, color=F.OKABE_ITO["grey"], linestyle=":",
                     linewidth=1.0, label=f"0.5 P_s = {0.5 * ps / PA_PER_BAR:g} bar (paper's limit)")
    ax_p.set_ylabel("p_r (bar gauge)")
    ax_v.set_ylabel("velocity v (m/s)")
    ax_v.set_xlabel("time t (s)")
    for ax in (ax_p, ax_v):
        F.style_axes(ax, params.font_size_pt)
    F.legend_below(fig, [ax_p, ax_v], font_size_pt=params.font_size_pt, ncol=2)
    named = "; ".join(f"{r} ({_lab(inputs, r)}, P_s = "
                      f"{meta_float(inputs.meta[r], 'supply_gauge_pa') / PA_PER_BAR:g} bar)"
                      for r in runs)
    return fig, (f" Runs: {named}." + (" " + "; ".join(notes) + "." if notes else ""))


KNEE_MARKERS = ("D", "s", "^", "v", "o")


EVENT_COLORS = {"stick-slip": F.OKABE_ITO["sky"], "stall": F.OKABE_ITO["yellow"]}


def build_stickslip(inputs: Inputs, params: ReportParams, reference: dict):
    """The paper's Fig. 12: velocity and reservoir pressure of the run with the most stick-slip
    events, the ±threshold band, the events shaded by kind (stick-slip sky blue, stall yellow
    hatched) and numbered, the time axis to the end of the last event; a zoom on the
    stick-slip events below."""
    rid = most_events_run(inputs)
    if rid is None:
        raise NotAvailable("no cyclic run with stick-slip events (stick_slip.csv)")
    v, src = inputs.velocity[rid], run_source(inputs, rid)
    s = inputs.samples[rid]
    ev = events(inputs, rid)
    thr = threshold_m_s(inputs)
    fig, axes = _fig(params, 2.0, 3, 1, height_ratios=[1, 0.8, 1])
    ax_v, ax_p, ax_z = axes[0, 0], axes[1, 0], axes[2, 0]
    ax_p.sharex(ax_v)
    t_end = max(t1 for _, t1, _ in ev) + 1.5
    t_beg = float(v["t_s"].min())
    st = _sty(inputs, rid)
    ss = [(t0, t1) for t0, t1, k in ev if k != "stall"]
    lo = min(t0 for t0, _ in ss) - 0.3 if ss else t_beg
    hi = max(t1 for _, t1 in ss) + 0.3 if ss else t_end
    for ax, (a, b) in ((ax_v, (t_beg, t_end)), (ax_z, (lo, hi))):
        vv = v[(v["t_s"] >= a) & (v["t_s"] <= b)]
        F.plot_traces(ax, [F.Trace(f"velocity, {_lab(inputs, rid)}", vv["t_s"].to_numpy(),
                                   vv["v_m_s"].to_numpy(), src, color=st["color"],
                                   linestyle="-")],
                      xlabel="", ylabel="velocity v (m/s)", font_size_pt=params.font_size_pt,
                      max_points=params.max_trace_points)
        ax.axhspan(-thr, thr, color="#999999", alpha=0.25, linewidth=0,
                   label=f"stick-slip band |v| < {thr:g} m/s")
        F.shade_events(ax, [e for e in ev if e[1] >= a and e[0] <= b], color=None,
                       label="", kind_colors=EVENT_COLORS)
        ax.set_xlim(a, b)
    pa0 = p_atm(inputs.meta[rid])
    sp = s[(s["t_s"] >= t_beg) & (s["t_s"] <= t_end)]
    x, y = F.envelope(sp["t_s"].to_numpy(), _bar(sp, "p_r_pa", pa0), params.max_trace_points)
    ax_p.plot(x, y, color=F.OKABE_ITO["blue"], linewidth=1.0, label="reservoir pressure p_r")
    ps = meta_float(inputs.meta[rid], "supply_gauge_pa")
    if is_num(ps):
        ax_p.axhline(ps / PA_PER_BAR, color=F.OKABE_ITO["grey"], linestyle=":", linewidth=0.9,
                     label=f"supply P_s = {ps / PA_PER_BAR:g} bar")
    F.shade_events(ax_p, ev, color=None, label="", kind_colors=EVENT_COLORS, legend=False)
    ax_p.set_ylabel("p_r (bar gauge)")
    F.style_axes(ax_p, params.font_size_pt)
    ax_p.set_xlim(t_beg, t_end)
    ax_p.set_xlabel("time t (s)")
    ax_z.set_xlabel("time t (s), zoom on the stick-slip events")
    ax_v.axvspan(lo, hi, facecolor="none", edgecolor="#333333", linewidth=0.8,
                 linestyle="--", label="zoomed below")
    vz = v[(v["t_s"] >= lo) & (v["t_s"] <= hi)]
    ymax = float(np.nanmax(np.abs(vz["v_m_s"].to_numpy()))) if len(vz) else thr
    n_ss = 0
    for t0, t1, kind in ev:
        if kind == "stall":
            continue
        n_ss += 1
        for ax, yy in ((ax_z, 1.02 * max(ymax, thr)),):
            ax.text((t0 + t1) / 2, yy, str(n_ss), ha="center", va="bottom",
                    fontsize=params.font_size_pt - 2)
    ax_z.set_ylim(top=1.25 * max(ymax, thr))
    F.legend_below(fig, [ax_v, ax_p, ax_z], font_size_pt=params.font_size_pt, ncol=3)
    n_stall = sum(k == "stall" for *_, k in ev)
    rig = inputs.meta[rid].get("rig_id", "")
    return fig, (f" Run {rid} (rig {rig}): {n_ss} stick-slip events (numbered) and "
                 f"{n_stall} stall(s); the time axis ends {t_end - max(t1 for _, t1, _ in ev):.1f} s "
                 "after the last event." + _cutoff_sentence(inputs, rid))


def _cutoff_sentence(inputs: Inputs, rid: str) -> str:
    """The velocity filter's cut-off and, when kinematics measured it (cutoff_effect.csv), how
    the event count depends on it."""
    kr = frame_or(inputs.kin_runs)
    row = kr[kr["run_id"] == rid] if kr is not None else None
    if row is None or row.empty:
        return ""
    rec = row.iloc[0].to_dict()
    cut = num(rec.get("cutoff_hz"))
    if not is_num(cut):
        m = re.search(r"cutoff ([0-9.]+) Hz", text(rec.get("method")))
        cut = float(m.group(1)) if m else math.nan
    if not is_num(cut):
        return ""
    out = (f" Velocity: zero-phase low-pass at {cut:g} Hz; the stick-slip oscillation is of "
           "the same order, so the count of events depends on the cut-off")
    eff = frame_or(getattr(inputs, "cutoff_effect", None))
    if eff is not None and {"run_id", "cutoff_hz", "stick_slip_events"} <= set(eff.columns):
        e = eff[eff["run_id"] == rid].sort_values("cutoff_hz")
        if len(e):
            out += (" (" + ", ".join(f"{num(c):g} Hz: {int(n)}" for c, n in
                                     zip(e["cutoff_hz"], e["stick_slip_events"])) +
                    " events; kinematics cutoff_effect.csv)")
    return out + "."


def build_peak_speed(inputs: Inputs, params: ReportParams, reference: dict):
    st = frame_or(inputs.strokes)
    if st is None:
        raise NotAvailable(inputs.strokes.reason)
    runs = [r for r in pair(inputs, "cyclic", "reservoir") if (st["run_id"] == r).any()]
    if not runs:
        raise NotAvailable(no_runs("cyclic reservoir") + " with strokes")
    series = peak_speed_series(inputs, st, runs)
    fig, axes = _fig(params, 1.1)
    ax = axes[0, 0]
    F.plot_peak_speeds(ax, series, ratio_paper=ref(reference, "experiment", "reservoir",
                                                     "speed_independent_until_ratio"),
                       font_size_pt=params.font_size_pt)
    row = paper_rows(inputs).get("experiment.reservoir.speed_independent_until_ratio")
    if row and is_num(num(row.get("experiment"))):
        ax.axvline(num(row["experiment"]), color=F.SOURCE_STYLE["emulated"]["color"],
                   linestyle="-.", linewidth=0.9,
                   label=f"speed starts to fall (experiment): {num(row['experiment']):.2f}")
    F.legend_below(fig, [ax], font_size_pt=params.font_size_pt, ncol=2)
    return fig


DIRECTION_MARKERS = {"extend": "o", "retract": "^"}


def peak_speed_series(inputs: Inputs, st: pd.DataFrame, runs: list[str]) -> list[dict]:
    """Figure 4's series: one per run and stroke direction (extend and retract strokes have
    their own speeds; joined in one line they drew a sawtooth), in stroke order."""
    series = []
    for r in runs:
        meta = inputs.meta[r]
        for direction in DIRECTION_MARKERS:
            sub = st[(st["run_id"] == r) & (st["direction"] == direction)]
            if sub.empty:
                continue
            sub = sub.sort_values("stroke", kind="stable")
            ratio = (pd.to_numeric(sub["p_r_start_pa"], errors="coerce") - p_atm(meta)) / \
                meta_float(meta, "supply_gauge_pa")
            style = _sty(inputs, r)
            if direction == "retract":
                style["linestyle"] = ":"
            series.append({"label": f"{_lab(inputs, r)}, {direction}", "run_id": r,
                           "direction": direction, "source": run_source(inputs, r),
                           "style": style, "marker": DIRECTION_MARKERS[direction],
                           "ratio": ratio.to_numpy(),
                           "peak_v_m_s": sub["peak_v_m_s"].abs().to_numpy(),
                           "stalled": sub["stalled"].astype(bool).to_numpy()})
    return series


def build_steps(inputs: Inputs, params: ReportParams, reference: dict):
    ps = params.step_supply_gauge_pa
    groups = [(True, step_runs(inputs, True, ps))]
    exp = step_runs(inputs, False, ps)
    for rig in rigs(inputs):         # one panel per rig
        groups.append((False, [(p, r) for p, r in exp if _origin(inputs, r) == rig]))
    groups = [(sim, g) for sim, g in groups if g]
    if not groups:
        raise NotAvailable(f"no readable step run at supply {ps / PA_PER_BAR:g} bar gauge "
                           "(report.step_supply_gauge_pa)")
    fig, axes = _fig(params, 1.15, 1, len(groups), sharey=True)
    cmap = matplotlib.colormaps["viridis"]
    levels = sorted({p for _, g in groups for p, _ in g})
    for ax, (sim, g) in zip(axes[0], groups):
        for pr0, rid in g:
            s = inputs.samples[rid]
            i = levels.index(pr0)
            c = matplotlib.colors.to_hex(cmap(i / max(len(levels) - 1, 1) * 0.9))
            x, y = F.envelope(s["t_s"].to_numpy(), s["x_m"].to_numpy() * 1e3,
                              params.max_trace_points)
            # the responses below the knee nearly coincide: dash pattern and marker per level
            # tell them apart where the colours are close
            ax.plot(x, y, color=c, linewidth=1.0, linestyle=STEP_DASHES[i % len(STEP_DASHES)],
                    marker=STEP_MARKERS[i % len(STEP_MARKERS)], markevery=(0.05 + 0.04 * i, 0.3),
                    markersize=3.5, label=f"{pr0 / PA_PER_BAR:g} bar")
        ax.set_xlabel("time t (s)")
        ax.set_ylabel("position x (mm)" if ax is axes[0, 0] else "")
        ax.set_title(f"{_lab(inputs, g[0][1])}\nP_s = {ps / PA_PER_BAR:g} bar",
                     fontsize=params.font_size_pt - 1)
        F.style_axes(ax, params.font_size_pt)
    F.legend_below(fig, [axes[0, -1]], font_size_pt=params.font_size_pt, ncol=5,
                   title="initial reservoir pressure p_r0 (gauge)")
    panels = "; ".join(_lab(inputs, g[0][1]) for _, g in groups)
    return fig, (f" Supply P_s = {ps / PA_PER_BAR:g} bar gauge; panels: {panels}. Up to the "
                 "knee the responses nearly coincide (τ_c is flat there): line style and marker "
                 "tell the levels apart.")


STEP_DASHES = ("-", "--", "-.", ":", (0, (5, 1)), (0, (3, 1, 1, 1, 1, 1)))
STEP_MARKERS = ("o", "s", "^", "v", "D", "x", "+", "*")


LAG_STOP = ("x0_m", "x_stop_m", "model_theta_s", "model_tau_s", "model_v_m_s",
            "model_decel_m_s2", "t_step_s")           # steps.csv of the model-free fit stage
FOPDT = ("x0_m", "k_m", "theta_s", "tau_s", "t_step_s")  # steps.csv of the earlier fit stage


def _model_of(s: pd.DataFrame):
    """(columns, model function name) of the first-order model steps.csv describes."""
    if all(c in s.columns for c in LAG_STOP):
        return LAG_STOP, "lag_stop"
    if all(c in s.columns for c in FOPDT):
        return FOPDT, "fopdt"
    raise NotAvailable("steps.csv lacks the model columns (" + ", ".join(LAG_STOP) + ")")


def _fit_runs(inputs: Inputs, params: ReportParams) -> tuple[list[dict], str]:
    """The fit diagnostic's runs: experiment step runs at report.step_supply_gauge_pa, the
    lowest and the highest p_r0 with a model fit."""
    s = step_table(inputs)
    if isinstance(s, Absent):
        raise NotAvailable(s.reason)
    cols, kind = _model_of(s)
    ok = np.ones(len(s), dtype=bool)
    for c in cols:
        ok &= pd.to_numeric(s[c], errors="coerce").notna().to_numpy()
    s = s[ok & s["run_id"].isin(list(inputs.samples)).to_numpy()]
    g = s[(s["source"] != "sim") & np.isclose(s["p_s_gauge_pa"], params.step_supply_gauge_pa)]
    if g.empty:
        g = s
    if g.empty:
        raise NotAvailable("no step run with a first-order fit and readable samples")
    g = g.sort_values("p_r0_gauge_pa", kind="stable")
    picks = [g.iloc[0]] + ([g.iloc[-1]] if len(g) > 1 else [])
    return [r.to_dict() for r in picks], kind


FIT_MARKERS = 250
FIT_DATA_MARKERS = 70       # open circles spaced so that the model's line shows between them
MODEL_TEXT = {"lag_stop": "first-order model: dead time, then the velocity lags (first order) "
                          "toward its final speed",
              "fopdt": "first-order model with dead time (position)"}


def build_fit(inputs: Inputs, params: ReportParams, reference: dict):
    # imported here, in the worker that draws this figure: the stage process itself does not
    # need scipy (stepmeasure imports scipy.special: 0.3 s of its start-up)
    from pipeline.analysis import stepfit
    from pipeline.analysis.stepmeasure import ONE_MINUS_INV_E

    picks, kind = _fit_runs(inputs, params)
    fig, axes = _fig(params, 1.05, 2, len(picks), sharex="col", height_ratios=[2, 1])
    for j, rec in enumerate(picks):
        s = inputs.samples[rec["run_id"]]
        t, x = s["t_s"].to_numpy(), s["x_m"].to_numpy()
        ts = num(rec["t_step_s"])
        m = (t >= ts - 0.1) & np.isfinite(x)
        tt, xx = t[m] - ts, x[m]
        x0 = num(rec["x0_m"])
        if kind == "lag_stop":
            model = stepfit.lag_stop(t[m], x0, num(rec["x_stop_m"]), num(rec["model_theta_s"]),
                                     num(rec["model_tau_s"]), num(rec["model_v_m_s"]),
                                     num(rec["model_decel_m_s2"]), ts)
            x_end = num(rec["x_stop_m"])
            t_model = num(rec.get("model_tau_c_s"))
        else:
            model = stepfit.fopdt(t[m], x0, num(rec["k_m"]), num(rec["theta_s"]),
                                  num(rec["tau_s"]), ts)
            x_end = x0 + num(rec["k_m"])
            t_model = num(rec["theta_s"]) + num(rec["tau_s"])
        ax, axr = axes[0, j], axes[1, j]
        # markers are costly in the PDF (one SVG <use> each): at most FIT_MARKERS per series
        # the model thin and below, the data on top (it hid under the fit)
        ax.plot(tt, model * 1e3, color=F.OKABE_ITO["vermillion"], linewidth=0.9, zorder=2,
                label=MODEL_TEXT[kind])
        a, b = F.decimate(tt, xx * 1e3, FIT_DATA_MARKERS)
        ax.plot(a, b, "o", markersize=2.4, markerfacecolor="none", markeredgewidth=0.6,
                color="#222222", zorder=3, label="measured position")
        x63 = (x0 + ONE_MINUS_INV_E * (x_end - x0)) * 1e3 if is_num(x0) and is_num(x_end) else math.nan
        if is_num(x63):
            ax.axhline(x63, color="#999999", linewidth=0.6, linestyle=":",
                       label="63.2 % of the travel")
        tc = num(rec.get("tau_c_s"))
        if is_num(tc):
            # τ_c and t63 often lie within a few ms: τ_c a marker on the data's crossing, t63
            # a dashed line, each with its value
            ax.plot([tc], [x63], marker="o", markersize=6, color=F.OKABE_ITO["green"],
                    linestyle="none", zorder=4,
                    label="τ_c: 63.2 % crossing of the data")
        if is_num(t_model):
            ax.axvline(t_model, color=F.OKABE_ITO["blue"], linestyle="--", linewidth=0.9,
                       zorder=1, label="t63 of the model")
        ax.text(0.97, 0.06, "\n".join(x for x in (
            f"τ_c = {tc:.3f} s" if is_num(tc) else "", f"t63 = {t_model:.3f} s"
            if is_num(t_model) else "") if x), transform=ax.transAxes, ha="right", va="bottom",
            fontsize=params.font_size_pt - 1.5,
            bbox={"facecolor": "white", "edgecolor": "#bbbbbb", "linewidth": 0.5})
        ax.set_title(f"p_r0 = {num(rec['p_r0_gauge_pa']) / PA_PER_BAR:g} bar, "
                     f"P_s = {num(rec['p_s_gauge_pa']) / PA_PER_BAR:g} bar",
                     fontsize=params.font_size_pt)
        a, b = F.envelope(tt, (xx - model) * 1e3, params.max_trace_points)
        axr.plot(a, b, color=F.OKABE_ITO["grey"], linewidth=0.8)
        axr.axhline(0, color="black", linewidth=0.6)
        axr.set_xlabel("time after the valve step (s)")
        if j == 0:
            ax.set_ylabel("position x (mm)")
            axr.set_ylabel("residual\n(mm)")
        for a_ in (ax, axr):
            F.style_axes(a_, params.font_size_pt)
    fig.align_ylabels(list(axes[:, 0]))
    F.legend_below(fig, list(axes[0]), font_size_pt=params.font_size_pt, ncol=3)
    runs = ", ".join(r["run_id"] for r in picks)
    what = (" The first-order model: after a dead time θ the piston's velocity follows a "
            "first-order lag (time constant τ) toward a final speed, then decelerates to the "
            "end stop (a lag in velocity, not in position)." if kind == "lag_stop" else "")
    return fig, f" Runs: {runs}." + what


def build_overlay(inputs: Inputs, params: ReportParams, reference: dict):
    rows = [(ex, pair(inputs, "cyclic", ex)) for ex in ("atmosphere", "reservoir")]
    rows = [(ex, r) for ex, r in rows if r]
    if not rows:
        raise NotAvailable(no_runs("cyclic"))
    fig, axes = _fig(params, 0.55 * len(rows) + 0.3, len(rows), 1, sharex=True)
    counts = []
    for ax, (ex, runs) in zip(axes[:, 0], rows):
        axv = ax.twinx()        # the valve command below the positions, on its own scale
        for j, r in enumerate(runs):
            s, src = inputs.samples[r], run_source(inputs, r)
            n = full_strokes(inputs, r)
            lab = (f"{_lab(inputs, r)}, exhaust to {ex}"
                   + (f": {n} full strokes" if n is not None else ""))
            counts.append(f"{_lab(inputs, r)}, {ex}: {n if n is not None else 'n/a'}")
            st = _sty(inputs, r)
            x, y = F.envelope(s["t_s"].to_numpy(), s["x_m"].to_numpy() * 1e3,
                              params.max_trace_points)
            ax.plot(x, y, linewidth=1.0, label=lab, **st)
            if "valve" in s.columns:
                t_v, u = _edges(s["t_s"].to_numpy(), s["valve"].to_numpy(dtype=float))
                axv.plot(t_v, u - 0.06 * j, color=st["color"], linewidth=0.7,
                         linestyle=st["linestyle"], drawstyle="steps-post",
                         label=f"valve command, {_lab(inputs, r)}")
        axv.set_ylim(-0.2, 4.0)
        axv.set_yticks([0, 1], ["retract", "extend"])
        axv.tick_params(labelsize=params.font_size_pt - 2)
        axv.set_ylabel("valve command", fontsize=params.font_size_pt - 1)
        ax.set_ylabel("position x (mm)")
        ax.set_title(f"exhaust to {ex}", fontsize=params.font_size_pt, loc="left")
        F.style_axes(ax, params.font_size_pt)
        lo, hi = ax.get_ylim()
        ticks = [y for y in matplotlib.ticker.MaxNLocator(4).tick_values(lo, hi)
                 if lo <= y <= hi]
        ax.set_ylim(lo - 0.45 * (hi - lo), hi)     # room below for the valve trace
        ax.set_yticks(ticks)
    axes[-1, 0].set_xlabel("time t (s)")
    F.legend_below(fig, list(axes[:, 0]), font_size_pt=params.font_size_pt)
    return fig, " Full strokes (kinematics strokes.csv): " + "; ".join(counts) + "."


def full_strokes(inputs: Inputs, run_id: str) -> int | None:
    """The run's full strokes (kinematics strokes.csv, column full); None without strokes."""
    st = frame_or(inputs.strokes)
    if st is None or "full" not in st.columns:
        return None
    sub = st[st["run_id"] == run_id]
    return int(sub["full"].astype(bool).sum()) if len(sub) else None


def _edges(t: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A step signal reduced to its switching points (and the last sample): drawn with
    drawstyle steps-post it is the same line with a few points instead of every sample."""
    if t.size == 0:
        return t, u
    keep = np.r_[True, np.diff(u) != 0]
    keep[-1] = True
    return t[keep], u[keep]


def build_chambers(inputs: Inputs, params: ReportParams, reference: dict):
    runs = pair(inputs, "cyclic", "reservoir")
    if not runs:
        raise NotAvailable(no_runs("cyclic reservoir"))
    fig, axes = _fig(params, 1.4, len(runs), 1, sharex=True, sharey=True)
    for ax, r in zip(axes[:, 0], runs):
        s, src = inputs.samples[r], run_source(inputs, r)
        pa0 = p_atm(inputs.meta[r])
        t = s["t_s"].to_numpy()
        for col, name, c in (("p_a_pa", "chamber A", F.OKABE_ITO["blue"]),
                             ("p_b_pa", "chamber B", F.OKABE_ITO["orange"]),
                             ("p_r_pa", "reservoir", F.OKABE_ITO["green"])):
            x, y = F.envelope(t, _bar(s, col, pa0), params.max_trace_points)
            ax.plot(x, y, color=c, linewidth=0.9, label=name)
        ax.set_title(_lab(inputs, r), loc="left", fontsize=params.font_size_pt)
        F.style_axes(ax, params.font_size_pt)
    # one label for the shared axis: a label per panel was taller than its panel and the
    # labels overlapped
    fig.supylabel("pressure (bar gauge)", fontsize=params.font_size_pt)
    axes[-1, 0].set_xlabel("time t (s)")
    F.legend_below(fig, [axes[0, 0]], font_size_pt=params.font_size_pt)
    return fig


def _build_velocity(exhaust: str):
    def build(inputs: Inputs, params: ReportParams, reference: dict):
        if isinstance(inputs.kin_runs, Absent):
            raise NotAvailable(inputs.kin_runs.reason)
        runs = [r for r in pair(inputs, "cyclic", exhaust) if r in inputs.velocity]
        if not runs:
            raise NotAvailable(no_runs(f"cyclic {exhaust}") + " with a velocity table")
        thr = threshold_m_s(inputs)
        fig, axes = _fig(params, 1.1)
        tr, ev, ev_style = [], {}, {}
        for r in runs:
            v, src = inputs.velocity[r], run_source(inputs, r)
            st, lab = _sty(inputs, r), _lab(inputs, r)
            tr.append(F.Trace(lab, v["t_s"].to_numpy(), v["v_m_s"].to_numpy(), src,
                              color=st["color"], linestyle=st["linestyle"]))
            ev[lab] = events(inputs, r)
            ev_style[lab] = (st["color"], lab)
        F.plot_velocity(axes[0, 0], tr, thr, ev, font_size_pt=params.font_size_pt,
                        max_points=params.max_trace_points, event_styles=ev_style)
        F.legend_below(fig, [axes[0, 0]], font_size_pt=params.font_size_pt)
        return fig, " Events: " + ", ".join(f"{k} {len(e)}" for k, e in ev.items()) + "."
    return build


def build_validation(inputs: Inputs, params: ReportParams, reference: dict):
    if isinstance(inputs.validation, Absent):
        raise NotAvailable(inputs.validation.reason)
    rows = [r for r in residual_rows(inputs.validation) if is_num(r["z_after"])]
    if not rows:
        raise NotAvailable("validation.json has no comparison with a numeric difference and "
                           "allowed tolerance")
    fig, axes = _fig(params, max(1.0, (0.12 * len(rows) + 1.0) / params.figure_height_in))
    ax = axes[0, 0]
    labels = [comparison_label(r["label"])[:60] for r in rows]
    F.plot_residuals(ax, labels, np.array([r["z_after"] for r in rows]),
                     [None if r["verdict"] not in ("pass", "fail") else r["verdict"] == "pass"
                      for r in rows], font_size_pt=params.font_size_pt,
                     xlabel="(model − experiment) / allowed tolerance")
    zb = np.array([r["z_before"] for r in rows])
    y = np.arange(len(rows))
    ok = np.isfinite(zb)
    ax.plot(np.clip(zb[ok], -3, 3), y[ok], "o", markerfacecolor="white", markeredgecolor="black",
            markersize=3, label="before calibration (clipped to ±3)", linestyle="none")
    for xv in (-1, 1):
        ax.axvline(xv, color="#555555", linestyle=":", linewidth=0.8)
    ax.tick_params(axis="y", labelsize=params.font_size_pt - 3)
    ax.set_xlim(-3.2, 3.2)
    F.legend_below(fig, [ax], font_size_pt=params.font_size_pt)
    after = ((inputs.validation.get("comparisons") or {}).get("after") or {})
    traces = [r for r in after.get("traces") or [] if isinstance(r, dict) and not r.get("in_sample")]
    n_fail = sum(r.get("verdict") == "fail" for r in traces)
    return fig, (f" Trace comparisons (normalized RMSE / allowed, out of sample): drawn only "
                 f"where they fail, {n_fail} of {len(traces)}." if traces else "")


# --------------------------------------------------------------------------- the registry

FIGURES: list[FigureSpec] = [
    FigureSpec("fig-tau", "Time constant τ_c against the initial reservoir pressure p_r0 "
               "(cf. the paper's Fig. 14)",
               "τ_c stays flat while the reservoir is low and rises beyond the knee, where "
               "capture should stop (shaded band: the knee's 95 % interval on the p_r0 axis; lines: the "
               "monotone curve through the levels that the knee is read from). "
               "One panel per supply pressure.", build_tau),
    FigureSpec("fig-cycle", "Reservoir pressure and velocity over the cyclic capture run "
               "(cf. the paper's Figs. 5, 6)",
               "The reservoir rises stroke by stroke; while it stays below the knee "
               "(from the step fits; open markers: where each run reaches it, dash-dotted: that "
               "time) the strokes keep their speed, beyond it they slow and the piston stalls. Dotted: the paper's limit 0.5 P_s.", build_cycle),
    FigureSpec("fig-stickslip", "The stick-slip run: velocity and reservoir pressure, and a zoom on the events (cf. the paper's "
               "Fig. 12)",
               "Grey band: |v| below the stick-slip threshold; shaded spans: stick-slip "
               "events (numbered) and stalls found by aircap kinematics.", build_stickslip),
    FigureSpec("fig-peak-speed", "Peak speed per stroke against p_r/P_s",
               "Does the cylinder keep its speed while capturing? Each marker is one stroke of "
               "a cyclic capture run, one line per direction (circles extend, triangles "
               "retract, dotted); crosses mark stalled strokes. Dotted: the paper's limit; "
               "dash-dotted: where our experiment's speed starts to fall (validation).",
               build_peak_speed),
    FigureSpec("fig-steps", "Position step responses against p_r0 (cf. the paper's Fig. 13)",
               "The higher the initial reservoir pressure, the later and slower the piston "
               "moves after the valve step; colour: p_r0.", build_steps),
    FigureSpec("fig-fit", "Fit diagnostic: data, the first-order fit and its residuals",
               "Two step runs of the first rig with step runs (lowest and highest p_r0): the data, the "
               "first-order model with dead time, τ_c read from the data (63.2 % crossing), "
               "the model's t63, and the model's residuals (bottom) (docs/fits.md).",
               build_fit),
    FigureSpec("fig-overlay", "Simulation against experiment: piston position in the cyclic "
               "runs (cf. the paper's Figs. 2, 3, 9, 11)",
               "Simulation dashed, each rig in its own colour and line style; below the "
               "positions the valve command (right axis). With the exhaust to the atmosphere the "
               "piston keeps cycling; with capture it stops after a few strokes.",
               build_overlay),
    FigureSpec("fig-validation", "Validation residuals: experiment against the model",
               "Bars: calibrated model against the experiment (green pass, vermillion fail, "
               "grey no verdict); open circles: before calibration. Dotted: ±1 tolerance.",
               build_validation),
    FigureSpec("fig-chambers", "Chamber and reservoir pressures, cyclic capture run (cf. the paper's Fig. 4)",
               "Gauge pressures of chambers A, B and the reservoir; one panel per origin "
               "(the simulation, then each rig), named above it.", build_chambers, section="appendix"),
    FigureSpec("fig-v-atm", "Velocity, exhaust to the atmosphere (cf. the paper's Fig. 10)",
               "Piston velocity of the simulation and each rig; grey band: the stick-slip "
               "threshold.", _build_velocity("atmosphere"), section="appendix"),
    FigureSpec("fig-v-res", "Velocity, exhaust to the reservoir (cf. the paper's Figs. 6, 12)",
               "Piston velocity of the simulation and each rig, events shaded.",
               _build_velocity("reservoir"), section="appendix"),
]


class _Recorded:
    """The Inputs a builder reads, recording which of their fields it uses: a figure is a
    function of those fields (with the parameters, the reference and the code), so their
    content keys its drawing."""

    def __init__(self, inputs: Inputs):
        object.__setattr__(self, "_inputs", inputs)
        object.__setattr__(self, "used", set())

    def __getattr__(self, name: str):
        self.used.add(name)
        return getattr(self._inputs, name)

    def key(self) -> tuple | None:
        """(field, content) of every field read, in name order; run tables read lazily from
        files (samples, velocity) by their files' sha256. None when one has no digest."""
        return fields_key(self._inputs, self.used)


def fields_key(inputs: Inputs, used) -> tuple | None:
    """(field, content) of the Inputs fields `used`, in name order (`_Recorded.key`)."""
    from pipeline.report.data import LazyFrames

    out = []
    digests = {path: sha for path, sha, _ in inputs.files}
    for name in sorted(used):
        value = getattr(inputs, name)
        if isinstance(value, LazyFrames):
            value = tuple((k, digests.get(str(value.path(k)))) for k in value)
            if any(d is None for _, d in value):
                return None
        out.append((name, value))
    return tuple(out)


@dataclass(frozen=True)
class PendingSVG:
    """A figure whose PNG (the PDF's) is drawn and whose SVG (the HTML's) is not yet:
    the laid-out Figure pickled (figures.fix_layout: its SVG is the same in any process), so
    that any worker draws the SVG while the stage renders the PDF; `key`: its memo key (None:
    not cached)."""

    figure: bytes
    prefix: str
    png: str
    key: tuple | None
    memo_name: str = "fig_registry"
    extra: str = ""                    # the caption's sentence from the builder (F.Drawn.extra)


class _NotCached(Exception):
    """draw_first's memo look-up found nothing (the memo stores nothing then)."""


def _not_cached():
    raise _NotCached


@contextlib.contextmanager
def _gc_paused():
    """The garbage collector off while a Figure is pickled or unpickled: the tens of
    thousands of objects it makes set off full collections (0.9 s of CPU for the eleven
    registry figures, 0.3 s without)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def draw_first(spec: FigureSpec, inputs: Inputs, params: ReportParams, reference: dict,
               memo: Memo = no_memo) -> tuple[FigureOut, PendingSVG | None]:
    """One registry entry as far as the PDF needs it: caption and PNG, or "not available"
    with the reason; and the SVG still to draw (`finish_svg`), or None when the memo had the
    whole drawing (SVG and PNG: most of a figure's time; "fig_registry"), keyed by the content
    of exactly the Inputs fields the builder read, the parameters, the reference and
    matplotlib's version: a changed parameter that leaves a figure's data as it was does not
    draw it again."""
    base = (spec.id, params, reference, matplotlib.__version__)
    if memo is not no_memo:
        d = _cached_without_building(base, inputs, memo)
        if d is not None:
            return FigureOut(spec.id, spec.title, spec.caption + d.extra, svg=d.svg,
                             png=d.png), None
    rec = _Recorded(inputs)
    try:
        with memo_scope(memo):          # the builder's own cached parts (knee_curve_of)
            out = spec.build(rec, params, reference)
    except NotAvailable as exc:
        return FigureOut(spec.id, spec.title, spec.caption, absent=str(exc)), None
    fig, extra = out if isinstance(out, tuple) else (out, "")
    parts = rec.key()
    key = None
    if parts is not None and memo is not no_memo:
        key = (*base, parts)
        try:
            d = memo("fig_registry", key, _not_cached)
        except _NotCached:
            pass
        except TypeError:       # an input content_key cannot hash: drawn, not cached
            key = None
        else:
            _remember_fields(base, rec.used, memo)
            return FigureOut(spec.id, spec.title, spec.caption + extra, svg=d.svg, png=d.png), None
        if key is not None:
            _remember_fields(base, rec.used, memo)
    png, pending = _png_first(fig, spec.id, params.pdf_figure_dpi, key, "fig_registry",
                              extra)
    return FigureOut(spec.id, spec.title, spec.caption + extra, png=png), pending


def _remember_fields(base: tuple, used, memo: Memo) -> None:
    """Keep the names of the Inputs fields a registry figure's builder read ("fig_fields",
    keyed by figure, parameters, reference and matplotlib: not by data), so that the next
    report finds its drawing without building it (`_cached_without_building`). The first
    names kept stay: a builder that reads other fields for other data only finds less."""
    memo("fig_fields", base, lambda: tuple(sorted(used)))


def _cached_without_building(base: tuple, inputs: Inputs, memo: Memo):
    """The cached drawing (F.Drawn) of a registry figure, found without running its builder
    (issue 29: the eleven builders cost ~2.4 s of CPU on every report): the fields it read
    last time ("fig_fields") give the content key of its drawing; if a drawing is stored
    under that key, it is the figure of these inputs (the key holds the names and content of
    every field the builder read to draw it, and a builder reads the same fields when what
    it has read so far is the same). None when anything is missing: then it is built."""
    try:
        used = memo("fig_fields", base, _not_cached)
        parts = fields_key(inputs, used)
        if parts is None:
            return None
        return memo("fig_registry", (*base, parts), _not_cached)
    except (_NotCached, TypeError):
        return None


def finish_svg(pending: PendingSVG, memo: Memo = no_memo) -> str:
    """The SVG of a `draw_first` figure; the whole drawing (SVG and PNG) goes into the memo."""
    def drawing() -> F.Drawn:
        with _gc_paused():
            fig = pickle.loads(pending.figure)
        return F.Drawn(F.svg_text(fig, pending.prefix), pending.png, pending.extra)
    if pending.key is None:
        return drawing().svg
    return memo(pending.memo_name, pending.key, drawing).svg


def _png_first(fig, prefix: str, dpi: int, key: tuple | None,
               memo_name: str, extra: str = "") -> tuple[str, PendingSVG]:
    """`fig`'s PNG, and its SVG still to draw (fix_layout first: the SVG's layout)."""
    F.fix_layout(fig)
    png = F.png_data_uri(fig, dpi)
    with _gc_paused():
        data = pickle.dumps(fig, protocol=pickle.HIGHEST_PROTOCOL)
    return png, PendingSVG(data, prefix, png, key, memo_name, extra)


def draw(spec: FigureSpec, inputs: Inputs, params: ReportParams, reference: dict,
         memo: Memo = no_memo) -> FigureOut:
    """One registry entry drawn whole: SVG, PNG and caption, or "not available" with the
    reason (draw_first, then finish_svg here)."""
    f, pending = draw_first(spec, inputs, params, reference, memo)
    if pending is not None:
        f.svg = finish_svg(pending, memo)
    return f


def registry_figure_task(i: int, inputs: Inputs, params: ReportParams, reference: dict) -> tuple:
    """What drawing the registry's figure i (0-based) needs, picklable for a worker process or
    a dask worker: the inputs travel without the tables they have read (LazyFrames)."""
    return ("registry", i, inputs, params, reference)


def draw_figure_task(task: tuple, memo: Memo = no_memo):
    """A registry_figure_task -> draw_first's (FigureOut (numbered), PendingSVG or None) and
    the memo counts; ("svg", PendingSVG) -> (finish_svg's SVG, memo counts); ("run",
    run_figure_task, png) -> draw_run_figure's result with svg_later (PNG first): one
    function for the executor's maps of every kind."""
    if task[0] == "registry":
        _, i, inputs, params, reference = task
        memo = worker_memo(memo)
        f, pending = draw_first(FIGURES[i], inputs, params, reference, memo)
        f.number = i + 1
        return f, pending, memo_counts(memo)
    if task[0] == "svg":
        memo = worker_memo(memo)
        return finish_svg(task[1], memo), memo_counts(memo)
    return draw_run_figure(task[1], memo, png=task[2], svg_later=True)


# --------------------------------------------------------------------------- per-run figure

def run_figure_task(inputs: Inputs, params: ReportParams, run_id: str, n: int) -> tuple | None:
    """What the small position (+ velocity) figure of one run needs, small and picklable (for
    a worker process or a dask worker): the files and their sha256, not the samples; None
    for a run without readable samples."""
    if run_id not in inputs.samples:
        return None
    digests = {path: sha for path, sha, _ in inputs.files}
    sp = str(inputs.samples.path(run_id))
    vp = str(inputs.velocity.path(run_id)) if run_id in inputs.velocity else None
    return (params, run_id, n, run_source(inputs, run_id), sp, digests.get(sp), vp,
            digests.get(vp) if vp else None, events(inputs, run_id), threshold_m_s(inputs))


def draw_run_figure(task: tuple, memo: Memo = no_memo, png: bool = True,
                    svg_later: bool = False) -> tuple:
    """(figures.Drawn: SVG, and PNG when `png`: a section the PDF holds, problem, memo (hits,
    misses)) of one `run_figure_task`: None and the reason when a file cannot be read. Through
    `memo` keyed by what it draws (the files by their sha256, or their content where no digest
    is known): a known run is neither read nor drawn again. With `svg_later` (and `png`): a
    fourth item, the SVG still to draw (PendingSVG, finish_svg; None when the memo had it),
    and the Drawn's SVG is None until then: the PDF needs only the PNG."""
    from pipeline.errors import AircapError
    from pipeline.formats.parquet import read_run

    params, run_id, n, src, sp, s_sha, vp, v_sha, ev, thr = task
    memo = worker_memo(memo)
    later = svg_later and png

    def samples():
        return read_run(sp, columns=("t_s", "x_m"))[1]

    def velocity():
        return None if vp is None else pd.read_parquet(vp, columns=["t_s", "v_m_s"])
    drawn, problem, pending = None, "", None
    try:
        if s_sha is not None and (vp is None or v_sha is not None):
            key = (params, run_id, n, src, s_sha, v_sha, ev, thr, png)
            s = v = None
        else:
            s, v = samples(), velocity()
            key = (params, run_id, n, src, s, v, ev, thr, png)

        def figure():
            return _run_fig(params, n, samples() if s is None else s, src,
                            velocity() if s is None else v, ev, thr)
        if not later:
            drawn = memo("fig_run", key,
                         lambda: F.drawn(figure(), f"fig-run{n}", params.pdf_figure_dpi, png))
        else:
            try:
                drawn = memo("fig_run", key, _not_cached)
            except _NotCached:
                png_uri, pending = _png_first(figure(), f"fig-run{n}", params.pdf_figure_dpi,
                                              None if memo is no_memo else key, "fig_run")
                drawn = F.Drawn(None, png_uri)
    except (AircapError, OSError, ValueError) as exc:
        problem = f"figure not drawn: {exc}"
    if svg_later:
        return drawn, problem, memo_counts(memo), pending
    return drawn, problem, memo_counts(memo)


def _run_fig(params: ReportParams, n: int, s: pd.DataFrame, src: str, v, ev, thr):
    has_v = v is not None
    fig = F.new_figure(params.figure_width_in, params.figure_height_in * 0.7,
                       params.font_size_pt)
    axes = fig.subplots(1, 2 if has_v else 1, squeeze=False)
    F.plot_traces(axes[0, 0], [F.Trace(F.source_label(src), s["t_s"].to_numpy(),
                                       s["x_m"].to_numpy(), src)],
                  xlabel="time t (s)", ylabel="position x (m)",
                  font_size_pt=params.font_size_pt, max_points=params.max_trace_points // 2)
    if has_v:
        F.plot_velocity(axes[0, 1], [F.Trace(F.source_label(src), v["t_s"].to_numpy(),
                                             v["v_m_s"].to_numpy(), src)],
                        thr, {src: ev}, font_size_pt=params.font_size_pt,
                        max_points=params.max_trace_points // 4)
    fig.suptitle(F.source_label(src), fontsize=params.font_size_pt)
    return fig
