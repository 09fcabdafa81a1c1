"""pipeline.memtune: with its allocator settings large arrays come from glibc's heap and are
kept for reuse when freed, instead of a fresh mapping each (mallinfo2 says which); aircap sets
them for the processes it starts, the launcher for its command, a user's own are kept."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from pipeline.memtune import ALLOCATOR_ENV, allocator_env

CODE = """
import ctypes
import numpy as np

class Info(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd",
                                              "usmblks", "fsmblks", "uordblks", "fordblks",
                                              "keepcost")]
libc = ctypes.CDLL(None)
libc.mallinfo2.restype = Info
x = np.ones((2, 3_600_000))                 # two one-hour 1 kHz columns: 58 MB
mapped = libc.mallinfo2().hblkhd            # bytes in mappings of their own
del x
kept = libc.mallinfo2().fordblks            # freed bytes the heap keeps for reuse
print(mapped, kept)
"""
NBYTES = 2 * 3_600_000 * 8


def plain_env() -> dict:
    return {k: v for k, v in os.environ.items()
            if not k.startswith(("MALLOC_", "GLIBC_TUNABLES"))}


def allocator(env: dict) -> tuple[int, int]:
    done = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True,
                          env=env, check=True)
    mapped, kept = map(int, done.stdout.split())
    return mapped, kept


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc")
def test_large_arrays_come_from_the_heap_and_stay_for_reuse():
    mapped, kept = allocator(plain_env())
    assert mapped >= NBYTES and kept < NBYTES       # glibc's default: a mapping, unmapped
    mapped, kept = allocator(allocator_env(plain_env()))
    assert mapped < NBYTES <= kept                  # tuned: from the heap, kept when freed


def test_aircap_and_the_launcher_set_them_for_the_processes_they_start():
    show = "import os; print(os.environ.get('MALLOC_MMAP_THRESHOLD_'))"
    out = subprocess.run([sys.executable, "-m", "pipeline.memtune", sys.executable, "-c", show],
                         capture_output=True, text=True, env=plain_env(), check=True).stdout
    assert out.strip() == ALLOCATOR_ENV["MALLOC_MMAP_THRESHOLD_"]
    code = ("import os, subprocess, sys; from pipeline.cli import main; main([]); "
            f"subprocess.run([sys.executable, '-c', {show!r}])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=plain_env(), check=True).stdout
    assert out.strip().splitlines()[-1] == ALLOCATOR_ENV["MALLOC_MMAP_THRESHOLD_"]


def test_the_users_own_allocator_settings_are_left_alone():
    mine = {"PATH": "/bin", "GLIBC_TUNABLES": "glibc.malloc.mmap_threshold=1048576"}
    assert allocator_env(mine) == mine
    assert allocator_env({"PATH": "/bin"}) == {"PATH": "/bin", **ALLOCATOR_ENV,
                                               "ARROW_DEFAULT_MEMORY_POOL": "system"}
    assert allocator_env({"ARROW_DEFAULT_MEMORY_POOL": "jemalloc"})[
        "ARROW_DEFAULT_MEMORY_POOL"] == "jemalloc"
