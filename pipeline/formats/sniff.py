"""Which rig-log format a file holds, from its first bytes, and one entry point to read it."""
from __future__ import annotations

import os
import re
import stat
from pathlib import Path

from pipeline.errors import InputFileError
from pipeline.formats.logrun import LogRun, p_atm_from_meta
from pipeline.formats.mcap_read import MAGIC, McapLimits, read_mcap
from pipeline.formats.plc_csv import read_plc_csv
from pipeline.formats.profile import (PROFILE_FILE_NAME, REQUIRED_FIELDS, Profile, ProfileError,
                                      merge_metadata, run_sidecar, sidecar_path)

LOG_SUFFIXES = (".mcap", ".csv", ".lvm")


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
             mcap_limits: McapLimits | None = None, profile: Profile | None = None) -> LogRun:
    """Open `path` read-only, sniff its format and read it into a `LogRun`.

    With a rig `profile` (pipeline.formats.profile) the file is read through it (a CSV
    dialect, or MCAP topics and fields) instead. Run metadata from a sidecar
    ``<log file name>.run.yaml`` beside the file fills what the log lacks (and the profile's
    ``metadata`` what both lack); a sidecar that contradicts the log is an error.

    Raises InputFileError for a directory, a FIFO, socket or device (never opened for
    reading: a FIFO would block), an unreadable or empty file, an unknown format (saying what
    a profile would have to map), a bad sidecar, or whatever the format's reader rejects.
    """
    run = _read(Path(path), threads, mcap_limits, profile)
    try:
        sidecar, _ = run_sidecar(Path(path))
    except ProfileError as exc:
        raise InputFileError(str(path), f"sidecar {exc.path}: {exc.key + ': ' if exc.key else ''}"
                                        f"{exc.problem}") from None
    if sidecar or profile is not None:
        run.meta, notes = merge_metadata(str(path), run.meta, sidecar,
                                         _profile_metadata(profile, Path(path)),
                                         sidecar_path(Path(path)).name)
        run.notes.extend(notes)
        p_atm = p_atm_from_meta(run.meta, str(path))
        if run.gauge_fields and p_atm != run.gauge_p_atm_pa:  # p_atm_pa from beside the log
            for name in run.gauge_fields:
                run.signals[name] = run.signals[name] + (p_atm - run.gauge_p_atm_pa)
            run.notes.append(f"gauge pressures ({', '.join(run.gauge_fields)}) made absolute "
                             f"with p_atm_pa={p_atm:g} from the sidecar or profile")
            run.gauge_p_atm_pa = p_atm
    return run


def _profile_metadata(profile: Profile | None, path: Path) -> dict[str, str]:
    """The profile's run metadata for one log; ``{stem}`` stands for the log's file name
    without its suffix (a run_id per file: ``run_id: "lab_{stem}"``)."""
    if profile is None:
        return {}
    return {k: v.replace("{stem}", path.stem) for k, v in profile.metadata.items()}


def _read(path: Path, threads: int, mcap_limits: McapLimits | None,
          profile: Profile | None) -> LogRun:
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
            raise InputFileError(shown, f"is not a regular file "
                                        f"({special_file_kind(st.st_mode)}): not read")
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
        if profile is not None:
            return _read_profiled(fh, shown, head, kind, profile)
        if kind == "mcap":
            return read_mcap(fh, shown, threads=threads, limits=mcap_limits)
        if kind == "plc-csv":
            return read_plc_csv(fh, shown, threads=threads)
        raise InputFileError(shown, unknown_format_message(head))


def _read_profiled(fh, shown: str, head: bytes, kind: str | None, profile: Profile) -> LogRun:
    from pipeline.formats.dialects import read_profiled_csv
    from pipeline.formats.topics import read_topics_mcap

    try:
        data = fh.read()
    except OSError as exc:
        raise InputFileError(shown, f"cannot be read ({exc.strerror})") from None
    if profile.is_mcap:
        if kind != "mcap":
            raise InputFileError(shown, f"is not MCAP (no MCAP magic), but the profile "
                                        f"{profile.path} has dialect {profile.dialect}")
        return read_topics_mcap(data, shown, profile)
    if kind == "mcap":
        raise InputFileError(shown, f"is MCAP, but the profile {profile.path} has the text "
                                    f"dialect {profile.dialect} (use dialect: ros2 or mcap)")
    return read_profiled_csv(data, shown, profile)


#: first lines of the exports of other tools -> the shipped dialect that reads them
_DIALECT_HINTS = (
    (re.compile(rb"^LabVIEW Measurement"), "labview-lvm"),
    (re.compile(rb"^Name[;\t,][^\r\n]*\r?\nFile[;\t,]"), "twincat-scope"),
    (re.compile(rb"^,(t_s|time_s|t_ms)\b|^(t_s|time_s),"), "pandas-csv"),
)


def unknown_format_message(head: bytes) -> str:
    """Why a file is neither MCAP nor a PLC export, and what a rig profile must say to read
    it: the first header row as read, the rig fields required, and the profile keys."""
    text = head[3:] if head.startswith(b"\xef\xbb\xbf") else head
    lines = text.split(b"\n")
    first = next((ln for ln in lines if ln.strip() and not ln.startswith(b"#")), b"")
    shown = first.rstrip(b"\r")[:160].decode("utf-8", "replace")
    hint = next((name for pattern, name in _DIALECT_HINTS if pattern.search(text)), None)
    dialect = f"dialect: {hint}" if hint else "dialect: csv (or a shipped dialect)"
    return ("is neither MCAP (no MCAP magic) nor a PLC CSV export (no 'Time [unit]' header "
            f"row; the first row as read: {shown!r}). Required: a time column and "
            f"{', '.join(REQUIRED_FIELDS)} (p_r_pa optional; valve may be derived). To read it, "
            f"write a rig profile ({PROFILE_FILE_NAME} in its folder, or --profile FILE) with "
            f"{dialect}; time: {{name: ..., unit: ms}}; columns: {{x_m: {{name: ..., unit: mm}}, "
            "p_a_pa: {name: ..., unit: bar, reference: gauge}, ..., valve: {name: ...} or "
            "{derive: motion}} (docs/ingest.md, 'Your own exports')")


def special_file_kind(mode: int) -> str:
    """What a path that is not a regular file is, for a skip reason ("a FIFO", ...)."""
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device")):
        if test(mode):
            return name
    return "not a plain file"
