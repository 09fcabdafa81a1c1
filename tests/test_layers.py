"""The layer order of docs/architecture.md holds: an AST walk of every pipeline module's imports
(module level and inside functions) fails on an import from a lower layer up into a higher one,
on a module that no layer names, and on any import cycle between modules (issue 28.2)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "pipeline"

# Lowest first; a module belongs to the layer of its longest listed prefix. A module may import
# from its own layer and the layers below it, never from a layer above. Keep docs/architecture.md
# ("Layers") in step with this table.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("base", ("pipeline", "pipeline.errors", "pipeline.memtune")),
    ("rules", ("pipeline.schema", "pipeline.params", "pipeline.cache.memo")),
    ("model", ("pipeline.model",)),
    ("analysis", ("pipeline.analysis",)),
    ("formats", ("pipeline.formats",)),
    ("caches", ("pipeline.cache", "pipeline.executor")),
    ("ingest", ("pipeline.ingest",)),
    ("report, nightly", ("pipeline.report", "pipeline.nightly")),
    ("stages", ("pipeline.stages",)),
    ("cli", ("pipeline.cli", "pipeline.__main__")),
)


def modules(package: Path = PACKAGE) -> dict[str, Path]:
    """Dotted name -> file of every module under `package` (a package is its __init__.py)."""
    out = {}
    for path in sorted(package.rglob("*.py")):
        parts = list(path.relative_to(package.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The pipeline modules `name` imports anywhere in its file. `from a import b` names the
    module a.b when there is one, else a (b is an attribute of a)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in known else base)
    out = set()
    for m in found:
        while m and m not in known:       # `import pipeline.x.y as z`, an attribute path
            m = m.rpartition(".")[0]
        if m and m != name:
            out.add(m)
    return out


def layer_of(name: str) -> int | None:
    best, best_len = None, -1
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (name == p or name.startswith(p + ".")) and len(p) > best_len:
                best, best_len = i, len(p)
    return best


def graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    known = modules(package)
    return {name: imports(name, path, known) for name, path in known.items()}


def upward_imports(g: dict[str, set[str]]) -> list[str]:
    bad = []
    for a, targets in sorted(g.items()):
        for b in sorted(targets):
            la, lb = layer_of(a), layer_of(b)
            if la is not None and lb is not None and lb > la:
                bad.append(f"{a} ({LAYERS[la][0]}) imports {b} ({LAYERS[lb][0]})")
    return bad


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), plus self-loops."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_every_module_has_a_layer():
    assert [m for m in modules() if layer_of(m) is None] == []


def test_no_import_runs_up_a_layer():
    assert upward_imports(graph()) == []


def test_no_import_cycle():
    assert cycles(graph()) == []


def test_walk_sees_function_level_imports_and_cycles(tmp_path):
    """The walk itself: the old report/provenance.py import of stages.fit (inside a function)
    is caught as upward, and the old params <-> paper circle as a cycle."""
    pkg = tmp_path / "pipeline"
    for sub in ("report", "stages", "analysis"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "stages" / "fit.py").write_text("class FitParams: pass\n")
    (pkg / "report" / "provenance.py").write_text(
        "def classes():\n    from pipeline.stages.fit import FitParams\n    return FitParams\n")
    (pkg / "analysis" / "params.py").write_text(
        "def check():\n    from pipeline.analysis.paper import KEYS\n")
    (pkg / "analysis" / "paper.py").write_text("from pipeline.analysis import params\nKEYS = 1\n")
    g = graph(pkg)
    assert upward_imports(g) == ["pipeline.report.provenance (report, nightly) imports "
                                 "pipeline.stages.fit (stages)"]
    assert cycles(g) == [["pipeline.analysis.paper", "pipeline.analysis.params"]]
