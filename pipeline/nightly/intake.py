"""Drop-folder intake: decide which logs are ready and move them atomically into raw/.

A file in the drop folder is *ready* when it has not been modified for `min_age_minutes` and,
for MCAP, ends with a footer record and the closing magic (a logger still writing has neither
yet). An MCAP without a footer that is older than `footer_grace_hours` is taken in anyway
(a logger that crashed: ingest recovers what it can and says so). Everything else waits for
the next night, untouched.

A ready file is moved to ``<raw_subdir>/<night>/<relative path>``: on one filesystem by a hard
link under the final name (which never overwrites) and then removing the drop entry; across
filesystems by a copy to a hidden temporary name in the target folder, fsync, sha256 check,
the same no-clobber link, then removal from the drop folder. At every instant the file exists
complete in the drop folder, in raw/, or in both; never half anywhere under a visible name.
Both copies existing (a job killed between link and unlink) is finished by the next night.
Nothing here reads params.yaml; the paths and limits are passed in.
"""
from __future__ import annotations

import contextlib
import errno
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from pipeline.formats.atomic import file_sha256
from pipeline.formats.mcap_read import MAGIC

#: MCAP footer record (opcode 0x02, 8-byte length 20, 20 bytes) followed by the closing magic
FOOTER_LEN = 1 + 8 + 20
TMP_PREFIX = ".nightly-"
TMP_SUFFIX = ".part"

TAKEN_IN = "taken_in"          # moved into raw/ tonight
FINISHED = "finished"          # an interrupted move of an earlier job completed (counts as new)
WAITING = "waiting"            # still being written: left for the next night
DUPLICATE = "duplicate"        # an identical file is already in raw/: drop copy removed
REJECTED = "rejected"          # cannot be taken in (name clash); left in the drop folder
UNREADABLE = "unreadable"      # cannot be read; left in the drop folder
IGNORED = "ignored"            # not a log (suffix, hidden); left alone


class DiskFullError(OSError):
    """No space left while copying into raw/ (the drop file is untouched)."""


@dataclass
class DropFile:
    """What intake did with one drop-folder entry. Paths as strings for JSON."""

    drop_path: str
    action: str
    reason: str = ""
    raw_path: str = ""
    sha256: str = ""
    size_bytes: int = 0

    def as_dict(self) -> dict:
        return asdict(self)


def has_mcap_footer(path: Path) -> bool:
    """True if the file starts with the MCAP magic and ends with a footer record + magic.

    Raises OSError if the file cannot be read.
    """
    with open(path, "rb") as fh:
        head = fh.read(len(MAGIC))
        size = os.fstat(fh.fileno()).st_size
        if head != MAGIC or size < 2 * len(MAGIC) + FOOTER_LEN:
            return False
        fh.seek(size - FOOTER_LEN - len(MAGIC))
        tail = fh.read(FOOTER_LEN + len(MAGIC))
    return (tail[0] == 0x02 and int.from_bytes(tail[1:9], "little") == 20
            and tail[-len(MAGIC):] == MAGIC)


def readiness(path: Path, now_s: float, min_age_s: float, footer_grace_s: float) -> str:
    """'' if `path` is ready to take in, else why it waits. Raises OSError if unreadable."""
    st = path.stat()
    age_s = now_s - st.st_mtime
    if age_s < min_age_s:
        return (f"modified {max(age_s, 0.0):.0f} s ago (< {min_age_s:.0f} s): "
                f"may still be written")
    if path.suffix.lower() == ".mcap" and not has_mcap_footer(path):
        if age_s < footer_grace_s:
            return "no MCAP footer yet: still being written"
    return ""


def scan_drop(drop: Path, suffixes: tuple[str, ...]) -> tuple[list[Path], list[DropFile]]:
    """Candidate logs under `drop` (recursive, sorted) and the ignored entries.

    Hidden names (starting with '.') and other suffixes are ignored. Raises OSError if
    `drop` cannot be listed.
    """
    if not drop.is_dir():
        raise FileNotFoundError(errno.ENOENT, "drop folder does not exist", str(drop))
    found, ignored = [], []
    low = tuple(s.lower() for s in suffixes)

    def onerror(exc: OSError) -> None:
        raise exc

    for root, dirs, files in os.walk(drop, onerror=onerror):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for name in sorted(files):
            p = Path(root) / name
            if name.startswith("."):
                ignored.append(DropFile(str(p), IGNORED, "hidden"))
            elif not name.lower().endswith(low):
                ignored.append(DropFile(str(p), IGNORED, f"not one of {', '.join(suffixes)}"))
            else:
                found.append(p)
    return found, ignored


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _copy_verified(src: Path, tmp: Path, sha: str) -> None:
    """Copy src to tmp, fsync, and check the copy's sha256. Removes tmp on any failure."""
    try:
        with open(src, "rb") as fin, open(tmp, "xb") as fout:
            shutil.copyfileobj(fin, fout, 1 << 20)
            shutil.copymode(src, tmp)
            fout.flush()
            os.fsync(fout.fileno())
        if file_sha256(tmp) != sha:
            raise OSError(errno.EIO, "copy differs from the original (sha256)", str(tmp))
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise DiskFullError(exc.errno, f"no space left copying {src} into {tmp.parent}",
                                str(tmp.parent)) from None
        raise


def move_into(src: Path, dst: Path, sha: str) -> None:
    """Move `src` to `dst` without ever overwriting and without a partial `dst`.

    Raises FileExistsError if `dst` exists, DiskFullError on ENOSPC (src untouched), OSError.
    """
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)                      # same filesystem: atomic, no clobber
    except OSError as exc:
        if exc.errno not in (errno.EXDEV, errno.EPERM, errno.EMLINK, errno.ENOTSUP):
            raise
        tmp = dst.parent / f"{TMP_PREFIX}{os.getpid()}-{dst.name}{TMP_SUFFIX}"
        _copy_verified(src, tmp, sha)
        try:
            os.link(tmp, dst)
        finally:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
    _fsync_dir(dst.parent)
    src.unlink()
    _fsync_dir(src.parent)


def clean_partials(root: Path) -> list[str]:
    """Remove temporary copies left under `root` by a killed job; return their paths."""
    removed = []
    if root.is_dir():
        for p in root.rglob(f"{TMP_PREFIX}*{TMP_SUFFIX}"):
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
                removed.append(str(p))
    return removed


def take_in(drop: Path, raw_dest: Path, *, suffixes: tuple[str, ...], min_age_s: float,
            footer_grace_s: float, now_s: float | None = None,
            on_file=None) -> list[DropFile]:
    """Move every ready log from `drop` into `raw_dest` (keeping its path below `drop`).

    Returns one DropFile per drop entry (ignored ones included). A file that is not ready
    waits, an unreadable one is reported and left, a name already used in `raw_dest` by a
    different file is rejected and left; an identical one is removed from the drop folder
    (the copy in raw/ is the same bytes). `on_file(DropFile)` is called after each file.
    Raises OSError if `drop` cannot be listed, DiskFullError if raw/ is full (files already
    moved stay moved; the rest stay in the drop folder).
    """
    now_s = time.time() if now_s is None else now_s
    found, results = scan_drop(drop, suffixes)
    for src in found:
        rel = src.relative_to(drop)
        dst = raw_dest / rel
        item = DropFile(str(src), WAITING)
        try:
            why = readiness(src, now_s, min_age_s, footer_grace_s)
            if why:
                item.reason = why
            else:
                before = src.stat()
                item.size_bytes = before.st_size
                item.sha256 = file_sha256(src)
                after = src.stat()
                if (after.st_size, after.st_mtime_ns) != (before.st_size, before.st_mtime_ns):
                    item.reason = "changed while being read: still being written"
                elif dst.exists():
                    if dst.is_file() and file_sha256(dst) == item.sha256:
                        src.unlink()
                        item.action, item.raw_path = DUPLICATE, str(dst)
                        item.reason = f"identical to {dst} already in raw/; drop copy removed"
                    else:
                        item.action = REJECTED
                        item.reason = (f"{dst} already exists with different content; "
                                       f"rename the file in the drop folder")
                else:
                    move_into(src, dst, item.sha256)
                    item.action, item.raw_path = TAKEN_IN, str(dst)
        except DiskFullError:
            raise
        except OSError as exc:
            if exc.errno in (errno.ENOSPC, errno.EDQUOT):
                raise DiskFullError(exc.errno, f"no space left moving {src} into {dst.parent}",
                                    str(dst.parent)) from None
            item.action = UNREADABLE
            item.reason = f"cannot read or move: {exc.strerror or exc}"
        results.append(item)
        if on_file is not None:
            on_file(item)
    return results
