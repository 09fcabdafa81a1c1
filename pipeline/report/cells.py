"""Cells and formatting of the report: `Cell`, `Table`, `FigureOut` and the functions that turn
numbers into the text a reader sees (rounded to their uncertainty, en dash for missing).
No data access and no figures here."""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import pandas as pd

from pipeline.analysis import rounding
from pipeline.errors import AircapError
from pipeline.schema import PA_PER_BAR, SYNTHETIC_SOURCES, source_kind  # noqa: F401 (re-exported)

DASH = "–"


@dataclass(frozen=True)
class Cell:
    """One table cell: text (escaped by the template), optional link and CSS class
    (ok / bad / warn: a verdict; synthetic: data origin, not an error; num: a number)."""

    text: str
    href: str | None = None
    cls: str | None = None


@dataclass(frozen=True)
class Column:
    """One column of a report table, addressed by `name` (never by its position): `header` as
    the reader sees it, `width` its relative width (fixed layout, cheap in the PDF), `fmt` the
    text of a value (default: strings kept, numbers through `fmt`), `cls` its CSS class: a
    class for every cell ("num") or a function of the cell's value (`status_cls`)."""

    name: str
    header: str
    width: float | None = None
    fmt: Callable[[Any], str] | None = None
    cls: str | Callable[[Any], str | None] | None = None

    def text_of(self, value: Any) -> str:
        if self.fmt is not None:
            return self.fmt(value)
        return value if isinstance(value, str) else fmt(value)

    def cls_of(self, value: Any) -> str | None:
        return self.cls(value) if callable(self.cls) else self.cls


class TableColumnError(AircapError):
    """A report table was given a cell of a column it does not have, or lacks one."""

    def __init__(self, table_id: str, problem: str):
        self.table_id, self.problem = table_id, problem
        super().__init__(f"report table {table_id}: {problem}")


@dataclass
class Table:
    """A table of the report: a list of named `Column`s and rows of `Cell`s in their order,
    added by column name (`add`). `absent` holds "not available" reasons instead of rows.
    `number` is set by the report (Table 1, 2, ... in body order)."""

    id: str
    title: str
    columns: list[Column]
    rows: list[list[Cell]] = field(default_factory=list)
    note: str = ""
    absent: str | None = None
    compact: bool = False
    number: int | None = None

    @property
    def headers(self) -> list[str]:
        return [c.header for c in self.columns]

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.columns]

    def index(self, name: str) -> int:
        """Where column `name` sits in a row (loud when the table has no such column)."""
        for i, c in enumerate(self.columns):
            if c.name == name:
                return i
        raise TableColumnError(self.id, f"no column {name!r} (columns: {', '.join(self.names)})")

    def column(self, name: str) -> list[Cell]:
        """The cells of column `name`, one per row."""
        i = self.index(name)
        return [row[i] for row in self.rows]

    def row(self, values: dict[str, Any], hrefs: dict[str, str | None] | None = None,
            cls: dict[str, str | None] | None = None) -> list[Cell]:
        """A row from `values` by column name, every column given and no other: each through
        its column's formatter and class; `hrefs` / `cls` (by name) link a cell or set its
        class where it depends on more than the cell's own value."""
        hrefs, cls = hrefs or {}, cls or {}
        unknown = (set(values) | set(hrefs) | set(cls)) - set(self.names)
        missing = [n for n in self.names if n not in values]
        if unknown or missing:
            raise TableColumnError(
                self.id, "; ".join(p for p in (
                    f"no column {', '.join(sorted(map(repr, unknown)))}" if unknown else "",
                    f"no value for {', '.join(map(repr, missing))}" if missing else "") if p))
        out = []
        for c in self.columns:
            v = values[c.name]
            out.append(Cell(c.text_of(v), hrefs.get(c.name),
                            cls[c.name] if c.name in cls else c.cls_of(v)))
        return out

    def add(self, values: dict[str, Any], hrefs: dict[str, str | None] | None = None,
            cls: dict[str, str | None] | None = None) -> None:
        """Append `row(values, hrefs, cls)`."""
        self.rows.append(self.row(values, hrefs, cls))

    @property
    def col_percent(self) -> list[str]:
        """Column widths in percent (fixed layout, cheap in the PDF), or [] for auto layout
        (when a column has no width)."""
        widths = [c.width for c in self.columns]
        if not widths or any(w is None for w in widths):
            return []
        total = float(sum(widths))
        return [f"{100 * w / total:.1f}%" for w in widths]


def columns(*specs) -> list[Column]:
    """Columns from (name, header, width[, fmt[, cls]]) tuples."""
    return [Column(*s) for s in specs]


@dataclass
class FigureOut:
    """A drawn figure: its registry id, title, caption, the SVG of the HTML and the PNG data
    URI of the PDF (or why it is absent) and its number in the report (set in body order)."""

    id: str
    title: str
    caption: str
    svg: str | None = None
    absent: str | None = None
    number: int | None = None
    png: str | None = None


def is_num(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) \
        and math.isfinite(float(v))


def num(v: Any) -> float:
    """A number from a CSV / JSON field, NaN when it is missing or not a number."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f if math.isfinite(f) else math.nan


def fmt(v: Any, spec: str = ".4g", scale: float = 1.0) -> str:
    """Number as text with `spec` after dividing by `scale`; missing / NaN -> an en dash.
    A result that rounds to zero is shown without its sign ("-0.0000" -> "0.0000")."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return DASH
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if is_num(v):
        s = format(float(v) / scale, spec)
        if s.startswith("-") and not any(c in "123456789" for c in s.split("e")[0]):
            s = s[1:]
        return s
    if isinstance(v, str):
        return v if v else DASH
    try:
        if pd.isna(v):
            return DASH
    except (TypeError, ValueError):
        pass
    return str(v)


def fmt_column(values, spec: str = ".4g", scale: float = 1.0) -> list[str]:
    """[fmt(v, spec, scale) for v in values], for a whole numeric column at once (the long
    appendix tables): finite numbers formatted here, anything else through fmt itself, so the
    text is the same cell for cell (tested)."""
    arr = np.asarray(values)
    if arr.dtype.kind not in "fiu":
        return [fmt(v, spec, scale) for v in values]
    out = []
    for v in arr.tolist():
        if v != v or v in (math.inf, -math.inf):
            out.append(fmt(v, spec, scale))
            continue
        s = format(float(v) / scale, spec)
        if s.startswith("-") and not any(c in "123456789" for c in s.split("e")[0]):
            s = s[1:]
        out.append(s)
    return out


def decimals_for(uncertainty: float, digits: int = 2, most: int = 6) -> int:
    """Decimals that show `uncertainty` with `digits` significant digits (0 .. most)."""
    if not (is_num(uncertainty) and uncertainty > 0):
        return 3
    d = digits - 1 - int(math.floor(math.log10(uncertainty)))
    return max(0, min(most, d))


def fmt_interval(v, lo, hi, spec: str | None = None, scale: float = 1.0) -> str:
    """'v [lo, hi]' rounded to the interval by the project's one rule
    (pipeline.analysis.rounding.decimals_for: the half-width to one significant digit, at
    least two decimals; so 0.712 [0.146, 1.279] s reads "0.71 [0.15, 1.28]" and 0.51044
    [0.51010, 0.51081] reads "0.5104 [0.5101, 0.5108]"); `spec` forces a format instead.
    An interval of zero width is shown as the value alone; missing bounds likewise."""
    if not is_num(v):
        return DASH
    have = is_num(lo) and is_num(hi)
    width = (float(hi) - float(lo)) / 2 / scale if have else math.nan
    if spec is None:        # the one rounding rule (pipeline.analysis.rounding)
        spec = (f".{rounding.decimals_for(float(lo) / scale, float(hi) / scale)}f"
                if have and width > 0 else ".3f")
    s = fmt(v, spec, scale)
    if have:
        a, b = fmt(lo, spec, scale), fmt(hi, spec, scale)
        if not (a == s == b):
            s += f" [{a}, {b}]"
    return s


def fmt_pm(v, u, scale: float = 1.0) -> str:
    """'v ± u' with u at two significant digits and v rounded to match."""
    if not is_num(v):
        return DASH
    if not is_num(u) or u <= 0:
        return fmt(v, ".3g", scale)
    d = decimals_for(abs(float(u)) / scale)
    return f"{fmt(v, f'.{d}f', scale)} ± {fmt(u, f'.{d}f', scale)}"


def text(v: Any) -> str:
    """A string field from a CSV (NaN for empty) as text."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return str(v)


def by_kind(source: str, *, model: str, synthetic: str, measured: str, unknown: str) -> str:
    """The text for a source's kind (schema.source_kind: the one rule) among the four."""
    return {"model": model, "synthetic": synthetic,
            "measured": measured}.get(source_kind(source), unknown)


def source_text(source: str) -> str:
    """Source as shown in tables, from the one rule (schema.source_kind): the model's runs are
    "simulation", synthetic ones "<source> (SYNTHETIC)", a rig's "measured"."""
    return by_kind(source, model="simulation", synthetic=f"{source} (SYNTHETIC)",
                   measured="measured", unknown=source or DASH)


def rig_text(source: str, rig_id: str) -> str:
    """Column label of one rig's data: "simulation", "emu-01 emulated (SYNTHETIC)",
    "rig-07 measured"."""
    if source_kind(source) == "model":
        return "simulation"
    return f"{rig_id or DASH} {source_text(source)}"


def say_rig(source: str, rig_id: str) -> str:
    """The same in a sentence: "the simulation", "the emulated rig emu-01 (SYNTHETIC)",
    "the measured rig rig-07"."""
    rig = rig_id or DASH
    return by_kind(source, model="the simulation", synthetic=f"the {source} rig {rig} (SYNTHETIC)",
                   measured=f"the measured rig {rig}",
                   unknown=f"rig {rig} (source {source or 'unknown'})")


def natural_key(s) -> tuple:
    """Sort key that orders numbers inside names by value: pr0 < pr0.5 < pr1 < pr10."""
    parts = re.split(r"(\d+(?:\.\d+)?)", str(s))
    return tuple((0, float(p), "") if i % 2 else (1, 0.0, p) for i, p in enumerate(parts))


def source_cls(source: str) -> str | None:
    return "synthetic" if source in SYNTHETIC_SOURCES else None


def bar(pa: Any, spec: str = ".3g") -> str:
    """A pressure difference in Pa as bar text ("4 bar" for 4e5)."""
    return fmt(pa, spec, PA_PER_BAR)


def run_anchor(run_id: str) -> str:
    return f"run-{run_id}"


def file_anchor(i: int) -> str:
    return f"file-{i}"


def frame_or(df) -> pd.DataFrame | None:
    return df if isinstance(df, pd.DataFrame) else None


def absent_reason(*items) -> str:
    from pipeline.report.data import Absent

    return "; ".join(x.reason for x in items if isinstance(x, Absent))


def status_cls(status: str) -> str | None:
    if status in ("ok",):
        return "ok"
    if status in ("rejected", "failed", "unreadable", "ingest_rejected"):
        return "bad"
    return "warn" if status else None


def status_cls_verdict(verdict: str) -> str | None:
    return {"pass": "ok", "fail": "bad"}.get(verdict)


def short(v: Any, limit: int = 160) -> str:
    """A value as at most `limit` characters of text (lists and mappings abbreviated)."""
    if isinstance(v, float):
        t = fmt(v, ".4g")
    elif isinstance(v, list) and all(is_num(x) for x in v):
        t = "[" + ", ".join(fmt(x, ".4g") for x in v) + "]"
    else:
        t = fmt(v) if not isinstance(v, (dict, list)) else str(v)
    return t if len(t) <= limit else t[:limit - 1] + "…"


# human labels of model parameters (pipeline/model/params.py field names) and of the
# calibration's derived knobs; the unit comes from the name's suffix (UNIT_SUFFIXES)
PARAM_LABELS = {"R": "gas constant R", "T": "air temperature T", "Cr": "critical pressure ratio",
                "Av": "valve effective area A_v", "A": "piston area A", "M": "moving mass M",
                "Ps": "supply pressure P_s", "Vr": "reservoir volume V_r",
                "B": "viscous friction B", "Cf": "discharge coefficient C_f",
                "k": "heat capacity ratio κ", "hose_volume_r": "reservoir hose volume",
                "dead_volume": "dead volume", "dead_volume_a": "dead volume, chamber A",
                "dead_volume_b": "dead volume, chamber B",
                "coulomb_extend": "Coulomb friction, extending",
                "coulomb_retract": "Coulomb friction, retracting",
                "static_extend": "breakaway friction, extending",
                "static_retract": "breakaway friction, retracting",
                "exhaust_asymmetry": "exhaust area asymmetry",
                "supply_Av": "supply path area", "valve_delay": "valve delay",
                "check_valve_cracking": "check valve cracking pressure",
                "rod_diameter": "rod diameter", "stroke": "stroke length",
                "polytropic": "polytropic exponent", "p_r0": "initial reservoir pressure p_r0",
                "supply": "supply P_s"}
UNIT_SUFFIXES = (("_J_kgK", "J/(kg K)"), ("_kg_s", "kg/s"), ("_m_s", "m/s"), ("_m3", "m³"),
                 ("_m2", "m²"), ("_kg", "kg"), ("_pa", "Pa"), ("_bar", "bar"), ("_K", "K"),
                 ("_n", "N"), ("_m", "m"), ("_s", "s"))
UNITS_OF_BARE_NAMES = {"R": "J/(kg K)", "T": "K"}      # the paper's Table 1 names R and T


def param_label(name: Any) -> str:
    """'B_kg_s' -> 'viscous friction B (kg/s)', 'hose_volume_r_m3' -> 'reservoir hose volume
    (m³)': a model parameter's name as a reader's label with its unit (never the code name)."""
    raw = text(name)
    base, unit = raw, ""
    for suffix, u in UNIT_SUFFIXES:
        if raw.endswith(suffix) and len(raw) > len(suffix):
            base, unit = raw[: -len(suffix)], u
            break
    if base == "polytropic" and unit == "N":         # polytropic_n: an exponent, not newtons
        unit = ""
    unit = unit or UNITS_OF_BARE_NAMES.get(raw, "")
    label = PARAM_LABELS.get(base, base.replace("_", " "))
    return f"{label} ({unit})" if unit else label


QUANTITY_LABELS = {"tau_c_s": "τ_c", "peak_v_extend_m_s": "peak speed, extend",
                   "peak_v_retract_m_s": "peak speed, retract", "knee_gauge_pa": "knee p_r0",
                   "c_re": "C_re", "strokes_before_stop": "full strokes before the stall",
                   "full_strokes_before_stop": "full strokes before the stall",
                   "x_m": "position (trace)", "v_m_s": "velocity (trace)",
                   "p_r_pa": "reservoir pressure (trace)", "p_a_pa": "chamber A pressure (trace)",
                   "p_b_pa": "chamber B pressure (trace)"}


def comparison_label(label: str) -> str:
    """'tau_c_s · step-reservoir ps4bar pr0.5bar' -> 'τ_c · step, P_s 4 bar, p_r0 0.5 bar'
    (and 'pr00.5bar' -> 'p_r0 0.5 bar')."""
    q, _, scen = label.partition(" · ")
    q = QUANTITY_LABELS.get(q, re.sub(r"_(m_s|s|pa|bar)$", "", q).replace("_", " "))
    scen = (scen.replace("cyclic-atmosphere", "cyclic, vented")
            .replace("cyclic-reservoir", "cyclic, capture").replace("step-reservoir", "step"))
    scen = re.sub(r"\s*ps([0-9.]+)bar", lambda m: f", P_s {float(m.group(1)):g} bar", scen)
    scen = re.sub(r"\s*pr([0-9.]+)bar", lambda m: f", p_r0 {float(m.group(1)):g} bar", scen)
    return f"{q} · {scen.strip(', ')}" if scen else q


def plain_names(note) -> str:
    """A stage's note with the quantity code names it quotes (QUANTITY_LABELS, e.g.
    peak_v_extend_m_s) in words."""
    out = text(note)
    for code, label in QUANTITY_LABELS.items():
        if "_" in code:
            out = re.sub(rf"\b{re.escape(code)}\b", label, out)
    return out
