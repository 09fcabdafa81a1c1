"""A second lab (issue 23, item 5): a temporary project with a rig that is not emu-01 in every
way the rig-log format allows -- another rig_id, source=rig, bore, stroke, reservoir volume,
sample rates 100 Hz and 2 kHz, a start between whole seconds, PLC CSV and both MCAP layouts --
written by `aircap emulate` with another parameter set (SYNTHETIC test data playing a measuring
lab), then `dvc repro` there. It must exit 0, and the outputs (knee.csv, validation.json, the
report's text) carry that rig's own numbers under its own rig_id and source, nothing of emu-01.

Kept short (two supplies of five p_r0 levels, a 12 s cyclic run, few draws and evaluations):
about a minute on the 2 shared cores.
"""
from __future__ import annotations

import html
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml

from pipeline.params import load_params, merge_params

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
RIG = "lab2-rig-7"
BORE_M, STROKE_M, VR_M3 = 0.040, 0.25, 3.0e-3          # emu-01: 31.9 mm, 0.35 m, 2 L
STARTED_AT = "2026-11-03T14:05:07.250000+02:00"          # not on a whole second

# laid over the packaged defaults, as a lab's own params.yaml would be
LAB = {
    "model": {"sets": {"lab2": {"base": "emulated", "A_m2": math.pi * BORE_M ** 2 / 4,
                                "stroke_m": STROKE_M, "Vr_m3": VR_M3}}},
    "simulate": {"scenarios": {
        "cyclic-atmosphere": {"experiment": "cyclic", "exhaust": "atmosphere",
                              "period_s": 6.0, "t_end_s": 12.0},
        "cyclic-reservoir": {"experiment": "cyclic", "exhaust": "reservoir",
                             "period_s": 6.0, "t_end_s": 12.0},
        "step-sweep": {"experiment": "step", "exhaust": "reservoir", "t_end_s": 3.0,
                       "supply_gauge_pa": [4.0e+5, 6.0e+5],
                       "reservoir_initial_gauge_pa": [0.0, 1.0e+5, 2.0e+5, 3.0e+5, 3.5e+5, 4.0e+5]}}},
    "emulate": {"parameter_set": "lab2", "rig_id": RIG, "source": "rig",
                "started_at": STARTED_AT, "seed": 7,
                "sensor": {"position_full_scale_m": STROKE_M},
                "runs": [
                    {"scenario": "step-sweep", "supply_gauge_pa": 4.0e+5, "format": "plc-csv",
                     "sample_rate_hz": 100.0},
                    {"scenario": "step-sweep", "supply_gauge_pa": 6.0e+5,
                     "format": "mcap-sample", "sample_rate_hz": 2000.0},
                    {"scenario": "cyclic-reservoir", "format": "mcap-block",
                     "sample_rate_hz": 2000.0}]},
    "fit": {"step": {"bootstrap_draws": 50},
            "knee": {"interval_draws": 100, "null_draws": 99}},
    "validate": {"calibration": {"max_nfev": 4, "bootstrap_draws": 200},
                 "decision": {"c_re_draws": 200, "whatif_volumes_m3": [3.0e-3],
                              "whatif_supply_area_factors": []}},
    "report": {"run_figures": False, "pdf_max_run_sections": 1, "pdf_max_table_rows": 10,
               "max_trace_points": 300},
    "parallel": {"workers": 1},
}


def _second_lab(tmp: Path) -> Path:
    """The temporary project: dvc.yaml, a full params.yaml (defaults + LAB: DVC's params deps
    need every block), the code and reference dvc.yaml lists, raw/<rig>/ from aircap emulate."""
    project = tmp / "lab2"
    project.mkdir()
    shutil.copy(ROOT / "dvc.yaml", project / "dvc.yaml")
    shutil.copytree(ROOT / "pipeline", project / "pipeline",
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "reference", project / "reference")
    for d in ("processed", "reports"):
        (project / d).mkdir()
    (project / "params.yaml").write_text(
        yaml.safe_dump(merge_params(load_params(ROOT / "pipeline/defaults/params.yaml"), LAB),
                       sort_keys=False), encoding="utf-8")
    return project


def _run(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    return subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def lab(tmp_path_factory) -> Path:
    project = _second_lab(tmp_path_factory.mktemp("second-lab"))
    aircap = str(Path(sys.executable).parent / "aircap")
    made = _run([aircap, "emulate", "--out", f"raw/{RIG}"], project)
    assert made.returncode == 0, made.stderr
    for step in (["dvc", "init", "--no-scm", "-q"], ["dvc", "repro", "-q"]):
        done = _run([str(Path(sys.executable).parent / step[0]), *step[1:]], project)
        assert done.returncode == 0, f"{' '.join(step)}: exit {done.returncode}\n{done.stderr[-4000:]}"
    return project


def test_the_emulated_files_are_the_second_rig_in_every_format(lab):
    inv = pd.read_csv(lab / "processed/ingest/inventory.csv")
    mine = inv[inv["file"].astype(str).str.contains(RIG)]
    assert len(mine) == 13 and (mine["status"] == "ok").all()
    assert sorted(mine["format"].unique()) == ["mcap-block", "mcap-sample", "plc-csv"]
    assert sorted(mine["sample_rate_hz"].round().unique()) == [100.0, 2000.0]
    assert set(mine["source"]) == {"rig"} and set(mine["meta_rig_id"]) == {RIG}
    assert mine["meta_started_at"].astype(str).str.contains(r"\.\d").all()   # 14:05:07.25 ...
    assert (mine["t0_ns"] % 10 ** 9 != 0).all()          # the log clocks too
    assert set(mine["meta_stroke_m"].astype(float)) == {STROKE_M}
    assert set(mine["meta_bore_m"].astype(float).round(4)) == {BORE_M}
    assert not inv["file"].astype(str).str.contains("emu-0").any()


def test_knee_csv_carries_the_rig_s_own_c_re(lab):
    knee = pd.read_csv(lab / "processed/fit/knee.csv")
    mine = knee[knee["rig_id"] == RIG]
    assert set(mine["source"]) == {"rig"}
    assert sorted(mine["p_s_gauge_pa"]) == [4.0e5, 6.0e5]
    assert mine["c_re"].notna().all()
    assert not knee["rig_id"].astype(str).str.startswith("emu-").any()


def test_validation_names_the_rig_and_skips_with_reasons_only(lab):
    v = json.loads((lab / "processed/validation/validation.json").read_text())
    assert v["synthetic"] is False                       # source=rig: measured, not SYNTHETIC
    assert set(v["calibrations"]) == {RIG}
    assert v["paper"]["rig_id"] == RIG
    assert {m["run_id"].split("_")[0] for m in v["matches"]} == {RIG}
    for s in v["skipped"]:                               # what was skipped says why
        assert s["reason"] and s["part"]
    assert {r["rig_id"] for r in v["decision"]} == {RIG}
    eff = v["calibrations"][RIG]["effective_reservoir_volume_m3"]
    assert eff == pytest.approx(VR_M3 + 2.0e-4, rel=0.5)  # its own volume (+ hose), not 2 L
    assert "emu-0" not in json.dumps(v)


def _report_text(lab: Path) -> str:
    page = (lab / "reports/report.html").read_text(encoding="utf-8")
    text = html.unescape(re.sub(r"<[^>]+>", " ", re.sub(r"(?s)<(style|svg).*?</\1>", " ", page)))
    return re.sub(r"\s+", " ", text)


def test_report_text_carries_the_rig_and_its_c_re(lab):
    text = _report_text(lab)
    assert RIG in text
    assert "emu-01" not in text and "emu-02" not in text
    knee = pd.read_csv(lab / "processed/fit/knee.csv")
    for c_re in knee.loc[knee["rig_id"] == RIG, "c_re"]:
        # each C_re of the rig appears in the report, at 3 or 4 decimals, wherever it is
        assert any(f"{c_re:.{d}f}" in text for d in (3, 4)), c_re
    assert (lab / "reports/report.pdf").stat().st_size > 0


def test_report_labels_the_rig_measured(lab):
    text = _report_text(lab)
    near = [text[max(0, m.start() - 150): m.end() + 150] for m in re.finditer(RIG, text)]
    # "measured" beside the rig's name, not "not measured" (a decision row without a sweep)
    assert any(re.search(r"(?<!not )\bmeasured\b", w) for w in near)


def test_a_start_between_whole_seconds_is_kept_to_the_microsecond():
    from pipeline.stages.simulate import start_time

    ns, text = start_time(STARTED_AT, 120.0)
    assert ns == 1_793_707_627_250_000_000 and text == "2026-11-03T14:07:07.250000+02:00"
    assert start_time("2026-12-01T08:00:00+00:00", 0.0)[0] == 1_796_112_000_000_000_000


def test_emulate_source_is_emulated_or_rig():
    from pipeline.errors import ParamsError
    from pipeline.params import apply_overrides
    from pipeline.stages.emulate import emulated_logs

    params = apply_overrides(load_params(ROOT / "params.yaml"), ["emulate.source=measured"])
    with pytest.raises(ParamsError, match="emulate.source = 'measured'"):
        emulated_logs(params)
