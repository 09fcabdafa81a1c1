"""The `report:` block of params.yaml as a typed, frozen object."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pipeline.errors import ParamsError
from pipeline.params import block, build
from pipeline.schema import R_AIR_J_KG_K, T_AIR_K

PAGE_SIZES = ("A4", "A3", "letter", "legal")


@dataclass(frozen=True)
class ReportParams:
    """Layout and content choices of the report (no analysis parameters live here).

    title : heading of the report and the PDF's title.
    page_size : CSS page size of the PDF (one of PAGE_SIZES), portrait.
    figure_width_in, figure_height_in : size of a figure (inches; 6.5 fits A4 with margins).
    font_size_pt : base font size of figure text (ticks one point smaller).
    max_trace_points : a trace is drawn from at most about this many of its samples: half as
        many columns of its x range, each keeping its smallest and largest value
        (figures.envelope: every extreme kept; SVG size).
    step_supply_gauge_pa : supply pressure (gauge, Pa) of the step-response figure.
    run_figures : draw a small position/velocity figure in the detail section of each cyclic
        run (step runs are all drawn in the step-response figure).
    generated_by : text naming who or what makes the report (shown in provenance).
    gas_constant_j_kg_k, temperature_k : R and T (paper, Table 1) of the isothermal estimate
        of the air supplied per stroke (the captured air comes from aircap kinematics).
    air_balance_tolerance_rel : the air-balance check passes when captured / supplied lies
        within 1 ± this (the supplied-air estimate neglects dead volumes).
    pdf_max_table_rows : longest table of the PDF (flagged rows first; the HTML has them all).
    pdf_max_run_sections : most run detail sections in the PDF (problems first, then the most
        recent; the HTML has one per input file). Both keep the PDF readable, and its
        rendering time bounded, however many runs the project holds.
    pdf_max_hash_rows : file hashes listed per provenance list in the PDF (HTML: all).
    pdf_figure_dpi : resolution of the PNG the PDF shows of each figure (the HTML shows the
        same figure as SVG): WeasyPrint drawing embedded SVG cost most of the PDF's time.
    """

    title: str = "aircap: capture of cylinder exhaust air: analysis report"
    page_size: str = "A4"
    figure_width_in: float = 6.5
    figure_height_in: float = 3.0
    font_size_pt: float = 9.0
    max_trace_points: int = 2000
    step_supply_gauge_pa: float = 5.0e5
    run_figures: bool = True
    generated_by: str = "aircap report"
    gas_constant_j_kg_k: float = R_AIR_J_KG_K
    temperature_k: float = T_AIR_K
    air_balance_tolerance_rel: float = 0.15
    pdf_max_table_rows: int = 40
    pdf_max_run_sections: int = 6
    pdf_max_hash_rows: int = 10
    pdf_figure_dpi: int = 200

    def check(self, where: str) -> None:
        """Raises ParamsError naming the key if a value is out of range."""
        if self.page_size not in PAGE_SIZES:
            raise ParamsError(f"{where}.page_size = {self.page_size!r}: expected one of "
                              f"{', '.join(PAGE_SIZES)}")
        for name, lo, hi in (("figure_width_in", 2.0, 12.0), ("figure_height_in", 1.5, 10.0),
                             ("font_size_pt", 5.0, 16.0)):
            v = getattr(self, name)
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ParamsError(f"{where}.{name} = {v!r} must lie in [{lo}, {hi}]")
        if self.max_trace_points < 100:
            raise ParamsError(f"{where}.max_trace_points = {self.max_trace_points} must be "
                              f"at least 100")
        if not (math.isfinite(self.step_supply_gauge_pa) and self.step_supply_gauge_pa > 0):
            raise ParamsError(f"{where}.step_supply_gauge_pa = {self.step_supply_gauge_pa!r} "
                              f"must be positive")
        for name in ("gas_constant_j_kg_k", "temperature_k", "air_balance_tolerance_rel"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParamsError(f"{where}.{name} = {v!r} must be positive")
        for name, lo in (("pdf_max_table_rows", 5), ("pdf_max_run_sections", 0),
                         ("pdf_max_hash_rows", 0), ("pdf_figure_dpi", 72)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ParamsError(f"{where}.{name} = {v!r} must be an integer of at least {lo}")
        if not self.title.strip():
            raise ParamsError(f"{where}.title must not be empty")


def report_params(params: dict[str, Any]) -> ReportParams:
    """ReportParams from a params.yaml mapping (its `report` block). Raises ParamsError."""
    return build(ReportParams, block(params, "report"), "report")
