"""Atomic output: write to a temporary name in the target folder, fsync, then rename.

A reader (or a process killed half-way) never sees a partial file under the final name.
Also `file_sha256`, the one content hash of whole files (ingest, nightly intake, caches).
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import IO, Iterator


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "wb", **kwargs) -> Iterator[IO]:
    """Open a temporary file beside `path`; on clean exit fsync and rename it to `path`.

    On an exception the temporary file is removed and `path` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=_tmp_prefix(path.name), suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; outputs are ordinary files
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


#: bytes of the final name kept in a temporary name: ".<name>.XXXXXXXX.tmp" then stays
#: under the 255-byte limit of file names for any final name that fits itself (a limit of
#: bytes, not characters: 80 CJK characters are 240 bytes in UTF-8)
_TMP_NAME_BYTES = 120


def cut_name(name: str, max_bytes: int) -> str:
    """The longest start of `name` whose file-system bytes (os.fsencode) fit `max_bytes`,
    never cutting a character in two (a byte that was not UTF-8 counts as one)."""
    out, used = [], 0
    for ch in name:
        n = len(os.fsencode(ch))
        if used + n > max_bytes:
            break
        out.append(ch)
        used += n
    return "".join(out)


def _tmp_prefix(name: str) -> str:
    """Prefix of the temporary name beside `name` (hidden, recognizable, never too long)."""
    return f".{cut_name(name, _TMP_NAME_BYTES)}."


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(text)


def place_file(src: str | Path, dst: str | Path) -> None:
    """Put `src` at `dst` atomically: a hard link when possible, else a copy."""
    src, dst = Path(src), Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(OSError):
        if os.path.samefile(src, dst):
            return  # already that file (rename between two links of one inode is a no-op)
    fd, tmp = tempfile.mkstemp(prefix=_tmp_prefix(dst.name), suffix=".tmp", dir=dst.parent)
    os.close(fd)
    os.unlink(tmp)
    try:
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def file_sha256(path: str | Path) -> str:
    """sha256 hex digest of a file's bytes, read in 1 MiB blocks. Raises OSError."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(1 << 20):
            h.update(block)
    return h.hexdigest()
