"""Warm-up: new logs read into the ingest stage's content-hash cache before `dvc repro`.

Worker processes write exactly the entries `aircap ingest --cache` writes (same code, same
IngestParams, same fingerprint), so the DVC ingest stage finds them ready and the per-file
work runs on every core although that stage reads one file at a time. A failure here only
costs time: the stage reads the file itself. Off by default (`nightly.prewarm_workers: 0`,
docs/nightly.md "Measured").
"""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Mapping

from pipeline.nightly.progress import Progress

if TYPE_CHECKING:
    from pipeline.ingest import IngestParams

PREWARM_PREFIX = ".nightly-prewarm-"


def _prewarm_one(path: str, params: IngestParams, cache_dir: str, work_root: str) -> tuple:
    """Worker: ingest one file into the content-hash cache. Returns (path, status, reason)."""
    from pipeline.ingest import ingest_paths

    with tempfile.TemporaryDirectory(prefix=PREWARM_PREFIX, dir=work_root) as out:
        summary = ingest_paths([path], out, params, cache_dir=cache_dir, claim_run_ids=False)
        row = summary.inventory.iloc[0]
        return path, str(row["status"]), str(row["reason"])


def prewarm(paths: list[str], params: IngestParams, cache_dir: Path, workers: int,
            progress: Progress) -> dict[str, tuple[str, str]]:
    """Read `paths` into the ingest cache with `workers` processes; path -> (status, reason).

    Memory is bounded by `workers` files at a time whatever the number of files.
    """
    from concurrent.futures import ProcessPoolExecutor, as_completed
    import multiprocessing

    cache_dir.mkdir(parents=True, exist_ok=True)
    work_root = cache_dir.parent
    out: dict[str, tuple[str, str]] = {}
    progress.step("warm-up (ingest cache)", len(paths))
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = [pool.submit(_prewarm_one, p, params, str(cache_dir), str(work_root))
                   for p in paths]
        try:
            for fut in as_completed(futures):
                path, status, reason = fut.result()
                out[path] = (status, reason)
                progress.advance(f"{Path(path).name} {status}")
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise
    progress.close()
    return out


def clean_prewarm(cache_dir: Path) -> None:
    """Remove warm-up work folders left by a killed job."""
    root = cache_dir.parent
    if root.is_dir():
        for d in root.glob(f"{PREWARM_PREFIX}*"):
            shutil.rmtree(d, ignore_errors=True)


def unreported_logs(project: Path, raw_root: Path, suffixes: tuple[str, ...],
                    ledger: Mapping[str, dict]) -> list[Path]:
    """Logs under `raw_root` that no finished night has reported (by path, cheap)."""
    reported = {e.get("file", "") for e in ledger.values()}
    low = tuple(s.lower() for s in suffixes)
    out = []
    if raw_root.is_dir():
        for p in sorted(raw_root.rglob("*")):
            rel = str(p.relative_to(project))
            if (p.is_file() and not p.name.startswith(".") and p.name.lower().endswith(low)
                    and rel not in reported):
                out.append(p)
    return out
