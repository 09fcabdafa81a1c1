"""The machine summary (reports/nightly.json) and the history ledger that survives dvc repro.

History lives in `nightly.history_dir` (default processed/history: ignored by git, not a DVC
output, so `dvc repro` never deletes it):

  ledger.json   {sha256: {night, file, run_id}} of every log a finished night reported;
                keyed by content hash, so re-running a night adds nothing twice
  nights.json   {night: {finished_at, exit_status, counts, files}} one entry per night
                (a re-run of the same night replaces its entry)
  trends.csv    the trend table (pipeline.nightly.trends.TREND_COLUMNS), recomputed whole
                each night from processed/ and the night of each run
  logs/<night>-<HHMMSS>-dvc.log   the output of that night's dvc repro

Every file is written whole under a temporary name and renamed (pipeline.formats.atomic).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from pipeline.formats.atomic import atomic_write_text

SCHEMA = "aircap-nightly/1"


def read_json(path: Path, default: Any) -> Any:
    """JSON content of `path`, or `default` if it does not exist. Raises ValueError if the
    file exists but is not JSON (a damaged history is not silently replaced)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return default
    try:
        return json.loads(text)
    except ValueError as exc:
        raise ValueError(f"{path} is not valid JSON ({exc}); move it away to start afresh") \
            from None


def _clean(value: Any) -> Any:
    """JSON-safe copy: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: Path, data: Any) -> None:
    """Write `data` as indented, key-sorted JSON atomically."""
    atomic_write_text(path, json.dumps(_clean(data), indent=2, sort_keys=True) + "\n")


def update_ledger(path: Path, entries: dict[str, dict]) -> dict[str, dict]:
    """Add `entries` ({sha256: {...}}) to the ledger at `path`; existing keys are kept."""
    ledger = read_json(path, {})
    for sha, entry in entries.items():
        ledger.setdefault(sha, entry)
    write_json(path, ledger)
    return ledger


def update_nights(path: Path, night: str, entry: dict) -> None:
    """Set nights.json[night] = entry (a re-run of the same night replaces it)."""
    nights = read_json(path, {})
    nights[night] = entry
    write_json(path, dict(sorted(nights.items())))
