"""The report stage's start-up (issue 29.2): importing it does not import scipy (the stage
process computes nothing with it; the fit diagnostic's worker imports stepfit when it draws)
nor WeasyPrint (imported while the workers draw the figures, render.prepare_pdf)."""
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
