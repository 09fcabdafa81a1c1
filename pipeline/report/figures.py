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

from pipeline.report.cells import by_kind  # noqa: E402
from pipeline.schema import PA_PER_BAR, source_kind  # noqa: E402,F401

# colour per origin of the data: simulation, synthetic emulated "experiment", real rig
# Okabe-Ito colours (distinguishable with the common colour-vision deficiencies), and line
# styles that tell the origins apart in grey print too
OKABE_ITO = {"orange": "#E69F00", "sky": "#56B4E9", "green": "#009E73", "yellow": "#F0E442",
             "blue": "#0072B2", "vermillion": "#D55E00", "purple": "#CC79A7",
             "grey": "#555555"}
SOURCE_STYLE = {
    "sim": {"color": OKABE_ITO["blue"], "linestyle": "--"},
    "emulated": {"color": OKABE_ITO["vermillion"], "linestyle": "-"},
}
OTHER_STYLE = {"color": OKABE_ITO["green"], "linestyle": "-"}
SUPPLY_COLORS = (OKABE_ITO["orange"], OKABE_ITO["sky"], OKABE_ITO["green"],
                 OKABE_ITO["purple"], OKABE_ITO["blue"], OKABE_ITO["vermillion"])
SOURCE_MARKER = {"sim": "s", "emulated": "o"}


def source_label(source: str, rig_id: str = "") -> str:
    """Legend text of a data origin, from the one rule (schema.source_kind): synthetic data is
    marked SYNTHETIC wherever shown, a rig's data is "measured"; `rig_id` names the rig."""
    rig = f" {rig_id}" if rig_id else ""
    return by_kind(source, model="simulation", synthetic=f"emulated rig{rig} (SYNTHETIC)",
                   measured=f"measured rig{rig}",
                   unknown=f"experiment{rig} ({source})" if source else "experiment")


# the second, third, ... rig of one source: other colours and dash patterns
RIG_STYLES = ({"color": OKABE_ITO["green"], "linestyle": "-."},
              {"color": OKABE_ITO["purple"], "linestyle": ":"},
              {"color": OKABE_ITO["sky"], "linestyle": (0, (5, 1))},
              {"color": OKABE_ITO["orange"], "linestyle": (0, (3, 1, 1, 1))})


def source_style(source: str, rig_index: int = 0) -> dict:
    """Line style of a data origin; `rig_index` > 0: the n-th rig of the same source."""
    if rig_index > 0 and source != "sim":
        return dict(RIG_STYLES[(rig_index - 1) % len(RIG_STYLES)])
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


def envelope(x, y, max_points: int):
    """At most about `max_points` of the samples (x, y) that draw the same line as all of
    them at the figure's resolution (a trace's lines; markers: `decimate`): the x range cut
    into max_points // 2 columns of equal width (about one pixel column each of the PNG at
    report.pdf_figure_dpi), each keeping its smallest and its largest y in their order, and
    the first and last sample. Every extreme is kept (a spike of one sample too, which
    keeping every k-th sample loses); a column with a missing value (NaN) keeps one, so a
    gap stays a gap. x in ascending order (time); otherwise the columns are of equal counts
    of samples."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    n = x.size
    if n <= max_points:
        return x, y
    cols = max(1, max_points // 2)
    if np.isfinite(x[0]) and np.isfinite(x[-1]) and x[-1] > x[0]:
        # column edges found by bisection (x ascending): no pass over the samples
        edges = np.searchsorted(x, np.linspace(x[0], x[-1], cols + 1)[1:-1], side="left")
    else:
        edges = np.arange(1, cols) * n // cols
    bounds = np.unique(np.r_[0, np.maximum.accumulate(edges), n])
    nan = np.isnan(y)
    if nan.any():
        hi, lo = np.where(nan, -np.inf, y), np.where(nan, np.inf, y)
        nans = np.flatnonzero(nan)
        firsts = np.searchsorted(nans, bounds[:-1])      # each column's first NaN, if any
        ok = firsts < nans.size
        gaps = nans[firsts[ok]]
        gaps = gaps[gaps < bounds[1:][ok]]
    else:
        hi = lo = y
        gaps = np.zeros(0, dtype=np.int64)
    keep = [np.array([0, n - 1]), gaps]
    ext = np.empty(2 * (bounds.size - 1), dtype=np.int64)
    for k, (a, b) in enumerate(zip(bounds[:-1].tolist(), bounds[1:].tolist())):
        ext[2 * k] = a + int(np.argmax(hi[a:b]))          # all NaN: its first sample, a NaN
        ext[2 * k + 1] = a + int(np.argmin(lo[a:b]))
    keep.append(ext)
    idx = np.unique(np.concatenate(keep))
    return x[idx], y[idx]


def decimate(x, y, max_points: int):
    """Every k-th point so that at most about max_points remain (keeps the first and last):
    for markers (each one drawn); a line is reduced by `envelope`."""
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
                max_points: int = 2000, legend: bool = False, drawstyle: str = "default") -> None:
    """Lines of `traces` on ax; with legend=True a legend right of the axes (outside the
    data); figures usually call `legend_below` once for the whole figure instead."""
    for tr in traces:
        st = source_style(tr.source)
        if tr.color:
            st["color"] = tr.color
        if tr.linestyle:
            st["linestyle"] = tr.linestyle
        x, y = envelope(tr.x, tr.y, max_points)
        ax.plot(x, y, label=tr.label, linewidth=1.0, drawstyle=drawstyle, **st)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    style_axes(ax, font_size_pt)
    if legend and traces:
        ax.legend(fontsize=font_size_pt - 1.5, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  frameon=False)


def legend_below(fig, axes, *, font_size_pt: float = 9, ncol: int = 3, title: str | None = None):
    """One legend for the figure, below the axes (outside every data area), with the unique
    labels of `axes` in order of appearance. Constrained layout makes room for it."""
    seen = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab and not lab.startswith("_"):
                seen.setdefault(lab, h)
    if seen:
        # columns that fit the figure's width: about 1.9 characters per point of width at
        # this font size, plus the handle; long labels get fewer columns
        chars = fig.get_figwidth() * 72 / ((font_size_pt - 1.5) * 0.62)
        longest = max(len(k) for k in seen) + 6
        ncol = max(1, min(ncol, len(seen), int(chars // longest)))
        fig.legend(list(seen.values()), list(seen.keys()), loc="outside lower center",
                   ncol=ncol, fontsize=font_size_pt - 1.5, frameon=False,
                   title=title, title_fontsize=font_size_pt - 1.5)


def shade_events(ax, events: list[tuple[float, float, str]], *, color: str | None,
                 label: str, kind_colors: dict | None = None, legend: bool = True) -> None:
    """Shade time intervals [(t_start_s, t_end_s, kind)]; stick-slip light, stalls hatched;
    `kind_colors` (kind -> colour) gives each kind its own colour instead of `color`."""
    first = {}
    for t0, t1, kind in events:
        lab = None
        if kind not in first and legend:
            first[kind] = True
            lab = f"{kind.replace('_', '-')} event" + (f" ({label})" if label else "")
        c = (kind_colors or {}).get(kind, color or OKABE_ITO["grey"])
        ax.axvspan(t0, t1, facecolor=c, alpha=0.35 if kind != "stall" else 0.30,
                   hatch=None if kind != "stall" else "///", edgecolor=c if kind == "stall" else None,
                   linewidth=0, label=lab)


def plot_velocity(ax, traces: list[Trace], threshold_m_s: float,
                  events: dict[str, list[tuple[float, float, str]]], *, font_size_pt: float = 9,
                  max_points: int = 2000, event_styles: dict | None = None) -> None:
    """Velocity lines, the +-threshold lines and each source's stick-slip/stall events shaded.

    events: source -> [(t_start_s, t_end_s, kind)].
    """
    for src, ev in events.items():
        if ev:
            color, label = (event_styles or {}).get(src, (source_style(src)["color"],
                                                          source_label(src)))
            shade_events(ax, ev, color=color, label=label)
    plot_traces(ax, traces, xlabel="time t (s)", ylabel="piston velocity v (m/s)",
                font_size_pt=font_size_pt, max_points=max_points, legend=False)
    ax.axhspan(-threshold_m_s, threshold_m_s, color="#999999", alpha=0.18, linewidth=0,
               label=f"stick-slip band |v| < {threshold_m_s:g} m/s")


def plot_tau_facet(ax, series: list[dict], *, font_size_pt: float = 9, title: str = "",
                   paper_ratio: float | None = None, supply_bar: float | None = None) -> None:
    """tau_c against p_r0 for one supply pressure (one facet), one series per data origin.

    series: [{source, label, p_r0_bar, tau_c_s, lo_s, hi_s (arrays), used, censored (bool
    arrays), hinge_p_bar, hinge_tau_s (arrays or None), knee_bar, knee_lo_bar, knee_hi_bar}]
    Filled markers: used in the knee fit; open: excluded; triangles: censored (a lower
    bound). The knee and its interval are drawn as a marker with a horizontal bar above the
    data, one row per origin (bands of several origins would overlap).
    """
    from matplotlib.transforms import blended_transform_factory

    trans = blended_transform_factory(ax.transData, ax.transAxes)  # noqa: F841
    tops, bottoms = [], []
    for j, s in enumerate(series):
        st = s.get("style") or source_style(s["source"])
        c, mk = st["color"], SOURCE_MARKER.get(s["source"], "D")
        x = np.asarray(s["p_r0_bar"], dtype=float)
        y = np.asarray(s["tau_c_s"], dtype=float)
        lo = np.asarray(s["lo_s"], dtype=float)
        hi = np.asarray(s["hi_s"], dtype=float)
        used = np.asarray(s["used"], dtype=bool)
        cens = np.asarray(s["censored"], dtype=bool)
        yerr = np.vstack([np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)])
        yerr = np.where(np.isfinite(yerr), yerr, 0.0)
        dx = (j - (len(series) - 1) / 2) * 0.06      # dodge: intervals side by side
        m = used & ~cens
        ax.errorbar(x[m] + dx, y[m], yerr=yerr[:, m], fmt=mk, color=c, markersize=4,
                    capsize=2, linewidth=0.8, label=f"{s['label']}: τ_c used in the knee fit")
        m = ~used & ~cens
        if m.any():
            ax.errorbar(x[m] + dx, y[m], yerr=yerr[:, m], fmt=mk, color=c,
                        markerfacecolor="white", markersize=4, capsize=2, linewidth=0.6,
                        label=f"{s['label']}: excluded from the fit")
        if cens.any():
            # a lower bound: an arrow pointing up from it, inside the frame (ylim below)
            for xc, yc in zip(x[cens] + dx, y[cens]):
                ax.annotate("", xy=(xc, yc * 1.12), xytext=(xc, yc),
                            arrowprops={"arrowstyle": "-|>", "color": c, "linewidth": 1.0,
                                        "mutation_scale": 7})
            ax.plot(x[cens] + dx, y[cens], "_", color=c, markersize=7, markeredgewidth=1.5,
                    linestyle="none", label=f"{s['label']}: censored (lower bound)")
        if s.get("hinge_tau_s") is not None:
            ax.plot(s["hinge_p_bar"], s["hinge_tau_s"], color=c, linewidth=1.1,
                    linestyle=st["linestyle"], label=f"{s['label']}: the curve the knee is read from")
        if np.isfinite(s.get("knee_bar", np.nan)):
            klo, khi = s["knee_lo_bar"], s["knee_hi_bar"]
            if np.isfinite(klo) and np.isfinite(khi) and khi > klo:
                # the knee's interval is a range of p_r0: a band on the p_r0 axis
                ax.axvspan(klo, khi, color=c, alpha=0.22, linewidth=0)
            ax.axvline(s["knee_bar"], color=c, linewidth=1.0, linestyle=(0, (1, 1)),
                       label=f"{s['label']}: knee and its interval")
        finite = np.isfinite(y)
        if finite.any():
            tops.append(float(np.nanmax(np.where(cens, y * 1.25, np.where(np.isfinite(hi), hi, y)))))
            bottoms.append(float(np.nanmin(np.where(np.isfinite(lo), lo, y))))
    if tops:
        span = max(tops) - min(bottoms)
        ax.set_ylim(max(0.0, min(bottoms) - 0.08 * span), max(tops) + 0.08 * span)
    if paper_ratio is not None and supply_bar is not None:
        ax.axvline(paper_ratio * supply_bar, color=OKABE_ITO["grey"], linestyle=":",
                   linewidth=0.9, label=f"paper: knee at {paper_ratio:g} P_s")
    ax.set_xlabel("initial reservoir pressure p_r0 (bar gauge)")
    ax.set_ylabel("time constant τ_c (s)")
    if title:
        ax.set_title(title, fontsize=font_size_pt)
    style_axes(ax, font_size_pt)


# the censored points' legend marker: an upward arrow as a filled outline (shaft and head),
# like the arrows drawn in the panels; the mathtext "$\uparrow$" it replaces built matplotlib's
# mathtext parser in the worker (about 0.1 s of CPU, once per process) for one glyph
UP_ARROW = [(-0.08, -1.0), (0.08, -1.0), (0.08, 0.25), (0.38, 0.25), (0.0, 1.0),
            (-0.38, 0.25), (-0.08, 0.25)]


def tau_legend(fig, sources: list, *, paper_ratio: float | None,
               font_size_pt: float = 9, excluded: bool = True, censored: bool = True) -> None:
    """The legend of the τ_c facets below them: one colour per origin, then the meaning of
    marker fill, censoring arrow, line and band in black (short, whatever the number of
    origins); entries for markers that no panel shows are left out."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    h, lab = [], []
    for item in sources:        # a source, or (source, label, style) of one rig
        src, label, st = item if isinstance(item, tuple) else (item, source_label(item),
                                                                source_style(item))
        h.append(Line2D([], [], color=st["color"], linestyle=st["linestyle"],
                        marker=SOURCE_MARKER.get(src, "D"), markersize=4))
        lab.append(label)
    k = "#333333"
    h.append(Line2D([], [], color=k, marker="o", linestyle="none", markersize=4))
    lab.append("τ_c ± 95 % (in the knee)")
    if excluded:
        h.append(Line2D([], [], color=k, marker="o", markerfacecolor="white", linestyle="none",
                        markersize=4))
        lab.append("excluded from the knee")
    if censored:
        h.append(Line2D([], [], color=k, marker=UP_ARROW, linestyle="none", markersize=7))
        lab.append("censored (τ_c above; lower bound)")
    h += [Line2D([], [], color=k, linewidth=1.1),
          Patch(facecolor=k, alpha=0.22, linewidth=0)]
    lab += ["monotone curve (the knee's)", "knee (dotted), 95 % band"]
    if paper_ratio is not None:
        h.append(Line2D([], [], color=OKABE_ITO["grey"], linestyle=":", linewidth=0.9))
        lab.append(f"paper: knee at {paper_ratio:g} P_s")
    chars = fig.get_figwidth() * 72 / ((font_size_pt - 1.5) * 0.62)
    ncol = max(1, min(3, int(chars // (max(len(x) for x in lab) + 6))))
    fig.legend(h, lab, loc="outside lower center", ncol=ncol, fontsize=font_size_pt - 1.5,
               frameon=False)


def plot_peak_speeds(ax, series: list[dict], *, ratio_paper: float | None,
                     font_size_pt: float = 9) -> None:
    """Peak speed per stroke against p_r at the stroke's start / P_s (both gauge).

    series: [{label, source, ratio (array), peak_v_m_s (array), stalled (bool array)}]
    """
    for s in series:
        st = s.get("style") or source_style(s["source"])
        r = np.asarray(s["ratio"], dtype=float)
        v = np.asarray(s["peak_v_m_s"], dtype=float)
        stalled = np.asarray(s["stalled"], dtype=bool)
        ax.plot(r, v, marker=s.get("marker", "o"), markersize=4, linewidth=0.8,
                label=s["label"], **st)
        if stalled.any():
            ax.plot(r[stalled], v[stalled], "x", color="black", markersize=6,
                    label="stalled stroke" if s is series[0] or not ax.get_legend() else None)
    if ratio_paper is not None:
        ax.axvline(ratio_paper, color="#555555", linestyle=":", linewidth=0.8,
                   label=f"paper: speed independent up to p_r/P_s ≈ {ratio_paper:g}")
    ax.set_xlabel("reservoir pressure at the stroke's start / supply pressure, p_r/P_s (gauge)")
    ax.set_ylabel("peak speed |v| (m/s)")
    ax.set_ylim(bottom=0)
    style_axes(ax, font_size_pt)


def plot_residuals(ax, names: list[str], residuals: np.ndarray, passed: list[bool | None], *,
                   font_size_pt: float = 9, xlabel: str = "relative residual") -> None:
    """Horizontal bars of validation residuals, green when the check passed, red when not."""
    y = np.arange(len(names))
    colors = [OKABE_ITO["green"] if p else (OKABE_ITO["vermillion"] if p is False else "#999999")
              for p in passed]
    ax.barh(y, residuals, color=colors, height=0.6)
    ax.axvline(0, color="black", linewidth=0.8)
    ax.set_yticks(y, names)
    ax.invert_yaxis()
    ax.set_xlabel(xlabel)
    style_axes(ax, font_size_pt)


_ID_RE = re.compile(r'(\bid=")([^"]+)(")')
_REF_RE = re.compile(r'(url\(#|xlink:href="#|href="#)([^)"]+)')


SVG_RC = {"svg.hashsalt": "aircap-report", "svg.fonttype": "none", "svg.image_inline": True}
SVG_METADATA = {"Date": None, "Creator": None}


def svg_text(fig: Figure, prefix: str) -> str:
    """The figure as an inline <svg> element: deterministic (fixed hash salt, no date), text
    kept as text, element ids prefixed with `prefix` so that many SVGs share one page."""
    buf = io.StringIO()
    with matplotlib.rc_context(SVG_RC):
        fig.savefig(buf, format="svg", metadata=SVG_METADATA)
    text = buf.getvalue()
    start = text.index("<svg")
    text = re.sub(r"<metadata>.*?</metadata>\s*", "", text[start:], flags=re.S)
    text = _ID_RE.sub(lambda m: f"{m.group(1)}{prefix}-{m.group(2)}{m.group(3)}", text)
    text = _REF_RE.sub(lambda m: f"{m.group(1)}{prefix}-{m.group(2)}", text)
    return text


def png_data_uri(fig: Figure, dpi: int) -> str:
    """The figure as a PNG data URI at `dpi` (RGB, no metadata: the same figure gives the same
    bytes), for the PDF: WeasyPrint embeds a PNG at a fraction of the cost of drawing an SVG
    of thousands of elements; the HTML keeps the SVG. Drawn by Agg straight into a buffer."""
    import base64

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    canvas, old_dpi = FigureCanvasAgg(fig), fig.dpi
    fig.dpi = dpi
    try:
        canvas.draw()
        rgba = canvas.buffer_rgba()
        img = Image.frombuffer("RGBA", (rgba.shape[1], rgba.shape[0]), rgba, "raw", "RGBA", 0, 1)
        rgb = img.convert("RGB")                 # no alpha: WeasyPrint needs no soft mask
    finally:
        fig.dpi = old_dpi
    out = io.BytesIO()
    # Pillow's default settings: the PDF takes this PNG's IDAT data as it is
    # (render.figure_images), the bytes WeasyPrint's own re-encoding would give
    rgb.save(out, format="PNG")
    return "data:image/png;base64," + base64.b64encode(out.getvalue()).decode("ascii")


@dataclass(frozen=True)
class Drawn:
    """One figure drawn once for both media: `svg` (inline, the HTML) and `png` (a data URI at
    report.pdf_figure_dpi, the PDF); `extra`: the sentence its builder appends to the
    caption (a registry figure's, kept with the drawing so that a cached one needs no build)."""

    svg: str
    png: str | None
    extra: str = ""


class _LaidOut(Exception):
    """fix_layout's way out of the SVG drawing once the layout is computed."""


def fix_layout(fig: Figure) -> None:
    """Compute the figure's layout (constrained) exactly as saving its SVG does (matplotlib's
    SVG renderer at 72 dpi measures the text), without drawing anything, and keep it (layout
    engine "none"): then the PNG and the SVG may be drawn in either order, and the SVG from a
    pickled copy in another process, with the same bytes as the SVG drawn first (tested). The
    PDF needs only the PNG: the stage draws it first and the SVG while the PDF renders."""
    from matplotlib import cbook

    engine = fig.get_layout_engine()
    if fig.axes and engine is not None:
        def layout_only(renderer):
            engine.execute(fig)
            raise _LaidOut
        with matplotlib.rc_context(SVG_RC), cbook._setattr_cm(fig, draw=layout_only):
            try:
                fig.savefig(io.StringIO(), format="svg", metadata=SVG_METADATA)
            except _LaidOut:
                pass
            else:
                raise RuntimeError("fix_layout: matplotlib saved the SVG without drawing the "
                                   "figure; the layout was not computed")
    fig.set_layout_engine("none")


def drawn(fig: Figure, prefix: str, dpi: int, png: bool = True) -> Drawn:
    """`fig` as SVG, and as PNG when `png` (a figure only the HTML shows needs none). The
    layout (constrained) is computed once (fix_layout) for both: a second layout pass cost a
    third of the PNG's time."""
    if not png:
        return Drawn(svg_text(fig, prefix), None)
    fix_layout(fig)
    return Drawn(svg_text(fig, prefix), png_data_uri(fig, dpi))
