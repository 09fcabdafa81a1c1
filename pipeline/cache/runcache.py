"""Per-run result cache by content hash, for the stages after ingest (`aircap kinematics
--cache`, `aircap fit --cache`; see docs/nightly.md).

    cache = RunCache(root, fingerprint(params_obj, [Path(pipeline/analysis/velocity.py), ...]))
    key = cache.key(run_parquet_path)            # sha256 of the run file (+ fingerprint)
    hit = cache.get_json(key, "summary")         # None on a miss
    if hit is None:
        result = compute(...)
        cache.put_file(key, "velocity.parquet", velocity_bytes)
        cache.put_json(key, "summary", row)      # JSON last: it marks the entry complete
    else:
        cache.link_file(key, "velocity.parquet", out_dir / "velocity" / f"{run_id}.parquet")

Layout: root/<key[:2]>/<key>.<name>; every file is written atomically, and an entry is used
only when its JSON part exists, so a kill -9 half-way through writing an entry is a miss.
Using an entry refreshes the modification time of its JSON part (`touch`): `prune_cache`
removes the entries of a cache folder not used for a given time (the nightly job does, see
`nightly.cache_max_age_days`).
The cache folder must survive `dvc repro`: `persist: true, cache: false` in dvc.yaml, as
processed/cache/ingest. Nothing here reads params.yaml.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any, Iterable

from pipeline.cache.cachedir import touch
from pipeline.formats.atomic import (atomic_write_bytes, atomic_write_text, file_sha256,
                                     place_file)


def fingerprint(params: Any, code_files: Iterable[Path]) -> str:
    """16 hex digits over a frozen params dataclass (or JSON-able value) and source files.

    Any change of a parameter value or of the code that computes a result changes it, so
    old entries are no longer found (they stay until the folder is cleaned).
    """
    h = hashlib.sha256()
    value = dataclasses.asdict(params) if dataclasses.is_dataclass(params) else params
    h.update(json.dumps(value, sort_keys=True, default=str).encode())
    for f in sorted(Path(p) for p in code_files):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


class RunCache:
    """Results of one stage keyed by (run file content, stage fingerprint)."""

    def __init__(self, root: str | Path, fingerprint: str):
        self.root = Path(root)
        self.fingerprint = fingerprint

    def key(self, run_file: str | Path) -> str:
        """sha256 of the run file's bytes + '-' + fingerprint. Raises OSError."""
        return f"{file_sha256(run_file)}-{self.fingerprint}"

    def _path(self, key: str, name: str) -> Path:
        return self.root / key[:2] / f"{key}.{name}"

    def get_json(self, key: str, name: str = "result") -> Any | None:
        """The JSON part `name` of an entry, or None if the entry is missing or damaged."""
        path = self._path(key, name + ".json")
        try:
            value = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        touch(path)
        return value

    def put_json(self, key: str, value: Any, name: str = "result") -> None:
        """Store the JSON part (write it after the entry's files: it marks it complete)."""
        atomic_write_text(self._path(key, name + ".json"),
                          json.dumps(value, sort_keys=True, default=str))

    def put_file(self, key: str, name: str, data: bytes) -> Path:
        path = self._path(key, name)
        atomic_write_bytes(path, data)
        return path

    def place(self, key: str, name: str, src: str | Path) -> Path:
        """Store the file `src` as part `name` (hard link, else copy; atomic)."""
        path = self._path(key, name)
        place_file(src, path)
        return path

    def file(self, key: str, name: str) -> Path | None:
        path = self._path(key, name)
        return path if path.is_file() else None

    def link_file(self, key: str, name: str, dst: str | Path) -> bool:
        """Place the cached file at `dst` atomically (hard link, else copy). False on a miss."""
        src = self.file(key, name)
        if src is None:
            return False
        place_file(src, dst)
        return True


class DiskMemo:
    """A pipeline.cache.memo.Memo that keeps results on disk, keyed by content.

        memo = DiskMemo(root, fingerprint({}, code_files))
        validation_report(..., memo=memo)
        memo.hits, memo.misses                      # per result name

    A result is stored as a pickle under root/<name>/<key[:2]>/<key>.pkl (written atomically:
    an interrupted write leaves no entry). A damaged or unreadable entry is recomputed and
    rewritten, never trusted. The key covers the fingerprint (parameters and code), the
    result's name and its key parts (pipeline.cache.memo.content_key). Only this program writes the
    folder; it is not meant to be shared with untrusted users (pickle).

    `code` gives a result name a fingerprint of its own instead of `fingerprint`: that of
    exactly the code computing it (pipeline.cache.codeprint), so that the result survives a
    change of any other code (validate's calibration: `code={"calibrate": ...}`). `roots`
    gives a result name a folder of its own instead of `root`: one that several stages share
    (the knee curves of fit, validate and trends: pipeline.cache.curves).
    """

    def __init__(self, root: str | Path, fingerprint: str, code: dict[str, str] | None = None,
                 roots: dict[str, str | Path] | None = None):
        self.root = Path(root)
        self.fingerprint = fingerprint
        self.code = dict(code or {})
        self.roots = {k: Path(v) for k, v in (roots or {}).items()}
        self.hits: dict[str, int] = {}
        self.misses: dict[str, int] = {}

    def _entry(self, name: str, key: tuple) -> Path:
        from pipeline.cache.memo import content_key

        digest = content_key(self.code.get(name, self.fingerprint), name, key)
        return self.roots.get(name, self.root) / name / digest[:2] / f"{digest}.pkl"

    def __call__(self, name: str, key: tuple, compute):
        import pickle

        path = self._entry(name, key)
        try:
            with open(path, "rb") as fh:
                value = pickle.load(fh)
        except Exception:   # missing, or damaged (kill -9 cannot leave one, a disk error can)
            pass
        else:
            touch(path)
            self.hits[name] = self.hits.get(name, 0) + 1
            return value
        value = compute()
        atomic_write_bytes(path, pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL))
        self.misses[name] = self.misses.get(name, 0) + 1
        return value

    def worker_copy(self) -> "DiskMemo":
        """The same cache with counts of its own (for one piece of work, maybe in another
        process; the caller adds the counts up)."""
        return DiskMemo(self.root, self.fingerprint, self.code, self.roots)

    def counts(self) -> str:
        """'N hits, M misses (name hits/total, ...)' for a log line."""
        names = sorted(set(self.hits) | set(self.misses))
        h, m = sum(self.hits.values()), sum(self.misses.values())
        per = ", ".join(f"{n} {self.hits.get(n, 0)}/{self.hits.get(n, 0) + self.misses.get(n, 0)}"
                        for n in names)
        return f"{h} hit(s), {m} miss(es)" + (f" ({per})" if per else "")

