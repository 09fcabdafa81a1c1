"""Figures of the report: plain functions that draw on a matplotlib `ax` from plain data
(arrays, small tables), and `svg_text`, which turns a figure into deterministic inline SVG.

No pyplot (no global figure state); rcParams are set only inside `svg_text`'s rc_context.
Pressures are drawn in bar gauge (labelled so), times in s, positions in m, speeds in m/s.
"""
from __future__ import annotations

import io
import re
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg", force=False)

import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

PA_PER_BAR = 1e5
# colour per origin of the data: simulation, synthetic emulated "experiment", real rig
SOURCE_STYLE = {
    "sim": {"color": "#1f77b4", "linestyle": "--"},
    "emulated": {"color": "#d62728", "linestyle": "-"},
}
OTHER_STYLE = {"color": "#2ca02c", "linestyle": "-"}
SUPPLY_COLORS = ("#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#e6ab02")


def source_label(source: str) -> str:
    """Legend text of a data origin; emulated data is marked SYNTHETIC wherever shown."""
    if source == "sim":
        return "simulation"
    if source == "emulated":
        return "emulated experiment (SYNTHETIC)"
    return f"experiment ({source})" if source else "experiment"


def source_style(source: str) -> dict:
    return dict(SOURCE_STYLE.get(source, OTHER_STYLE))


@dataclass(frozen=True)
class Trace:
    """One line: label, x and y arrays (same length), and the data origin for its style."""

    label: str
    x: np.ndarray
    y: np.ndarray
    source: str = ""
    color: str | None = None
    linestyle: str | None = None


def decimate(x, y, max_points: int):
    """Every k-th point so that at most about max_points remain (keeps the first and last)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.size <= max_points:
        return x, y
    step = int(np.ceil(x.size / max_points))
    idx = np.unique(np.r_[np.arange(0, x.size, step), x.size - 1])
    return x[idx], y[idx]


def new_figure(width_in: float, height_in: float, font_size_pt: float) -> Figure:
    """A Figure of the given size (no pyplot), constrained layout."""
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    fig.set_layout_engine("constrained", h_pad=0.04, w_pad=0.04)
    return fig


def style_axes(ax, font_size_pt: float) -> None:
    ax.tick_params(labelsize=font_size_pt - 1)
    ax.xaxis.label.set_size(font_size_pt)
    ax.yaxis.label.set_size(font_size_pt)
    ax.title.set_size(font_size_pt)
    ax.grid(True, color="#dddddd", linewidth=0.5)


def plot_traces(ax, traces: list[Trace], *, xlabel: str, ylabel: str, font_size_pt: float = 9,
                max_points: int = 2000, legend: bool = True, drawstyle: str = "default") -> None:
    """Lines of `traces` on ax; legend in the upper right unless legend=False."""
    for tr in traces:
        st = source_style(tr.source)
        if tr.color:
            st["color"] = tr.color
        if tr.linestyle:
            st["linestyle"] = tr.linestyle
        x, y = decimate(tr.x, tr.y, max_points)
        ax.plot(x, y, label=tr.label, linewidth=1.0, drawstyle=drawstyle, **st)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    style_axes(ax, font_size_pt)
    if legend and traces:
        ax.legend(fontsize=font_size_pt - 1.5, loc="best", framealpha=0.85)


def shade_events(ax, events: list[tuple[float, float, str]], *, color: str,
                 label: str) -> None:
    """Shade time intervals [(t_start_s, t_end_s, kind)]; stick-slip light, stalls hatched."""
    first = {}
    for t0, t1, kind in events:
        lab = None
        if kind not in first:
            first[kind] = True
            lab = f"{label}: {kind.replace('_', '-')}"
        ax.axvspan(t0, t1, color=color, alpha=0.18 if kind != "stall" else 0.10,
                   hatch=None if kind != "stall" else "///", linewidth=0, label=lab)


def plot_velocity(ax, traces: list[Trace], threshold_m_s: float,
                  events: dict[str, list[tuple[float, float, str]]], *, font_size_pt: float = 9,
                  max_points: int = 2000) -> None:
    """Velocity lines, the +-threshold lines and each source's stick-slip/stall events shaded.

    events: source -> [(t_start_s, t_end_s, kind)].
    """
    for src, ev in events.items():
        if ev:
            shade_events(ax, ev, color=source_style(src)["color"], label=source_label(src))
    plot_traces(ax, traces, xlabel="time t (s)", ylabel="piston velocity v (m/s)",
                font_size_pt=font_size_pt, max_points=max_points, legend=False)
    for sign in (1, -1):
        ax.axhline(sign * threshold_m_s, color="#555555", linewidth=0.8, linestyle=":",
                   label=f"stick-slip threshold ±{threshold_m_s:g} m/s" if sign > 0 else None)
    ax.legend(fontsize=font_size_pt - 1.5, loc="upper center", bbox_to_anchor=(0.5, -0.2),
              ncol=3, frameon=False)


def plot_tau_curve(ax, points: list[dict], hinges: list[dict], *, font_size_pt: float = 9,
                   title: str = "") -> None:
    """tau_c against p_r0 per supply pressure, with the fitted hinge, knee band and C_re.

    points: [{supply_bar, p_r0_bar (array), tau_c_s, lo_s, hi_s (arrays), used (bool array)}]
    hinges: [{supply_bar, p_bar (array), tau_s (array) or None, knee_bar, knee_lo_bar,
              knee_hi_bar, label}] -- knee_* NaN when there is no knee.
    Points used in the fit are filled, excluded ones open.
    """
    colors = {}
    for i, pt in enumerate(points):
        c = SUPPLY_COLORS[i % len(SUPPLY_COLORS)]
        colors[pt["supply_bar"]] = c
        y = np.asarray(pt["tau_c_s"], dtype=float)
        lo = np.asarray(pt["lo_s"], dtype=float)
        hi = np.asarray(pt["hi_s"], dtype=float)
        x = np.asarray(pt["p_r0_bar"], dtype=float)
        used = np.asarray(pt["used"], dtype=bool)
        yerr = np.vstack([np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)])
        yerr = np.where(np.isfinite(yerr), yerr, 0.0)
        ax.errorbar(x[used], y[used], yerr=yerr[:, used], fmt="o", color=c, markersize=4,
                    capsize=2, linewidth=0.8, label=f"P_s = {pt['supply_bar']:g} bar")
        if (~used).any():
            ax.errorbar(x[~used], y[~used], yerr=yerr[:, ~used], fmt="o", color=c,
                        markerfacecolor="white", markersize=4, capsize=2, linewidth=0.6,
                        alpha=0.8)
    for h in hinges:
        c = colors.get(h["supply_bar"], "#333333")
        if np.isfinite(h["knee_lo_bar"]) and np.isfinite(h["knee_hi_bar"]):
            ax.axvspan(h["knee_lo_bar"], h["knee_hi_bar"], color=c, alpha=0.15, linewidth=0)
        if h.get("tau_s") is not None:
            ax.plot(h["p_bar"], h["tau_s"], color=c, linewidth=1.2)
        if np.isfinite(h["knee_bar"]):
            ax.axvline(h["knee_bar"], color=c, linewidth=0.8, linestyle=":")
    ax.set_xlabel("initial reservoir pressure p_r0 (bar gauge)")
    ax.set_ylabel("time constant τ_c (s)")
    if title:
        ax.set_title(title)
    style_axes(ax, font_size_pt)
    lines = [h["label"] for h in hinges if h.get("label")]
    if lines:
        ax.text(0.02, 0.97, "\n".join(lines), transform=ax.transAxes, va="top", ha="left",
                fontsize=font_size_pt - 2,
                bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "#cccccc"})
    ax.legend(fontsize=font_size_pt - 1.5, loc="lower right", framealpha=0.85)


def plot_peak_speeds(ax, series: list[dict], *, ratio_paper: float | None,
                     font_size_pt: float = 9) -> None:
    """Peak speed per stroke against p_r at the stroke's start / P_s (both gauge).

    series: [{label, source, ratio (array), peak_v_m_s (array), stalled (bool array)}]
    """
    for s in series:
        st = source_style(s["source"])
        r = np.asarray(s["ratio"], dtype=float)
        v = np.asarray(s["peak_v_m_s"], dtype=float)
        stalled = np.asarray(s["stalled"], dtype=bool)
        ax.plot(r, v, marker="o", markersize=4, linewidth=0.8, label=s["label"], **st)
        if stalled.any():
            ax.plot(r[stalled], v[stalled], "x", color="black", markersize=6,
                    label="stalled stroke" if s is series[0] or not ax.get_legend() else None)
    if ratio_paper is not None:
        ax.axvline(ratio_paper, color="#555555", linestyle=":", linewidth=0.8,
                   label=f"paper: speed independent up to p_r/P_s ≈ {ratio_paper:g}")
    ax.set_xlabel("reservoir pressure at stroke start / supply pressure (gauge ratio)")
    ax.set_ylabel("peak speed |v| (m/s)")
    ax.set_ylim(bottom=0)
    style_axes(ax, font_size_pt)
    handles, labels = ax.get_legend_handles_labels()
    seen = {}
    for hd, lb in zip(handles, labels):
        seen.setdefault(lb, hd)
    ax.legend(seen.values(), seen.keys(), fontsize=font_size_pt - 1.5, loc="lower left",
              framealpha=0.85)


def plot_residuals(ax, names: list[str], residuals: np.ndarray, passed: list[bool | None], *,
                   font_size_pt: float = 9, xlabel: str = "relative residual") -> None:
    """Horizontal bars of validation residuals, green when the check passed, red when not."""
    y = np.arange(len(names))
    colors = ["#2ca02c" if p else ("#d62728" if p is False else "#7f7f7f") for p in passed]
    ax.barh(y, residuals, color=colors, height=0.6)
    ax.axvline(0, color="black", linewidth=0.8)
    ax.set_yticks(y, names)
    ax.invert_yaxis()
    ax.set_xlabel(xlabel)
    style_axes(ax, font_size_pt)


_ID_RE = re.compile(r'(\bid=")([^"]+)(")')
_REF_RE = re.compile(r'(url\(#|xlink:href="#|href="#)([^)"]+)')


def svg_text(fig: Figure, prefix: str) -> str:
    """The figure as an inline <svg> element: deterministic (fixed hash salt, no date), text
    kept as text, element ids prefixed with `prefix` so that many SVGs share one page."""
    buf = io.StringIO()
    with matplotlib.rc_context({"svg.hashsalt": "aircap-report", "svg.fonttype": "none",
                                "svg.image_inline": True}):
        fig.savefig(buf, format="svg", metadata={"Date": None, "Creator": None})
    text = buf.getvalue()
    start = text.index("<svg")
    text = re.sub(r"<metadata>.*?</metadata>\s*", "", text[start:], flags=re.S)
    text = _ID_RE.sub(lambda m: f"{m.group(1)}{prefix}-{m.group(2)}{m.group(3)}", text)
    text = _REF_RE.sub(lambda m: f"{m.group(1)}{prefix}-{m.group(2)}", text)
    return text
