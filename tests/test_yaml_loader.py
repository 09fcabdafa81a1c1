"""One YAML loader for the package (pipeline.params.load_yaml): libyaml's C safe loader.

Every stage process reads params.yaml twice (the packaged defaults and the project's file);
PyYAML's pure-Python safe loader takes ~0.06 s for it, the C one ~0.005 s (issue 29: the
night's fixed cost). The loader is written once; a stray yaml.safe_load elsewhere would bring
the slow path back without anyone noticing.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

from pipeline import params as params_mod

PKG = Path(params_mod.__file__).resolve().parent
LOADERS = {"safe_load", "load", "full_load", "unsafe_load", "safe_load_all", "load_all"}


def test_no_module_but_params_calls_a_yaml_loader_itself():
    stray = []
    for path in sorted(PKG.rglob("*.py")):
        if path == PKG / "params.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in LOADERS and isinstance(node.func.value, ast.Name)
                    and node.func.value.id == "yaml"):
                stray.append(f"{path.relative_to(PKG.parent)}:{node.lineno}")
    assert not stray, f"call pipeline.params.load_yaml instead of yaml's loaders: {stray}"


@pytest.mark.skipif(not hasattr(yaml, "CSafeLoader"), reason="PyYAML built without libyaml")
def test_load_yaml_uses_the_c_safe_loader(monkeypatch):
    used = []

    class Spy(yaml.CSafeLoader):
        def __init__(self, stream):
            used.append(type(self))
            super().__init__(stream)

    monkeypatch.setattr(yaml, "CSafeLoader", Spy)
    assert params_mod.load_yaml("a: 1\n") == {"a": 1}
    assert used == [Spy]


def test_load_yaml_reads_the_packaged_params_as_the_pure_python_safe_loader_does():
    text = params_mod.defaults_path().read_text(encoding="utf-8")
    assert params_mod.load_yaml(text) == yaml.load(text, Loader=yaml.SafeLoader)


def test_load_yaml_is_safe_and_loud():
    with pytest.raises(yaml.YAMLError):
        params_mod.load_yaml("!!python/object/apply:os.system ['true']\n")
    with pytest.raises(yaml.YAMLError) as err:
        params_mod.load_yaml("a: [1, 2\n")
    assert err.value.problem_mark is not None
