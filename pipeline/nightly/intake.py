"""Drop-folder intake: decide which logs are ready and copy them atomically into raw/.

A file in the drop folder is *ready* when it has not been modified for `min_age_minutes` and,
for MCAP, ends with a footer record and the closing magic (a logger still writing has neither
yet). An MCAP without a footer that is older than `footer_grace_hours` is taken in anyway
(a logger that crashed: ingest recovers what it can and says so). Everything else waits for
the next night, untouched.

A ready file is copied to a hidden temporary name in ``<raw_subdir>/<night>/<relative
path>``'s folder, fsynced, its sha256 checked against the drop file's, then hard-linked under
the final name (which never overwrites) and removed from the drop folder. Always a copy, never
a link to the drop file's inode: a logger that still holds the file open (its mtime looking
old) keeps writing to its own inode, not to raw/. A file that changes while it is copied
waits for the next night. At every instant the file exists complete in the drop folder, in
raw/, or in both; never half anywhere under a visible name. Both copies existing (a job
killed between link and unlink) is finished by the next night.

Only regular files are taken in: symbolic links (whose target could be anything, anywhere)
and FIFOs, sockets or devices (a FIFO blocks a reader) are rejected and left where they are;
a subfolder that cannot be listed is reported unreadable and the rest is taken in. A file
whose content is already in raw/ (under any name, per `known`) is a duplicate: the drop copy
is removed and nothing is added.
Nothing here reads params.yaml; the paths and limits are passed in.
"""
from __future__ import annotations

import contextlib
import datetime as dt
import errno
import os
import re
import shutil
import stat
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping

from pipeline.formats.atomic import cut_name, file_sha256
from pipeline.formats.mcap_read import MAGIC
from pipeline.formats.sniff import special_file_kind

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


#: folder levels below the drop folder that are searched; a log deeper than this is rejected
#: with its reason and left where it is (Python's recursive walks, dvc's hashing of raw/
#: included, stop near 1 000 levels; the rigs' loggers write one or two)
MAX_DEPTH = 32
#: an mtime further in the future than this is a wrong clock, not a file being written
CLOCK_SKEW_S = 300.0
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f]")


def name_problem(name: str) -> str:
    """'' if a drop entry's name can go into raw/ and every table, else why not.

    Any name the file system allows reaches here (os.scandir): bytes that are not UTF-8
    (os.fsdecode's surrogates) cannot be written to the UTF-8 inventory, and control
    characters (newline, ESC, ...) would break log lines and spreadsheet rows, so those two
    are rejected; every other name (CJK, spaces, quotes, a leading '-' or '=') is taken in.
    """
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        return ("its name is not valid UTF-8 (bytes "
                f"{os.fsencode(name)!r}); rename it")
    m = _CONTROL.search(name)
    if m:
        return f"its name holds the control character {m.group()!r}; rename it"
    return ""


def scan_drop(drop: Path, suffixes: tuple[str, ...]) -> tuple[list[Path], list[DropFile]]:
    """Candidate logs under `drop` (recursive, sorted) and the entries that are not.

    The second list holds the ignored entries (hidden names, other suffixes), the rejected
    ones (symbolic links, FIFOs, sockets, devices: never opened; names that are not UTF-8 or
    hold control characters; folders deeper than MAX_DEPTH) and the subfolders that cannot be
    listed (unreadable; the rest is still scanned). A loop over a stack, not recursion, so
    any depth is fine. Raises OSError if `drop` itself cannot be listed.
    """
    if not drop.is_dir():
        raise FileNotFoundError(errno.ENOENT, "drop folder does not exist", str(drop))
    found: list[Path] = []
    others: list[DropFile] = []
    low = tuple(s.lower() for s in suffixes)
    stack: list[tuple[Path, int]] = [(drop, 0)]
    while stack:
        folder, depth = stack.pop()
        subfolders = _scan(folder, depth, low, suffixes, found, others, top=depth == 0)
        stack.extend(reversed([(d, depth + 1) for d in subfolders]))
    found.sort(key=lambda q: q.relative_to(drop).parts)
    return found, others


def _scan(folder: Path, depth: int, low: tuple[str, ...], suffixes: tuple[str, ...],
          found: list[Path], others: list[DropFile], top: bool = False) -> list[Path]:
    """One folder: its files into `found` / `others`; returns its subfolders to search."""
    try:
        with os.scandir(folder) as it:
            entries = sorted(it, key=lambda e: e.name)
    except OSError as exc:
        if top:
            raise
        others.append(DropFile(str(folder), UNREADABLE,
                               f"folder cannot be listed: {exc.strerror or exc}"))
        return []
    subfolders = []
    for e in entries:
        p = Path(e.path)
        if e.name.startswith("."):
            others.append(DropFile(str(p), IGNORED, "hidden"))
            continue
        try:
            st = os.lstat(p)
        except OSError as exc:
            others.append(DropFile(str(p), UNREADABLE, f"cannot read: {exc.strerror or exc}"))
            continue
        bad_name = name_problem(e.name)
        if stat.S_ISLNK(st.st_mode):
            others.append(DropFile(str(p), REJECTED, "is a symbolic link: not followed; put "
                                                     "the file itself in the drop folder"))
        elif stat.S_ISDIR(st.st_mode):
            if bad_name:
                others.append(DropFile(str(p), REJECTED, f"folder left there: {bad_name}"))
            elif depth + 1 > MAX_DEPTH:
                others.append(DropFile(str(p), REJECTED,
                                       f"folder more than {MAX_DEPTH} levels below the drop "
                                       "folder: not searched, left there; move its logs up"))
            else:
                subfolders.append(p)
        elif not e.name.lower().endswith(low):
            others.append(DropFile(str(p), IGNORED, f"not one of {', '.join(suffixes)}"))
        elif not stat.S_ISREG(st.st_mode):
            others.append(DropFile(str(p), REJECTED, f"is not a regular file "
                                                     f"({special_file_kind(st.st_mode)}): left there"))
        elif bad_name:
            others.append(DropFile(str(p), REJECTED, f"left there: {bad_name}"))
        else:
            found.append(p)
    return subfolders


def _span(seconds: float) -> str:
    return f"{seconds / 86400:.1f} days" if seconds >= 86400 else f"{seconds:.0f} s"


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class ChangedWhileCopied(Exception):
    """The drop file's bytes changed while being copied (a logger still writing)."""


def _copy_verified(src: Path, tmp: Path, sha: str) -> None:
    """Copy src to tmp, fsync, and check the copy's sha256. Removes tmp on any failure.

    Raises ChangedWhileCopied if the copy's sha256 is not `sha` (src changed meanwhile),
    DiskFullError on ENOSPC / EDQUOT, OSError otherwise.
    """
    try:
        with open(src, "rb") as fin, open(tmp, "xb") as fout:
            shutil.copyfileobj(fin, fout, 1 << 20)
            shutil.copymode(src, tmp)
            fout.flush()
            os.fsync(fout.fileno())
        if file_sha256(tmp) != sha:
            raise ChangedWhileCopied(str(src))
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise DiskFullError(exc.errno, f"no space left copying {src} into {tmp.parent}",
                                str(tmp.parent)) from None
        raise


def _tmp_name(dst: Path) -> Path:
    # the final name cut short, by bytes: the temporary name must fit where the final one fits
    return dst.parent / f"{TMP_PREFIX}{os.getpid()}-{cut_name(dst.name, 100)}{TMP_SUFFIX}"


def move_into(src: Path, dst: Path, sha: str) -> None:
    """Copy `src` to `dst` (a new inode), then remove `src`; never overwriting, never a
    partial `dst`.

    Raises FileExistsError if `dst` exists, ChangedWhileCopied if src changed while copied
    (src untouched), DiskFullError on ENOSPC (src untouched), OSError.
    """
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_name(dst)
    _copy_verified(src, tmp, sha)
    try:
        os.link(tmp, dst)                      # atomic, no clobber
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
            known: dict[str, str] | None = None, on_file=None) -> list[DropFile]:
    """Copy every ready log from `drop` into `raw_dest` (keeping its path below `drop`) and
    remove it from `drop`.

    Returns one DropFile per drop entry (ignored, rejected and unreadable ones included). A
    file that is not ready waits; an unreadable one is reported and left; a name already used
    in `raw_dest` by a different file is rejected and left; a file identical to one already
    in raw/ (the same name in `raw_dest`, or a sha256 in `known`: sha256 -> where it is, or
    a file taken in earlier tonight) is removed from the drop folder as a duplicate.
    `on_file(DropFile)` is called after each file. Raises OSError if `drop` cannot be
    listed, DiskFullError if raw/ is full (files already moved stay moved; the rest stay in
    the drop folder).
    """
    now_s = time.time() if now_s is None else now_s
    known = dict(known or {})
    found, results = scan_drop(drop, suffixes)
    for src in found:
        item = _take_one(src, raw_dest / src.relative_to(drop), now_s=now_s,
                         min_age_s=min_age_s, footer_grace_s=footer_grace_s, known=known)
        results.append(item)
        if on_file is not None:
            on_file(item)
    return results


def _take_one(src: Path, dst: Path, *, now_s: float, min_age_s: float,
              footer_grace_s: float, known: dict[str, str]) -> DropFile:
    """The DropFile of drop file `src`, moved to `dst` if it is ready and new (take_in).
    Adds what it takes in to `known`; raises DiskFullError if raw/ is full."""
    item = DropFile(str(src), WAITING)
    try:
        ahead_s = src.stat().st_mtime - now_s
        why = readiness(src, now_s, min_age_s, footer_grace_s)
        if ahead_s > CLOCK_SKEW_S:
            item.action = REJECTED
            stamp = dt.datetime.fromtimestamp(src.stat().st_mtime, dt.timezone.utc)
            item.reason = (f"modified {_span(ahead_s)} in the future "
                           f"({stamp:%Y-%m-%d %H:%M} UTC): the clock of whatever wrote it is wrong, so its "
                           "age cannot tell whether it is still written; left there "
                           "(`touch` it once it is complete)")
        elif why:
            item.reason = why
        else:
            _take_ready(item, src, dst, known)
    except DiskFullError:
        raise
    except ChangedWhileCopied:
        item.reason = "changed while being copied: still being written"
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise DiskFullError(exc.errno, f"no space left moving {src} into {dst.parent}",
                                str(dst.parent)) from None
        if exc.errno == errno.ENAMETOOLONG:   # the drop file is fine; raw/ cannot hold it
            item.action = REJECTED
            item.reason = (f"its path in raw/ ({len(os.fsencode(str(dst)))} bytes) is too "
                           "long for the file system; left there: move it up or rename it")
        else:
            item.action = UNREADABLE
            item.reason = f"cannot read or move: {exc.strerror or exc}"
    return item


def _take_ready(item: DropFile, src: Path, dst: Path, known: dict[str, str]) -> None:
    """A ready file: hashed; then a duplicate (removed from the drop folder), a name clash
    (rejected, left) or new (moved into raw/, its hash added to `known`)."""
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
    elif item.sha256 in known:
        src.unlink()
        item.action, item.raw_path = DUPLICATE, known[item.sha256]
        item.reason = (f"same content as {known[item.sha256]}, already ingested; "
                       "drop copy removed")
    else:
        move_into(src, dst, item.sha256)
        item.action, item.raw_path = TAKEN_IN, str(dst)
        known[item.sha256] = str(dst)


def known_content(project: Path, ledger: Mapping[str, Any], inventory: Path
                  ) -> dict[str, str]:
    """sha256 -> file (relative to the project) of every log already in raw/, as the last
    ingest listed it in `inventory` (only files still there with that size), and of the
    ledger's entries: a drop file with one of these contents is a duplicate, not a new file."""
    import pandas as pd

    from pipeline.formats import csvcells

    known: dict[str, str] = {}
    for sha, entry in ledger.items():
        f = str(entry.get("file", "")) if isinstance(entry, dict) else ""
        if f and (project / f).is_file():
            known[sha] = f
    try:
        inv = csvcells.read_csv(inventory, dtype=str, keep_default_na=False,
                                usecols=["file", "sha256", "size_bytes"])
    except (OSError, ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
        return known
    for f, sha, size in zip(inv["file"], inv["sha256"], inv["size_bytes"]):
        path = project / f
        try:
            if sha and path.is_file() and str(path.stat().st_size) == size:
                known.setdefault(sha, f)
        except OSError:
            continue
    return known
