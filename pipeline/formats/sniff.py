"""Which rig-log format a file holds, from its first bytes, and one entry point to read it."""
from __future__ import annotations

import os
import re
import stat
from pathlib import Path

from pipeline.errors import InputFileError
from pipeline.formats.logrun import LogRun
from pipeline.formats.mcap_read import MAGIC, McapLimits, read_mcap
from pipeline.formats.plc_csv import read_plc_csv

LOG_SUFFIXES = (".mcap", ".csv")


#: bytes read to recognize a file: the metadata block of a PLC export is free text (notes)
#: and may be long; a probe without a complete non-metadata line still counts as a PLC
#: export when it starts with a metadata line (the reader then names what is wrong)
PROBE_BYTES = 1 << 16
_TIME_HEADER = re.compile(rb"(^|[;,])\s*time\s*\[", re.IGNORECASE)


def sniff(head: bytes) -> str | None:
    """Return 'mcap' or 'plc-csv' for the first bytes of a file, None if neither.

    MCAP is recognized by its magic; a PLC export by its first line that is not a ``#``
    metadata line or blank: it holds a ``Time [`` column (any case, spaces optional). Bytes
    are compared, not decoded text: a header or metadata line that is not UTF-8 (Latin-1,
    NUL) still makes a PLC export, which the reader then rejects naming the line. A probe
    of metadata lines only (a long metadata block) is a PLC export too.
    """
    if head.startswith(MAGIC):
        return "mcap"
    if head.startswith(b"\xef\xbb\xbf"):
        head = head[3:]
    lines = head.split(b"\n")
    complete = lines[:-1] if len(lines) > 1 else []
    for line in complete:
        if line.startswith(b"#") or not line.strip():
            continue
        return "plc-csv" if _TIME_HEADER.search(line) else None
    if _TIME_HEADER.search(lines[-1]) or any(line.startswith(b"#") for line in lines):
        return "plc-csv"  # the probe ends inside the metadata block (or the header row)
    return None


def read_log(path: str | Path, *, threads: int = 2,
             mcap_limits: McapLimits | None = None) -> LogRun:
    """Open `path` read-only, sniff its format and read it into a `LogRun`.

    Raises InputFileError for a directory, a FIFO, socket or device (never opened for
    reading: a FIFO would block), an unreadable or empty file, an unknown format, or
    whatever the format's reader rejects.
    """
    path = Path(path)
    shown = str(path)
    if path.is_dir():
        raise InputFileError(shown, "is a directory, not a log file")
    try:
        # O_NONBLOCK: opening a FIFO does not wait for a writer; fstat then tells it apart
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise InputFileError(shown, f"cannot be opened ({exc.strerror})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputFileError(shown, f"is not a regular file ({_kind(st.st_mode)}): not read")
        os.set_blocking(fd, True)
        fh = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    with fh:
        try:
            size = os.fstat(fh.fileno()).st_size
            head = fh.read(PROBE_BYTES)
            fh.seek(0)
        except OSError as exc:
            raise InputFileError(shown, f"cannot be read ({exc.strerror})") from None
        if size == 0:
            raise InputFileError(shown, "is empty (0 bytes)")
        kind = sniff(head)
        if kind == "mcap":
            return read_mcap(fh, shown, threads=threads, limits=mcap_limits)
        if kind == "plc-csv":
            return read_plc_csv(fh, shown, threads=threads)
        raise InputFileError(shown, "is neither MCAP (no MCAP magic) nor a PLC CSV export "
                                    "(no 'Time [unit]' header row)")


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device")):
        if test(mode):
            return name
    return "not a plain file"
