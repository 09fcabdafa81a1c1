"""Which rig-log format a file holds, from its first bytes, and one entry point to read it."""
from __future__ import annotations

import os
from pathlib import Path

from pipeline.errors import InputFileError
from pipeline.formats.logrun import LogRun
from pipeline.formats.mcap_read import MAGIC, McapLimits, read_mcap
from pipeline.formats.plc_csv import read_plc_csv

LOG_SUFFIXES = (".mcap", ".csv")


def sniff(head: bytes) -> str | None:
    """Return 'mcap' or 'plc-csv' for the first bytes of a file, None if neither.

    MCAP is recognized by its magic; a PLC export by being UTF-8 text whose first line that
    is not a ``#`` metadata line or blank contains a ``Time [`` column.
    """
    if head.startswith(MAGIC):
        return "mcap"
    if head.startswith(b"\xef\xbb\xbf"):
        head = head[3:]
    if b"\x00" in head:
        return None
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(head) - 4:  # not just a multi-byte character cut by the probe
            return None
        text = head[:exc.start].decode("utf-8")
    for line in text.splitlines():
        if line.startswith("#") or not line.strip():
            continue
        return "plc-csv" if "time [" in line.lower() else None
    return None


def read_log(path: str | Path, *, threads: int = 2,
             mcap_limits: McapLimits | None = None) -> LogRun:
    """Open `path` read-only, sniff its format and read it into a `LogRun`.

    Raises InputFileError for a directory, an unreadable or empty file, an unknown format, or
    whatever the format's reader rejects.
    """
    path = Path(path)
    shown = str(path)
    if path.is_dir():
        raise InputFileError(shown, "is a directory, not a log file")
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise InputFileError(shown, f"cannot be opened ({exc.strerror})") from None
    with fh:
        try:
            size = os.fstat(fh.fileno()).st_size
            head = fh.read(4096)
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
