"""dvc.yaml's deps cover the code each stage runs: for every stage, the pipeline modules its
command imports (transitively, statically: every import statement, function-level ones too,
found with ast) must each lie under a listed dep. A stage whose code changed is then never
skipped by `dvc repro`."""
from __future__ import annotations

import ast
import shlex
from pathlib import Path

import pytest
import yaml

from pipeline.cli import COMMANDS

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "pipeline"


def _module_file(name: str) -> Path | None:
    """The file of module `name` (pipeline.x.y) in this tree, or None if not a module."""
    base = ROOT.joinpath(*name.split("."))
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    return None


def _imports(name: str, path: Path) -> set[str]:
    """Pipeline modules imported anywhere in the file (module level or inside functions)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                out.add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = name.split(".")[: len(name.split(".")) - node.level + (1 if is_pkg else 0)]
                base = ".".join(parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            out.add(base)
            for alias in node.names:  # `from pipeline.x import y`: y may be a module
                out.add(f"{base}.{alias.name}")
    return {m for m in out if (m == PACKAGE or m.startswith(PACKAGE + ".")) and _module_file(m)}


def imported_files(module: str) -> set[Path]:
    """Files (relative to the project) of `module` and every pipeline module it imports,
    transitively, with the __init__.py of each package on the way (they run on import)."""
    todo, seen = [module], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        parts = name.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))  # parent packages
        todo.extend(_imports(name, _module_file(name)) - seen)
    return {_module_file(n).relative_to(ROOT) for n in seen}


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
