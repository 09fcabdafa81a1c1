"""Run `dvc repro` as a child process with the virtual environment's bin first on PATH.

The child starts a new session (its own process group, recorded in the job lock) and gets
SIGTERM if the job dies (Linux PR_SET_PDEATHSIG through util-linux setpriv), so no stage outlives a killed job for long;
whatever still runs is stopped by the next job (pipeline.nightly.lock).
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.nightly.lock import stop_group
from pipeline.params import load_yaml

_RUNNING = re.compile(r"^Running stage '([^']+)'")
_SKIPPED = re.compile(r"^Stage '([^']+)' didn't change, skipping")


@dataclass
class DvcResult:
    """What `dvc repro` did: exit code, stages run and skipped, seconds, output lines."""

    returncode: int
    stages_run: list[str] = field(default_factory=list)
    stages_skipped: list[str] = field(default_factory=list)
    seconds: float = 0.0
    lines: list[str] = field(default_factory=list)
    timed_out: bool = False
    # seconds from each stage's start to the next stage's start (or dvc's end): its command
    # plus dvc's hashing of its outputs; only stages that ran
    stage_seconds: dict[str, float] = field(default_factory=dict)

    def tail(self, n: int = 20) -> str:
        return "\n".join(self.lines[-n:])


def venv_bin() -> Path:
    """The bin folder of the running interpreter (the project's virtual environment)."""
    return Path(sys.executable).parent


def child_env(extra_path: Path | None = None) -> dict[str, str]:
    """The environment for dvc: venv bin (and `extra_path`) first on PATH."""
    env = dict(os.environ)
    parts = [str(venv_bin())] + ([str(extra_path)] if extra_path else [])
    env["PATH"] = os.pathsep.join(parts + [env.get("PATH", "")])
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def dying_with_parent(argv: list[str]) -> list[str]:
    """`argv` run through util-linux `setpriv --pdeathsig TERM` (Linux PR_SET_PDEATHSIG, set
    in the child and kept across exec), so the command gets SIGTERM when this process dies;
    `argv` unchanged where setpriv is missing (the next job then stops what is left, lock.py)."""
    setpriv = shutil.which("setpriv")
    return [setpriv, "--pdeathsig", "TERM", "--", *argv] if setpriv else list(argv)


def stage_names(project: Path) -> list[str]:
    """Stage names of project/dvc.yaml (foreach stages counted once). [] if unreadable."""
    import yaml

    try:
        data = load_yaml((project / "dvc.yaml").read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError):
        return []
    stages = data.get("stages") or {}
    return list(stages) if isinstance(stages, dict) else []


def run_dvc_repro(project: Path, *, args: tuple[str, ...] = (), timeout_s: float = 21600.0,
                  on_child=None, on_stage=None, max_lines: int = 5000) -> DvcResult:
    """Run `dvc repro [args]` in `project`; return its DvcResult.

    on_child(pgid) is called with the child's process group once it runs (and with None when
    it ended); on_stage(name, ran) for each stage dvc starts (ran=True) or skips.
    On any exception in the caller's thread (SIGTERM turned into an exception, Ctrl-C) the
    child group is stopped before the exception propagates. Raises FileNotFoundError if dvc
    is not installed in the environment.
    """
    dvc = venv_bin() / "dvc"
    exe = str(dvc) if dvc.exists() else "dvc"
    t0 = time.monotonic()
    proc = subprocess.Popen(dying_with_parent([exe, "repro", *args]), cwd=project, env=child_env(),
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, bufsize=1,
                            start_new_session=True)
    result = DvcResult(returncode=-1)
    lines: deque[str] = deque(maxlen=max_lines)
    timer = threading.Timer(timeout_s, lambda: (setattr(result, "timed_out", True),
                                                stop_group(proc.pid)))
    try:
        if on_child is not None:
            on_child(proc.pid)
        timer.start()
        assert proc.stdout is not None
        running: tuple[str, float] | None = None

        def ended(now: float) -> None:
            if running is not None:
                result.stage_seconds[running[0]] = round(now - running[1], 3)
        for line in proc.stdout:
            line = line.rstrip("\n")
            lines.append(line)
            if m := _RUNNING.match(line):
                now = time.monotonic()
                ended(now)
                running = (m.group(1), now)
                result.stages_run.append(m.group(1))
                if on_stage is not None:
                    on_stage(m.group(1), True)
            elif m := _SKIPPED.match(line):
                ended(time.monotonic())
                running = None
                result.stages_skipped.append(m.group(1))
                if on_stage is not None:
                    on_stage(m.group(1), False)
        result.returncode = proc.wait()
        ended(time.monotonic())
    except BaseException:
        stop_group(proc.pid)
        proc.wait()
        raise
    finally:
        timer.cancel()
        if on_child is not None:
            on_child(None)
    result.seconds = time.monotonic() - t0
    result.lines = list(lines)
    return result
