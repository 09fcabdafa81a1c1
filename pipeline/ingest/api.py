"""Ingest as a library: files and folders in, normalized runs and the inventory out.

`ingest_paths(paths, out_dir, params, cache_dir=None)` is what `aircap ingest` (and the DVC
stage, and `aircap analyze`) call. Layout of `out_dir`:

    out_dir/inventory.csv          one row per input file (pipeline.ingest.inventory)
    out_dir/runs/<run_id>.parquet  one normalized run (pipeline.formats.parquet.write_run)

Inputs are only ever opened read-only. With `cache_dir`, results are kept by content hash
(sha256 of the file + a fingerprint of the ingest parameters and of the ingest/format code), so
an unchanged file costs a stat, a small JSON read and a hard link; the cache can live outside
DVC's outputs so that it survives `dvc repro` deleting them.
"""
from __future__ import annotations

import errno
import hashlib
import json
import os
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from pipeline.cache.cachedir import touch
from pipeline.errors import InputFileError
from pipeline.formats.atomic import atomic_write_text, file_sha256, place_file
from pipeline.formats.parquet import (read_run, read_run_head, read_run_meta, read_run_span_s,
                                     write_run)
from pipeline.formats.profile import (PROFILE_FILE_NAME, SIDECAR_SUFFIX, Profile, ProfileError,
                                      folder_profile, resolve_profile, sidecar_path)
from pipeline.formats.sniff import LOG_SUFFIXES, read_log
from pipeline.ingest.checks import OK, RECOVERED, REJECTED, normalize
from pipeline.ingest.inventory import (inventory_frame, meta_fields, read_inventory,
                                       write_inventory)
from pipeline.ingest.params import IngestParams

INVENTORY_NAME = "inventory.csv"
RUNS_DIR = "runs"
RUN_IDS_NAME = "run-ids.json"   # in the cache folder: which file each run_id was analysed from
EXIT_OK, EXIT_PARTIAL = 0, 1
_CODE_DIRS = ("formats", "ingest")
# modules outside those folders whose rules decide what ingest writes (the gap rule, the schema)
_CODE_FILES = ("analysis/sampling.py", "schema.py")


@dataclass
class IngestSummary:
    """What one ingest produced. `inventory` has one row per input file."""

    out_dir: Path
    inventory: pd.DataFrame
    ignored: list[str] = field(default_factory=list)
    cache_hits: int = 0
    seconds: float = 0.0

    @property
    def counts(self) -> dict[str, int]:
        return {s: int((self.inventory["status"] == s).sum()) for s in (OK, RECOVERED, REJECTED)}

    @property
    def exit_status(self) -> int:
        """0 if every file is ok, 1 if any was rejected or only partly recovered."""
        c = self.counts
        return EXIT_OK if c[RECOVERED] == 0 and c[REJECTED] == 0 else EXIT_PARTIAL

    def run_paths(self) -> dict[str, Path]:
        """run_id -> normalized Parquet file, for the ok and recovered runs."""
        inv = self.inventory[self.inventory["status"] != REJECTED]
        return {r: self.out_dir / f for r, f in zip(inv["run_id"], inv["run_file"])}


# --------------------------------------------------------------------------- inputs

def find_inputs(paths: list[str | Path]) -> tuple[list[Path], list[str], dict[str, str]]:
    """Expand files and folders into the list of inputs, in a stable order.

    A file given by name is always an input. A folder is searched. Under a folder, files
    whose name ends in .mcap or .csv (any case) are inputs, sorted by path; hidden entries and
    other names are returned in the second list as ignored. A folder whose name ends in .mcap
    or .csv (`dir.csv/`) is searched like any other; if it holds no log at all it is an input
    too, rejected as a directory (so an empty one is listed, not lost). Symbolic links to
    folders are followed (a folder reached twice, e.g. by a link loop, is searched once).
    Any depth: a loop over a stack, not recursion. A path that does not exist is an input
    (rejected with "cannot be opened").

    Nothing is skipped silently: a folder that cannot be listed is an input too, and the
    third value maps it (as str) to the reason, so that it gets a rejected inventory row.
    """
    inputs: list[Path] = []
    ignored: list[str] = []
    problems: dict[str, str] = {}
    seen: set[tuple[int, int]] = set()
    for given in paths:
        p = Path(given)
        if not p.is_dir():
            inputs.append(p)
            continue
        found: list[Path] = []
        _walk(p, found, ignored, problems, seen)
        if not found and p.name.lower().endswith(LOG_SUFFIXES):
            found.append(p)  # an empty directory named like a log: rejected as such
        inputs.extend(sorted(found, key=lambda q: q.parts))
    return inputs, ignored, problems


def _walk(top: Path, found: list[Path], ignored: list[str], problems: dict[str, str],
          seen: set[tuple[int, int]]) -> None:
    stack = [top]
    log_named: list[Path] = []   # dir.csv/ folders: inputs themselves only if they hold no log
    start = len(found)
    while stack:
        folder = stack.pop()
        try:
            st = folder.stat()
            if (st.st_dev, st.st_ino) in seen:
                ignored.append(f"{folder}/ (a folder already searched: symbolic link loop?)")
                continue
            seen.add((st.st_dev, st.st_ino))
            with os.scandir(folder) as it:
                entries = sorted(it, key=lambda e: e.name)
        except OSError as exc:
            found.append(folder)
            problems[str(folder)] = (f"folder cannot be listed ({exc.strerror or exc}): "
                                     "the logs in it are not read")
            continue
        for e in entries:
            full = Path(e.path)
            try:
                is_dir = e.is_dir()  # follows a symbolic link
            except OSError:
                is_dir = False
            if e.name.startswith("."):
                ignored.append(f"{full}{'/' if is_dir else ''} (hidden)")
            elif is_dir:
                if e.name.lower().endswith(LOG_SUFFIXES):
                    log_named.append(full)
                stack.append(full)
            elif e.name.lower().endswith(LOG_SUFFIXES):
                found.append(full)
            elif e.name == PROFILE_FILE_NAME or e.name.endswith(SIDECAR_SUFFIX):
                ignored.append(f"{full} (read with the logs: "
                               f"{'rig profile' if e.name == PROFILE_FILE_NAME else 'sidecar metadata'})")
            else:
                ignored.append(f"{full} (not .mcap/.csv/.lvm)")
    under = {parent for f in found[start:] for parent in f.parents}
    found.extend(d for d in log_named if d not in under)


def code_fingerprint() -> str:
    """Hash of the source of pipeline/formats, pipeline/ingest and the modules they take their
    rules from (_CODE_FILES) (cache invalidation)."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    files = [f for sub in _CODE_DIRS for f in sorted((root / sub).glob("*.py"))]
    for f in files + [root / name for name in _CODE_FILES]:
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


# --------------------------------------------------------------------------- cache

class _Cache:
    """Content-addressed results: entries/<sha256>-<fingerprint>.{json,parquet}."""

    def __init__(self, root: Path | None, fingerprint: str):
        self.root = root
        self.fingerprint = fingerprint
        self.stat_index: dict[str, list] = {}
        self.dirty = False
        if root is not None:
            (root / "entries").mkdir(parents=True, exist_ok=True)
            try:
                self.stat_index = json.loads((root / "stat-index.json").read_text())
            except (OSError, ValueError):
                self.stat_index = {}

    def sha256(self, path: Path) -> str:
        """sha256 of `path`, reused from the stat index when size, mtime, inode and ctime
        match (ctime too: an in-place rewrite can keep size, mtime and inode, but every
        write and utime moves the ctime, which no user call can set back)."""
        st = path.stat()
        key = str(path.resolve())
        sig = [st.st_size, st.st_mtime_ns, st.st_ino, st.st_ctime_ns]
        hit = self.stat_index.get(key)
        if self.root is not None and hit and len(hit) == 5 and hit[:4] == sig:
            return hit[4]
        digest = file_sha256(path)
        if self.root is not None:
            self.stat_index[key] = sig + [digest]
            self.dirty = True
        return digest

    def _entry(self, sha: str) -> Path:
        return self.root / "entries" / f"{sha}-{self.fingerprint}"

    def get(self, sha: str) -> tuple[dict, Path | None] | None:
        if self.root is None:
            return None
        entry = self._entry(sha)
        try:
            row = json.loads(entry.with_suffix(".json").read_text())
        except (OSError, ValueError):
            return None
        touch(entry.with_suffix(".json"))  # last use, for pruning (nightly.cache_max_age_days)
        run = entry.with_suffix(".parquet")
        if row["status"] != REJECTED and not run.is_file():
            return None
        return row, (run if row["status"] != REJECTED else None)

    def put(self, sha: str, row: dict, meta, samples) -> Path | None:
        if self.root is None:
            return None
        entry = self._entry(sha)
        run = None
        if samples is not None:
            run = entry.with_suffix(".parquet")
            write_run(run, meta, samples)
        atomic_write_text(entry.with_suffix(".json"), json.dumps(row, sort_keys=True))
        return run

    def save(self) -> None:
        """Write the stat index, merged with what other processes (nightly warm-up workers)
        wrote meanwhile; a lost entry only costs hashing that file again."""
        if self.root is None or not self.dirty:
            return
        path = self.root / "stat-index.json"
        try:
            current = json.loads(path.read_text())
        except (OSError, ValueError):
            current = {}
        current.update(self.stat_index)
        atomic_write_text(path, json.dumps(current))


class _RunIds:
    """cache_dir/run-ids.json: {run_id: {file, path, sha256}} of the file each run_id was
    first analysed from. Kept beside the cache (outside DVC's outputs, which DVC deletes
    before the stage runs), so a run already analysed keeps its data: a later file reusing
    its run_id is rejected whatever the order of the paths (`raw/nightly/<night>/...` sorts
    by night label and name) as long as that first file is still there with its content."""

    def __init__(self, root: Path | None):
        self.path = root / RUN_IDS_NAME if root is not None else None
        self.data: dict[str, dict] = {}
        if self.path is not None:
            try:
                data = json.loads(self.path.read_text(encoding="utf-8"))
                self.data = data if isinstance(data, dict) else {}
            except (OSError, ValueError):
                self.data = {}
        self.changed = False

    def owner(self, run_id: str, cache: "_Cache") -> dict | None:
        """The entry of `run_id` if its file still exists with the recorded content."""
        entry = self.data.get(run_id)
        if not isinstance(entry, dict):
            return None
        path = Path(str(entry.get("path", "")))
        try:
            if _regular_file(path) and cache.sha256(path) == entry.get("sha256"):
                return entry
        except OSError:
            pass
        return None

    def claim(self, run_id: str, shown: str, path: Path, sha: str) -> None:
        entry = {"file": shown, "path": str(path.resolve()), "sha256": sha}
        if self.data.get(run_id) != entry:
            self.data[run_id] = entry
            self.changed = True

    def save(self) -> None:
        if self.path is None:
            return
        if self.changed or not self.path.exists():
            atomic_write_text(self.path, json.dumps(self.data, sort_keys=True, indent=0))
        else:
            touch(self.path)   # in use: kept by the cache pruning


# --------------------------------------------------------------------------- one file

def ingest_file(path: Path, params: IngestParams, *, shown: str | None = None,
                profile: Profile | None = None):
    """Read and check one file (through `profile` when given). Returns (row, meta, samples);
    meta/samples None if rejected.

    Never raises for a bad file: the problem is in row['status'] and row['reason'].
    """
    shown = shown or str(path)
    row: dict = {"file": shown, "status": REJECTED, "format": "unknown",
                 "recovered_fraction": 0.0, "n_samples": 0}
    try:
        run = read_log(path, threads=params.threads, mcap_limits=params.mcap_limits(),
                       profile=profile)
    except InputFileError as exc:
        row["reason"] = exc.problem
        return row, None, None
    except MemoryError:
        row["reason"] = "file too large to read into memory"
        return row, None, None
    row["format"] = run.format
    result = normalize(run, params, shown)
    meta = result.meta if result.meta is not None else dict(run.meta)
    f = result.findings
    row.update({
        "run_id": str(meta.get("run_id", "")),
        "status": result.status,
        "reason": "; ".join(result.reasons),
        "recovered_fraction": f["recovered_fraction"] if result.status != REJECTED else 0.0,
        "source": str(meta.get("source", "")),
        "experiment": str(meta.get("experiment", "")),
        "exhaust": str(meta.get("exhaust", "")),
        "n_samples": f["n_samples"] if result.status != REJECTED else 0,
        "t0_ns": f["t0_ns"],
        "duration_s": f.get("duration_s"),
        "sample_rate_hz": f.get("sample_rate_hz"),
        "dt_jitter_s": f.get("dt_jitter_s"),
        "n_gaps": f.get("n_gaps", 0),
        "longest_gap_s": f.get("longest_gap_s", 0.0),
        "n_dropouts": f.get("n_dropouts", 0),
        "n_duplicates_removed": f.get("n_duplicates_removed", 0),
        "notes": "; ".join(result.notes),
        **meta_fields(meta),
    })
    if result.status == REJECTED:
        return row, None, None
    run_meta = dict(meta)
    run_meta.update({"ingest_status": result.status, "ingest_format": run.format,
                     "ingest_recovered_fraction": repr(float(f["recovered_fraction"]))})
    if f["t0_ns"] is not None:
        run_meta["t0_ns"] = str(f["t0_ns"])
    return row, run_meta, result.samples


# --------------------------------------------------------------------------- many files

def _regular_file(path: Path) -> bool:
    """True for a regular file (after symbolic links); False for a FIFO, socket, device,
    folder or a missing path, which must not be opened for hashing (a FIFO blocks)."""
    try:
        return stat.S_ISREG(path.stat().st_mode)
    except OSError:
        return False


class _Profiles:
    """Which rig profile reads a file: the one given (``--profile``) for every file, else the
    nearest ``aircap-profile.yaml`` in the file's folder or above it up to the folder given
    as input. A folder profile that is not valid rejects the files under it (with the key)."""

    def __init__(self, given: Profile | None, roots: list[Path]):
        self.given = given
        self.roots = [r for r in roots if r.is_dir()]
        self.loaded: dict[Path, Profile | ProfileError] = {}

    def for_file(self, path: Path) -> Profile | None:
        if self.given is not None:
            return self.given
        root = next((r for r in sorted(self.roots, key=lambda r: -len(r.parts))
                     if path.parts[:len(r.parts)] == r.parts), None)
        found = folder_profile(path, root if root is not None else path.parent)
        if found is None:
            return None
        if found not in self.loaded:
            try:
                self.loaded[found] = resolve_profile(found)
            except ProfileError as exc:
                self.loaded[found] = exc
        result = self.loaded[found]
        if isinstance(result, ProfileError):
            raise result
        return result


def _input_key(sha: str, path: Path, profile: Profile | None) -> str:
    """The cache key of a file: its sha256, combined with the profile that reads it and its
    sidecar metadata file when there are any (both change what the file gives)."""
    side = sidecar_path(path)
    extra = profile.digest if profile is not None else ""
    if side.is_file():
        extra += file_sha256(side)
    if not extra:
        return sha
    return hashlib.sha256(f"{sha}\0{extra}".encode()).hexdigest()


def ingest_paths(paths: list[str | Path], out_dir: str | Path, params: IngestParams, *,
                 cache_dir: str | Path | None = None, claim_run_ids: bool = True,
                 profile: Profile | None = None) -> IngestSummary:
    """Ingest files and folders into `out_dir`; return the summary (see module docstring).

    `profile`: a rig profile that reads every file; without it, a file under an input folder
    is read through the nearest ``aircap-profile.yaml`` in its folder or above (if any).

    A bad file never stops the others: it gets a rejected row with the reason. With
    `cache_dir`, a run_id already analysed from another file that is still there with its
    content (cache_dir/run-ids.json) is rejected ("already analysed from FILE"), whatever the
    order; otherwise a run_id that an earlier file (in input order) already used is rejected.
    `claim_run_ids=False` (the nightly warm-up, one file into a scratch folder) reads that
    record but does not add to it. Run files in out_dir/runs that
    this ingest did not produce are removed, so the folder always matches the inventory.
    Raises OSError only if out_dir or cache_dir cannot be written.
    """
    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    runs_dir = out_dir / RUNS_DIR
    runs_dir.mkdir(parents=True, exist_ok=True)
    cache = _Cache(Path(cache_dir) if cache_dir is not None else None,
                   f"{params.fingerprint()}{code_fingerprint()}"[:24])
    run_ids = _RunIds(Path(cache_dir) if cache_dir is not None else None)
    inputs, ignored, problems = find_inputs(paths)
    profiles = _Profiles(profile, [Path(p) for p in paths])
    rows, seen, produced = [], {}, set()
    claims: dict[str, tuple[str, Path, str]] = {}
    hits = 0
    for path in inputs:
        shown = str(path)
        sha, size = "", 0
        cached = None
        if shown in problems:
            rows.append({"file": shown, "status": REJECTED, "format": "unknown",
                         "recovered_fraction": 0.0, "n_samples": 0,
                         "reason": problems[shown], "sha256": "", "size_bytes": 0})
            continue
        try:
            file_profile = profiles.for_file(path)
        except ProfileError as exc:
            rows.append({"file": shown, "status": REJECTED, "format": "unknown",
                         "recovered_fraction": 0.0, "n_samples": 0, "sha256": "",
                         "size_bytes": 0, "reason": f"its folder profile is not valid: {exc}"})
            continue
        key = ""
        if _regular_file(path):
            try:
                size = path.stat().st_size
                sha = cache.sha256(path)
                key = _input_key(sha, path, file_profile)
                cached = cache.get(key)
            except OSError:
                sha = ""  # unreadable: read_log reports it below
        if cached is not None:
            hits += 1
            row, src = dict(cached[0]), cached[1]
            row["file"] = shown
            meta = samples = None
        else:
            row, meta, samples = ingest_file(path, params, shown=shown, profile=file_profile)
            src = None
            if sha and key:
                cache_row = {k: v for k, v in row.items() if k != "file"}
                src = cache.put(key, cache_row, meta, samples)
        row["sha256"], row["size_bytes"] = sha, size
        run_id = row.get("run_id", "")
        if row["status"] != REJECTED:
            owner = run_ids.owner(run_id, cache)
            if owner is not None and owner.get("sha256") != sha:
                row.update(status=REJECTED, n_samples=0, recovered_fraction=0.0,
                           reason=f"run_id {run_id!r} already analysed from {owner['file']}; "
                                  "this file's data is not used (give it its own run_id)")
            elif run_id in seen:
                row.update(status=REJECTED, n_samples=0, recovered_fraction=0.0,
                           reason=f"run_id {run_id!r} is already used by {seen[run_id]}")
            else:
                dst = runs_dir / f"{run_id}.parquet"
                try:
                    if src is not None:
                        place_file(src, dst)
                    else:
                        write_run(dst, meta, samples)
                except OSError as exc:
                    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
                        raise  # the output cannot be written: the whole ingest cannot run
                    row.update(status=REJECTED, n_samples=0, recovered_fraction=0.0,
                               reason=f"its run file {dst.name!r} cannot be written "
                                      f"({exc.strerror or exc})")
                else:
                    seen[run_id] = shown
                    if sha:
                        claims[run_id] = (shown, path, sha)
                    row["run_file"] = f"{RUNS_DIR}/{run_id}.parquet"
                    produced.add(dst.name)
        rows.append(row)
    for stale in runs_dir.glob("*.parquet"):
        if stale.name not in produced:
            stale.unlink()
    cache.save()
    if claim_run_ids:
        for run_id, (shown, path, sha) in claims.items():
            run_ids.claim(run_id, shown, path, sha)
        run_ids.save()
    inventory = inventory_frame(rows)
    write_inventory(out_dir / INVENTORY_NAME, inventory)
    return IngestSummary(out_dir, inventory, ignored, hits, time.perf_counter() - t_start)


class StoredRun:
    """An ingested run whose samples are read from its Parquet file at each access and not
    kept, so that a list of many long runs costs only their metadata in memory."""

    def __init__(self, path: str | Path, meta: dict[str, str]):
        self.path = Path(path)
        self.meta = meta

    @property
    def samples(self) -> pd.DataFrame:
        """The validated sample table (read now). Raises InputFileError / SchemaError."""
        return read_run(self.path)[1]

    def span_s(self) -> float:
        """t_s[-1] - t_s[0] from the file's footer (the samples are not read)."""
        return read_run_span_s(self.path)

    def head(self, duration_s: float) -> pd.DataFrame:
        """The first duration_s of the samples (schema.first_seconds), reading only the
        row groups that hold them."""
        return read_run_head(self.path, duration_s)[1]


def stored_runs(out_dir: str | Path, *, statuses: tuple[str, ...] = (OK, RECOVERED)
                ) -> list[StoredRun]:
    """The runs of an ingest with the given statuses, in inventory order, as StoredRun
    (metadata read now, samples on access). Raises InputFileError if the inventory or a run
    file's metadata cannot be read."""
    out_dir = Path(out_dir)
    inventory = read_inventory(out_dir / INVENTORY_NAME)
    return [StoredRun(out_dir / row["run_file"], read_run_meta(out_dir / row["run_file"]))
            for row in inventory[inventory["status"].isin(statuses)].to_dict("records")]


def load_runs(out_dir: str | Path, *, statuses: tuple[str, ...] = (OK, RECOVERED)):
    """Yield (inventory row as dict, run metadata, sample table) for the runs of an ingest.

    Reads out_dir/inventory.csv and the run files it lists with the given statuses.
    Raises InputFileError / SchemaError if the inventory or a run file is not as written.
    """
    out_dir = Path(out_dir)
    inventory = read_inventory(out_dir / INVENTORY_NAME)
    for row in inventory[inventory["status"].isin(statuses)].to_dict("records"):
        meta, samples = read_run(out_dir / row["run_file"])
        yield row, meta, samples
