"""The report's PDF rendered in a process of its own, beside the stage (issue 29.2), and kept by
the content of what it is rendered from.

    pdfs = PdfProcess()                       # forked before any thread or pool: imports WeasyPrint
    job = pdf_job(html, attachments, memo, pdfs)   # the cached PDF, or submitted to the child
    ...                                       # the stage renders and writes the HTML meanwhile
    data = job()                              # the PDF's bytes

WeasyPrint costs the stage seconds of serial CPU (its import ~0.6 s, the PDF ~3.7 s on the
shipped data). In the stage process it ran after everything else: here a child forked at the
stage's start imports it while the stage builds the tables, renders the PDF while the stage
waits for the HTML's SVGs, renders the HTML and writes it. The child is this very process
forked (same code, environment, working directory): it renders what `render.render_pdf`
here would, byte for byte (tested).

`pdf_job` keys the PDF by the sha256 of its HTML (figures inline, provenance included) and
attachments and the versions of the packages that write it (`pdf_key`): the same HTML gives
the same PDF (render_pdf: its identifier and dates come from the HTML), so a report whose
PDF's HTML is unchanged (a rerun for a parameter that changes nothing the report shows, the
`parallel:` block, a repeated `aircap report`) takes it from the report's cache ("pdf").
The system's fonts are not in the key (as for the figures, matplotlib's): the cache is
the machine's own.
"""
from __future__ import annotations

import hashlib
import multiprocessing
import pickle
from collections.abc import Callable

from pipeline.cache.memo import Memo, no_memo

#: the packages whose versions key a cached PDF (what writes its bytes)
PDF_PACKAGES = ("weasyprint", "pydyf", "fonttools", "tinycss2", "cssselect2", "tinyhtml5",
                "pillow")
STOP = b""            # the message that ends the child


class PdfProcessError(RuntimeError):
    """The PDF process failed or ended without a result (its message says which)."""


def package_versions(names=PDF_PACKAGES) -> tuple:
    """((name, version or None), ...) from the installed distributions' metadata (no import)."""
    from importlib import metadata

    out = []
    for name in names:
        try:
            out.append((name, metadata.version(name)))
        except metadata.PackageNotFoundError:
            out.append((name, None))
    return tuple(out)


def pdf_key(html: str, attachments=()) -> tuple:
    """What a report's PDF bytes are a function of: the HTML it is rendered from, its
    attachments (name, description, bytes) and the versions of the packages that write it."""
    parts = [hashlib.sha256(html.encode("utf-8")).hexdigest()]
    for name, desc, data in attachments:
        parts.append((name, desc, hashlib.sha256(data).hexdigest()))
    return ("pdf", package_versions(), tuple(parts))


class _Miss(Exception):
    """pdf_job's memo look-up found nothing."""


def _miss():
    raise _Miss


class PdfProcess:
    """`render.render_pdf` in a child forked from this process; it imports WeasyPrint at once,
    then renders each submitted (HTML, attachments) in order. Fork it before any thread or
    process pool is started (a fork copies only the calling thread). `submit` returns a
    function that waits for that PDF's bytes; an error in the child is raised there, with its
    message. `close()` ends the child (also when it is left unused)."""

    def __init__(self):
        ctx = multiprocessing.get_context("fork")
        self._jobs_r, self._jobs_w = ctx.Pipe(duplex=False)
        self._out_r, self._out_w = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=self._serve, name="aircap-report-pdf", daemon=True)
        self._proc.start()
        self._jobs_r.close()
        self._out_w.close()
        self._submitted = self._read = 0

    def _serve(self) -> None:               # the child
        from pipeline.report.render import prepare_pdf, render_pdf

        self._jobs_w.close()
        self._out_r.close()
        prepare_pdf()
        while True:
            try:
                msg = self._jobs_r.recv_bytes()
            except EOFError:
                return
            if msg == STOP:
                return
            html, attachments = pickle.loads(msg)
            try:
                out = ("ok", render_pdf(html, attachments=attachments))
            except BaseException as exc:     # noqa: BLE001 (sent to the parent, raised there)
                out = ("error", f"{type(exc).__name__}: {exc}")
            self._out_w.send_bytes(pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL))

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def submit(self, html: str, attachments=()) -> Callable[[], bytes]:
        """Render `html` (with `attachments`) in the child; the result's function waits."""
        n = self._submitted
        self._submitted += 1
        self._jobs_w.send_bytes(pickle.dumps((html, list(attachments)),
                                             protocol=pickle.HIGHEST_PROTOCOL))
        got: dict[int, bytes] = {}

        def result() -> bytes:
            if n not in got:
                if self._read != n:
                    raise PdfProcessError("PDF results are read in the order submitted")
                try:
                    status, value = pickle.loads(self._out_r.recv_bytes())
                except EOFError:
                    self._proc.join()
                    raise PdfProcessError(f"the report's PDF process ended without a result "
                                          f"(exit code {self._proc.exitcode})") from None
                self._read += 1
                if status != "ok":
                    raise PdfProcessError(f"rendering the report's PDF failed: {value}")
                got[n] = value
            return got[n]
        return result

    def close(self) -> None:
        """End the child: at once if a submitted PDF was not read (nobody will), else once
        it has nothing left to do."""
        if self._read < self._submitted:
            self._proc.terminate()
        try:
            self._jobs_w.send_bytes(STOP)
        except OSError:                     # the child is gone already (or ending)
            pass
        self._jobs_w.close()
        self._proc.join()

    def __enter__(self) -> "PdfProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def pdf_job(html: str, attachments=(), memo: Memo = no_memo,
            pdfs: PdfProcess | None = None) -> Callable[[], bytes]:
    """The PDF of `html`: from `memo` ("pdf", keyed by `pdf_key`) when it holds it, else
    rendered by `pdfs` (or here, when None) and then stored in `memo`. Returns a function
    that gives its bytes (waiting for the child)."""
    key = pdf_key(html, attachments)
    try:
        data = memo("pdf", key, _miss)
    except _Miss:
        pass
    else:
        return lambda: data
    if pdfs is not None:
        rendered = pdfs.submit(html, attachments)
    else:
        from pipeline.report.render import render_pdf

        data = render_pdf(html, attachments=attachments)
        rendered = lambda: data                              # noqa: E731
    done: dict[str, bytes] = {}

    def result() -> bytes:
        if "pdf" not in done:
            done["pdf"] = memo("pdf", key, rendered)
        return done["pdf"]
    return result
