"""dvc.yaml's deps cover the code each stage runs: for every stage, the pipeline modules its
command imports (transitively, statically: every import statement, function-level ones too,
found with ast) must each lie under a listed dep. A stage whose code changed is then never
skipped by `dvc repro`."""
from __future__ import annotations

import shlex
from pathlib import Path

import pytest
import yaml

from pipeline.cache.codeprint import closure_files
from pipeline.cli import COMMANDS

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "pipeline"


def imported_files(module: str) -> set[Path]:
    """Files (relative to the project) of `module` and every pipeline module it imports,
    transitively, with the __init__.py of each package on the way (they run on import) and
    the files a module loads by path (pipeline.cache.codeprint, the one import scan)."""
    return {f.relative_to(ROOT) for f in closure_files(module, ROOT / PACKAGE)}


def _covered(path: Path, deps: list[str]) -> bool:
    return any(path == Path(d) or Path(d) in path.parents for d in deps)


STAGES = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]


def test_the_import_scan_follows_function_level_and_from_imports():
    files = imported_files("pipeline.stages.nightly")
    # job.py imports pipeline.analysis.knee inside a function (compute_trends)
    assert Path("pipeline/analysis/knee.py") in files
    assert Path("pipeline/ingest/api.py") in files              # via `from pipeline.ingest import`
    assert Path("pipeline/ingest/__init__.py") in files
    assert Path("pipeline/stages/report.py") not in files


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_stage_deps_cover_every_module_its_command_imports(stage):
    spec = STAGES[stage]
    argv = shlex.split(" ".join(spec["cmd"].split()))
    assert argv[0] == "aircap" and argv[1] in COMMANDS, spec["cmd"]
    module = COMMANDS[argv[1]][0]
    deps = [d if isinstance(d, str) else next(iter(d)) for d in spec.get("deps", [])]
    missing = sorted(str(f) for f in imported_files(module) if not _covered(f, deps))
    assert not missing, f"dvc.yaml stage {stage!r} does not list: {missing}"
