"""The report stage's start-up (issue 29.2): importing it does not import scipy (the stage
process computes nothing with it; the fit diagnostic's worker imports stepfit when it draws)
nor WeasyPrint (the PDF is rendered in a child that imports it: report/pdfproc.py)."""
from __future__ import annotations

import json
import subprocess
import sys


def test_the_report_stage_imports_neither_scipy_nor_weasyprint_at_start_up():
    code = ("import json, sys; import pipeline.stages.report; "
            "print(json.dumps(sorted(m for m in sys.modules "
            "if m.split('.')[0] in ('scipy', 'weasyprint', 'lmfit'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert json.loads(out) == []


def test_the_provenance_is_collected_in_a_forked_process_with_the_same_result(monkeypatch,
                                                                            tmp_path):
    """provenance_later: prov.collect runs in a child forked from the stage (its imports and
    git beside the table building), returns what collect returns here, and an error there is
    raised here with its message."""
    import os

    import pytest

    from pipeline.report import provenance as prov
    from pipeline.stages import report as stage

    kw = dict(repo_dir=stage.REPO_DIR, params_path=stage.REPO_DIR / "params.yaml",
              params={}, params_sha256="ab" * 32, files=[], inventory=None, command="pytest")
    assert stage.provenance_later(**kw)() == prov.collect(**kw)
    real = prov.collect
    monkeypatch.setattr(prov, "collect", lambda **k: dict(real(**k), pid=os.getpid()))
    got = stage.provenance_later(**kw)
    assert got()["pid"] != os.getpid() and got() is got()       # another process, read once

    def broken(**k):
        raise ValueError("no such repository")
    monkeypatch.setattr(prov, "collect", broken)
    with pytest.raises(RuntimeError, match="ValueError: no such repository"):
        stage.provenance_later(**kw)()
