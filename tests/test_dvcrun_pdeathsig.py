"""A `dvc repro` child dies with the nightly job: the command runs through util-linux
`setpriv --pdeathsig TERM` (no hand-made C binding), so killing the parent with SIGKILL, which
no handler sees, still ends the child."""
import os
import shutil
import subprocess
import sys
import time

import pytest

from pipeline.nightly.dvcrun import dying_with_parent

PARENT = """
import subprocess, sys
from pipeline.nightly.dvcrun import dying_with_parent
child = subprocess.Popen(dying_with_parent(["sleep", "60"]), start_new_session=True)
print(child.pid, flush=True)
sys.stdin.read()
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _comm(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/comm") as f:
            return f.read().strip()
    except FileNotFoundError:
        return ""


@pytest.mark.skipif(shutil.which("setpriv") is None, reason="util-linux setpriv not installed")
def test_the_child_gets_sigterm_when_the_job_is_killed():
    parent = subprocess.Popen([sys.executable, "-c", PARENT], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    pid = int(parent.stdout.readline())
    try:
        # setpriv sets the death signal and then execs the command: kill the parent only once
        # the command runs (a parent that dies before the prctl leaves no signal to send)
        deadline = time.monotonic() + 10
        while _comm(pid) != "sleep" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert _comm(pid) == "sleep"
        parent.kill()
        parent.wait()
        deadline = time.monotonic() + 5
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(pid), "the child outlived its killed parent"
    finally:
        if _alive(pid):
            os.kill(pid, 9)


def test_without_setpriv_the_command_is_unchanged(monkeypatch):
    monkeypatch.setattr(shutil, "which", lambda name: None)
    assert dying_with_parent(["dvc", "repro"]) == ["dvc", "repro"]


def test_no_module_binds_a_c_library_by_hand():
    """Issue 17: no ctypes / cffi anywhere in the package (libraries and tools serve)."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "pipeline"
    found = []
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            found += [f"{path.relative_to(root)}: {n}" for n in names
                      if n.split(".")[0] in ("ctypes", "cffi")]
    assert not found, found
