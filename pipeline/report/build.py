"""Turn the report's `Inputs` into the template context: summary numbers, tables (cells as
text), figures (inline SVG) and per-run sections. No file access here: `Inputs` (data.py)
and `Provenance` (provenance.py) carry everything read from disk.

Units: pressures in the tables are bar gauge where labelled "(bar)", otherwise Pa as named;
times s; speeds m/s; masses g where labelled "(g)".
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pipeline.memo import Memo, no_memo
from pipeline.report import figures as F
from pipeline.report.data import Absent, Inputs
from pipeline.report.params import ReportParams

PA_PER_BAR = 1e5
DASH = "–"
SYNTHETIC_SOURCES = ("emulated",)


# --------------------------------------------------------------------------- small helpers

@dataclass(frozen=True)
class Cell:
    """One table cell: text (escaped by the template), optional link and CSS class."""

    text: str
    href: str | None = None
    cls: str | None = None


@dataclass
class Table:
    """A table of the report. `absent` holds "not available" reasons instead of rows."""

    id: str
    title: str
    columns: list[str]
    rows: list[list[Cell]] = field(default_factory=list)
    note: str = ""
    absent: str | None = None
    compact: bool = False
    widths: list[float] | None = None   # relative column widths -> fixed table layout

    @property
    def col_percent(self) -> list[str]:
        """Column widths in percent (fixed layout, cheap in the PDF), or [] for auto layout."""
        if not self.widths:
            return []
        total = float(sum(self.widths))
        return [f"{100 * w / total:.1f}%" for w in self.widths]


@dataclass
class FigureOut:
    id: str
    title: str
    caption: str
    svg: str | None = None
    absent: str | None = None


def is_num(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) \
        and math.isfinite(float(v))


def fmt(v: Any, spec: str = ".4g", scale: float = 1.0) -> str:
    """Number as text with `spec` after dividing by `scale`; missing / NaN -> an en dash."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return DASH
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if is_num(v):
        return format(float(v) / scale, spec)
    if isinstance(v, str):
        return v if v else DASH
    try:
        if pd.isna(v):
            return DASH
    except (TypeError, ValueError):
        pass
    return str(v)


def fmt_interval(v, lo, hi, spec: str = ".3g", scale: float = 1.0) -> str:
    """'v [lo, hi]' or just 'v' when the bounds are missing."""
    if not is_num(v):
        return DASH
    s = fmt(v, spec, scale)
    if is_num(lo) and is_num(hi):
        s += f" [{fmt(lo, spec, scale)}, {fmt(hi, spec, scale)}]"
    return s


def text(v: Any) -> str:
    """A string field from a CSV (NaN for empty) as text."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return str(v)


def source_text(source: str) -> str:
    """Source name as shown in tables: emulated data is marked SYNTHETIC."""
    if source in SYNTHETIC_SOURCES:
        return f"{source} (SYNTHETIC)"
    return source or DASH


def run_anchor(run_id: str) -> str:
    return f"run-{run_id}"


def file_anchor(i: int) -> str:
    return f"file-{i}"


def frame_or(df) -> pd.DataFrame | None:
    return df if isinstance(df, pd.DataFrame) else None


def absent_reason(*items) -> str:
    return "; ".join(x.reason for x in items if isinstance(x, Absent))


# --------------------------------------------------------------------------- run selection

def run_index(inputs: Inputs) -> pd.DataFrame:
    """Inventory rows with run_id, source, experiment, exhaust, status (empty if absent)."""
    inv = frame_or(inputs.inventory)
    if inv is None:
        return pd.DataFrame(columns=["file", "run_id", "status", "source", "experiment",
                                     "exhaust"])
    return inv


def pick_run(inputs: Inputs, *, experiment: str, exhaust: str, sim: bool,
             supply_gauge_pa: float | None = None) -> str | None:
    """run_id of the first readable run of that kind (status ok before recovered)."""
    inv = run_index(inputs)
    if inv.empty:
        return None
    m = (inv["experiment"] == experiment) & (inv["exhaust"] == exhaust) & \
        (inv["status"] != "rejected")
    m &= (inv["source"] == "sim") if sim else (inv["source"] != "sim")
    if supply_gauge_pa is not None and "meta_supply_gauge_pa" in inv.columns:
        m &= np.isclose(pd.to_numeric(inv["meta_supply_gauge_pa"], errors="coerce"),
                        supply_gauge_pa)
    cand = inv[m]
    for status in ("ok", "recovered"):
        for run_id in cand.loc[cand["status"] == status, "run_id"]:
            if run_id in inputs.samples:
                return run_id
    return None


def meta_float(meta: dict, key: str, default: float = math.nan) -> float:
    try:
        return float(meta.get(key, default))
    except (TypeError, ValueError):
        return default


def p_atm(meta: dict) -> float:
    v = meta_float(meta, "p_atm_pa", 101325.0)
    return v if math.isfinite(v) else 101325.0


def run_source(inputs: Inputs, run_id: str) -> str:
    return str(inputs.meta.get(run_id, {}).get("source", ""))


# --------------------------------------------------------------------------- figures

def _fig(params: ReportParams, height_scale: float = 1.0, nrows: int = 1, ncols: int = 1,
         **kw):
    fig = F.new_figure(params.figure_width_in, params.figure_height_in * height_scale,
                       params.font_size_pt)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def _pair(inputs: Inputs, experiment: str, exhaust: str) -> list[str]:
    out = []
    for sim in (True, False):
        rid = pick_run(inputs, experiment=experiment, exhaust=exhaust, sim=sim)
        if rid is not None:
            out.append(rid)
    return out


def _no_runs(kind: str) -> str:
    return f"no readable {kind} run (simulation or experiment) in the ingest inventory"


def fig_command_position(inputs: Inputs, params: ReportParams, exhaust: str,
                         fig_id: str, cf: str) -> FigureOut:
    title = f"Command and position, exhaust to {exhaust} ({cf})"
    runs = _pair(inputs, "cyclic", exhaust)
    caption = ("Valve command (1 = extend, A supplied) and piston position x, simulation "
               "(dashed) and experiment overlaid. Runs: " + ", ".join(
                   f"{r} [{F.source_label(run_source(inputs, r))}]" for r in runs) + ".")
    if not runs:
        return FigureOut(fig_id, title, "", absent=_no_runs(f"cyclic {exhaust}"))
    fig, axes = _fig(params, 1.2, 2, 1, sharex=True, height_ratios=[1, 3])
    cmd, pos = [], []
    for r in runs:
        s, src = inputs.samples[r], run_source(inputs, r)
        cmd.append(F.Trace(F.source_label(src), s["t_s"].to_numpy(),
                           s["valve"].to_numpy(dtype=float), src))
        pos.append(F.Trace(F.source_label(src), s["t_s"].to_numpy(), s["x_m"].to_numpy(), src))
    F.plot_traces(axes[0, 0], cmd, xlabel="", ylabel="command", legend=False,
                  font_size_pt=params.font_size_pt, max_points=params.max_trace_points,
                  drawstyle="steps-post")
    axes[0, 0].set_yticks([0, 1], ["retract", "extend"])
    F.plot_traces(axes[1, 0], pos, xlabel="time t (s)", ylabel="position x (m)",
                  font_size_pt=params.font_size_pt, max_points=params.max_trace_points)
    return FigureOut(fig_id, title, caption, svg=F.svg_text(fig, fig_id))


def fig_chamber_pressures(inputs: Inputs, params: ReportParams) -> FigureOut:
    fig_id = "fig-chambers"
    title = "Chamber pressures, exhaust to reservoir (cf. Fig. 4)"
    runs = _pair(inputs, "cyclic", "reservoir")
    if not runs:
        return FigureOut(fig_id, title, "", absent=_no_runs("cyclic reservoir"))
    fig, axes = _fig(params, 1.3, len(runs), 1, sharex=True, sharey=True)
    for ax, r in zip(axes[:, 0], runs):
        s, src = inputs.samples[r], run_source(inputs, r)
        pa0 = p_atm(inputs.meta[r])
        t = s["t_s"].to_numpy()
        tr = [F.Trace("p_A (chamber A)", t, (s["p_a_pa"].to_numpy() - pa0) / PA_PER_BAR, src,
                      color="#1f77b4", linestyle="-"),
              F.Trace("p_B (chamber B)", t, (s["p_b_pa"].to_numpy() - pa0) / PA_PER_BAR, src,
                      color="#ff7f0e", linestyle="-")]
        F.plot_traces(ax, tr, xlabel="time t (s)" if ax is axes[-1, 0] else "",
                      ylabel="pressure (bar gauge)", font_size_pt=params.font_size_pt,
                      max_points=params.max_trace_points)
        ax.set_title(F.source_label(src), loc="left")
        ax.legend(fontsize=params.font_size_pt - 1.5, loc="upper right", ncol=2,
                  framealpha=0.85)
    caption = "Gauge pressures of chambers A and B (bar); top: simulation, bottom: experiment."
    return FigureOut(fig_id, title, caption, svg=F.svg_text(fig, fig_id))


def fig_reservoir(inputs: Inputs, params: ReportParams) -> FigureOut:
    fig_id = "fig-reservoir"
    title = "Reservoir and differential pressure (cf. Fig. 5)"
    runs = _pair(inputs, "cyclic", "reservoir")
    if not runs:
        return FigureOut(fig_id, title, "", absent=_no_runs("cyclic reservoir"))
    fig, axes = _fig(params, 1.0)
    ax = axes[0, 0]
    tr = []
    for r in runs:
        s, src = inputs.samples[r], run_source(inputs, r)
        pa0 = p_atm(inputs.meta[r])
        t = s["t_s"].to_numpy()
        lab = "sim" if src == "sim" else F.source_label(src)
        tr.append(F.Trace(f"p_r, {lab}", t, (s["p_r_pa"].to_numpy() - pa0) / PA_PER_BAR, src,
                          color="#2ca02c"))
        tr.append(F.Trace(f"P_s - p_r, {lab}", t,
                          (s["p_s_pa"].to_numpy() - s["p_r_pa"].to_numpy()) / PA_PER_BAR, src,
                          color="#9467bd"))
    F.plot_traces(ax, tr, xlabel="time t (s)", ylabel="pressure (bar)",
                  font_size_pt=params.font_size_pt, max_points=params.max_trace_points)
    ax.legend(fontsize=params.font_size_pt - 1.5, loc="center right", framealpha=0.85)
    caption = ("Reservoir gauge pressure p_r and the differential pressure P_s - p_r that "
               "drives the piston (bar); dashed: simulation, solid: experiment.")
    return FigureOut(fig_id, title, caption, svg=F.svg_text(fig, fig_id))


def _events(inputs: Inputs, run_id: str) -> list[tuple[float, float, str]]:
    ev = frame_or(inputs.stick_slip)
    if ev is None:
        return []
    sub = ev[ev["run_id"] == run_id]
    return [(float(a), float(b), str(k)) for a, b, k in
            zip(sub["t_start_s"], sub["t_end_s"], sub["kind"])]


def threshold_m_s(inputs: Inputs) -> float:
    """The stick-slip threshold the kinematics stage used (runs.csv), else the paper's."""
    kr = frame_or(inputs.kin_runs)
    if kr is not None and "threshold_m_s" in kr.columns:
        v = pd.to_numeric(kr["threshold_m_s"], errors="coerce").dropna()
        if len(v):
            return float(v.iloc[0])
    return 0.07


def fig_velocity(inputs: Inputs, params: ReportParams, exhaust: str, fig_id: str,
                 cf: str) -> FigureOut:
    title = f"Velocity, exhaust to {exhaust}, stick-slip events shaded ({cf})"
    if isinstance(inputs.kin_runs, Absent):
        return FigureOut(fig_id, title, "", absent=inputs.kin_runs.reason)
    runs = [r for r in _pair(inputs, "cyclic", exhaust) if r in inputs.velocity]
    if not runs:
        return FigureOut(fig_id, title, "", absent=_no_runs(f"cyclic {exhaust}") +
                         " with a velocity table")
    thr = threshold_m_s(inputs)
    fig, axes = _fig(params, 1.1)
    tr, events = [], {}
    for r in runs:
        v, src = inputs.velocity[r], run_source(inputs, r)
        tr.append(F.Trace(F.source_label(src), v["t_s"].to_numpy(), v["v_m_s"].to_numpy(),
                          src))
        events[src] = _events(inputs, r)
    F.plot_velocity(axes[0, 0], tr, thr, events, font_size_pt=params.font_size_pt,
                    max_points=params.max_trace_points)
    n_ev = {src: len(e) for src, e in events.items()}
    caption = (f"Piston velocity (aircap kinematics), threshold ±{thr:g} m/s (paper, "
               "section 4); shaded: stick-slip and stall events of each run (" +
               ", ".join(f"{F.source_label(s)}: {n}" for s, n in n_ev.items()) + ").")
    return FigureOut(fig_id, title, caption, svg=F.svg_text(fig, fig_id))


def fig_peak_speeds(inputs: Inputs, params: ReportParams, ratio_paper: float | None) -> FigureOut:
    fig_id = "fig-peak-speed"
    title = "Does the cylinder keep its speed while capturing? Peak speed per stroke"
    st = frame_or(inputs.strokes)
    if st is None:
        return FigureOut(fig_id, title, "", absent=inputs.strokes.reason)
    runs = [r for r in _pair(inputs, "cyclic", "reservoir") if (st["run_id"] == r).any()]
    if not runs:
        return FigureOut(fig_id, title, "", absent=_no_runs("cyclic reservoir") +
                         " with strokes")
    series = []
    for r in runs:
        sub = st[st["run_id"] == r]
        meta = inputs.meta[r]
        pa0 = p_atm(meta)
        ps_g = meta_float(meta, "supply_gauge_pa")
        ratio = (pd.to_numeric(sub["p_r_start_pa"], errors="coerce") - pa0) / ps_g
        src = run_source(inputs, r)
        series.append({"label": f"{F.source_label(src)}", "source": src,
                       "ratio": ratio.to_numpy(), "peak_v_m_s": sub["peak_v_m_s"].abs().to_numpy(),
                       "stalled": sub["stalled"].astype(bool).to_numpy()})
    fig, axes = _fig(params, 1.0)
    F.plot_peak_speeds(axes[0, 0], series, ratio_paper=ratio_paper,
                       font_size_pt=params.font_size_pt)
    caption = ("Peak speed of every stroke of the cyclic reservoir runs against the gauge "
               "reservoir pressure at the stroke's start over the gauge supply pressure; "
               "crosses: stalled strokes.")
    return FigureOut(fig_id, title, caption, svg=F.svg_text(fig, fig_id))


def step_runs(inputs: Inputs, sim: bool, supply_gauge_pa: float) -> list[tuple[float, str]]:
    """(p_r0 gauge Pa, run_id) of the readable step runs of one supply pressure, by p_r0."""
    inv = run_index(inputs)
    out = []
    for rec in inv.to_dict("records"):
        rid = rec.get("run_id")
        if rec.get("experiment") != "step" or rid not in inputs.samples:
            continue
        if (rec.get("source") == "sim") != sim:
            continue
        meta = inputs.meta[rid]
        if not math.isclose(meta_float(meta, "supply_gauge_pa"), supply_gauge_pa, rel_tol=1e-6):
            continue
        pr0 = meta_float(meta, "reservoir_initial_gauge_pa")
        out.append((pr0, rid))
    return sorted(out)


def fig_steps(inputs: Inputs, params: ReportParams) -> FigureOut:
    fig_id = "fig-steps"
    ps = params.step_supply_gauge_pa
    title = f"Position step responses against p_r0, P_s = {ps / PA_PER_BAR:g} bar (cf. Fig. 13)"
    groups = [(sim, step_runs(inputs, sim, ps)) for sim in (True, False)]
    groups = [(sim, g) for sim, g in groups if g]
    if not groups:
        return FigureOut(fig_id, title, "", absent=f"no readable step run at supply "
                         f"{ps:g} Pa gauge (report.step_supply_gauge_pa)")
    fig, axes = _fig(params, 1.1, 1, len(groups), sharey=True)
    import matplotlib

    cmap = matplotlib.colormaps["viridis"]
    levels = sorted({p for _, g in groups for p, _ in g})
    for ax, (sim, g) in zip(axes[0], groups):
        tr = []
        for pr0, rid in g:
            s = inputs.samples[rid]
            c = cmap(levels.index(pr0) / max(len(levels) - 1, 1) * 0.9)
            tr.append(F.Trace(f"{pr0 / PA_PER_BAR:g} bar", s["t_s"].to_numpy(),
                              s["x_m"].to_numpy(), "sim" if sim else run_source(inputs, rid),
                              color=matplotlib.colors.to_hex(c), linestyle="-"))
        F.plot_traces(ax, tr, xlabel="time t (s)",
                      ylabel="position x (m)" if ax is axes[0, 0] else "",
                      font_size_pt=params.font_size_pt, max_points=params.max_trace_points,
                      legend=False)
        src = "sim" if sim else run_source(inputs, g[0][1])
        ax.set_title(F.source_label(src), loc="left")
    axes[0, -1].legend(fontsize=params.font_size_pt - 2, loc="lower right", title="p_r0",
                       title_fontsize=params.font_size_pt - 2, framealpha=0.85)
    caption = ("Piston position after the valve step for every initial reservoir pressure "
               "p_r0 (gauge); left: simulation, right: experiment.")
    return FigureOut(fig_id, title, caption, svg=F.svg_text(fig, fig_id))


def knee_rows(inputs: Inputs) -> pd.DataFrame | None:
    k = frame_or(inputs.knee)
    if k is None:
        return None
    if "source" not in k.columns:
        k = k.assign(source="")
    return k


def fig_tau(inputs: Inputs, params: ReportParams) -> FigureOut:
    fig_id = "fig-tau"
    title = "τ_c against p_r0 per supply pressure, fitted hinge, knee interval and C_re (cf. Fig. 14)"
    steps = frame_or(inputs.steps)
    if steps is None:
        return FigureOut(fig_id, title, "", absent=inputs.steps.reason)
    steps = steps[pd.to_numeric(steps.get("p_s_gauge_pa"), errors="coerce").notna()]
    if steps.empty:
        return FigureOut(fig_id, title, "", absent="steps.csv has no fitted step run")
    knee = knee_rows(inputs)
    sources = sorted(steps["source"].fillna("").unique(), key=lambda s: (s != "sim", s))
    fig, axes = _fig(params, 1.25, 1, len(sources), sharey=True)
    for ax, src in zip(axes[0], sources):
        sub = steps[steps["source"].fillna("") == src]
        points, hinges = [], []
        for ps in sorted(sub["p_s_gauge_pa"].unique()):
            g = sub[sub["p_s_gauge_pa"] == ps].sort_values("p_r0_gauge_pa")
            points.append({"supply_bar": ps / PA_PER_BAR,
                           "p_r0_bar": g["p_r0_gauge_pa"].to_numpy() / PA_PER_BAR,
                           "tau_c_s": g["tau_c_s"].to_numpy(), "lo_s": g["tau_c_lo_s"].to_numpy(),
                           "hi_s": g["tau_c_hi_s"].to_numpy(),
                           "used": (g["status"] == "ok").to_numpy()})
            h = {"supply_bar": ps / PA_PER_BAR, "knee_bar": math.nan, "knee_lo_bar": math.nan,
                 "knee_hi_bar": math.nan, "tau_s": None, "p_bar": None, "label": ""}
            if knee is not None:
                kr = knee[(knee["source"].fillna("") == src) & np.isclose(knee["p_s_gauge_pa"], ps)]
                if len(kr):
                    k = kr.iloc[0]
                    if k["status"] == "ok" and is_num(k.get("knee_gauge_pa")):
                        from pipeline.analysis.knee import hinge

                        p = np.linspace(0, g["p_r0_gauge_pa"].max(), 200)
                        h.update(knee_bar=k["knee_gauge_pa"] / PA_PER_BAR,
                                 knee_lo_bar=float(k["knee_lo_gauge_pa"]) / PA_PER_BAR,
                                 knee_hi_bar=float(k["knee_hi_gauge_pa"]) / PA_PER_BAR,
                                 p_bar=p / PA_PER_BAR,
                                 tau_s=hinge(p, float(k["knee_gauge_pa"]),
                                             float(k["tau_at_knee_s"]),
                                             float(k["slope_below_s_pa"]),
                                             float(k["slope_above_s_pa"])),
                                 label=f"{ps / PA_PER_BAR:g} bar: C_re = "
                                       f"{fmt_interval(k['c_re'], k['c_re_lo'], k['c_re_hi'], '.2f')}")
                    else:
                        h["label"] = f"{ps / PA_PER_BAR:g} bar: no knee ({k['status']})"
            hinges.append(h)
        F.plot_tau_curve(ax, points, hinges, font_size_pt=params.font_size_pt,
                         title=F.source_label(src))
        if ax is not axes[0, 0]:
            ax.set_ylabel("")
    caption = ("Fitted time constants with their intervals (filled: used in the knee fit; open: "
               "excluded, see the step-fit table), the fitted hinge per supply pressure, the "
               "knee's confidence interval as a band and C_re = p_r0(knee)/P_s (gauge, eq. 10).")
    return FigureOut(fig_id, title, caption, svg=F.svg_text(fig, fig_id))


def validation_checks(validation: dict) -> list[dict]:
    """The list of checks of validation.json, whatever its exact layout: a list under
    "checks" (or "results"), or a mapping name -> check. Each check is a dict."""
    for key in ("checks", "results", "validation"):
        v = validation.get(key)
        if isinstance(v, list):
            return [c if isinstance(c, dict) else {"value": c} for c in v]
        if isinstance(v, dict):
            return [{"name": k, **(c if isinstance(c, dict) else {"value": c})}
                    for k, c in v.items()]
    out = []
    for k, c in validation.items():
        if isinstance(c, dict):
            out.append({"name": k, **c})
    return out


def _first(d: dict, *keys):
    for k in keys:
        if k in d and d[k] is not None:
            return d[k]
    return None


def check_passed(c: dict) -> bool | None:
    v = _first(c, "passed", "pass", "ok")
    if isinstance(v, bool):
        return v
    s = _first(c, "status", "result", "verdict")
    if isinstance(s, str):
        s = s.lower()
        if s in ("pass", "passed", "ok", "true"):
            return True
        if s in ("fail", "failed", "false"):
            return False
    return None


def check_name(c: dict, i: int) -> str:
    return str(_first(c, "name", "id", "check", "quantity") or f"check {i + 1}")


def check_value(c: dict):
    return _first(c, "value", "measured", "observed", "actual", "model", "estimate")


def check_reference(c: dict):
    return _first(c, "reference", "expected", "paper", "target")


def residual_rows(validation: dict) -> list[dict]:
    """Experiment-vs-model comparisons of validation.json (comparisons.<before|after>.
    {scalars,tau_c,knee}) as rows: label, difference / allowed before and after, verdict."""
    comp = validation.get("comparisons")
    if not isinstance(comp, dict):
        return []
    def rows_of(which):
        out = {}
        part = comp.get(which) or {}
        for group in ("scalars", "knee", "tau_c"):
            for r in part.get(group) or []:
                if not isinstance(r, dict):
                    continue
                label = f"{r.get('quantity', '?')} · {r.get('scenario', '')}"
                d, allowed = r.get("difference"), r.get("allowed")
                z = float(d) / float(allowed) if is_num(d) and is_num(allowed) and allowed else math.nan
                out[label] = (z, r.get("verdict"))
        return out
    after, before = rows_of("after"), rows_of("before")
    return [{"label": k, "z_after": z, "verdict": v, "z_before": before.get(k, (math.nan,))[0]}
            for k, (z, v) in after.items()]


def fig_residuals(inputs: Inputs, params: ReportParams) -> FigureOut:
    fig_id = "fig-validation"
    title = "Validation residuals: experiment against the model"
    if isinstance(inputs.validation, Absent):
        return FigureOut(fig_id, title, "", absent=inputs.validation.reason)
    rows = [r for r in residual_rows(inputs.validation) if is_num(r["z_after"])]
    if not rows:
        return FigureOut(fig_id, title, "", absent="validation.json has no comparison with a "
                         "numeric difference and allowed tolerance")
    fig, axes = _fig(params, max(1.0, (0.13 * len(rows) + 0.8) / params.figure_height_in))
    ax = axes[0, 0]
    F.plot_residuals(ax, [r["label"][:60] for r in rows], np.array([r["z_after"] for r in rows]),
                     [None if r["verdict"] not in ("pass", "fail") else r["verdict"] == "pass"
                      for r in rows], font_size_pt=params.font_size_pt,
                     xlabel="(model - experiment) / allowed tolerance")
    zb = np.array([r["z_before"] for r in rows])
    y = np.arange(len(rows))
    ok = np.isfinite(zb)
    ax.plot(np.clip(zb[ok], -3, 3), y[ok], "o", markerfacecolor="white", markeredgecolor="black",
            markersize=3, label="before calibration (clipped to ±3)")
    for x in (-1, 1):
        ax.axvline(x, color="#555555", linestyle=":", linewidth=0.8)
    ax.tick_params(axis="y", labelsize=params.font_size_pt - 3)
    ax.set_xlim(-3.2, 3.2)
    ax.legend(fontsize=params.font_size_pt - 2, loc="lower right", framealpha=0.85)
    v = inputs.validation
    caption = (f"Bars: model {v.get('model_variant_after', '')} against the experiment (green "
               f"pass, red fail, grey no verdict); open circles: model "
               f"{v.get('model_variant_before', '')} before calibration. Dotted: ±1 tolerance. "
               "The experiment is SYNTHETIC when its runs are source=emulated.")
    return FigureOut(fig_id, title, caption, svg=F.svg_text(fig, fig_id))


def fig_run(inputs: Inputs, params: ReportParams, run_id: str, n: int,
            memo: Memo = no_memo) -> str | None:
    """Small position (+ velocity) figure of one run, or None without samples. Through `memo`
    (pipeline.memo), keyed by everything it draws: known runs are not drawn again."""
    if run_id not in inputs.samples:
        return None
    s = inputs.samples[run_id]
    src = run_source(inputs, run_id)
    v = inputs.velocity.get(run_id)
    events = _events(inputs, run_id)
    thr = threshold_m_s(inputs)
    return memo("fig_run", (params, run_id, n, src, s[["t_s", "x_m"]],
                            None if v is None else v[["t_s", "v_m_s"]], events, thr),
                lambda: _draw_run(params, n, s, src, v, events, thr))


def _draw_run(params: ReportParams, n: int, s: pd.DataFrame, src: str, v, events, thr) -> str:
    has_v = v is not None
    fig = F.new_figure(params.figure_width_in, params.figure_height_in * 0.7,
                       params.font_size_pt)
    axes = fig.subplots(1, 2 if has_v else 1, squeeze=False)
    F.plot_traces(axes[0, 0], [F.Trace(F.source_label(src), s["t_s"].to_numpy(),
                                       s["x_m"].to_numpy(), src)],
                  xlabel="time t (s)", ylabel="position x (m)", legend=False,
                  font_size_pt=params.font_size_pt, max_points=params.max_trace_points // 2)
    if has_v:
        F.plot_velocity(axes[0, 1], [F.Trace(F.source_label(src), v["t_s"].to_numpy(),
                                             v["v_m_s"].to_numpy(), src)],
                        thr, {src: events},
                        font_size_pt=params.font_size_pt,
                        max_points=params.max_trace_points // 4)
        axes[0, 1].get_legend().remove()
    fig.suptitle(F.source_label(src), fontsize=params.font_size_pt)
    return F.svg_text(fig, f"fig-run{n}")


# --------------------------------------------------------------------------- tables

def _cells(values: list, hrefs: dict[int, str] | None = None,
           cls: dict[int, str] | None = None) -> list[Cell]:
    hrefs, cls = hrefs or {}, cls or {}
    return [Cell(v if isinstance(v, str) else fmt(v), hrefs.get(i), cls.get(i))
            for i, v in enumerate(values)]


def status_cls(status: str) -> str | None:
    if status in ("ok",):
        return "ok"
    if status in ("rejected", "failed", "unreadable", "ingest_rejected"):
        return "bad"
    return "warn" if status else None


def inventory_table(inputs: Inputs) -> Table:
    t = Table("tab-inventory", "Run inventory", ["#", "file", "run", "source", "kind",
                                                   "exhaust", "format", "status", "n",
                                                   "Hz", "s", "sha256"],
              compact=True, widths=[3, 24, 21, 10, 5, 7, 7, 7, 5, 4, 3, 11],
              note="Every input file, in ingest order. SYNTHETIC marks emulated data (not a "
                   "measurement). The run name links to its detail section; sha256 shows the "
                   "first 16 hex digits (full hashes in the provenance section).")
    inv = frame_or(inputs.inventory)
    if inv is None:
        t.absent = inputs.inventory.reason
        return t
    for i, rec in enumerate(inv.to_dict("records")):
        rid = text(rec.get("run_id"))
        anchor = run_anchor(rid) if rid else file_anchor(i)
        st = text(rec.get("status"))
        t.rows.append(_cells([str(i + 1), text(rec.get("file")), rid or "(no run id)",
                              source_text(text(rec.get("source"))), text(rec.get("experiment")),
                              text(rec.get("exhaust")), text(rec.get("format")), st,
                              fmt(rec.get("n_samples"), ".0f"),
                              fmt(rec.get("sample_rate_hz"), ".4g"),
                              fmt(rec.get("duration_s"), ".4g"),
                              text(rec.get("sha256"))[:16] or DASH],
                             hrefs={2: f"#{anchor}"}, cls={7: status_cls(st),
                                                           3: "synthetic" if text(rec.get("source")) in SYNTHETIC_SOURCES else None}))
    return t


def rejected_table(inputs: Inputs) -> Table:
    t = Table("tab-rejected", "Rejected and partly recovered files, with reasons",
              ["#", "file", "status", "kept", "reason"], widths=[3, 30, 9, 7, 51],
              note="Files rejected at ingest are not analysed; recovered files are analysed "
                   "on the samples that could be read.")
    inv = frame_or(inputs.inventory)
    if inv is None:
        t.absent = inputs.inventory.reason
        return t
    for i, rec in enumerate(inv.to_dict("records")):
        st = text(rec.get("status"))
        if st == "ok":
            continue
        rid = text(rec.get("run_id"))
        t.rows.append(_cells([str(i + 1), text(rec.get("file")), st,
                              fmt(rec.get("recovered_fraction"), ".1%"),
                              text(rec.get("reason"))],
                             hrefs={1: f"#{run_anchor(rid) if rid else file_anchor(i)}"},
                             cls={2: status_cls(st)}))
    if not t.rows:
        t.note = "Every input file was read completely."
    return t


def strokes_table(inputs: Inputs, run_id: str | None = None) -> Table:
    t = Table("tab-strokes" if run_id is None else f"tab-strokes-{run_id}",
              "Per-stroke table", ["run", "#", "dir.", "t0 (s)", "t1 (s)",
                                   "travel (m)", "full", "stall", "peak |v| (m/s)",
                                   "mean |v| (m/s)", "t90 (s)", "p_r0 (bar)",
                                   "Δp_r (bar)", "air (g)", "slip (s)"],
              compact=True, widths=[22, 5, 7, 6, 6, 6, 4, 5, 6, 6, 5, 6, 6, 6, 6],
              note="From aircap kinematics (docs/kinematics.md). #: stroke number; t0, t1: "
                   "start and end; p_r0: reservoir gauge pressure at the start (bar); air: "
                   "captured, isothermal V_r Δp_r / (R T); slip: time in stick-slip.")
    st = frame_or(inputs.strokes)
    if st is None:
        t.absent = inputs.strokes.reason
        return t
    if run_id is not None:
        st = st[st["run_id"] == run_id]
    for rec in st.to_dict("records"):
        rid = text(rec["run_id"])
        pa0 = p_atm(inputs.meta.get(rid, {}))
        t.rows.append(_cells([rid, fmt(rec["stroke"], ".0f"), text(rec["direction"]),
                              fmt(rec["t_start_s"], ".3f"), fmt(rec["t_end_s"], ".3f"),
                              fmt(rec["travel_m"], ".4f"), bool(rec["full"]),
                              bool(rec["stalled"]), fmt(abs(rec["peak_v_m_s"]), ".3f")
                              if is_num(rec["peak_v_m_s"]) else DASH,
                              fmt(abs(rec["mean_v_m_s"]), ".3f") if is_num(rec["mean_v_m_s"])
                              else DASH, fmt(rec["t90_s"], ".3f"),
                              fmt(rec["p_r_start_pa"] - pa0, ".3f", PA_PER_BAR)
                              if is_num(rec["p_r_start_pa"]) else DASH,
                              fmt(rec["p_r_rise_pa"], ".3f", PA_PER_BAR),
                              fmt(rec["m_captured_kg"], ".3f", 1e-3),
                              fmt(rec.get("stick_slip_s"), ".3f")],
                             hrefs={0: f"#{run_anchor(rid)}"} if run_id is None else None,
                             cls={7: "warn" if rec["stalled"] else None}))
    if not t.rows:
        t.note = "No strokes."
    return t


def stick_slip_table(inputs: Inputs, run_id: str | None = None) -> Table:
    t = Table("tab-stickslip" if run_id is None else f"tab-stickslip-{run_id}",
              "Stick-slip and stall events",
              ["run", "stroke", "kind", "t start (s)", "t end (s)", "duration (s)",
               "min |v| (m/s)", "x (m)", "fraction of stroke"],
              note=f"Events where |v| fell below the threshold ({threshold_m_s(inputs):g} m/s) "
                   "inside the stroke's band (aircap kinematics).")
    ev = frame_or(inputs.stick_slip)
    if ev is None:
        t.absent = inputs.stick_slip.reason
        return t
    if run_id is not None:
        ev = ev[ev["run_id"] == run_id]
    for rec in ev.to_dict("records"):
        rid = text(rec["run_id"])
        t.rows.append(_cells([rid, fmt(rec["stroke"], ".0f"), text(rec["kind"]),
                              fmt(rec["t_start_s"], ".3f"), fmt(rec["t_end_s"], ".3f"),
                              fmt(rec["duration_s"], ".3f"), fmt(rec["v_min_m_s"], ".3g"),
                              fmt(rec["x_m"], ".4f"), fmt(rec["fraction"], ".2f")],
                             hrefs={0: f"#{run_anchor(rid)}"} if run_id is None else None))
    if not t.rows:
        t.note += " None found."
    return t


def steps_table(inputs: Inputs, run_id: str | None = None) -> Table:
    t = Table("tab-steps" if run_id is None else f"tab-steps-{run_id}",
              "Step-response fits: τ_c with intervals and flags",
              ["run", "source", "P_s (bar)", "p_r0 (bar)", "τ_c (s) [interval]", "t63 (s)",
               "R²", "status", "flags", "reason"], compact=True,
              widths=[20, 9, 5, 5, 13, 5, 5, 7, 12, 19],
              note="First-order fits of aircap fit (docs/fits.md); only status ok enters the "
                   "knee. Interval at the confidence level of fit.step.confidence.")
    s = frame_or(inputs.steps)
    if s is None:
        t.absent = inputs.steps.reason
        return t
    if run_id is not None:
        s = s[s["run_id"] == run_id]
    for rec in s.to_dict("records"):
        rid = text(rec["run_id"])
        st = text(rec["status"])
        href = f"#{run_anchor(rid)}" if rid in inputs.meta and run_id is None else None
        t.rows.append(_cells([rid, source_text(text(rec.get("source"))),
                              fmt(rec.get("p_s_gauge_pa"), ".3g", PA_PER_BAR),
                              fmt(rec.get("p_r0_gauge_pa"), ".3g", PA_PER_BAR),
                              fmt_interval(rec.get("tau_c_s"), rec.get("tau_c_lo_s"),
                                           rec.get("tau_c_hi_s"), ".3f"),
                              fmt(rec.get("t63_s"), ".3f"), fmt(rec.get("r2"), ".3f"), st,
                              text(rec.get("flags")).replace(";", ", "),
                              text(rec.get("reason"))],
                             hrefs={0: href} if href else None, cls={7: status_cls(st)}))
    return t


def knee_table(inputs: Inputs) -> Table:
    t = Table("tab-knee", "Knee of τ_c(p_r0) and C_re per supply pressure",
              ["source", "P_s (bar)", "status", "knee (bar) [interval]", "C_re [interval]",
               "C_re abs [interval]", "C_r", "runs used / levels", "sup-F p", "reason"],
              widths=[10, 5, 7, 13, 13, 13, 5, 7, 5, 22],
              note="Hinge regression with profile-likelihood knee interval (docs/fits.md). "
                   "C_re = p_r0(knee) / P_s, both gauge (paper eq. 10); C_re abs uses absolute "
                   "pressures and is compared with the critical ratio C_r of eq. 2.")
    k = knee_rows(inputs)
    if k is None:
        t.absent = inputs.knee.reason
        return t
    for rec in k.to_dict("records"):
        st = text(rec["status"])
        t.rows.append(_cells([source_text(text(rec.get("source"))),
                              fmt(rec["p_s_gauge_pa"], ".3g", PA_PER_BAR), st,
                              fmt_interval(rec.get("knee_gauge_pa"), rec.get("knee_lo_gauge_pa"),
                                           rec.get("knee_hi_gauge_pa"), ".3f", PA_PER_BAR),
                              fmt_interval(rec.get("c_re"), rec.get("c_re_lo"),
                                           rec.get("c_re_hi"), ".3f"),
                              fmt_interval(rec.get("c_re_abs"), rec.get("c_re_abs_lo"),
                                           rec.get("c_re_abs_hi"), ".3f"),
                              fmt(rec.get("c_r"), ".3f"),
                              f"{fmt(rec.get('n_used'), '.0f')} / {fmt(rec.get('n_levels'), '.0f')}",
                              fmt(rec.get("p_value"), ".3g"), text(rec.get("reason"))],
                             cls={2: status_cls(st)}))
    return t


def _short(v: Any, limit: int = 160) -> str:
    """A value as at most `limit` characters of text (lists and mappings abbreviated)."""
    if isinstance(v, float):
        t = fmt(v, ".4g")
    elif isinstance(v, list) and all(is_num(x) for x in v):
        t = "[" + ", ".join(fmt(x, ".4g") for x in v) + "]"
    else:
        t = fmt(v) if not isinstance(v, (dict, list)) else str(v)
    return t if len(t) <= limit else t[:limit - 1] + "…"


def validation_table(inputs: Inputs) -> Table:
    """The paper table of validation.json (paper.after): each reference number against the
    simulation and the experiment, with verdicts. Falls back to a generic list of checks."""
    t = Table("tab-validation", "Validation table: the paper's numbers against simulation and "
              "experiment", ["paper key", "paper", "simulation", "verdict", "experiment",
                             "verdict", "allowed", "note"], compact=True,
              widths=[24, 9, 10, 6, 10, 6, 7, 28])
    if isinstance(inputs.validation, Absent):
        t.absent = inputs.validation.reason
        return t
    v = inputs.validation
    paper = v.get("paper") if isinstance(v.get("paper"), dict) else None
    rows = paper.get("after") if paper else None
    if isinstance(rows, list) and rows:
        t.note = (f"From validation.json (paper.after): simulation model "
                  f"{v.get('model_variant_after', '')}. Experiment values of source=emulated "
                  "runs are SYNTHETIC.")
        for r in rows:
            if not isinstance(r, dict):
                continue
            vs, ve = text(r.get("verdict_simulation")), text(r.get("verdict_experiment"))
            t.rows.append(_cells([text(r.get("key")), _short(r.get("paper"), 60),
                                  _short(r.get("simulation"), 60), vs,
                                  _short(r.get("experiment"), 60), ve, _short(r.get("allowed")),
                                  _short(r.get("note"))],
                                 cls={3: status_cls_verdict(vs), 5: status_cls_verdict(ve)}))
        return t
    checks = validation_checks(v)
    if not checks:
        t.absent = "validation.json holds neither a paper table nor checks"
        return t
    t.columns, t.widths = ["check", "value", "reference", "passed", "details"], [20, 12, 12, 8, 48]
    for i, c in enumerate(checks):
        p = check_passed(c)
        rest = {k: x for k, x in c.items() if k not in ("name", "id", "check", "quantity",
                                                         "value", "reference", "passed",
                                                         "status")}
        details = "; ".join(f"{k}: {_short(x, 60)}" for k, x in sorted(rest.items()))
        t.rows.append(_cells([check_name(c, i), _short(check_value(c)),
                              _short(check_reference(c)),
                              DASH if p is None else ("pass" if p else "FAIL"),
                              _short(details, 300)],
                             cls={3: None if p is None else ("ok" if p else "bad")}))
    return t


def status_cls_verdict(verdict: str) -> str | None:
    return {"pass": "ok", "fail": "bad"}.get(verdict)


def calibration_table(inputs: Inputs) -> Table:
    t = Table("tab-calibration", "Calibration estimates",
              ["parameter", "estimate [interval]", "std. error", "start", "bounds",
               "at bound", "identifiable", "reason"], compact=True,
              widths=[16, 20, 9, 8, 12, 6, 8, 21])
    cal = inputs.validation.get("calibration") if isinstance(inputs.validation, dict) else None
    if not isinstance(cal, dict) or not isinstance(cal.get("estimates"), list):
        t.absent = (absent_reason(inputs.validation) or
                    "validation.json has no calibration.estimates")
        return t
    t.note = (f"Model parameters fitted to the experiment runs {', '.join(map(str, cal.get('runs', [])))} "
              f"starting from {cal.get('start_model', '?')} (validation stage); scaled rms "
              f"{fmt(cal.get('rms_scaled_before'), '.3g')} before, "
              f"{fmt(cal.get('rms_scaled_after'), '.3g')} after"
              + ("; the runs are SYNTHETIC" if cal.get("synthetic") else "") + ".")
    for e in cal["estimates"]:
        if not isinstance(e, dict):
            continue
        t.rows.append(_cells([text(e.get("name")),
                              fmt_interval(e.get("value"), e.get("lo"), e.get("hi"), ".4g"),
                              fmt(e.get("stderr"), ".2g"), fmt(e.get("initial"), ".4g"),
                              f"[{fmt(e.get('min'), '.3g')}, {fmt(e.get('max'), '.3g')}]",
                              fmt(e.get("at_bound")), fmt(e.get("identifiable")),
                              _short(e.get("reason"))],
                             cls={6: None if e.get("identifiable") else "warn"}))
    return t


TREND_QUANTITIES = {"tau_c_p0_s": ("tau_c at p_r0 = 0", "s", ".3f"),
                    "knee_gauge_pa": ("knee p_r0", "bar", ".2f"),
                    "c_re": ("C_re", "", ".3f"),
                    "peak_v_m_s": ("peak speed", "m/s", ".3f"),
                    "strokes_to_stall": ("full strokes to stall", "", ".1f")}


def trends_table(inputs: Inputs) -> Table:
    """Trends across nights per rig (aircap nightly), with the drift alarms."""
    t = Table("tab-trends", "Trends across nights, per rig",
              ["rig", "quantity", "condition", "night", "value", "baseline", "drift",
               "limit", "alarm", "runs", "note"], compact=True,
              widths=[12, 13, 15, 9, 8, 8, 6, 6, 6, 4, 13])
    tr = inputs.trends
    if not isinstance(tr, pd.DataFrame):
        t.absent = absent_reason(tr)
        return t
    alarms = 0
    order = {q: i for i, q in enumerate(TREND_QUANTITIES)}
    tr = tr.assign(_q=tr["quantity"].map(order).fillna(99)).sort_values(
        ["source", "rig_id", "_q", "condition", "night"], kind="stable")
    for rec in tr.to_dict("records"):
        label, unit, spec = TREND_QUANTITIES.get(rec.get("quantity"), (text(rec.get("quantity")), "", ".4g"))
        scale = 1e-5 if rec.get("quantity") == "knee_gauge_pa" else 1.0
        num = lambda v: (fmt(float(v) * scale, spec) if is_num(v) else "–")
        alarm = str(rec.get("alarm")).lower() == "true"
        alarms += alarm
        synthetic = str(rec.get("synthetic")).lower() == "true"
        rig = f"{text(rec.get('rig_id'))} ({text(rec.get('source'))}{', SYNTHETIC' if synthetic else ''})"
        drift = rec.get("drift_rel")
        t.rows.append(_cells([rig, f"{label}" + (f" [{unit}]" if unit else ""),
                              text(rec.get("condition")), text(rec.get("night")),
                              num(rec.get("value")), num(rec.get("baseline")),
                              fmt(float(drift) * 100, "+.1f") + " %" if is_num(drift) else "–",
                              fmt(float(rec.get("limit_rel")) * 100, ".0f") + " %"
                              if is_num(rec.get("limit_rel")) else "–",
                              "ALARM" if alarm else "", text(rec.get("n_runs")),
                              _short(rec.get("note"))],
                             cls={8: "bad" if alarm else None}))
    t.note = (f"{alarms} alarm(s). Baseline: median of a series' first nights; an alarm when a "
              "value drifts beyond its limit (nightly.drift_limits_rel): a leak shows as a "
              "falling knee, C_re and strokes to stall, rising friction as falling peak speeds "
              "and a rising tau_c at p_r0 = 0. Written by `aircap nightly`.")
    return t


def supplied_mass_kg(samples: pd.DataFrame, meta: dict, i_start: int, i_end: int,
                     direction: str, R: float, T: float) -> float:
    """Isothermal estimate of the air supplied in one stroke (kg): the driving chamber's
    gas content at the stroke's end minus at its start, p V / (R T), with V the swept volume
    of that chamber (piston area from bore_m; dead volumes and the rod neglected)."""
    bore = meta_float(meta, "bore_m")
    stroke = meta_float(meta, "stroke_m")
    if not (is_num(bore) and is_num(stroke)) or i_end <= i_start:
        return math.nan
    area = math.pi * bore ** 2 / 4
    i_end = min(i_end, len(samples) - 1)
    x = samples["x_m"].to_numpy()
    col = "p_a_pa" if direction == "extend" else "p_b_pa"
    p = samples[col].to_numpy()
    vol = (lambda i: area * x[i]) if direction == "extend" else (lambda i: area * (stroke - x[i]))
    return (p[i_end] * vol(i_end) - p[i_start] * vol(i_start)) / (R * T)


def air_table(inputs: Inputs, params: ReportParams) -> tuple[Table, list[dict]]:
    """Air captured per cycle (two strokes) and its share of the supplied air."""
    t = Table("tab-air", "Air captured per cycle and its share of the supplied air",
              ["run", "source", "cycle", "strokes", "captured (g)", "supplied (g, est.)",
               "share", "p_r end (bar)"], widths=[30, 12, 6, 10, 10, 10, 8, 10],
              note="Captured: sum of the strokes' V_r Δp_r/(R T) (aircap kinematics). Supplied: "
                   "isothermal estimate p V/(R T) of the driving chamber's swept volume at the "
                   "stroke's end minus its start (piston area from bore_m; dead volumes and "
                   f"rod neglected, R = {params.gas_constant_j_kg_k:g} J/(kg K), "
                   f"T = {params.temperature_k:g} K), so the share is an upper-side estimate. All "
                   "exhausted air goes to the reservoir (the non-return valves keep the rest in "
                   "the chamber), so about 100 % is expected; a share above 100 % is the bias "
                   "of the supplied-air estimate, not air from nowhere.")
    st = frame_or(inputs.strokes)
    if st is None:
        t.absent = inputs.strokes.reason
        return t, []
    inv = run_index(inputs)
    res_runs = [r for r in inv.loc[(inv["exhaust"] == "reservoir") &
                                   (inv["experiment"] == "cyclic"), "run_id"]
                if isinstance(r, str) and r in inputs.samples]
    summary = []
    for rid in res_runs:
        sub = st[st["run_id"] == rid]
        if sub.empty:
            continue
        samples, meta = inputs.samples[rid], inputs.meta[rid]
        pa0 = p_atm(meta)
        shares = []
        for cyc, g in sub.groupby(sub["stroke"] // 2, sort=True):
            cap = pd.to_numeric(g["m_captured_kg"], errors="coerce").sum(min_count=1)
            sup = sum(supplied_mass_kg(samples, meta, int(r.i_start), int(r.i_end), r.direction,
                                       params.gas_constant_j_kg_k, params.temperature_k)
                      for r in g.itertuples())
            share = cap / sup if is_num(cap) and is_num(sup) and sup > 0 else math.nan
            if not g["stalled"].astype(bool).any() and is_num(share):
                shares.append((cap, share))
            p_end = pd.to_numeric(g["p_r_end_pa"], errors="coerce").iloc[-1]
            t.rows.append(_cells([rid, source_text(run_source(inputs, rid)), str(int(cyc) + 1),
                                  ", ".join(str(int(s)) for s in g["stroke"]),
                                  fmt(cap, ".3f", 1e-3), fmt(sup, ".3f", 1e-3),
                                  fmt(share, ".0%"),
                                  fmt(p_end - pa0, ".2f", PA_PER_BAR) if is_num(p_end) else DASH],
                                 hrefs={0: f"#{run_anchor(rid)}"}))
        if shares:
            summary.append({"run_id": rid, "source": run_source(inputs, rid),
                            "captured_g": float(np.mean([c for c, _ in shares])) * 1e3,
                            "share": float(np.mean([s for _, s in shares])),
                            "n_cycles": len(shares)})
    if not t.rows:
        t.absent = "no cyclic reservoir run with strokes"
    return t, summary


# --------------------------------------------------------------------------- summary

@dataclass
class Headline:
    quantity: str
    source: str
    value: str
    paper: str
    note: str = ""
    cls: str | None = None


def peak_speed_stats(strokes: pd.DataFrame, run_id: str) -> dict[str, tuple[float, float, float, int]]:
    """direction -> (median, min, max, n) of |peak v| over the run's full, unstalled strokes."""
    sub = strokes[(strokes["run_id"] == run_id) & strokes["full"].astype(bool) &
                  ~strokes["stalled"].astype(bool)]
    out = {}
    for d in ("extend", "retract"):
        v = sub.loc[sub["direction"] == d, "peak_v_m_s"].abs().dropna().to_numpy()
        if v.size:
            out[d] = (float(np.median(v)), float(v.min()), float(v.max()), int(v.size))
    return out


def strokes_to_stall(strokes: pd.DataFrame, run_id: str) -> tuple[int, bool]:
    """(full strokes before the first stalled one, stalled at all) of one run."""
    sub = strokes[strokes["run_id"] == run_id].sort_values("stroke")
    n = 0
    for full, stalled in zip(sub["full"].astype(bool), sub["stalled"].astype(bool)):
        if stalled:
            return n, True
        n += int(full)
    return n, False


def _ref(reference: dict, *path, default=None):
    node = reference
    for p in path:
        if not isinstance(node, dict) or p not in node:
            return default
        node = node[p]
    return node


def summary(inputs: Inputs, reference: dict, air: list[dict]) -> dict:
    """Headline numbers, counts and the synthetic-data statement."""
    heads: list[Headline] = []
    inv = frame_or(inputs.inventory)
    counts = {}
    if inv is not None:
        counts = {"files": len(inv), "ok": int((inv["status"] == "ok").sum()),
                  "recovered": int((inv["status"] == "recovered").sum()),
                  "rejected": int((inv["status"] == "rejected").sum())}
        by_source = inv[inv["status"] != "rejected"]["source"].fillna("").value_counts()
        counts["by_source"] = [(source_text(s), int(n)) for s, n in sorted(by_source.items())]
        n_syn = int(inv["source"].isin(SYNTHETIC_SOURCES).sum())
        counts["synthetic"] = n_syn
    kr = frame_or(inputs.kin_runs)
    if kr is not None:
        counts["kinematics_ok"] = int((kr["status"] == "ok").sum())
    s = frame_or(inputs.steps)
    if s is not None:
        counts["steps_ok"] = int((s["status"] == "ok").sum())
        counts["steps"] = len(s)
    # C_re and knee
    k = knee_rows(inputs)
    c_re_paper = _ref(reference, "experiment", "step", "c_re")
    if k is not None:
        for rec in k.to_dict("records"):
            src = text(rec.get("source"))
            ps = fmt(rec["p_s_gauge_pa"], ".3g", PA_PER_BAR)
            if rec["status"] == "ok":
                heads.append(Headline(f"C_re and knee p_r0 at P_s = {ps} bar", source_text(src),
                                      "C_re " + fmt_interval(rec["c_re"], rec["c_re_lo"],
                                                             rec["c_re_hi"], ".3f") +
                                      "; knee " + fmt_interval(rec["knee_gauge_pa"],
                                                               rec["knee_lo_gauge_pa"],
                                                               rec["knee_hi_gauge_pa"], ".3f",
                                                               PA_PER_BAR) + " bar",
                                      f"C_re ≈ {c_re_paper:g} (experiment)" if c_re_paper else DASH,
                                      f"{rec.get('confidence', 0.95):.0%} intervals; gauge"))
            else:
                heads.append(Headline(f"C_re at P_s = {ps} bar", source_text(src),
                                      f"no knee ({rec['status']})",
                                      f"≈ {c_re_paper:g} (experiment)" if c_re_paper else DASH,
                                      text(rec.get("reason")), cls="warn"))
    else:
        heads.append(Headline("C_re", DASH, "not available", DASH, inputs.knee.reason, "warn"))
    # peak speeds and strokes to stall
    st = frame_or(inputs.strokes)
    if st is not None:
        for exhaust in ("atmosphere", "reservoir"):
            for rid in _pair(inputs, "cyclic", exhaust):
                src = run_source(inputs, rid)
                ps = peak_speed_stats(st, rid)
                if src == "sim":
                    paper = (f"≈ {_ref(reference, 'simulation', 'reservoir', 'peak_speed_m_s')} "
                             "(simulation)")
                else:
                    pe = _ref(reference, "experiment", "atmosphere", "peak_speed_m_s") or {}
                    paper = (f"{pe.get('one_direction', DASH)} / "
                             f"{pe.get('other_direction', DASH)} (experiment)")
                vals = " / ".join(f"{m:.3f} [{lo:.3f}, {hi:.3f}]" for m, lo, hi, _ in
                                  (ps.get(d, (math.nan,) * 4) for d in ("extend", "retract")))
                heads.append(Headline(f"peak speed extend / retract, exhaust to {exhaust} (m/s)",
                                      source_text(src), vals, paper,
                                      "median [min, max] over full strokes before a stall"))
        for rid in _pair(inputs, "cyclic", "reservoir"):
            src = run_source(inputs, rid)
            n, stalled = strokes_to_stall(st, rid)
            if src == "sim":
                paper = f"{_ref(reference, 'simulation', 'reservoir', 'strokes_before_stop')} (simulation)"
            else:
                rng = _ref(reference, "experiment", "reservoir", "strokes_before_stop") or []
                paper = f"{'–'.join(str(x) for x in rng)} (experiment)"
            heads.append(Headline("full strokes before the piston stalls", source_text(src),
                                  str(n) if stalled else f"{n} (no stall)", paper,
                                  f"run {rid}"))
    else:
        heads.append(Headline("peak speeds, strokes to stall", DASH, "not available", DASH,
                              inputs.strokes.reason, "warn"))
    for a in air:
        heads.append(Headline("air captured per cycle before the stall", source_text(a["source"]),
                              f"{a['captured_g']:.2f} g, {a['share']:.0%} of the supplied air",
                              DASH, f"run {a['run_id']}: mean over {a['n_cycles']} cycles; "
                                    "supplied air estimated without dead volumes (about "
                                    "100 % expected: all exhaust air is captured)"))
    # validation
    validation = validation_summary(inputs)
    return {"headlines": heads, "counts": counts, "validation": validation}


def validation_summary(inputs: Inputs) -> dict:
    """state PASS / FAIL / not available, with the counts behind it."""
    v = inputs.validation
    if isinstance(v, Absent):
        return {"state": "not available", "reason": v.reason, "cls": "warn", "groups": []}
    groups = []
    comp = v.get("comparisons")
    if isinstance(comp, dict) and isinstance(comp.get("after"), dict):
        c = comp["after"].get("counts") or {}
        groups.append(("experiment against the model " + text(v.get("model_variant_after")), c))
    paper = v.get("paper")
    if isinstance(paper, dict) and isinstance(paper.get("counts_after"), dict):
        for who, c in sorted(paper["counts_after"].items()):
            groups.append((f"paper against the {who}", c))
    if not groups:
        checks = validation_checks(v)
        verdicts = [check_passed(c) for c in checks]
        groups.append(("checks", {"pass": verdicts.count(True), "fail": verdicts.count(False),
                                  "n/a": verdicts.count(None)}))
    n_fail = sum(int(c.get("fail", 0) or 0) for _, c in groups)
    n_pass = sum(int(c.get("pass", 0) or 0) for _, c in groups)
    state = "PASS" if n_fail == 0 and n_pass > 0 else "FAIL"
    reason = "; ".join(f"{name}: {c.get('pass', 0)} pass, {c.get('fail', 0)} fail, "
                       f"{c.get('n/a', 0)} n/a" for name, c in groups)
    if v.get("synthetic"):
        reason += " (experiment SYNTHETIC)"
    return {"state": state, "reason": reason, "cls": "ok" if state == "PASS" else "bad",
            "groups": groups}


# --------------------------------------------------------------------------- per run

def run_sections(inputs: Inputs, params: ReportParams, memo: Memo = no_memo) -> list[dict]:
    """One detail section per inventory row (rejected files included)."""
    inv = frame_or(inputs.inventory)
    if inv is None:
        return []
    kr = frame_or(inputs.kin_runs)
    out = []
    for i, rec in enumerate(inv.to_dict("records")):
        rid = text(rec.get("run_id"))
        src = text(rec.get("source"))
        shown = ("file", "run_id", "status", "source", "run_file")
        meta_rows = [(k[5:] if k.startswith("meta_") else k, text(v)) for k, v in rec.items()
                     if k not in shown and text(v) != ""]
        kin = []
        if kr is not None and rid:
            row = kr[kr["run_id"] == rid]
            if len(row):
                kin = [(k, fmt(v)) for k, v in row.iloc[0].items() if k != "run_id"]
        sec = {"anchor": run_anchor(rid) if rid else file_anchor(i), "index": i + 1,
               "run_id": rid, "file": text(rec.get("file")), "status": text(rec.get("status")),
               "status_cls": status_cls(text(rec.get("status"))),
               "source": source_text(src), "synthetic": src in SYNTHETIC_SOURCES,
               "metadata": meta_rows, "kinematics": kin,
               "problem": inputs.run_problems.get(rid, ""), "figure": None, "tables": []}
        if rid and rec.get("status") != "rejected":
            if params.run_figures and text(rec.get("experiment")) != "step":
                sec["figure"] = fig_run(inputs, params, rid, i, memo)
            if text(rec.get("experiment")) == "step":
                sec["tables"].append(steps_table(inputs, rid))
            else:
                tab = strokes_table(inputs, rid)
                sec["tables"].append(tab)
                ev = stick_slip_table(inputs, rid)
                if ev.rows:
                    sec["tables"].append(ev)
        out.append(sec)
    return out


# --------------------------------------------------------------------------- all of it

def build_context(inputs: Inputs, params: ReportParams, provenance: dict,
                  reference: dict, memo: Memo = no_memo) -> dict:
    """The template context: title, summary, figures, tables, runs, provenance.

    `provenance` is the mapping provenance.collect() returns; `reference` the paper's
    numbers (reference/paper-reference.yaml as a mapping, may be empty); `memo` caches the
    per-run figures (pipeline.memo; the result is the same without it).
    """
    ratio = _ref(reference, "experiment", "reservoir", "speed_independent_until_ratio")
    air, air_summary = air_table(inputs, params)
    figures = [
        fig_command_position(inputs, params, "atmosphere", "fig-cmd-atm", "cf. Figs. 2, 9"),
        fig_command_position(inputs, params, "reservoir", "fig-cmd-res", "cf. Figs. 3, 11"),
        fig_chamber_pressures(inputs, params),
        fig_reservoir(inputs, params),
        fig_velocity(inputs, params, "atmosphere", "fig-v-atm", "cf. Fig. 10"),
        fig_velocity(inputs, params, "reservoir", "fig-v-res", "cf. Figs. 6, 12"),
        fig_peak_speeds(inputs, params, ratio),
        fig_steps(inputs, params),
        fig_tau(inputs, params),
        fig_residuals(inputs, params),
    ]
    tables = {
        "inventory": inventory_table(inputs),
        "rejected": rejected_table(inputs),
        "strokes": strokes_table(inputs),
        "stick_slip": stick_slip_table(inputs),
        "steps": steps_table(inputs),
        "knee": knee_table(inputs),
        "validation": validation_table(inputs),
        "calibration": calibration_table(inputs),
        "trends": trends_table(inputs),
        "air": air,
    }
    inv = frame_or(inputs.inventory)
    synthetic_note = ""
    if inv is not None and inv["source"].isin(SYNTHETIC_SOURCES).any():
        sets = sorted({str(m.get("emulated_parameter_set")) for m in inputs.meta.values()
                       if m.get("source") in SYNTHETIC_SOURCES and m.get("emulated_parameter_set")})
        named = (f"parameter set{'s' if len(sets) > 1 else ''} {', '.join(sets)}" if sets
                 else "its emulated parameter sets")
        synthetic_note = ("The experiment data in this report are SYNTHETIC: source=emulated runs "
                          f"were made by the simulator ({named}) with sensor noise "
                          "and quantization (`aircap emulate`); they are not measurements.")
    return {"title": params.title, "page_size": params.page_size,
            "synthetic_note": synthetic_note,
            "summary": summary(inputs, reference, air_summary),
            "figures": figures, "tables": tables, "runs": run_sections(inputs, params, memo),
            "provenance": provenance, "medium": "html", "runs_total": len(inv) if inv is not None
            else 0, "runs_note": ""}


# --------------------------------------------------------------------------- the PDF's view

def _run_priority(sec: dict) -> int:
    """0 rejected / recovered, 1 a problem reading it, 2 a flagged row (excluded fit, stalled
    stroke, ...), 3 stick-slip or stall events, 4 the rest."""
    if sec["status"] in ("rejected", "recovered"):
        return 0
    if sec["problem"]:
        return 1
    if any(c.cls in ("bad", "warn") for tab in sec["tables"] for row in tab.rows for c in row):
        return 2
    if any(tab.id.startswith("tab-stickslip") for tab in sec["tables"]):
        return 3
    return 4


def _trim_table(tab: Table, max_rows: int) -> Table:
    """At most `max_rows` rows: the flagged ones (cells of class bad / warn) first, then the
    others in order; the rows kept stay in their order, and the note says what is left out."""
    if tab.absent or len(tab.rows) <= max_rows:
        return tab
    flagged = [i for i, row in enumerate(tab.rows) if any(c.cls in ("bad", "warn") for c in row)]
    rest = [i for i in range(len(tab.rows)) if i not in set(flagged)]
    keep = sorted((flagged + rest)[:max_rows])
    note = (f"PDF: {len(keep)} of {len(tab.rows)} rows ({'flagged rows first, then ' if flagged else ''}"
            f"in order); every row is in the HTML report of the same build.")
    return dataclasses.replace(tab, rows=[tab.rows[i] for i in keep],
                               note=f"{tab.note} {note}".strip())


def pdf_view(context: dict, params: ReportParams) -> dict:
    """The context of the PDF: the same report with its length bounded, so the PDF stays
    readable (and its rendering cost fixed) however many runs the project holds.

    Tables longer than params.pdf_max_table_rows keep their flagged rows first; run detail
    sections are kept for at most params.pdf_max_run_sections runs, by priority (rejected or
    recovered, problems, flagged rows, stick-slip events, then the most recent in inventory
    order); file lists of the provenance likewise. Every cut is said where it is made; the
    HTML (`context` itself) keeps everything.
    """
    k = params.pdf_max_table_rows
    ctx = dict(context)
    ctx["medium"] = "pdf"
    ctx["tables"] = {name: _trim_table(tab, k) for name, tab in context["tables"].items()}
    runs = context["runs"]
    n_max = params.pdf_max_run_sections
    if len(runs) > n_max:
        order = sorted(range(len(runs)), key=lambda i: (_run_priority(runs[i]), -i))
        kept = sorted(order[:n_max])
        ctx["runs"] = [runs[i] for i in kept]
        ctx["runs_note"] = (
            f"The PDF shows the detail sections of {len(kept)} of {len(runs)} input files: "
            "first those rejected or partly recovered, with a problem, with a flagged fit or "
            "stroke, or with stick-slip or stall events, then the most recent. Every file has "
            "its section in the HTML report of the same build.")
        anchors = {r["anchor"] for r in ctx["runs"]}
        ctx["tables"] = {name: _unlink(tab, anchors) for name, tab in ctx["tables"].items()}
    prov = dict(context["provenance"])
    for key in ("files", "raw_files"):
        items = list(prov.get(key, []))
        if len(items) > k:
            prov[key] = items[:k]
            prov[f"{key}_note"] = (f"PDF: the first {k} of {len(items)} files; every file and "
                                   "its sha256 is in the HTML report of the same build.")
    ctx["provenance"] = prov
    return ctx


def _unlink(tab: Table, anchors: set[str]) -> Table:
    """Drop links to run sections the PDF does not hold."""
    def cell(c: Cell) -> Cell:
        if c.href and c.href.startswith(("#run-", "#file-")) and c.href[1:] not in anchors:
            return dataclasses.replace(c, href=None)
        return c
    return dataclasses.replace(tab, rows=[[cell(c) for c in row] for row in tab.rows])
