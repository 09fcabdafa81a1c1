"""One night: lock, intake, ingest-cache warm-up, `dvc repro`, trends, summary.

`run_night(...)` is what `aircap nightly` calls. Order, and why it is safe to kill anywhere:

 1. take the lock (a second job stops here, status 2, having touched nothing);
 2. stop leftovers of a killed job's dvc, remove its temporary copies in raw/; check
    dvc.lock (rewritten in place by dvc, so a kill can cut it) and the history files, and
    restore what is broken (pipeline.nightly.guard), saying so in nightly.json;
 3. intake: ready drop files are moved (atomically, never overwriting) into
    raw/nightly/<night>/;
 4. warm-up: the new files are read in parallel worker processes into the ingest stage's
    content-hash cache (the same entries `aircap ingest` would write), so the DVC ingest
    stage finds them ready; a failure here only costs time;
 5. `dvc repro` (the same pipeline as a manual run; each stage writes atomically);
 6. trends and the summary from processed/, written atomically; the ledger last.
Any unexpected exception ends the job with status 2, one line and the traceback in
processed/history/logs (never Python's status 1, which means "some files rejected").
A job killed before 6 leaves the ledger unchanged, so the next job reports the same runs as
new and produces what an uninterrupted job would have.
"""
from __future__ import annotations

import contextlib
import json
import datetime as dt
import errno
import os
import re
import shutil
import signal
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from pipeline.cache.cachedir import Pruned, prune_cache
from pipeline.errors import AircapError, ParamsError
from pipeline.formats import csvcells
from pipeline.formats.atomic import atomic_open, atomic_write_text
from pipeline.nightly import guard
from pipeline.nightly import intake as ik
from pipeline.nightly.dvcrun import run_dvc_repro, stage_names
from pipeline.nightly.lock import JobLock, LockHeldError
from pipeline.nightly.params import NightlyParams, nightly_params
from pipeline.nightly.progress import Progress, printable
from pipeline.nightly.summary import (SCHEMA, read_json, update_ledger, update_nights,
                                      write_json)
from pipeline.nightly.trends import trend_table
from pipeline.schema import NOT_MEASURED_SOURCES

EXIT_OK, EXIT_PARTIAL, EXIT_FAILED = 0, 1, 2
PREWARM_PREFIX = ".nightly-prewarm-"
_NIGHT = re.compile(r"^\d{4}-\d{2}-\d{2}$")


class JobInterrupted(KeyboardInterrupt):
    """SIGTERM (or SIGINT) arrived; raised in the main thread so cleanup runs."""


@dataclass
class NightResult:
    """The outcome of one job: exit status, a one-line message and the summary dict
    (None when the job stopped before touching anything, e.g. the lock was held)."""

    exit_status: int
    message: str
    summary: dict | None = None
    paths: dict[str, str] = field(default_factory=dict)


def night_label(now: dt.datetime, rollover_hour: int) -> str:
    """YYYY-MM-DD of the night a job started at `now` (local) belongs to: before
    `rollover_hour` it is the previous day's night."""
    day = now.date() - (dt.timedelta(days=1) if now.hour < rollover_hour else dt.timedelta())
    return day.isoformat()


# --------------------------------------------------------------------------- warm-up

def _prewarm_one(path: str, ingest_block: dict, cache_dir: str, work_root: str) -> tuple:
    """Worker: ingest one file into the content-hash cache. Returns (path, status, reason)."""
    from pipeline.ingest import IngestParams, ingest_paths
    from pipeline.params import build

    params = build(IngestParams, ingest_block, "ingest")
    with tempfile.TemporaryDirectory(prefix=PREWARM_PREFIX, dir=work_root) as out:
        summary = ingest_paths([path], out, params, cache_dir=cache_dir, claim_run_ids=False)
        row = summary.inventory.iloc[0]
        return path, str(row["status"]), str(row["reason"])


def prewarm(paths: list[str], ingest_block: dict, cache_dir: Path, workers: int,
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
        futures = [pool.submit(_prewarm_one, p, ingest_block, str(cache_dir), str(work_root))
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


# --------------------------------------------------------------------------- tables

def _read_csv(path: Path) -> pd.DataFrame | None:
    """A table the pipeline wrote, or None if that stage has not produced it."""
    try:
        return csvcells.read_csv(path, keep_default_na=True)
    except FileNotFoundError:
        return None
    except (pd.errors.EmptyDataError, pd.errors.ParserError) as exc:
        raise AircapError(f"{path}: not a readable table ({exc})") from None


def run_nights(inventory: pd.DataFrame, raw_subdir: str) -> pd.DataFrame:
    """RUN_INFO table of pipeline.nightly.trends: night of every run of the inventory.

    Night: the <night> folder of `raw_subdir/<night>/...`; else the date of the run's
    started_at metadata; else "unknown". Depends on the inventory only, so the trends of a
    nightly job and of a manual `dvc repro` (the `--trends-only` stage) are the same.
    """
    prefix = raw_subdir.rstrip("/") + "/"
    nights = []
    for rec in inventory.to_dict("records"):
        file = str(rec.get("file", "")).replace(os.sep, "/")
        night = ""
        if prefix in file or file.startswith(prefix):
            part = file.split(prefix, 1)[1].split("/", 1)[0]
            night = part if _NIGHT.match(part) else ""
        if not night:
            started = str(rec.get("meta_started_at", "") or "")
            night = started[:10] if _NIGHT.match(started[:10]) else "unknown"
        nights.append(night)
    inv = inventory.assign(night=nights)
    p_s = pd.to_numeric(inv.get("meta_supply_gauge_pa", pd.Series(dtype=float)),
                        errors="coerce")
    rig = inv.get("meta_rig_id", pd.Series([""] * len(inv), index=inv.index))
    return pd.DataFrame({
        "run_id": inv["run_id"].fillna("").astype(str), "night": inv["night"],
        "source": inv["source"].fillna("").astype(str),
        "rig_id": rig.fillna("").astype(str),
        "experiment": inv["experiment"].fillna("").astype(str),
        "exhaust": inv["exhaust"].fillna("").astype(str),
        "p_s_gauge_pa": p_s.astype(float)})


def _headline(knee: pd.DataFrame | None, trends: pd.DataFrame, runs_k: pd.DataFrame | None
              ) -> dict:
    head: dict[str, Any] = {"knee": [], "latest": [], "peak_speeds": []}
    if knee is not None and not knee.empty:
        cols = [c for c in ("source", "rig_id", "p_s_gauge_pa", "knee_gauge_pa", "knee_lo_gauge_pa",
                            "knee_hi_gauge_pa", "c_re", "c_re_lo", "c_re_hi", "status",
                            "n_used") if c in knee.columns]
        head["knee"] = knee[cols].to_dict("records")
    if not trends.empty:
        last = trends.sort_values("night").groupby(
            ["source", "rig_id", "quantity", "condition"], sort=True).tail(1)
        head["latest"] = last[["source", "rig_id", "night", "quantity", "condition", "value",
                               "unit", "baseline", "drift_rel", "alarm"]].to_dict("records")
    if runs_k is not None and not runs_k.empty and "peak_v_extend_m_s" in runs_k.columns:
        ok = runs_k[runs_k["status"] == "ok"]
        head["peak_speeds"] = ok[["run_id", "source", "peak_v_extend_m_s",
                                  "peak_v_retract_m_s"]].to_dict("records")
    return head


# --------------------------------------------------------------------------- the job

def run_night(project: str | Path, drop: str | Path, params: dict, *,
              night: str | None = None, now: dt.datetime | None = None,
              progress: Progress | None = None, run_dvc: bool = True,
              dvc_args: tuple[str, ...] = ()) -> NightResult:
    """Run one nightly job in `project` taking logs from `drop`. See the module docstring.

    params: the whole params.yaml mapping (blocks `nightly`, and `ingest` for the warm-up).
    Never raises for bad input files; returns NightResult with exit status 0 (all good),
    1 (some files rejected, recovered or waiting on an unreadable name) or 2 (could not run:
    bad parameters, lock held, drop folder missing, disk full, dvc repro failed). Raises
    JobInterrupted / KeyboardInterrupt on SIGTERM / Ctrl-C after stopping the child.
    """
    project, drop = Path(project).resolve(), Path(drop)
    progress = progress or Progress()
    try:
        np_ = nightly_params(params)
    except ParamsError as exc:
        return NightResult(EXIT_FAILED, f"bad parameters: {exc}")
    if night is not None and not _NIGHT.match(night):
        return NightResult(EXIT_FAILED, f"--night {night!r} is not YYYY-MM-DD")
    now = now or dt.datetime.now().astimezone()
    night = night or night_label(now, np_.night_rollover_hour)
    lock = JobLock(project / np_.lock_file)
    try:
        lock.acquire()
    except LockHeldError as exc:
        return NightResult(EXIT_FAILED, str(exc))
    old_handler = signal.getsignal(signal.SIGTERM)

    def _on_term(signum, frame):
        raise JobInterrupted(f"signal {signum}")

    signal.signal(signal.SIGTERM, _on_term)
    try:
        return _run_locked(project, drop, params, np_, night, now, progress, lock, run_dvc,
                           dvc_args)
    finally:
        signal.signal(signal.SIGTERM, old_handler)
        progress.close()
        lock.release()


def _run_locked(project: Path, drop: Path, params: dict, np_: NightlyParams, night: str,
                now: dt.datetime, progress: Progress, lock: JobLock, run_dvc: bool,
                dvc_args: tuple[str, ...]) -> NightResult:
    t0 = time.monotonic()
    history = project / np_.history_dir
    paths = {"summary": str(project / np_.summary_json), "history": str(history),
             "trends": str(history / "trends.csv")}
    summary: dict[str, Any] = {
        "schema": SCHEMA, "night": night, "started_at": now.isoformat(timespec="seconds"),
        "drop": str(drop), "project": str(project), "status": "failed", "exit_status": 2,
        "message": "", "counts": {}, "files": [], "waiting": [], "ignored": [],
        "intake_problems": [], "repaired": [], "dvc": {}, "headline": {}, "alarms": [],
        "trends_csv": str(Path(np_.history_dir) / "trends.csv"),
        "synthetic_note": ("runs with source emulated or sim are SYNTHETIC (simulator), "
                           "not measurements"),
    }

    def fail(message: str) -> NightResult:
        summary.update(status="failed", exit_status=EXIT_FAILED, message=message,
                       seconds=round(time.monotonic() - t0, 3))
        with contextlib.suppress(OSError):
            write_json(project / np_.summary_json, summary)
        return NightResult(EXIT_FAILED, message, summary, paths)

    def steps() -> NightResult:
        where = _drop_overlaps(project, drop)
        if where:
            return fail(f"the drop folder {drop} {where}: it must be outside the project "
                        f"{project} (intake would move the project's own files)")
        if lock.leftover_processes:
            progress.log(f"stopped {lock.leftover_processes} process(es) left by a killed job")
        raw_dest = project / np_.raw_subdir / night
        for p in ik.clean_partials(project / np_.raw_subdir):
            progress.log(f"removed a partial copy left by a killed job: {p}")
        clean_prewarm(project / np_.ingest_cache)
        _clean_atomic_leftovers(project, np_)
        if clear_stale_dvc_rwlock(project):
            progress.log("removed dvc's lock file left by a killed job's dvc (its processes are gone)")
        # files a killed job (or its dvc) may have left cut: checked, repaired, said so
        try:
            repaired = guard.check_dvc_lock(project, history)
            for name in ("ledger.json", "nights.json"):
                repaired += guard.check_json(history / name, project)
        except OSError as exc:
            return fail(f"cannot check or repair dvc.lock and the history: {exc}")
        for r in repaired:
            progress.log(f"repaired {r['file']}: {r['problem']}: {r['action']}")
        try:   # this job's repairs and those of killed jobs no finished night reported
            summary["repaired"] = guard.record_repairs(history, repaired, night)
        except OSError as exc:
            return fail(f"cannot record the repairs in {history}: {exc}")

        # 3. intake
        try:
            found, _ = ik.scan_drop(drop, np_.suffixes)
        except OSError as exc:
            return fail(f"cannot read the drop folder {drop}: {exc.strerror or exc}")
        progress.step("intake", len(found))
        try:
            items = ik.take_in(drop, raw_dest, suffixes=np_.suffixes,
                               known=_known_content(project, np_),
                               min_age_s=np_.min_age_minutes * 60.0,
                               footer_grace_s=np_.footer_grace_hours * 3600.0,
                               now_s=now.timestamp(),
                               on_file=lambda it: progress.advance(
                                   f"{Path(it.drop_path).name} {it.action}"))
        except ik.DiskFullError as exc:
            return fail(f"disk full: {exc.strerror}; no partial copy was left in raw/, files "
                        f"already moved are complete there, the others are still in {drop}")
        except OSError as exc:
            return fail(f"intake failed: {exc}")
        progress.close()
        by_action: dict[str, list[ik.DropFile]] = {}
        for it in items:
            by_action.setdefault(it.action, []).append(it)
        summary["waiting"] = [it.as_dict() for it in by_action.get(ik.WAITING, [])]
        summary["ignored"] = [it.as_dict() for it in by_action.get(ik.IGNORED, [])]
        summary["intake_problems"] = [it.as_dict() for it in items
                                      if it.action in (ik.REJECTED, ik.UNREADABLE, ik.DUPLICATE)]
        taken = [it for it in items if it.action == ik.TAKEN_IN]
        for it in summary["intake_problems"]:
            progress.log(f"{it['action']}: {it['drop_path']}: {it['reason']}")

        # 4. warm-up of the ingest cache, in parallel
        ledger_path = history / "ledger.json"
        try:
            ledger = read_json(ledger_path, {})
        except ValueError as exc:
            return fail(str(exc))
        if run_dvc and np_.prewarm_workers > 0 and "ingest" in params:
            fresh = [str(p) for p in _unreported_raw(project, np_, ledger)]
            if fresh:
                try:
                    prewarm(fresh, params["ingest"], project / np_.ingest_cache,
                            np_.prewarm_workers, progress)
                except OSError as exc:
                    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
                        return fail(f"disk full while reading new logs into the ingest cache: "
                                    f"{exc}; raw/ and the drop folder are unchanged")
                    progress.log(f"warm-up skipped ({exc}); dvc repro reads the files itself")
                except AircapError as exc:
                    progress.log(f"warm-up skipped ({exc}); dvc repro reads the files itself")
                finally:
                    clean_prewarm(project / np_.ingest_cache)

        # 5. the pipeline
        if run_dvc:
            special = _special_files(project / "raw")
            if special:
                return fail(f"{len(special)} entr(y/ies) under raw/ are not regular files or "
                            f"folders, and dvc would block hashing them (a FIFO waits for a "
                            f"writer forever); remove them: {', '.join(special[:5])}")
            with contextlib.suppress(OSError):   # the copy a cut dvc.lock is restored from
                guard.save_good_lock(project, history)
            names = stage_names(project)
            progress.step("dvc repro (stages)", len(names) or None)
            try:
                res = run_dvc_repro(project, args=dvc_args, timeout_s=np_.dvc_timeout_s,
                                    on_child=lock.set_child,
                                    on_stage=lambda name, ran: progress.advance(
                                        f"{name} {'running' if ran else 'unchanged'}"))
            except FileNotFoundError as exc:
                return fail(f"cannot start dvc: {exc}")
            progress.close()
            stamp = time.strftime("%H%M%S")
            log_path = history / "logs" / f"{night}-{stamp}-dvc.log"
            with contextlib.suppress(OSError):
                atomic_write_text(log_path, "\n".join(printable(line) for line in res.lines)
                                  + "\n")   # control characters of file names escaped
            summary["dvc"] = {"returncode": res.returncode, "stages_run": res.stages_run,
                              "stages_skipped": res.stages_skipped,
                              "seconds": round(res.seconds, 3),
                              "stage_seconds": res.stage_seconds, "timed_out": res.timed_out,
                              "log": str(log_path.relative_to(project))}
            if res.returncode != 0:
                disk = any("No space left" in line for line in res.lines)
                why = "disk full" if disk else ("timed out" if res.timed_out else "failed")
                tail = "\n".join(printable(line) for line in res.lines[-8:])
                return fail(f"dvc repro {why} (exit {res.returncode}); last lines:\n"
                            f"{tail}\nfull output: {log_path}")
            with contextlib.suppress(OSError):
                guard.save_good_lock(project, history)

            # The caches of the stages that ran (cache_root/<stage>): a stage that ran has just
            # used every entry the current data needs, so what it has not used for
            # cache_max_age_days only serves older data or parameters. A skipped stage read
            # nothing: its cache is left as it is, however old.
            if np_.cache_max_age_days > 0 and res.stages_run:
                pruned = Pruned()
                try:
                    for stage in res.stages_run:
                        pruned.add(prune_cache(project / np_.cache_root / stage,
                                               np_.cache_max_age_days * 86400.0, now.timestamp()))
                except OSError as exc:
                    progress.log(f"cache pruning stopped: {exc}")
                summary["cache_pruned"] = pruned.as_dict()
                if pruned.entries:
                    progress.log(f"cache: removed {pruned.entries} entr(y/ies) not used for "
                                 f"{np_.cache_max_age_days:g} days ({pruned.bytes / 2**20:.1f} MiB)")

        # 6. tables, trends, summary, ledger
        try:
            return _report(project, params, np_, night, summary, paths, items, taken, ledger,
                           ledger_path, progress, t0)
        except OSError as exc:
            if exc.errno in (errno.ENOSPC, errno.EDQUOT):
                return fail(f"disk full writing the summary: {exc}")
            raise
        except AircapError as exc:
            return fail(f"cannot summarize the pipeline's results: {exc}")

    try:
        return steps()
    except KeyboardInterrupt as exc:  # JobInterrupted (SIGTERM) or Ctrl-C: say so, then stop
        why = str(exc) or "Ctrl-C"
        summary.update(status="interrupted", exit_status=EXIT_FAILED,
                       message=f"interrupted ({why}); the next job redoes what this one did "
                               "not finish", seconds=round(time.monotonic() - t0, 3))
        with contextlib.suppress(OSError):
            write_json(project / np_.summary_json, summary)
        raise
    except Exception as exc:  # a bug, not bad input: status 2 and the traceback in a log file
        log = crash_log(history / "logs", night, exc)
        summary["crash_log"] = log
        return fail(f"internal error: {one_line(exc)} (a bug in aircap, not in the input; "
                    f"traceback: {log})")


def one_line(exc: BaseException, limit: int = 300) -> str:
    """`Type: message` of an exception on one line, control characters escaped, cut."""
    text = printable(f"{type(exc).__name__}: {exc}".replace("\n", " "))
    return text if len(text) <= limit else text[:limit] + "..."


def crash_log(folder: Path, night: str, exc: BaseException) -> str:
    """Write the traceback of `exc` to folder/<night>-<HHMMSS>-crash.log (atomically);
    return its path, or a note that it could not be written (then it goes to stderr)."""
    import sys
    import traceback

    text = "".join(traceback.format_exception(exc))
    path = folder / f"{night}-{time.strftime('%H%M%S')}-{os.getpid()}-crash.log"
    try:
        atomic_write_text(path, text)
        return str(path)
    except OSError as err:
        print(text, file=sys.stderr, end="")
        return f"(not written: {err}; printed on stderr)"


def _special_files(root: Path) -> list[str]:
    """FIFOs, sockets and devices under `root` (not following links), sorted."""
    import stat as st_

    out = []
    for folder, dirs, files in os.walk(root):
        for name in sorted(files):
            p = Path(folder) / name
            try:
                mode = os.lstat(p).st_mode
            except OSError:
                continue
            if not (st_.S_ISREG(mode) or st_.S_ISLNK(mode)):
                out.append(str(p))
        dirs.sort()
    return sorted(out)


def _drop_overlaps(project: Path, drop: Path) -> str:
    """'' if the drop folder lies outside the project, else how they overlap."""
    d = Path(os.path.realpath(drop))
    if d == project:
        return "is the project folder"
    if project in d.parents:
        return "is inside the project"
    if d in project.parents:
        return "holds the project"
    return ""


def _known_content(project: Path, np_: NightlyParams) -> dict[str, str]:
    """sha256 -> file (relative to the project) of every log already in raw/, as the last
    ingest listed it (only files still there with that size), and of the ledger's entries:
    a drop file with one of these contents is a duplicate, not a new file."""
    known: dict[str, str] = {}
    try:
        ledger = read_json(project / np_.history_dir / "ledger.json", {})
    except ValueError:
        ledger = {}
    for sha, entry in ledger.items():
        f = str(entry.get("file", "")) if isinstance(entry, dict) else ""
        if f and (project / f).is_file():
            known[sha] = f
    try:
        inv = csvcells.read_csv(project / np_.ingest_dir / "inventory.csv", dtype=str,
                          keep_default_na=False, usecols=["file", "sha256", "size_bytes"])
    except (OSError, ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
        return known
    for f, sha, size in zip(inv["file"], inv["sha256"], inv["size_bytes"]):
        path = project / f
        try:
            if sha and path.is_file() and str(path.stat().st_size) == size:
                known.setdefault(sha, f)
        except OSError:
            continue
    return known


def _pid_dead(pid: int) -> bool:
    """True if `pid` is gone or a zombie (a killed job's dvc that nobody reaps: on machines
    whose PID 1 does not reap orphans, dvc would take the zombie for a live holder)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[-1].split()[0] in ("Z", "X")


def clear_stale_dvc_rwlock(project: Path) -> bool:
    """Remove .dvc/tmp/rwlock when every process it names is dead; return whether removed.

    Called while the nightly lock is held, so no other nightly dvc runs; a live `dvc repro`
    started by hand keeps its lock (its PID is alive).
    """
    path = project / ".dvc" / "tmp" / "rwlock"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    pids = set()
    for mode in data.values():
        for holders in (mode or {}).values():
            for h in holders if isinstance(holders, list) else [holders]:
                if isinstance(h, dict) and "pid" in h:
                    pids.add(int(h["pid"]))
    if not pids or not all(_pid_dead(pid) for pid in pids):
        return False
    with contextlib.suppress(FileNotFoundError):
        path.unlink()
    return True


def _clean_atomic_leftovers(project: Path, np_: NightlyParams) -> None:
    """Remove temporary files of atomic writes this job makes, left by a kill -9."""
    history = project / np_.history_dir
    if history.is_dir():
        for p in history.rglob(".*.tmp"):
            p.unlink(missing_ok=True)
    summary = project / np_.summary_json
    if summary.parent.is_dir():
        for p in summary.parent.glob(f".{summary.name}.*.tmp"):
            p.unlink(missing_ok=True)


def _unreported_raw(project: Path, np_: NightlyParams, ledger: dict) -> list[Path]:
    """Logs under raw_subdir that no finished night has reported (by path, cheap)."""
    reported = {e.get("file", "") for e in ledger.values()}
    root = project / np_.raw_subdir
    low = tuple(s.lower() for s in np_.suffixes)
    out = []
    if root.is_dir():
        for p in sorted(root.rglob("*")):
            rel = str(p.relative_to(project))
            if (p.is_file() and not p.name.startswith(".") and p.name.lower().endswith(low)
                    and rel not in reported):
                out.append(p)
    return out


def read_tables(project: Path, np_: NightlyParams) -> dict[str, pd.DataFrame | None]:
    """The pipeline's tables the summary and trends use (None: that stage has not run).

    Raises AircapError if there is no inventory or a table cannot be parsed.
    """
    inv = _read_csv(project / np_.ingest_dir / "inventory.csv")
    if inv is None:
        raise AircapError(f"{project / np_.ingest_dir / 'inventory.csv'} does not exist: "
                          f"the pipeline produced no inventory")
    for col in ("file", "run_id", "status", "reason", "sha256", "source", "experiment",
                "exhaust"):
        if col not in inv.columns:
            inv[col] = ""
        inv[col] = inv[col].astype(object).fillna("").astype(str)  # an all-empty column reads as float
    return {"inventory": inv,
            "steps": _read_csv(project / np_.fit_dir / "steps.csv"),
            "knee": _read_csv(project / np_.fit_dir / "knee.csv"),
            "strokes": _read_csv(project / np_.kinematics_dir / "strokes.csv"),
            "runs_k": _read_csv(project / np_.kinematics_dir / "runs.csv")}


def compute_trends(tables: dict, params: dict, np_: NightlyParams) -> pd.DataFrame:
    """The trend table from `read_tables` output; knee settings from params.yaml `fit`."""
    from pipeline.analysis.knee import KneeParams
    from pipeline.params import build

    fit_block = params.get("fit") or {}
    knee_params = build(KneeParams, dict(fit_block.get("knee", {})), "fit.knee")
    if "kappa" not in fit_block:     # no silent default: C_re depends on it (issue 28)
        raise ParamsError("params.yaml fit.kappa is missing: the trends' C_re needs the heat "
                          "capacity ratio of eq. 2")
    kappa = float(fit_block["kappa"])
    info = run_nights(tables["inventory"], np_.raw_subdir)
    return trend_table(info, tables["steps"], tables["strokes"], np_, knee_params, kappa,
                       knee_params.seed)


def write_trends(path: Path, trends: pd.DataFrame) -> None:
    """Write the trend table as CSV atomically."""
    with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
        csvcells.write_csv(fh, trends)


def _report(project, params, np_, night, summary, paths, items, taken, ledger, ledger_path,
            progress, t0) -> NightResult:
    progress.step("trends and summary", 3)
    tables = read_tables(project, np_)
    inv, steps, knee, runs_k = tables["inventory"], tables["steps"], tables["knee"], \
        tables["runs_k"]
    progress.advance("tables read")
    trends = compute_trends(tables, params, np_)
    write_trends(project / np_.history_dir / "trends.csv", trends)
    progress.advance("trends.csv")

    # which inventory rows are new: content hashes no finished night has reported
    tonight = {os.path.relpath(it.raw_path, project) for it in taken}
    new = inv[((inv["sha256"] != "") & ~inv["sha256"].isin(set(ledger)))
              | inv["file"].isin(tonight)]
    fitted = set(steps.loc[steps["status"] == "ok", "run_id"]) if steps is not None else set()
    kin_ok = (set(runs_k.loc[runs_k["status"] == "ok", "run_id"]) if runs_k is not None
              else set())
    files = []
    for rec in new.to_dict("records"):
        files.append({"file": rec["file"], "run_id": rec["run_id"], "status": rec["status"],
                      "reason": rec["reason"], "source": rec["source"],
                      "synthetic": rec["source"] in NOT_MEASURED_SOURCES,
                      "experiment": rec["experiment"], "sha256": rec["sha256"],
                      "fitted": rec["run_id"] in fitted, "kinematics": rec["run_id"] in kin_ok})
    n_intake_rejected = sum(it.action in (ik.REJECTED, ik.UNREADABLE) for it in items)
    counts = {
        "taken_in": len(taken),
        "new": len(files),
        "analysed": sum(f["status"] != "rejected" for f in files),
        "recovered": sum(f["status"] == "recovered" for f in files),
        "rejected": sum(f["status"] == "rejected" for f in files) + n_intake_rejected,
        "waiting": len(summary["waiting"]),
        "duplicates": sum(it.action == ik.DUPLICATE for it in items),
        "ignored": len(summary["ignored"]),
        "runs_total": int((inv["status"] != "rejected").sum()),
        "alarms": int(trends["alarm"].sum()) if len(trends) else 0,
    }
    alarms = trends[trends["alarm"]].to_dict("records") if len(trends) else []
    unreadable = [it for it in items if it.action == ik.UNREADABLE]
    if unreadable:
        status, code = "failed", EXIT_FAILED
        message = (f"{len(unreadable)} file(s) in the drop folder could not be read and were "
                   f"left there: {', '.join(Path(u.drop_path).name for u in unreadable)}")
    elif counts["rejected"] or counts["recovered"]:
        status, code = "partial", EXIT_PARTIAL
        message = (f"{counts['rejected']} file(s) rejected, {counts['recovered']} only partly "
                   f"recovered")
    else:
        status, code, message = "ok", EXIT_OK, "all files analysed"
    if counts["waiting"]:   # said in every case: a file that waits is not analysed yet
        message += (f"; {counts['waiting']} file(s) waiting for the next night (still being "
                    "written)")
    summary.update(status=status, exit_status=code, message=message, counts=counts,
                   files=files, alarms=alarms, headline=_headline(knee, trends, runs_k),
                   finished_at=dt.datetime.now().astimezone().isoformat(timespec="seconds"),
                   seconds=round(time.monotonic() - t0, 3))
    write_json(project / np_.summary_json, summary)
    progress.advance("nightly.json")
    update_nights(project / np_.history_dir / "nights.json", night, {
        "finished_at": summary["finished_at"], "exit_status": code, "counts": counts,
        "files": [{"file": f["file"], "sha256": f["sha256"], "status": f["status"]}
                  for f in files]})
    update_ledger(ledger_path, {f["sha256"]: {"night": night, "file": f["file"],
                                              "run_id": f["run_id"]} for f in files})
    guard.mark_reported(project / np_.history_dir)
    progress.close()
    return NightResult(code, message, summary, paths)
