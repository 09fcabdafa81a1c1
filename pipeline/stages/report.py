"""aircap report: the reviewers' report, HTML and PDF from one template.

    aircap report --ingest processed/ingest --kinematics processed/kinematics \\
        --fit processed/fit --validation processed/validation \\
        --html reports/report.html --pdf reports/report.pdf

Reads the processed tables (any of them may be missing: its section then says "not
available: <why>"), reference/paper-reference.yaml and the `report:` block of params.yaml
(params.yaml is also hashed and compared with the code's defaults for the provenance).
Writes the HTML (self-contained, figures inline as SVG, everything) and the PDF
(WeasyPrint, from the same template; its long tables and run sections are bounded by
report.pdf_max_table_rows / pdf_max_run_sections, flagged rows and problem runs first, and it
says so where it cuts) atomically. With --cache DIR the per-run figures are kept by content;
they are drawn in parallel (parallel: block, --scheduler; pipeline/executor.py).
Same inputs, same bytes. Exit 0: every input was there; 1: the report
was written but some inputs were not available (0 with --exit-zero, for dvc repro); 2: could
not run (bad parameters, unwritable output).
"""
from __future__ import annotations

import argparse
import functools
import shlex
import sys
import time
from pathlib import Path

import yaml

from pipeline import executor
from pipeline.formats.atomic import atomic_write_bytes, atomic_write_text
from pipeline.params import (add_params_argument, apply_overrides, load_params, load_yaml,
                             params_file, params_sha256)
from pipeline.report import provenance as prov
from pipeline.cache.memo import no_memo
from pipeline.report.build import build_context, draw_registry, pdf_view
from pipeline.report.data import Absent, load_inputs
from pipeline.report.params import report_params
from pipeline.report.pdfproc import PdfProcess, pdf_job
from pipeline.report.render import render_html

EXIT_OK, EXIT_PARTIAL, EXIT_FAILED = 0, 1, 2
REPO_DIR = Path(__file__).resolve().parent.parent.parent


OPTIONAL_INPUTS = ("cutoff_effect", "knee_slowdown")   # data.Inputs fields that may be absent


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ingest", metavar="DIR", help="output folder of aircap ingest")
    parser.add_argument("--kinematics", metavar="DIR", help="output folder of aircap kinematics")
    parser.add_argument("--fit", metavar="DIR", help="output folder of aircap fit")
    parser.add_argument("--validation", metavar="DIR",
                        help="folder with validation.json and metrics.json")
    parser.add_argument("--trends", metavar="DIR",
                        help="folder with trends.csv (aircap nightly --trends-only)")
    parser.add_argument("--reference", default="reference/paper-reference.yaml", metavar="YAML",
                        help="the paper's reference numbers (default: %(default)s)")
    parser.add_argument("--html", required=True, metavar="FILE", help="HTML report to write")
    parser.add_argument("--pdf", metavar="FILE", help="PDF report to write (from the same HTML)")
    add_params_argument(parser, "report, parallel")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a parameter, e.g. report.page_size=letter")
    parser.add_argument("--cache", metavar="DIR",
                        help="keep the per-run figures here, keyed by content, so known runs "
                             "are not drawn again (the nightly job)")
    parser.add_argument("--exit-zero", action="store_true",
                        help="exit 0 even when some inputs were not available (for dvc repro)")
    executor.add_arguments(parser)          # where the per-run figures are drawn


def report_memo(cache_dir: str | Path):
    """The on-disk memo of the report's per-run figures (fingerprint: the report's code)."""
    from pipeline.cache.runcache import DiskMemo, fingerprint

    pkg = Path(__file__).resolve().parents[1]
    code = sorted([*(pkg / "report").glob("*.py"), pkg / "cache" / "memo.py"])
    return DiskMemo(cache_dir, fingerprint({"stage": "report"}, code))


def read_reference(path: str | Path) -> tuple[dict, str | None]:
    """The paper's numbers as a mapping, or ({}, why not)."""
    try:
        data = load_yaml(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        return {}, f"cannot read {path}: {exc.strerror}"
    except yaml.YAMLError as exc:
        return {}, f"{path} is not valid YAML: {exc}"
    if not isinstance(data, dict):
        return {}, f"{path}: expected a mapping"
    return data, None


def provenance_later(**kw):
    """prov.collect(**kw) started in a forked child process (started before any thread or
    pool: the fork copies a single-threaded process), and a function that returns its result.
    collect imports the parameter classes (scipy through the fit's: ~0.5 s of CPU) and runs
    git: the child does that while this process builds the tables. The child is this very
    process forked (same code, environment and working directory), so it finds what collect
    here would find. An error in the child is raised here, with its message."""
    import multiprocessing
    import pickle

    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    def child() -> None:
        try:
            out = ("ok", prov.collect(**kw))
        except BaseException as exc:      # noqa: BLE001 (sent to the parent, raised there)
            out = ("error", f"{type(exc).__name__}: {exc}")
        send.send_bytes(pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL))
        send.close()

    proc = ctx.Process(target=child, name="aircap-report-provenance", daemon=True)
    proc.start()
    send.close()

    def result() -> dict:
        try:
            status, value = pickle.loads(recv.recv_bytes())
        except EOFError:
            proc.join()
            raise RuntimeError(f"the report's provenance process ended without a result "
                               f"(exit code {proc.exitcode})") from None
        proc.join()
        if status != "ok":
            raise RuntimeError(f"collecting the report's provenance failed: {value}")
        return value
    return functools.cache(result)


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    raw = apply_overrides(load_params(args.params), args.set)
    params = report_params(raw)
    reference, ref_problem = read_reference(args.reference)
    inputs = load_inputs(args.ingest, args.kinematics, args.fit, args.validation, args.trends)
    inv = inputs.inventory if not isinstance(inputs.inventory, Absent) else None
    command = "aircap report " + " ".join(
        shlex.quote(a) for a in (sys.argv[2:] if len(sys.argv) > 2 and
                                 sys.argv[1] == "report" else []))
    memo = report_memo(args.cache) if args.cache else no_memo
    pdf = {}
    provenance = provenance_later(repo_dir=REPO_DIR, params_path=params_file(args.params),
                                  params=raw, params_sha256=params_sha256(args.params),
                                  files=inputs.files, inventory=inv, command=command.strip())
    # WeasyPrint in a child forked now (before the pool's threads): it imports WeasyPrint
    # while this process builds the tables and renders the PDF while this one finishes the
    # HTML (pdfproc.py); a PDF whose HTML is unchanged comes from the cache
    pdfs = PdfProcess() if args.pdf else None

    def pdf_early(ctx: dict) -> None:
        # the PDF's HTML as soon as the figures it shows are in, while the workers draw the
        # figures of the run sections only the HTML holds
        view = pdf_view(dict(ctx, provenance=provenance()), params)
        pdf.update(runs=[r["anchor"] for r in view["runs"]],
                   job=pdf_job(render_html(view), view["attachments"], memo, pdfs))

    try:
        with executor.open_executor(executor.parallel_params(raw),
                                    scheduler=args.scheduler) as mapper:
            # the workers draw the registry's figures from here on, while this process
            # builds the tables
            registry = draw_registry(inputs, params, reference, memo, mapper)
            # (the provenance is filled in when the PDF or the HTML is rendered:
            # provenance_later)
            context = build_context(inputs, params, {}, reference, memo, analysis_params=raw,
                                    mapper=mapper, early=pdf_early if args.pdf else None,
                                    registry=registry)
        context["provenance"] = provenance()
        html = render_html(context)
        atomic_write_text(args.html, html)
        if args.pdf:
            view = pdf_view(context, params)
            if [r["anchor"] for r in view["runs"]] != pdf.get("runs"):
                # a figure drawn later had a problem that moved its section into the PDF:
                # rendered here (the child's PDF is not read; close ends it)
                pdf["job"] = pdf_job(render_html(view), view["attachments"], memo)
            atomic_write_bytes(args.pdf, pdf["job"]())
    finally:
        if pdfs is not None:
            pdfs.close()
    # optional inputs (written only by some stage versions) are not missing when absent
    missing = [f"{name}: {v.reason}" for name, v in vars(inputs).items()
               if isinstance(v, Absent) and name not in OPTIONAL_INPUTS]
    if ref_problem:
        missing.append(f"reference: {ref_problem}")
    print(f"aircap report: {args.html}" + (f", {args.pdf}" if args.pdf else "") +
          f" in {time.perf_counter() - t0:.1f} s; {len(missing)} input(s) not available",
          file=sys.stderr)
    for m in missing:
        print(f"  not available: {m}", file=sys.stderr)
    if args.cache:
        print(f"  cache {args.cache}: {memo.counts()}", file=sys.stderr)
    return EXIT_OK if not missing or args.exit_zero else EXIT_PARTIAL
