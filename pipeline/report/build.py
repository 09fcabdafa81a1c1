"""Turn the report's `Inputs` into the template context: the findings (page 1), the numbered
figures of the registry (figlist.py), the numbered tables (tables.py), the methods' parameters
and the per-run sections. No file access here: `Inputs` (data.py) and the provenance mapping
carry everything read from disk. The PDF's bounded view is pdfview.pdf_view.

Units: pressures in the tables are bar gauge where labelled "(bar)", times s, speeds m/s,
masses g where labelled "(g)".
"""
from __future__ import annotations

import functools

from pipeline.cache.memo import Memo, add_memo_counts, no_memo
from pipeline.report.cells import (SYNTHETIC_SOURCES, file_anchor, fmt, frame_or, run_anchor,
                                   source_text, status_cls, text)
from pipeline.report.data import Inputs, step_table
from pipeline.report.figlist import (FIGURES, draw_figure_task, registry_figure_task,
                                     run_figure_task)
from pipeline.report.params import ReportParams
from pipeline.report.pdfview import pdf_run_indices, pdf_view  # noqa: F401  (the stage imports pdf_view from here)
from pipeline.report.summary import summary
from pipeline.report import tables as T
from pipeline.schema import PA_PER_BAR

# body order of the tables: their numbers follow it (main body first, then the appendix)
MAIN_TABLES = ("knee", "decision", "loso")
APPENDIX_TABLES = ("inventory", "rejected", "steps", "strokes", "stick_slip", "air",
                   "validation", "val_skipped", "oos_fails", "calibration", "whatif", "trends")


def run_sections(inputs: Inputs, params: ReportParams, memo: Memo = no_memo,
                 mapper=map, stroke_rows=None, registry=(), on_registry=None,
                 early=None, idle=None, steps_full=None) -> list[dict]:
    """One detail section per inventory row (rejected files included). The per-run figures
    are drawn through `mapper` (map, or a pipeline.executor Executor: worker processes or a
    dask cluster), each from its files, and cached in `memo`; `stroke_rows`: T.stroke_rows
    when the caller has them. `registry`: the results of the registry's figures, being drawn
    (`draw_registry`: started before the tables, so the workers draw while this process
    builds them); `on_registry(figures)` gets them. The figures of the sections the PDF
    holds (pdf_run_indices, as far as known before drawing) go first; `idle()` is called
    once every figure is submitted, before the first result is read (the caller's own work
    while the workers draw), and `early(sections)` when the PDF's figures are in, while the
    workers draw the others. `steps_full`: T.steps_table(inputs) when the caller has it (each
    step run's table is its rows)."""
    inv = frame_or(inputs.inventory)
    if inv is None:
        if idle is not None:
            idle()
        drawn, finish = registry_started(registry, memo, mapper)
        if on_registry is not None:
            on_registry(drawn)
        if early is not None:
            early([])
        finish()
        return []
    if stroke_rows is None:
        stroke_rows = T.stroke_rows(inputs)
    kr = frame_or(inputs.kin_runs)
    steps = None                 # data.step_table, once for all step runs
    out, figures = [], []
    for i, rec in enumerate(inv.to_dict("records")):
        rid = text(rec.get("run_id"))
        src = text(rec.get("source"))
        shown = ("file", "run_id", "status", "source", "run_file", "t0_ns", "sha256")
        meta_rows = detail_rows({(k[5:] if k.startswith("meta_") else k): v
                                 for k, v in rec.items() if k not in shown})
        kin = []
        if kr is not None and rid:
            row = kr[kr["run_id"] == rid]
            if len(row):
                kin = detail_rows({k: v for k, v in row.iloc[0].items()
                                   if k not in ("run_id", "file", "source", "experiment",
                                                "exhaust", "status", "ingest_status")})
        sec = {"anchor": run_anchor(rid) if rid else file_anchor(i), "index": i + 1,
               "run_id": rid, "file": text(rec.get("file")), "status": text(rec.get("status")),
               "status_cls": status_cls(text(rec.get("status"))),
               "source": source_text(src), "synthetic": src in SYNTHETIC_SOURCES,
               "metadata": meta_rows, "kinematics": kin,
               "problem": inputs.run_problems.get(rid, ""), "figure": None, "figure_png": None,
               "tables": []}
        if rid and rec.get("status") != "rejected":
            if params.run_figures and text(rec.get("experiment")) != "step":
                task = run_figure_task(inputs, params, rid, i)
                if task is not None:
                    figures.append((sec, task))
            if text(rec.get("experiment")) == "step":
                if steps_full is None:
                    if steps is None:
                        steps = step_table(inputs)
                    sec["tables"].append(T.steps_table(inputs, rid, steps=steps))
                else:
                    sec["tables"].append(T.run_steps_table(steps_full, rid))
            else:
                sec["tables"].append(T.strokes_table(inputs, rid, rows=stroke_rows))
                ev = T.stick_slip_table(inputs, rid)
                if ev.rows:
                    sec["tables"].append(ev)
        out.append(sec)
    pdf_runs = {out[i]["anchor"] for i in pdf_run_indices(out, params)}
    figures.sort(key=lambda f: f[0]["anchor"] not in pdf_runs)      # stable: PDF's first
    n_first = sum(sec["anchor"] in pdf_runs for sec, _ in figures)
    drawn = iter(mapper(functools.partial(draw_figure_task, memo=memo),
                        [("run", t, sec["anchor"] in pdf_runs) for sec, t in figures]))
    if idle is not None:
        idle()
    regs, finish = registry_started(registry, memo, mapper)
    if on_registry is not None:
        on_registry(regs)
    if n_first == 0 and early is not None:
        early(out)
        early = None
    later, svgs = [], iter(())         # the PDF's sections: their SVGs drawn after the PNGs
    for k, ((sec, task), (fig, problem, counts, pending)) in enumerate(zip(figures, drawn),
                                                                        start=1):
        sec["figure"] = fig.svg if fig is not None else None
        sec["figure_png"] = fig.png if fig is not None else None
        if pending is not None:
            later.append((sec, pending))
        if problem:
            sec["problem"] = "; ".join(p for p in (sec["problem"], problem) if p)
        add_memo_counts(memo, counts)
        if k == n_first:
            svgs = mapper(functools.partial(draw_figure_task, memo=memo),
                          [("svg", pending) for _, pending in later])
            if early is not None:
                early(out)
                early = None
    if early is not None:
        early(out)
    for (sec, _), (svg, counts) in zip(later, svgs, strict=True):
        sec["figure"] = svg
        add_memo_counts(memo, counts)
    finish()
    return out


def registry_started(registry, memo: Memo = no_memo, mapper=map):
    """The registry's figures from `draw_registry`'s results: (their FigureOut with caption
    and PNG, all the PDF needs; `finish()`, which fills in their SVGs). The SVGs still to
    draw are submitted to `mapper` here, so the workers draw them while this process renders
    the PDF; `finish()` waits for them."""
    regs = list(registry)
    for _, _, counts in regs:
        add_memo_counts(memo, counts)
    figures = [f for f, _, _ in regs]
    todo = [(f, pending) for f, pending, _ in regs if pending is not None]
    svgs = mapper(functools.partial(draw_figure_task, memo=memo),
                  [("svg", pending) for _, pending in todo])

    def finish() -> None:
        for (f, _), (svg, counts) in zip(todo, svgs, strict=True):
            f.svg = svg
            add_memo_counts(memo, counts)
    return figures, finish


def draw_registry(inputs: Inputs, params: ReportParams, reference: dict, memo: Memo = no_memo,
                  mapper=map):
    """The registry's figures (figlist.FIGURES) submitted to `mapper`: an iterator of their
    figlist.draw_first results (FigureOut with the PNG, the SVG still to draw) in registry
    order (registry_started turns them into figures). On a pool or a cluster they are drawn
    from this call on."""
    return mapper(functools.partial(draw_figure_task, memo=memo),
                  [registry_figure_task(i, inputs, params, reference)
                   for i in range(len(FIGURES))])


# unit suffixes of the stage outputs' column names -> (unit shown, scale)
UNIT_SUFFIXES = (("_gauge_pa", "bar gauge", PA_PER_BAR), ("_pa", "bar", PA_PER_BAR), ("_m_s", "m/s", 1.0),
                 ("_hz", "Hz", 1.0), ("_m3", "L", 1e-3), ("_kg", "g", 1e-3), ("_mm", "mm", 1.0),
                 ("_m", "mm", 1e-3), ("_s", "s", 1.0), ("_rel", "%", 0.01))
DETAIL_LABELS = {"n_samples": "samples", "dt_jitter_s": "sampling jitter (s)",
                 "n_gaps": "gaps", "n_dropouts": "dropouts", "recovered_fraction": "recovered",
                 "n_duplicates_removed": "duplicates removed", "size_bytes": "size (bytes)",
                 "v_noise_floor_m_s": "velocity noise floor (m/s)",
                 "x_noise_m": "position noise (mm)", "still_s": "time at rest (s)",
                 "p_atm_pa": "atmosphere (bar absolute)", "started_at": "started at",
                 "rig_id": "rig"}


def _label_value(key: str, v) -> tuple[str, str]:
    """A column of the stage outputs as a reader's label with its unit, and its value."""
    if key in DETAIL_LABELS and key != "p_atm_pa":
        label, scale = DETAIL_LABELS[key], (1e-3 if key == "x_noise_m" else 1.0)
    else:
        label, scale = key, 1.0
        for suf, unit, sc in UNIT_SUFFIXES:
            if key.endswith(suf):
                label, scale = f"{key[:-len(suf)]} ({unit})", sc
                break
        if key == "p_atm_pa":
            label = DETAIL_LABELS[key]
    label = label.replace("_", " ")
    if isinstance(v, str) and v.strip().startswith("{"):
        import json

        try:
            d = json.loads(v)
        except ValueError:
            d = None
        if isinstance(d, dict):
            return label, "; ".join(f"{k.replace('_', ' ')}: {text(x)}" for k, x in d.items())
    num_v = v
    if isinstance(v, str):
        try:
            num_v = float(v)
        except ValueError:
            return label, v
    if isinstance(num_v, (int, float)) and not isinstance(num_v, bool):
        return label, fmt(float(num_v) / scale, ".4g")
    return label, fmt(v)


def detail_rows(rec: dict) -> list[tuple[str, str]]:
    """(label with unit, value) of a run's inventory / kinematics fields that have a value."""
    out = []
    for k, v in rec.items():
        if text(v) == "" or fmt(v) == "–":
            continue
        out.append(_label_value(str(k), v))
    return out


def synthetic_note(inputs: Inputs) -> str:
    inv = frame_or(inputs.inventory)
    if inv is None or not inv["source"].isin(SYNTHETIC_SOURCES).any():
        return ""
    sets = sorted({str(m.get("emulated_parameter_set")) for m in inputs.meta.values()
                   if m.get("source") in SYNTHETIC_SOURCES and m.get("emulated_parameter_set")})
    named = (f" (parameter set{'s' if len(sets) > 1 else ''} {', '.join(sets)})" if sets else "")
    return ("Synthetic: the experiment runs (origin emulated) are the simulator with sensor "
            f"noise{named}, an emulated rig, not measurements.")


def build_context(inputs: Inputs, params: ReportParams, provenance: dict,
                  reference: dict, memo: Memo = no_memo,
                  analysis_params: dict | None = None, mapper=map, early=None,
                  idle=None, registry=None) -> dict:
    """The template context: title, findings, figures, tables, methods, runs, provenance.

    `provenance` is the mapping provenance.collect() returns; `reference` the paper's
    numbers (reference/paper-reference.yaml as a mapping, may be empty); `memo` caches the
    per-run figures (pipeline.cache.memo; the result is the same without it), which are drawn
    through `mapper` (run_sections); `analysis_params` the params.yaml mapping whose
    kinematics and fit values the methods section quotes. `early(context)`, if given, is
    called with the context as soon as the run sections the PDF holds have their figures,
    while the workers draw the others (the stage renders the PDF then): the other sections
    may still lack their figures and problems. The registry's figures are submitted first,
    so the workers draw them while this process builds the tables; `idle()`, if given, is
    called when every figure is submitted and the tables are built (the stage imports the
    PDF renderer then). `registry`: draw_registry(...) when the caller started it already.
    """
    if registry is None:
        registry = draw_registry(inputs, params, reference, memo, mapper)
    air, air_checks = T.air_balance(inputs, params)
    stroke_rows = T.stroke_rows(inputs)
    tables = {
        "inventory": T.inventory_table(inputs),
        "rejected": T.rejected_table(inputs),
        "strokes": T.strokes_table(inputs, rows=stroke_rows),
        "stick_slip": T.stick_slip_table(inputs),
        "steps": T.steps_table(inputs),
        "knee": T.knee_table(inputs),
        "decision": T.decision_table(inputs),
        "loso": T.loso_table(inputs),
        "validation": T.validation_table(inputs),
        "val_skipped": T.validation_skipped_table(inputs),
        "oos_fails": T.out_of_sample_fails_table(inputs),
        "calibration": T.calibration_table(inputs),
        "whatif": T.whatif_table(inputs),
        "trends": T.trends_table(inputs),
        "air": air,
    }
    for n, key in enumerate(MAIN_TABLES + APPENDIX_TABLES, start=2):   # Table 1: findings
        tables[key].number = n
    inv = frame_or(inputs.inventory)
    context = {"title": params.title, "page_size": params.page_size,
               "synthetic_note": synthetic_note(inputs),
               "summary": summary(inputs, reference, air_checks),
               "tables": tables, "main_tables": list(MAIN_TABLES),
               "appendix_tables": list(APPENDIX_TABLES),
               "methods": methods_params(analysis_params or {}, reference),
               "provenance": provenance, "medium": "html",
               "runs_total": len(inv) if inv is not None else 0, "runs_note": ""}

    def registry_figures(figures):     # drawn by the workers first, with the runs' figures
        context.update({"figures": figures, "fig": {f.id: f for f in figures},
                        "main_figures": [f for s, f in zip(FIGURES, figures)
                                         if s.section == "main"],
                        "appendix_figures": [f for s, f in zip(FIGURES, figures)
                                             if s.section == "appendix"]})

    def with_first_runs(runs):
        if early is not None:
            early(dict(context, runs=runs))
    context["runs"] = run_sections(inputs, params, memo, mapper, stroke_rows, registry=registry,
                                   on_registry=registry_figures, early=with_first_runs,
                                   idle=idle, steps_full=tables["steps"])
    return context


def methods_params(raw: dict, reference: dict) -> dict:
    """The analysis parameters the methods section quotes (— when params.yaml lacks one)."""
    def get(*path):
        node = raw
        for p in path:
            if not isinstance(node, dict) or p not in node:
                return "–"
            node = node[p]
        return node
    return {"cutoff_hz": get("kinematics", "velocity", "cutoff_hz"),
            "filter_order": get("kinematics", "velocity", "filter_order"),
            "threshold_m_s": get("kinematics", "stick_slip", "threshold_m_s"),
            "hysteresis_m_s": get("kinematics", "stick_slip", "hysteresis_m_s"),
            "min_duration_s": get("kinematics", "stick_slip", "min_duration_s"),
            "full_fraction": get("kinematics", "strokes", "full_fraction"),
            "step_confidence": get("fit", "step", "confidence"),
            "phi_max": get("fit", "step", "phi_max"),
            "t63_tolerance_s": get("fit", "step", "t63_tolerance_s"),
            "t63_tolerance_rel": get("fit", "step", "t63_tolerance_rel"),
            "r2_min": get("fit", "step", "r2_min"),
            "knee_min_points": get("fit", "knee", "min_points"),
            "knee_grid_pa": get("fit", "knee", "grid_step_pa"),
            "knee_confidence": get("fit", "knee", "confidence"),
            "knee_alpha": get("fit", "knee", "test_alpha"),
            "knee_draws": get("fit", "knee", "null_draws"),
            "knee_rise_fraction": get("fit", "knee", "rise_fraction"),
            "knee_flat_fraction": get("fit", "knee", "flat_fraction_of_supply"),
            "knee_interval_draws": get("fit", "knee", "interval_draws")}
