"""Progress for a person watching: a tqdm bar per step on a terminal, plain lines otherwise.

Nothing here decides anything; the job calls `step(name, total)` and `advance(text)`.
"""
from __future__ import annotations

import shutil
import sys
import time
from typing import TextIO

from pipeline.formats.safetext import printable

__all__ = ["Progress", "printable"]


class Progress:
    """Progress reporter. `bars=None` chooses bars when `stream` is a terminal."""

    def __init__(self, stream: TextIO | None = None, *, bars: bool | None = None):
        self.stream = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", lambda: False)
        self.bars = bool(isatty()) if bars is None else bars
        self._bar = None
        self._name = ""
        self._total = 0
        self._done = 0
        self._t0 = time.monotonic()

    def log(self, text: str) -> None:
        """One plain line (on a terminal printed above the bar)."""
        line = f"aircap nightly: {printable(text)}"
        if self._bar is not None:
            self._bar.write(line, file=self.stream)
        else:
            print(line, file=self.stream, flush=True)

    def step(self, name: str, total: int | None) -> None:
        """Start step `name` with `total` items (None: unknown)."""
        self.close()
        self._name, self._total, self._done = name, total or 0, 0
        self._t0 = time.monotonic()
        if self.bars:
            from tqdm import tqdm

            tqdm.monitor_interval = 0          # no monitor thread (the job forks workers)
            cols = shutil.get_terminal_size((100, 20)).columns   # 0-width ptys: fallback
            self._bar = tqdm(total=total, desc=name, unit="item", file=self.stream,
                             ncols=max(cols, 60), leave=True)
        else:
            self.log(f"{name}: start ({total if total is not None else '?'} item(s))")

    def advance(self, text: str = "", n: int = 1) -> None:
        """Count `n` more items of the current step; `text` says which."""
        self._done += n
        if self._bar is not None:
            if text:
                self._bar.set_postfix_str(printable(text)[-60:], refresh=False)
            self._bar.update(n)
        else:
            total = self._total if self._total else "?"
            self.log(f"{self._name}: {self._done}/{total} {text}".rstrip())

    def close(self) -> None:
        """End the current step (a summary line when not on a terminal)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self._name:
            self.log(f"{self._name}: done, {self._done} item(s) in "
                     f"{time.monotonic() - self._t0:.1f} s")
        self._name = ""
