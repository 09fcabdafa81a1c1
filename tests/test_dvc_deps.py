"""dvc.yaml's deps cover the code each stage runs. Every stage but `code` depends on
processed/code/<command>.txt, the listing of its command's code (pipeline.cache.codeprint:
the pipeline modules the command imports, transitively and statically, every import statement,
function-level ones too, found with ast, and the data files those modules read); the `code`
stage depends on the whole package and writes the listings. A stage whose code changed is then
never skipped by `dvc repro`, and a change elsewhere does not rerun it."""
from __future__ import annotations

import shlex
import shutil
from pathlib import Path

import pytest
import yaml

from pipeline.cache import codeprint
from pipeline.cache.codeprint import closure_files, code_listing, command_files
from pipeline.cli import COMMANDS
from pipeline.stages import code as code_stage

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "pipeline"


def imported_files(module: str) -> set[Path]:
    """Files (relative to the project) of `module` and every pipeline module it imports,
    transitively, with the __init__.py of each package on the way (they run on import) and
    the files a module loads by path (pipeline.cache.codeprint, the one import scan)."""
    return {f.relative_to(ROOT) for f in closure_files(module, ROOT / PACKAGE)}


STAGES = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]


def _deps(spec) -> list[str]:
    return [d if isinstance(d, str) else next(iter(d)) for d in spec.get("deps", [])]


def _command(spec) -> str:
    argv = shlex.split(" ".join(spec["cmd"].split()))
    assert argv[0] == "aircap" and argv[1] in COMMANDS, spec["cmd"]
    return argv[1]


def test_the_import_scan_follows_function_level_and_from_imports():
    files = imported_files("pipeline.stages.nightly")
    # job.py imports pipeline.analysis.knee inside a function (compute_trends)
    assert Path("pipeline/analysis/knee.py") in files
    assert Path("pipeline/ingest/api.py") in files              # via `from pipeline.ingest import`
    assert Path("pipeline/ingest/__init__.py") in files
    assert Path("pipeline/stages/report.py") not in files


def test_the_code_stage_depends_on_the_package_and_writes_the_listings():
    spec = STAGES["code"]
    assert _command(spec) == "code"
    assert _deps(spec) == ["pipeline"]
    assert [o if isinstance(o, str) else next(iter(o)) for o in spec["outs"]] == ["processed/code"]


@pytest.mark.parametrize("stage", sorted(s for s in STAGES if s != "code"))
def test_every_stage_depends_on_its_commands_listing_and_on_no_module_by_hand(stage):
    spec = STAGES[stage]
    deps = _deps(spec)
    assert f"processed/code/{_command(spec)}.txt" in deps, deps
    by_hand = [d for d in deps if d == PACKAGE or d.startswith(PACKAGE + "/")]
    assert not by_hand, f"stage {stage!r} lists code by hand (its listing has it): {by_hand}"


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_commands_listing_names_every_module_it_imports(command):
    module = COMMANDS[command][0]
    listed = {ln.split("  ")[2] for ln in code_listing(module).splitlines()[1:]}
    assert {p.as_posix() for p in imported_files(module)} <= listed
    assert f"pipeline/stages/{command}.py" in listed


def test_every_file_of_the_package_is_code_or_claimed_by_a_module_that_reads_it():
    pkg = ROOT / PACKAGE
    claimed = {f for owner, folders in codeprint.DATA_FOLDERS.items()
               for folder in folders for f in (pkg / folder).rglob("*") if f.is_file()}
    for owner in codeprint.DATA_FOLDERS:
        assert (ROOT / owner).is_file(), owner
    stray = sorted(str(f.relative_to(ROOT)) for f in pkg.rglob("*")
                   if f.is_file() and f.suffix != ".py" and f not in claimed
                   and "__pycache__" not in f.parts
                   and not f.name.endswith(codeprint.NOT_CODE_SUFFIXES))
    assert not stray, f"files of the package no DATA_FOLDERS entry claims: {stray}"


def test_the_reports_listing_holds_its_templates_and_ingests_the_profiles_and_defaults():
    report = {p.relative_to(ROOT).as_posix() for p in command_files("pipeline.stages.report")}
    ingest = {p.relative_to(ROOT).as_posix() for p in command_files("pipeline.stages.ingest")}
    assert "pipeline/report/templates/report.html.j2" in report
    assert "pipeline/profiles/ros2.yaml" in ingest and "pipeline/defaults/params.yaml" in ingest
    assert not any(p.startswith("pipeline/report/templates/") for p in ingest)


def test_a_listing_changes_with_its_commands_code_and_only_with_it(tmp_path):
    """A copy of the package: one byte more in a module fit imports changes fit's listing and
    not simulate's; a new module nobody imports changes no listing; a template changes the
    report's only."""
    pkg = tmp_path / PACKAGE
    shutil.copytree(ROOT / PACKAGE, pkg, ignore=shutil.ignore_patterns("__pycache__"))
    before = {c: code_listing(f"pipeline.stages.{c}", pkg) for c in ("fit", "simulate", "report")}
    with open(pkg / "analysis" / "stepfit.py", "a") as fh:
        fh.write("\n")
    (pkg / "analysis" / "unused_new.py").write_text("X = 1\n")
    after = {c: code_listing(f"pipeline.stages.{c}", pkg) for c in before}
    assert after["fit"] != before["fit"] and after["simulate"] == before["simulate"]
    with open(pkg / "report" / "templates" / "style.css.j2", "a") as fh:
        fh.write("\n")
    again = {c: code_listing(f"pipeline.stages.{c}", pkg) for c in before}
    assert again["report"] != after["report"]
    assert again["fit"] == after["fit"] and again["simulate"] == after["simulate"]


def test_the_code_command_writes_one_listing_per_command_module(tmp_path):
    written = code_stage.write_listings(tmp_path / "code")
    names = sorted(p.stem for p in written)
    stage_modules = sorted(p.stem for p in (ROOT / PACKAGE / "stages").glob("*.py")
                           if p.name != "__init__.py")
    assert names == stage_modules
    assert set(COMMANDS) <= set(names)
    assert (tmp_path / "code" / "fit.txt").read_text() == code_listing("pipeline.stages.fit")


def test_the_code_command_imports_nothing_heavy():
    """The `code` stage runs on every change of pipeline/: its process imports no numpy,
    pandas, pyarrow, scipy or yaml (an import scan and sha256 only)."""
    import subprocess
    import sys

    probe = ("import sys, tempfile; from pipeline.stages import code; "
             "code.write_listings(tempfile.mkdtemp()); "
             "print(sorted(m for m in ('numpy', 'pandas', 'pyarrow', 'scipy', 'yaml') "
             "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
