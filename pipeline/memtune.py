"""The C allocator's settings for the pipeline's processes (glibc's malloc tunables).

A one-hour 1 kHz run is 3.6 M samples: every float column and every temporary of the
analysis is a 29 MB array, and blocks of several columns are larger. glibc serves a request
above its mmap threshold (adaptive, at most 32 MB) with a fresh mapping and unmaps it when
freed, so each such temporary costs the kernel thousands of new zeroed pages: on the 20-log
night about a fifth of the job's CPU was system time. With the threshold at 256 MiB and the
heap kept up to 1 GiB above what is in use, freed arrays are reused instead (the 20-log
night: 76.9 -> 73.1 s, system time 24.4 -> 19.7 s, the same peak memory; docs/nightly.md).
Peak memory is what the analysis holds at once; memory freed below it stays with the process
until it ends (every stage is a process of its own, and so is every worker).

glibc reads these settings when a process starts, from its environment, so they are set
for the processes a command starts: `aircap` puts them into its own environment (its worker
processes, and dvc and the stages under `aircap nightly`, inherit them), and `make run`
starts dvc through `python -m pipeline.memtune dvc repro`. Settings the user made
(MALLOC_MMAP_THRESHOLD_, MALLOC_TRIM_THRESHOLD_, GLIBC_TUNABLES) are left as they are.
Other C libraries ignore the variables. Results never depend on them, only the time.
"""
from __future__ import annotations

import os
import sys
from typing import Mapping

ALLOCATOR_ENV = {"MALLOC_MMAP_THRESHOLD_": str(256 << 20),
                 "MALLOC_TRIM_THRESHOLD_": str(1 << 30)}
USER_SETTINGS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES")
# pyarrow (Parquet reads and writes) allocates from its own pool (mimalloc), which hands
# freed pages back to the kernel as glibc did: "system" makes it use the tuned malloc
# (kinematics of the 20-log night: system time 3.7 -> 1.9..2.4 s)
ARROW_ENV = {"ARROW_DEFAULT_MEMORY_POOL": "system"}


def allocator_env(env: Mapping[str, str]) -> dict[str, str]:
    """`env` with ALLOCATOR_ENV (and ARROW_ENV) added, unless it sets the allocator (or
    Arrow's pool) itself: a user's own settings are kept."""
    out = dict(env)
    if not any(k in env for k in USER_SETTINGS):
        out.update(ALLOCATOR_ENV)
        for k, v in ARROW_ENV.items():
            out.setdefault(k, v)
    return out


def main(argv: list[str]) -> None:
    """python -m pipeline.memtune COMMAND [ARGS...]: run COMMAND with allocator_env."""
    if not argv:
        sys.exit("usage: python -m pipeline.memtune COMMAND [ARGS...]")
    os.execvpe(argv[0], argv, allocator_env(os.environ))


if __name__ == "__main__":
    main(sys.argv[1:])
