"""The night's typed context (issue 28 item 3): params.yaml parsed once at the edge into frozen
dataclasses, a missing or malformed key a ParamsError naming it before anything runs, and no
function of pipeline/nightly/ longer than ~60 lines."""
from __future__ import annotations

import ast
import copy
import dataclasses
import datetime as dt
import os
from pathlib import Path

import pytest

import pipeline.nightly
from pipeline.errors import ParamsError
from pipeline.nightly.context import night_context
from pipeline.nightly.job import run_night
from pipeline.params import load_params

ROOT = Path(__file__).resolve().parents[1]
CSV = ROOT / "raw" / "emulated" / "emu-01_20261212T0322_step_ps5_pr0.csv"
MAX_FUNCTION_LINES = 60
NOW = dt.datetime(2026, 12, 21, 2, 30, tzinfo=dt.timezone.utc)


def long_functions(folder: Path, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """`file:function (N lines)` of every function or method (nested ones too) in the .py
    files of `folder` that spans more than `limit` lines, its decorators included."""
    out = []
    for path in sorted(folder.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = min([node.lineno] + [d.lineno for d in node.decorator_list])
                n = node.end_lineno - first + 1
                if n > limit:
                    out.append(f"{path.name}:{node.name} ({n} lines)")
    return out


def test_no_function_of_the_nightly_package_is_over_60_lines():
    folder = Path(pipeline.nightly.__file__).parent
    assert long_functions(folder) == []


def test_the_length_walk_sees_methods_and_nested_functions(tmp_path):
    body = "\n".join(f"        x{i} = {i}" for i in range(60))
    (tmp_path / "m.py").write_text(f"class A:\n    def m(self):\n{body}\n"
                                   f"def f():\n    def inner():\n{body}\n    return inner\n")
    assert sorted(long_functions(tmp_path)) == ["m.py:f (63 lines)", "m.py:inner (61 lines)",
                                                "m.py:m (61 lines)"]


def _night(tmp_path: Path) -> tuple[Path, Path, Path, dict]:
    proj, drop = tmp_path / "proj", tmp_path / "drop"
    (proj / "raw").mkdir(parents=True)
    drop.mkdir()
    log = drop / "a.csv"
    log.write_bytes(CSV.read_bytes())
    os.utime(log, (NOW.timestamp() - 3600,) * 2)
    return proj, drop, log, load_params(ROOT / "params.yaml")


def _untouched(proj: Path, log: Path) -> bool:
    """Nothing ran: the drop file is where it was, no raw/nightly, no summary, no lock."""
    return (log.is_file() and not (proj / "raw" / "nightly").exists()
            and not (proj / "reports").exists() and not (proj / "processed").exists()
            and not (proj / ".aircap-nightly.lock").exists())


def _without(params: dict, block: str, key: str) -> dict:
    out = copy.deepcopy(params)
    del out[block][key]
    return out


@pytest.mark.parametrize("block, key, said", [
    ("fit", "kappa", "params.yaml fit.kappa is missing"),     # once filled in with 1.4
    ("nightly", "min_age_minutes", "nightly: missing parameter min_age_minutes"),
])
def test_a_missing_key_stops_the_night_before_anything_runs(tmp_path, block, key, said):
    proj, drop, log, params = _night(tmp_path)
    res = run_night(proj, drop, _without(params, block, key), night="2026-12-20", now=NOW,
                    run_dvc=False)
    assert res.exit_status == 2 and res.summary is None
    assert res.message.startswith("bad parameters: ") and said in res.message
    assert _untouched(proj, log)
    # the same params with the key: the night runs (and takes the log in)
    res = run_night(proj, drop, params, night="2026-12-20", now=NOW, run_dvc=False)
    assert (proj / "raw" / "nightly" / "2026-12-20" / "a.csv").is_file()
    assert not log.exists()


@pytest.mark.parametrize("change, said", [
    ({"fit": {"kappa": "1.4"}}, "fit.kappa: expected a number, got '1.4'"),
    ({"fit": {"knee": {"rise_fraction": "x"}}}, "fit.knee.rise_fraction: expected a number"),
    ({"nightly": {"prewarm_workers": 2}, "ingest": {"no_such_key": 1}},
     "ingest: unknown parameter(s) no_such_key"),
])
def test_a_malformed_key_stops_the_night_before_anything_runs(tmp_path, change, said):
    proj, drop, log, params = _night(tmp_path)
    for name, values in change.items():
        params[name].update(values)
    res = run_night(proj, drop, params, night="2026-12-20", now=NOW, run_dvc=True)
    assert res.exit_status == 2 and said in res.message, res.message
    assert _untouched(proj, log)


def test_the_context_is_frozen_and_holds_the_parsed_blocks(tmp_path):
    proj, drop, _, params = _night(tmp_path)
    params["nightly"]["prewarm_workers"] = 2
    ctx = night_context(proj, drop, params, now=NOW)
    assert ctx.night == "2026-12-20"               # 02:30 is before the noon rollover
    assert ctx.params.trends.kappa == params["fit"]["kappa"]
    assert ctx.params.trends.knee.seed == params["fit"]["knee"]["seed"]
    assert ctx.params.ingest is not None           # the warm-up runs: its block is parsed
    assert night_context(proj, drop, params, now=NOW, run_dvc=False).params.ingest is None
    assert ctx.paths.raw_dest == proj.resolve() / "raw" / "nightly" / "2026-12-20"
    assert ctx.paths.ledger == proj.resolve() / "processed" / "history" / "ledger.json"
    for obj in (ctx, ctx.params, ctx.paths, ctx.params.trends):
        with pytest.raises(dataclasses.FrozenInstanceError):
            obj.night = "x"
    with pytest.raises(ParamsError, match="no block 'fit'"):
        night_context(proj, drop, {k: v for k, v in params.items() if k != "fit"}, now=NOW)
