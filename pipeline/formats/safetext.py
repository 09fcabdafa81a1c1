"""Text printed to a console or a log: control characters escaped, one line per line.

File names reach the logs (intake, ingest, dvc's output) and may hold ESC or newlines; printed
raw they would move the terminal's cursor or forge lines of the journal (issue 24).
"""
from __future__ import annotations

import re

#: C0 controls (newline, ESC, ...), DEL, C1 controls, and the lone surrogates that stand for
#: undecodable bytes of a file name (os.fsdecode): never printed raw, so a file name cannot
#: forge a log line or move the terminal's cursor
_UNPRINTABLE = re.compile("[\x00-\x1f\x7f-\x9f\ud800-\udfff\u2028\u2029]")


def _escape(m: re.Match) -> str:
    c = m.group()
    if 0xDC80 <= ord(c) <= 0xDCFF:          # a byte that was not UTF-8 (surrogateescape)
        return f"\\x{ord(c) - 0xDC00:02x}"
    return f"\\x{ord(c):02x}" if ord(c) < 0x100 else f"\\u{ord(c):04x}"


def printable(text: str) -> str:
    """`text` with control characters and undecodable bytes written as \\xNN / \\uNNNN
    (one line, nothing a terminal interprets). Everything else, CJK included, is kept."""
    return _UNPRINTABLE.sub(_escape, str(text))
