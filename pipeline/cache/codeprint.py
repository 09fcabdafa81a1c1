"""The code a cached result depends on: the source files of a module and of every pipeline
module it imports (transitively, statically: every import statement, function-level ones
too, found with ast), with the `__init__.py` of each package on the way and the files a
module loads by path (a string naming a `.py` file beside it: model/rk_kernel.py).

A result cached under `code_fingerprint(closure_files("pipeline.analysis.calibrate"))` is
then found again after any change elsewhere (the report, the knee, the velocity) and missed
after a change of the code that computes it. The versions of the compiled libraries that
compute numbers (numpy, scipy, numba) are part of the fingerprint too.
"""
from __future__ import annotations

import ast
import hashlib
from importlib import metadata
from pathlib import Path
from typing import Iterable

PACKAGE = "pipeline"
PACKAGE_DIR = Path(__file__).resolve().parents[1]
#: libraries whose version can change a computed number (their compiled kernels)
NUMERIC_LIBRARIES = ("numpy", "scipy", "numba")


def _module_file(name: str, package_dir: Path = PACKAGE_DIR) -> Path | None:
    """The file of pipeline module `name` ("pipeline.x.y"), or None if it is not one."""
    parts = name.split(".")
    if not parts or parts[0] != PACKAGE:
        return None
    base = package_dir.joinpath(*parts[1:])
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    return None


def _imports(name: str, path: Path, package_dir: Path) -> tuple[set[str], set[Path]]:
    """Pipeline modules imported anywhere in the file `path` of module `name`, and the source
    files beside it that it names as a string ("rk_kernel.py", which model/compiled.py
    loads by path, not by an import statement)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    named: set[Path] = set()
    for node in ast.walk(tree):
        if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                and node.value.endswith(".py") and "/" not in node.value
                and (path.parent / node.value).is_file()):
            named.add(path.parent / node.value)
        elif isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = name.split(".")
                parts = parts[: len(parts) - node.level + (1 if is_pkg else 0)]
                base = ".".join(parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            out.add(base)
            out.update(f"{base}.{alias.name}" for alias in node.names)  # y may be a module
    return {m for m in out if _module_file(m, package_dir) is not None}, named


def closure_files(module: str, package_dir: Path = PACKAGE_DIR) -> list[Path]:
    """Sorted source files of `module` and of every pipeline module it imports, transitively,
    with the __init__.py of each package on the way (they run on import) and the source files
    a module names beside it (loaded by path); `package_dir` is the folder of the package
    (a copy of it in the tests). Raises ValueError for a name that is not a pipeline module."""
    package_dir = Path(package_dir)
    if _module_file(module, package_dir) is None:
        raise ValueError(f"closure_files: {module!r} is not a module of {package_dir}")
    todo, seen, files = [module], set(), set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        parts = name.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))   # parent packages
        path = _module_file(name, package_dir)
        if path is None:
            continue
        files.add(path)
        modules, named = _imports(name, path, package_dir)
        files.update(named)
        todo.extend(modules - seen)
    return sorted(files)


def code_fingerprint(files: Iterable[Path], libraries: Iterable[str] = NUMERIC_LIBRARIES,
                     package_dir: Path = PACKAGE_DIR) -> str:
    """16 hex digits over the files (path below `package_dir`, else the name, and bytes) and
    the installed versions of `libraries` ("-" for one not installed)."""
    h = hashlib.sha256()
    root = Path(package_dir).resolve()
    for f in sorted(Path(p) for p in files):
        rel = f.resolve().relative_to(root) if f.resolve().is_relative_to(root) else Path(f.name)
        data = f.read_bytes()
        h.update(f"{rel.as_posix()}:{len(data)};".encode())
        h.update(data)
    for lib in libraries:
        try:
            version = metadata.version(lib)
        except metadata.PackageNotFoundError:
            version = "-"
        h.update(f"{lib}={version};".encode())
    return h.hexdigest()[:16]
