"""Check the files a night rewrites before the next night starts, and restore the broken ones.

`dvc repro` rewrites `dvc.lock` in place (not through a temporary name): a job killed while
its dvc writes it leaves a cut file (measured, issue 24: 36 587 -> 16 345 bytes), and every
later `dvc repro` fails on it. So, under the nightly lock and before anything else:

- `dvc.lock` must be a lock file DVC can load (YAML, schema 2.0, DVC's own lock-file
  schema); one it cannot load stops every later `dvc repro`. A broken one is kept aside (`<history>/dvc.lock.broken-<stamp>`) and replaced by the job's
  own last good copy (`<history>/dvc.lock.good`, saved before and after every `dvc repro` that
  starts from a good file), else by the version committed in git (`git show HEAD:dvc.lock`),
  else removed (dvc then runs every stage again; its outputs are checked by hash either way).
  Any of these is safe: DVC compares the hashes a lock file records with the files.
- The job's own JSON files (ledger, nights, nightly.json) are always written whole under a
  temporary name and renamed (pipeline.formats.atomic), so a kill cannot cut them; one that
  does not parse anyway (edited by hand, a disk fault) is kept aside as
  `<name>.broken-<stamp>` and the night starts without it (the ledger's files are then
  reported as new once more), instead of failing every night.

Each repair is one dict {file, problem, action} for nightly.json's `repaired` list.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import yaml

from pipeline.formats.atomic import atomic_write_bytes
from pipeline.params import load_yaml

LOCK_NAME = "dvc.lock"
GOOD_NAME = "dvc.lock.good"


def lock_problem(text: str | bytes) -> str:
    """'' if `text` is a lock file DVC can load, else what is wrong with it.

    Checked with DVC's own lock-file schema (dvc.schema), and by form where dvc is not
    importable. A file cut at a line end may still load: it then lacks stages, entries or
    digits of a hash, and DVC runs those stages again (it never skips a stage whose entry
    differs from dvc.yaml or from the files), so only what DVC cannot load is broken.
    """
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            return f"not UTF-8 ({exc})"
    if not text.strip():
        return "empty"
    try:
        data = load_yaml(text)
    except yaml.YAMLError as exc:
        return f"not YAML ({' '.join(str(exc).split())[:200]})"
    if not isinstance(data, dict) or str(data.get("schema")) != "2.0":
        return "not a DVC 2.0 lock file (no schema: '2.0')"
    stages = data.get("stages")
    if not isinstance(stages, dict):
        return "has no mapping of stages"
    for name, st in stages.items():
        if not isinstance(st, dict) or not isinstance(st.get("cmd"), (str, list)):
            return f"stage {name!r} has no cmd"
        for key in ("deps", "outs"):
            for e in st.get(key) or []:
                if not isinstance(e, dict) or not isinstance(e.get("path"), str):
                    return f"stage {name!r}: an entry of {key} has no path"
    try:
        from dvc.schema import COMPILED_LOCKFILE_SCHEMA
    except ImportError:
        return ""
    try:
        COMPILED_LOCKFILE_SCHEMA(data)
    except Exception as exc:  # voluptuous.Invalid and its kin: whatever DVC would refuse
        return f"refused by DVC's lock-file schema ({' '.join(str(exc).split())[:200]})"
    return ""


def _git_version(project: Path) -> bytes | None:
    """dvc.lock as committed at HEAD, or None (no git, not a repository, not tracked)."""
    git = shutil.which("git")
    if git is None:
        return None
    try:
        done = subprocess.run([git, "-C", str(project), "show", f"HEAD:./{LOCK_NAME}"],
                              capture_output=True, timeout=60, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout if done.returncode == 0 else None


def check_dvc_lock(project: Path, history: Path) -> list[dict]:
    """Check project/dvc.lock and repair it if broken (see the module docstring).

    Returns [] when it is fine or absent, else one {file, problem, action} dict.
    Raises OSError if the project cannot be written.
    """
    path = project / LOCK_NAME
    try:
        current = path.read_bytes()
    except FileNotFoundError:
        return []
    problem = lock_problem(current)
    if not problem:
        return []
    good_path = history / GOOD_NAME
    try:
        good = good_path.read_bytes()
    except OSError:
        good = None
    good_ok = good is not None and not lock_problem(good)
    stamp = time.strftime("%Y%m%dT%H%M%S")
    history.mkdir(parents=True, exist_ok=True)
    aside = history / f"{LOCK_NAME}.broken-{stamp}"
    atomic_write_bytes(aside, current)
    rel_aside = os.path.relpath(aside, project)
    if good_ok:
        atomic_write_bytes(path, good)
        action = f"restored from the last good copy {os.path.relpath(good_path, project)}"
    else:
        committed = _git_version(project)
        if committed is not None and not lock_problem(committed):
            atomic_write_bytes(path, committed)
            action = "restored from git (HEAD:dvc.lock)"
        else:
            path.unlink()
            action = "removed (no good copy, none in git): dvc runs every stage again"
    return [{"file": LOCK_NAME, "problem": f"{problem} ({len(current)} bytes)",
             "action": f"{action}; the broken file is kept as {rel_aside}"}]


def save_good_lock(project: Path, history: Path) -> bool:
    """Keep a copy of project/dvc.lock as the last good one if it is whole; return whether
    it was saved. Called before and after a `dvc repro` (never while one runs)."""
    try:
        current = (project / LOCK_NAME).read_bytes()
    except OSError:
        return False
    if lock_problem(current):
        return False
    atomic_write_bytes(history / GOOD_NAME, current)
    return True


def check_json(path: Path, project: Path) -> list[dict]:
    """[] if `path` is absent or parses as JSON; else keep it aside as
    `<name>.broken-<stamp>`, remove it and return one {file, problem, action} dict."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return []
    try:
        json.loads(raw.decode("utf-8"))
        return []
    except (UnicodeDecodeError, ValueError) as exc:
        problem = f"not JSON ({exc}; {len(raw)} bytes)"
    aside = path.with_name(f"{path.name}.broken-{time.strftime('%Y%m%dT%H%M%S')}")
    os.replace(path, aside)
    return [{"file": os.path.relpath(path, project), "problem": problem,
             "action": f"kept aside as {os.path.relpath(aside, project)}; the night starts "
                       "without it"}]


REPAIRS_NAME = "repairs.json"


def record_repairs(history: Path, repairs: list[dict], night: str) -> list[dict]:
    """Add `repairs` (this job's) to history/repairs.json and return every repair no finished
    night has reported yet: a job killed after repairing still gets its repair reported, by
    the next night that finishes. Each entry gains `night` and `at`."""
    path = history / REPAIRS_NAME
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        entries = data if isinstance(data, list) else []
    except (OSError, ValueError):
        entries = []
    if repairs:
        at = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        entries += [dict(r, night=night, at=at, reported=False) for r in repairs]
        atomic_write_bytes(path, json.dumps(entries, indent=1).encode("utf-8"))
    return [{k: v for k, v in e.items() if k != "reported"} for e in entries
            if isinstance(e, dict) and not e.get("reported")]


def mark_reported(history: Path) -> None:
    """Every repair in history/repairs.json is now in a finished night's nightly.json."""
    path = history / REPAIRS_NAME
    try:
        entries = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    if isinstance(entries, list) and any(isinstance(e, dict) and not e.get("reported")
                                         for e in entries):
        for e in entries:
            if isinstance(e, dict):
                e["reported"] = True
        atomic_write_bytes(path, json.dumps(entries, indent=1).encode("utf-8"))
