"""One home for every physical constant and unit factor (issue 28.1): an AST walk over pipeline/
fails on a numeric literal of one outside the module that defines it. Import the named constant
(schema.PA_PER_BAR, schema.P_ATM_DEFAULT_PA, ...) instead of writing the number again."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "pipeline"

# value -> (its name, the module that is its home). Strings and comments are not looked at.
HOMES: dict[float, tuple[str, str]] = {
    1e5: ("schema.PA_PER_BAR", "pipeline/schema.py"),
    1e9: ("schema.NS_PER_S", "pipeline/schema.py"),
    101325.0: ("schema.P_ATM_DEFAULT_PA", "pipeline/schema.py"),
    287.0: ("schema.R_AIR_J_KG_K", "pipeline/schema.py"),
    293.0: ("schema.T_AIR_K", "pipeline/schema.py"),
    293.15: ("schema.T_AIR_K (the paper's 293 K)", "pipeline/schema.py"),
    0.07: ("stickslip.PAPER_THRESHOLD_M_S", "pipeline/analysis/stickslip.py"),
    0.632: ("stepmeasure.ONE_MINUS_INV_E", "pipeline/analysis/stepmeasure.py"),
    0.6321: ("stepmeasure.ONE_MINUS_INV_E", "pipeline/analysis/stepmeasure.py"),
}
# Values that are also ordinary numbers: a stray only in the role named here.
PA_TO_BAR = 1e-5      # 1 / PA_PER_BAR, unless given to a name of another quantity (rtol, *_m3)
KAPPA = 1.4           # as kappa / k (heat capacity ratio): schema.KAPPA_AIR; a 1.4 inch is fine
KAPPA_NAMES = {"kappa", "k"}


def _parents(tree: ast.AST) -> dict[ast.AST, ast.AST]:
    return {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}


def _given_to(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> str | None:
    """The name the literal `node` is given to: the keyword, parameter (default), assigned
    name or attribute, or the key of a .get(key, literal) fallback; None otherwise."""
    parent = parents.get(node)
    if isinstance(parent, ast.keyword):
        return parent.arg
    if isinstance(parent, (ast.AnnAssign, ast.Assign)):
        targets = [parent.target] if isinstance(parent, ast.AnnAssign) else parent.targets
        for t in targets:
            if isinstance(t, ast.Name):
                return t.id
            if isinstance(t, ast.Attribute):
                return t.attr
    if isinstance(parent, ast.arguments):
        args = parent.posonlyargs + parent.args
        pairs = list(zip(args[len(args) - len(parent.defaults):], parent.defaults))
        pairs += list(zip(parent.kwonlyargs, parent.kw_defaults))
        for arg, default in pairs:
            if default is node:
                return arg.arg
    if isinstance(parent, ast.Call) and parent.args and isinstance(parent.args[0], ast.Constant) \
            and node in parent.args[1:]:
        return str(parent.args[0].value)
    return None


def _named_other_quantity(name: str | None) -> bool:
    """1e-5 given to a name that says it is something else (rtol, first_step_s, a volume
    dead_volume_a_m3) is not a Pa -> bar factor; unnamed (in arithmetic) or a scale is one."""
    if name is None:
        return False
    low = name.lower()
    return not any(w in low for w in ("scale", "factor", "bar", "_pa"))


def strays(path: Path, rel: str) -> list[str]:
    """'file:line: value (use NAME)' for every stray literal in the file at `path`."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    parents = _parents(tree)
    out = []
    nodes = sorted((n for n in ast.walk(tree) if isinstance(n, ast.Constant)),
                   key=lambda n: (n.lineno, n.col_offset))
    for node in nodes:
        if not (isinstance(node, ast.Constant) and type(node.value) in (int, float)):
            continue
        v = float(node.value)
        if type(node.value) is int and v == 1e5:    # a count (100_000 samples), not a pressure
            continue
        where = f"{rel}:{node.lineno}: {node.value!r}"
        if v in HOMES and HOMES[v][1] != rel:
            out.append(f"{where} (use {HOMES[v][0]})")
        elif v == PA_TO_BAR and not _named_other_quantity(_given_to(node, parents)):
            out.append(f"{where} (a Pa -> bar factor: use 1 / schema.PA_PER_BAR)")
        elif v == KAPPA and _given_to(node, parents) in KAPPA_NAMES and rel != "pipeline/schema.py":
            out.append(f"{where} (kappa: use schema.KAPPA_AIR)")
    return out


def all_strays(package: Path = PACKAGE) -> list[str]:
    out = []
    for path in sorted(package.rglob("*.py")):
        out += strays(path, path.relative_to(package.parent).as_posix())
    return out


def test_no_stray_constant_in_pipeline():
    assert all_strays() == []


def test_homes_define_their_constants():
    """Each home still holds its literal (so a move leaves no constant without a home)."""
    for value, (name, rel) in HOMES.items():
        if value in (293.15, 0.6321, 0.632):   # synonyms, or computed in its home (1 - 1/e)
            continue
        found = [n for n in ast.walk(ast.parse((ROOT / rel).read_text(encoding="utf-8")))
                 if isinstance(n, ast.Constant) and type(n.value) in (int, float)
                 and float(n.value) == value]
        assert found, f"{name}: no literal {value!r} in {rel}"


def test_walk_catches_each_kind_of_stray(tmp_path):
    pkg = tmp_path / "pipeline"
    pkg.mkdir()
    (pkg / "schema.py").write_text("PA_PER_BAR = 1e5\nKAPPA_AIR = 1.4\n")
    (pkg / "stray.py").write_text(
        "def f(p_pa, kappa=1.4, height_in=1.4):\n"
        "    bar = p_pa / 1e5\n"
        "    also = p_pa * 1e-5\n"
        "    rtol = 1e-5\n"
        "    scale = 1e-5 if p_pa else 1.0\n"
        "    p_atm = meta.get('p_atm_pa', 101325.0)\n"
        "    k = cfg.get('kappa', 1.4)\n"
        "    return fig(height_in, 1.4) if p_atm > 0.07 else 0.632\n")
    found = all_strays(pkg)
    assert [s.split(": ", 1)[1].split(" ")[0] for s in found] == \
        ["1.4", "100000.0", "1e-05", "1e-05", "101325.0", "1.4", "0.07", "0.632"], found


# --------------------------------------------------------------------------- metadata numbers
# schema.meta_float is the one reader of a number in run metadata (issue 28.1: meta_float was
# written twice, and ingest's checks had a lenient copy): outside schema.py no function turns a
# value read from a `*meta` mapping into a number with float(), directly or through a name.
META_HOME = "pipeline/schema.py"


def _is_meta(node: ast.AST) -> bool:
    name = node.id if isinstance(node, ast.Name) else node.attr if isinstance(
        node, ast.Attribute) else ""
    return name.endswith("meta")


def _reads_meta(expr: ast.AST) -> bool:
    """`meta[...]`, `meta.get(...)`, `run.meta.get(...)`, ... anywhere in `expr`."""
    return any((isinstance(n, ast.Subscript) and _is_meta(n.value))
               or (isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
                   and n.func.attr in ("get", "pop") and _is_meta(n.func.value))
               for n in ast.walk(expr))


def metadata_readers(path: Path, rel: str) -> list[str]:
    """'file:line: function' for every float() of a metadata value in the file."""
    out = []
    for fn in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        names = {t.id for n in ast.walk(fn) if isinstance(n, ast.Assign) and _reads_meta(n.value)
                 for t in n.targets if isinstance(t, ast.Name)}
        for n in ast.walk(fn):
            if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "float" \
                    and n.args and (_reads_meta(n.args[0]) or any(
                        isinstance(a, ast.Name) and a.id in names for a in ast.walk(n.args[0]))):
                out.append(f"{rel}:{n.lineno}: {fn.name} (use schema.meta_float)")
    return sorted(set(out))


def all_metadata_readers(package: Path = PACKAGE) -> list[str]:
    out = []
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package.parent).as_posix()
        if rel != META_HOME:
            out += metadata_readers(path, rel)
    return out


def test_no_second_reader_of_metadata_numbers():
    assert all_metadata_readers() == []


def test_metadata_reader_walk_catches_each_kind(tmp_path):
    pkg = tmp_path / "pipeline"
    pkg.mkdir()
    (pkg / "schema.py").write_text("def meta_float(meta, key):\n    return float(meta[key])\n")
    (pkg / "stray.py").write_text(
        "def _float_meta(meta, key):\n"          # ingest's old lenient copy
        "    raw = str(meta.get(key, '')).strip()\n"
        "    try:\n"
        "        value = float(raw)\n"
        "    except ValueError:\n"
        "        return None\n"
        "    return value\n"
        "def direct(run):\n"
        "    return float(run.meta['stroke_m'])\n"
        "def fine(meta, x):\n"
        "    n = len(meta)\n"
        "    return float(x) + n\n")
    assert [s.split(": ", 1)[1] for s in all_metadata_readers(pkg)] == \
        ["_float_meta (use schema.meta_float)", "direct (use schema.meta_float)"]
