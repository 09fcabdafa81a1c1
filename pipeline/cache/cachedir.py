"""Cache folders of the stages: marking an entry as used, and removing the unused ones.

Every content-hash cache of aircap (`processed/cache/<stage>`: the ingest cache, the
RunCache of kinematics and fit, the DiskMemo of validate and report) keeps an entry as files
sharing a name up to the first dot, one of them a JSON or pickle part read on every hit.
`touch` refreshes that part's modification time on a hit; `prune_cache` removes what was not
used for a given time. Nothing else reads these times.
"""
from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path


#: the part of an entry whose modification time says when the entry was last used
USE_MARKERS = (".json", ".pkl")


def touch(path: Path) -> None:
    """Mark a cache entry as used now (its modification time). Never raises: a cache that
    cannot be touched is still read, it only ages sooner."""
    try:
        os.utime(path)
    except OSError:
        pass


@dataclasses.dataclass
class Pruned:
    """What prune_cache removed: entries, files, their bytes (freed on disk unless a stage
    output still links the file), and the entries kept."""
    entries: int = 0
    files: int = 0
    bytes: int = 0
    kept_entries: int = 0

    def add(self, other: "Pruned") -> None:
        for f in dataclasses.fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


def prune_cache(root: str | Path, max_age_s: float, now_s: float | None = None) -> Pruned:
    """Remove the entries under `root` not used for more than `max_age_s` seconds.

    An entry is the files of one folder that share a name up to the first dot
    (`<key>.velocity.parquet`, `<key>.summary.json`; `<sha>-<fp>.json` and `.parquet` of the
    ingest cache; `<digest>.pkl` of a DiskMemo). Its last use is the newest modification time
    of its JSON or pickle parts (refreshed on every hit), or of all its files when it has
    none (a part left by an interrupted write). Leftover temporary files of atomic writes
    (`.<name>.<random>.tmp`) older than the limit go too; the ingest cache's
    `stat-index.json` is not an entry. Files placed elsewhere by hard link (the stage
    outputs) are not touched. Raises ValueError for a negative age.
    """
    if not max_age_s >= 0:
        raise ValueError(f"max_age_s = {max_age_s!r} must be >= 0")
    root = Path(root)
    now_s = time.time() if now_s is None else now_s
    out = Pruned()
    if not root.is_dir():
        return out
    entries: dict[tuple[str, str], list[tuple[Path, os.stat_result]]] = {}
    for dirpath, _, names in os.walk(root):
        for name in names:
            if dirpath == str(root) and name == "stat-index.json":
                continue
            path = Path(dirpath) / name
            try:
                st = path.lstat()
            except OSError:
                continue
            key = name if name.startswith(".") else name.split(".", 1)[0]
            entries.setdefault((dirpath, key), []).append((path, st))
    for files in entries.values():
        markers = [st.st_mtime for path, st in files if path.suffix in USE_MARKERS]
        last_use = max(markers or [st.st_mtime for _, st in files])
        if now_s - last_use <= max_age_s:
            out.kept_entries += 1
            continue
        removed = False
        for path, st in files:
            try:
                path.unlink()
            except FileNotFoundError:
                continue
            out.files += 1
            out.bytes += st.st_size
            removed = True
        out.entries += removed
    return out
