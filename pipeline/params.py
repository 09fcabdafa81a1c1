"""params.yaml, parsed once into typed, frozen dataclasses.

The defaults are package data (pipeline/defaults/params.yaml); a parameters file (a project's
params.yaml, or --params FILE) is laid over them, so it may hold only the values it changes.

Each analysis module defines the frozen dataclass of its own block; `build` fills it from a
mapping, converting numbers and rejecting unknown or missing keys with the key's full path.
Nothing here reads a file except `load_params` (and `params_sha256`).
"""
from __future__ import annotations

import dataclasses
import hashlib
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from pipeline.errors import ParamsError

T = typing.TypeVar("T")


DEFAULTS_NAME = "defaults/params.yaml"   # package data: the one home of every default value
PROJECT_PARAMS = "params.yaml"           # a project's file, used when --params is not given


def defaults_path() -> Path:
    """The packaged default parameters (pipeline/defaults/params.yaml, installed with the
    package). A project's params.yaml is a copy of it (tests/test_params_defaults.py) or holds
    only the values it changes."""
    from importlib.resources import files

    return Path(str(files("pipeline").joinpath(DEFAULTS_NAME)))


def params_file(path: str | Path | None = None) -> Path:
    """The parameters file a command uses: `path` if given (--params FILE), else params.yaml
    of the current directory if there is one, else the packaged defaults."""
    if path is not None:
        return Path(path)
    here = Path(PROJECT_PARAMS)
    return here if here.is_file() else defaults_path()


def load_yaml(text: str) -> Any:
    """The project's one YAML loader: PyYAML's safe loader, in libyaml's C version where PyYAML
    has it (about 10x faster: 0.005 instead of 0.06 s for params.yaml, which every stage process
    reads twice, defaults and project), else the pure-Python one. Both accept the same YAML and
    build the same data; raises yaml.YAMLError (with its problem_mark) on bad text."""
    return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ParamsError(f"cannot read parameters file {path}: {exc.strerror}") from None
    try:
        data = load_yaml(text)
    except yaml.YAMLError as exc:
        raise ParamsError(f"{path} is not valid YAML: {exc}") from None
    if data is None:
        data = {}          # an empty overrides file: the defaults
    if not isinstance(data, dict):
        raise ParamsError(f"{path}: expected a mapping at the top level")
    return data


def merge_params(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """`base` with `over` laid on it: mappings merged key by key, any other value (a number, a
    list, a string) replaced whole. Neither argument is changed."""
    import copy

    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_params(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_params(path: str | Path | None = None) -> dict[str, Any]:
    """The packaged defaults with the parameters file `path` laid over them (merge_params),
    as plain Python values. path None: params_file() (params.yaml here, else the defaults
    alone). Raises ParamsError if a given file is missing or malformed."""
    defaults = _read_yaml(defaults_path())
    path = params_file(path)
    if path.resolve() == defaults_path().resolve():
        return defaults
    over = _read_yaml(path)
    unknown = sorted(set(over) - set(defaults))
    if unknown:      # a misspelt block would otherwise leave its defaults in force silently
        raise ParamsError(f"{path}: unknown block(s) {', '.join(map(str, unknown))}; "
                          f"known: {', '.join(defaults)}")
    return merge_params(defaults, over)


def params_sha256(path: str | Path | None = None) -> str:
    return hashlib.sha256(params_file(path).read_bytes()).hexdigest()


PARAMS_HELP = ("parameters file laid over the packaged defaults (it may hold only the values it "
               "changes); default: params.yaml of the current directory if there is one, else "
               "the packaged defaults")


def add_params_argument(parser, blocks: str = "") -> None:
    """The --params FILE option every command has (see params_file, load_params)."""
    parser.add_argument("--params", default=None, metavar="FILE",
                        help=PARAMS_HELP + (f"; blocks used: {blocks}" if blocks else ""))


def block(params: dict[str, Any], name: str) -> dict[str, Any]:
    """Return the top-level block `name` of params, or raise ParamsError naming it."""
    if name not in params or not isinstance(params[name], dict):
        raise ParamsError(f"params.yaml has no block '{name}'")
    return params[name]


def apply_overrides(params: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Return a copy of params with dotted `key.path=value` overrides applied (values as YAML).

    The key path must already exist, so a typo is an error instead of a silently ignored value.
    """
    import copy

    out = copy.deepcopy(params)
    for item in overrides or []:
        if "=" not in item:
            raise ParamsError(f"override {item!r} is not of the form key.path=value")
        key, raw = item.split("=", 1)
        parts = key.strip().split(".")
        node = out
        for i, part in enumerate(parts):
            if not isinstance(node, dict) or part not in node:
                raise ParamsError(f"override {item!r}: no parameter {'.'.join(parts[:i + 1])}")
            if i == len(parts) - 1:
                node[part] = load_yaml(raw)
            else:
                node = node[part]
    return out


def _convert(value: Any, hint: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(value, inner[0], where)
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ParamsError(f"{where}: expected a mapping, got {value!r}")
        return build(hint, value, where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ParamsError(f"{where}: expected a list, got {value!r}")
        item_hint = args[0] if args else Any
        return tuple(_convert(v, item_hint, f"{where}[{i}]") for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, dict):
            raise ParamsError(f"{where}: expected a mapping, got {value!r}")
        vh = args[1] if len(args) == 2 else Any
        return types.MappingProxyType({k: _convert(v, vh, f"{where}.{k}") for k, v in value.items()})
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamsError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParamsError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ParamsError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ParamsError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def build(cls: type[T], mapping: dict[str, Any], where: str) -> T:
    """Build the frozen dataclass `cls` from `mapping`; `where` is the key path for messages."""
    if not isinstance(mapping, dict):
        raise ParamsError(f"{where}: expected a mapping, got {mapping!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        raise ParamsError(f"{where}: unknown parameter(s) {', '.join(unknown)}; "
                          f"known: {', '.join(fields)}")
    kwargs = {}
    for name, f in fields.items():
        if name in mapping:
            kwargs[name] = _convert(mapping[name], hints[name], f"{where}.{name}")
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ParamsError(f"{where}: missing parameter {name}")
    obj = cls(**kwargs)
    check = getattr(obj, "check", None)
    if callable(check):
        check(where)
    return obj
