"""One nightly job at a time: an flock on a lock file, plus the leftovers of a killed job.

The lock is a kernel `flock` on `lock_file`, so it is released however the holder dies
(kill -9 included). The file holds JSON {pid, started_at, child_pgid}: who holds it and the
process group of the `dvc repro` it started. A job that takes the lock and finds a child
group recorded by a dead holder stops what is left of that group (a stage command orphaned by
kill -9) before it starts, so two pipelines never write the same outputs.
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import signal
import time
from pathlib import Path

from pipeline.errors import AircapError


class LockHeldError(AircapError):
    """Another nightly job holds the lock."""


def _processes_in_group(pgid: int) -> list[int]:
    """pids whose process group is `pgid` and whose command line names dvc or aircap (Linux
    /proc; the name check keeps a reused group id of an unrelated program safe)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # pid (comm) state ppid pgrp ...: comm may hold spaces, so split after the last ')'
        fields = stat[stat.rfind(")") + 2:].split()
        if len(fields) > 2 and int(fields[2]) == pgid and fields[0] != "Z":
            try:
                cmd = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if b"dvc" in cmd or b"aircap" in cmd or b"pipeline" in cmd:
                pids.append(int(entry.name))
    return pids


def _signal_all(pgid: int, sig: int) -> None:
    for pid in _processes_in_group(pgid):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, sig)


def stop_group(pgid: int, *, grace_s: float = 10.0) -> int:
    """SIGTERM the process group `pgid`, SIGKILL what is left after `grace_s`; wait for it.

    Returns how many processes were found in the group. Never signals the caller's group.
    """
    if pgid <= 1 or pgid == os.getpgrp():
        return 0
    found = _processes_in_group(pgid)
    if not found:
        return 0
    _signal_all(pgid, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    while _processes_in_group(pgid) and time.monotonic() < deadline:
        time.sleep(0.05)
    if _processes_in_group(pgid):
        _signal_all(pgid, signal.SIGKILL)
        deadline = time.monotonic() + 5.0
        while _processes_in_group(pgid) and time.monotonic() < deadline:
            time.sleep(0.05)
    return len(found)


class JobLock:
    """Context manager holding the nightly lock. Raises LockHeldError if it is taken.

    `previous` is what the last holder recorded (dict, possibly empty); `leftover_processes`
    counts processes of a dead holder's child group that were stopped.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.fd: int | None = None
        self.previous: dict = {}
        self.leftover_processes = 0
        self.info: dict = {}

    def acquire(self) -> "JobLock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = {}
            with contextlib.suppress(OSError, ValueError):
                holder = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise LockHeldError(
                    f"another aircap nightly is running (pid {holder.get('pid', '?')}, started "
                    f"{holder.get('started_at', '?')}; lock {self.path}); nothing was touched"
                ) from None
            raise
        self.fd = fd
        with contextlib.suppress(ValueError, UnicodeDecodeError):
            self.previous = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
        pgid = self.previous.get("child_pgid")
        if isinstance(pgid, int):
            self.leftover_processes = stop_group(pgid)
        self.info = {"pid": os.getpid(),
                     "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "child_pgid": None}
        self._write()
        return self

    def _write(self) -> None:
        data = json.dumps(self.info).encode()
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, data, 0)
        os.fsync(self.fd)

    def set_child(self, pgid: int | None) -> None:
        """Record (or clear) the process group of the running child."""
        self.info["child_pgid"] = pgid
        self._write()

    def release(self) -> None:
        if self.fd is not None:
            self.info["child_pgid"] = None
            with contextlib.suppress(OSError):
                self._write()
            os.close(self.fd)           # closing drops the flock
            self.fd = None

    def __enter__(self) -> "JobLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
