"""What a killed job may have left, and what must not be in the way of a night.

Before each night (under the job's lock, so no other nightly job runs): the partial copies of
intake in raw/nightly/, the warm-up's work folders, the temporary files of this job's own
atomic writes and a dvc `rwlock` whose processes are all gone are removed. Refused outright:
a drop folder that overlaps the project (intake would move the project's own files) and,
before `dvc repro`, FIFOs, sockets or devices under raw/ (dvc would block hashing them).
"""
from __future__ import annotations

import contextlib
import json
import os
import stat
from pathlib import Path

from pipeline.nightly import intake as ik
from pipeline.nightly.context import NightPaths
from pipeline.nightly.warmup import clean_prewarm


def drop_overlaps(project: Path, drop: Path) -> str:
    """'' if the drop folder lies outside the project, else how they overlap."""
    d = Path(os.path.realpath(drop))
    if d == project:
        return "is the project folder"
    if project in d.parents:
        return "is inside the project"
    if d in project.parents:
        return "holds the project"
    return ""


def special_files(root: Path) -> list[str]:
    """FIFOs, sockets and devices under `root` (not following links), sorted."""
    out = []
    for folder, dirs, files in os.walk(root):
        for name in sorted(files):
            p = Path(folder) / name
            try:
                mode = os.lstat(p).st_mode
            except OSError:
                continue
            if not (stat.S_ISREG(mode) or stat.S_ISLNK(mode)):
                out.append(str(p))
        dirs.sort()
    return sorted(out)


def _pid_dead(pid: int) -> bool:
    """True if `pid` is gone or a zombie (a killed job's dvc that nobody reaps: on machines
    whose PID 1 does not reap orphans, dvc would take the zombie for a live holder)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return text.rsplit(")", 1)[-1].split()[0] in ("Z", "X")


def clear_stale_dvc_rwlock(project: Path) -> bool:
    """Remove .dvc/tmp/rwlock when every process it names is dead; return whether removed.

    Called while the nightly lock is held, so no other nightly dvc runs; a live `dvc repro`
    started by hand keeps its lock (its PID is alive).
    """
    path = project / ".dvc" / "tmp" / "rwlock"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    pids = set()
    for mode in data.values():
        for holders in (mode or {}).values():
            for h in holders if isinstance(holders, list) else [holders]:
                if isinstance(h, dict) and "pid" in h:
                    pids.add(int(h["pid"]))
    if not pids or not all(_pid_dead(pid) for pid in pids):
        return False
    with contextlib.suppress(FileNotFoundError):
        path.unlink()
    return True


def _clean_atomic_leftovers(paths: NightPaths) -> None:
    """Remove temporary files of atomic writes this job makes, left by a kill -9."""
    if paths.history.is_dir():
        for p in paths.history.rglob(".*.tmp"):
            p.unlink(missing_ok=True)
    summary = paths.summary_json
    if summary.parent.is_dir():
        for p in summary.parent.glob(f".{summary.name}.*.tmp"):
            p.unlink(missing_ok=True)


def remove_leftovers(paths: NightPaths) -> list[str]:
    """Remove what a killed job left (see the module docstring); one line per notable
    removal, for the job's log."""
    said = [f"removed a partial copy left by a killed job: {p}"
            for p in ik.clean_partials(paths.raw_root)]
    clean_prewarm(paths.ingest_cache)
    _clean_atomic_leftovers(paths)
    if clear_stale_dvc_rwlock(paths.project):
        said.append("removed dvc's lock file left by a killed job's dvc (its processes are "
                    "gone)")
    return said
