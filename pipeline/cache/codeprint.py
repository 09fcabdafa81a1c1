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
import functools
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


@functools.lru_cache(maxsize=4096)
def _imports_of(name: str, path: Path, package_dir: Path, stamp: tuple) -> tuple:
    """_imports, kept per (module, file, its mtime and size) for the process: the `code` stage
    scans ten commands' closures, which share most of their files."""
    return _imports(name, path, package_dir)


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
        st = path.stat()
        modules, named = _imports_of(name, path, package_dir, (st.st_mtime_ns, st.st_size))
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


#: data files a module reads from a folder of the package (not a Python import): they are part
#: of the code of every command whose closure holds that module (tests/test_code_stage.py fails
#: on a file of the package that no entry claims)
DATA_FOLDERS: dict[str, tuple[str, ...]] = {
    "pipeline/params.py": ("defaults",),              # the packaged default params.yaml
    "pipeline/formats/profile.py": ("profiles",),     # the shipped rig profiles
    "pipeline/report/render.py": ("report/templates",),   # the report's Jinja templates and CSS
}
#: what a package folder holds that is not code: byte code and numba's compile caches
NOT_CODE = ("__pycache__",)
NOT_CODE_SUFFIXES = (".pyc", ".nbi", ".nbc")


def command_files(module: str, package_dir: Path = PACKAGE_DIR) -> list[Path]:
    """closure_files(module) and the data files its modules read (DATA_FOLDERS), sorted."""
    package_dir = Path(package_dir)
    files = set(closure_files(module, package_dir))
    root = package_dir.parent
    for owner, folders in DATA_FOLDERS.items():
        if root / owner in files:
            for folder in folders:
                files.update(p for p in (package_dir / folder).rglob("*")
                             if p.is_file() and not set(p.parts) & set(NOT_CODE)
                             and not p.name.endswith(NOT_CODE_SUFFIXES))
    return sorted(files)


def code_listing(module: str, package_dir: Path = PACKAGE_DIR) -> str:
    """The text of processed/code/<command>.txt: one line per file of `command_files(module)`,
    `sha256  bytes  path` (path below the package's parent folder, POSIX), after a header.
    Its bytes change exactly when a file the command runs or reads changes, is added or goes,
    so a DVC stage that depends on it reruns then, and only then (the `code` stage)."""
    package_dir = Path(package_dir)
    root = package_dir.parent
    lines = [f"# code of {module}: every module it imports (transitively, statically) and the "
             f"data files they read; sha256, bytes, path"]
    for f in command_files(module, package_dir):
        data = f.read_bytes()
        lines.append(f"{hashlib.sha256(data).hexdigest()}  {len(data)}  "
                     f"{f.relative_to(root).as_posix()}")
    return "\n".join(lines) + "\n"
