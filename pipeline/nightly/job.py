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
import datetime as dt
import errno
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from pipeline.cache.cachedir import Pruned, prune_cache
from pipeline.cache.curves import KNEE_FOLDER, KNEE_USERS
from pipeline.errors import AircapError, ParamsError
from pipeline.formats.atomic import atomic_write_text
from pipeline.nightly import guard, outcome
from pipeline.nightly import intake as ik
from pipeline.nightly.context import NightContext, NightLabelError, night_context
from pipeline.nightly.dvcrun import DvcResult, run_dvc_repro, stage_names
from pipeline.nightly.housekeeping import (clear_stale_dvc_rwlock, drop_overlaps,
                                           remove_leftovers, special_files)
from pipeline.nightly.lock import JobLock, LockHeldError
from pipeline.nightly.outcome import EXIT_FAILED, EXIT_OK, EXIT_PARTIAL
from pipeline.nightly.progress import Progress, printable
from pipeline.nightly.results import compute_trends, night_trends, read_tables, write_trends
from pipeline.nightly.summary import read_json, update_ledger, update_nights, write_json
from pipeline.nightly.warmup import clean_prewarm, prewarm, unreported_logs

# imported from here by pipeline/stages/nightly.py, pipeline/cli.py and the tests
__all__ = ["EXIT_OK", "EXIT_PARTIAL", "EXIT_FAILED", "JobInterrupted", "NightResult",
           "run_night", "one_line", "crash_log", "clear_stale_dvc_rwlock", "compute_trends",
           "read_tables", "write_trends"]


class JobInterrupted(KeyboardInterrupt):
    """SIGTERM (or SIGINT) arrived; raised in the main thread so cleanup runs."""


class NightFailed(Exception):
    """A step cannot go on: the night ends with status 2 and this message."""


@dataclass
class NightResult:
    """The outcome of one job: exit status, a one-line message and the summary dict
    (None when the job stopped before touching anything, e.g. the lock was held)."""

    exit_status: int
    message: str
    summary: dict | None = None
    paths: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class History:
    """What finished nights left: the ledger ({sha256: {night, file, run_id}}), read once
    after the repairs of step 2."""

    ledger: Mapping[str, Any]


# --------------------------------------------------------------------------- the job

def run_night(project: str | Path, drop: str | Path, params: dict, *,
              night: str | None = None, now: dt.datetime | None = None,
              progress: Progress | None = None, run_dvc: bool = True,
              dvc_args: tuple[str, ...] = ()) -> NightResult:
    """Run one nightly job in `project` taking logs from `drop`. See the module docstring.

    params: the whole params.yaml mapping, parsed here once into the night's context
    (pipeline.nightly.context) before anything is touched.
    Never raises for bad input files; returns NightResult with exit status 0 (all good),
    1 (some files rejected, recovered or waiting on an unreadable name) or 2 (could not run:
    bad parameters, lock held, drop folder missing, disk full, dvc repro failed). Raises
    JobInterrupted / KeyboardInterrupt on SIGTERM / Ctrl-C after stopping the child.
    """
    progress = progress or Progress()
    try:
        ctx = night_context(project, drop, params, night=night, now=now, run_dvc=run_dvc,
                            dvc_args=dvc_args)
    except ParamsError as exc:
        return NightResult(EXIT_FAILED, f"bad parameters: {exc}")
    except NightLabelError as exc:
        return NightResult(EXIT_FAILED, str(exc))
    lock = JobLock(ctx.paths.project / ctx.nightly.lock_file)
    try:
        lock.acquire()
    except LockHeldError as exc:
        return NightResult(EXIT_FAILED, str(exc))
    old_handler = signal.getsignal(signal.SIGTERM)

    def _on_term(signum, frame):
        raise JobInterrupted(f"signal {signum}")

    signal.signal(signal.SIGTERM, _on_term)
    try:
        return _run_locked(ctx, lock, progress)
    finally:
        signal.signal(signal.SIGTERM, old_handler)
        progress.close()
        lock.release()


def _run_locked(ctx: NightContext, lock: JobLock, progress: Progress) -> NightResult:
    """The night under the lock; whatever happens, nightly.json says it (but on kill -9)."""
    t0 = time.monotonic()
    summary = outcome.new_summary(ctx)
    try:
        return _steps(ctx, lock, progress, summary, t0)
    except NightFailed as exc:
        return _failed(ctx, summary, t0, str(exc))
    except KeyboardInterrupt as exc:  # JobInterrupted (SIGTERM) or Ctrl-C: say so, then stop
        why = str(exc) or "Ctrl-C"
        summary.update(status="interrupted", exit_status=EXIT_FAILED,
                       message=f"interrupted ({why}); the next job redoes what this one did "
                               "not finish", seconds=round(time.monotonic() - t0, 3))
        with contextlib.suppress(OSError):
            write_json(ctx.paths.summary_json, summary)
        raise
    except Exception as exc:  # a bug, not bad input: status 2 and the traceback in a log file
        log = crash_log(ctx.paths.logs, ctx.night, exc)
        summary["crash_log"] = log
        return _failed(ctx, summary, t0, f"internal error: {one_line(exc)} (a bug in aircap, "
                                         f"not in the input; traceback: {log})")


def _failed(ctx: NightContext, summary: dict, t0: float, message: str) -> NightResult:
    """Status 2: nightly.json says why (if it can be written at all)."""
    summary.update(status="failed", exit_status=EXIT_FAILED, message=message,
                   seconds=round(time.monotonic() - t0, 3))
    with contextlib.suppress(OSError):
        write_json(ctx.paths.summary_json, summary)
    return NightResult(EXIT_FAILED, message, summary, ctx.paths.result_paths())


def _steps(ctx: NightContext, lock: JobLock, progress: Progress, summary: dict, t0: float
           ) -> NightResult:
    """Steps 2-6 of the module docstring; a step that cannot go on raises NightFailed."""
    _tidy(ctx, lock, progress, summary)                      # 2. leftovers, repairs
    history = _read_history(ctx)
    items = _intake(ctx, history, progress, summary)         # 3. intake
    _warm_up(ctx, history, progress)                         # 4. warm-up (off by default)
    if ctx.run_dvc:                                          # 5. the pipeline
        res = _dvc_repro(ctx, lock, progress, summary)
        _prune_caches(ctx, res, progress, summary)
    try:                                                     # 6. trends, summary, ledger
        return _report(ctx, history, items, progress, summary, t0)
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise NightFailed(f"disk full writing the summary: {exc}") from None
        raise
    except AircapError as exc:
        raise NightFailed(f"cannot summarize the pipeline's results: {exc}") from None


# --------------------------------------------------------------------------- the steps

def _tidy(ctx: NightContext, lock: JobLock, progress: Progress, summary: dict) -> None:
    """2. Refuse a drop folder that overlaps the project; remove what a killed job left;
    check the files a kill may have cut and repair them, saying so in the summary."""
    p = ctx.paths
    where = drop_overlaps(p.project, p.drop)
    if where:
        raise NightFailed(f"the drop folder {p.drop} {where}: it must be outside the project "
                          f"{p.project} (intake would move the project's own files)")
    if lock.leftover_processes:
        progress.log(f"stopped {lock.leftover_processes} process(es) left by a killed job")
    for line in remove_leftovers(p):
        progress.log(line)
    try:
        repaired = guard.check_dvc_lock(p.project, p.history)
        for path in (p.ledger, p.nights):
            repaired += guard.check_json(path, p.project)
    except OSError as exc:
        raise NightFailed(f"cannot check or repair dvc.lock and the history: {exc}") from None
    for r in repaired:
        progress.log(f"repaired {r['file']}: {r['problem']}: {r['action']}")
    try:   # this job's repairs and those of killed jobs no finished night reported
        summary["repaired"] = guard.record_repairs(p.history, repaired, ctx.night)
    except OSError as exc:
        raise NightFailed(f"cannot record the repairs in {p.history}: {exc}") from None


def _read_history(ctx: NightContext) -> History:
    try:
        return History(ledger=read_json(ctx.paths.ledger, {}))
    except ValueError as exc:
        raise NightFailed(str(exc)) from None


def _intake(ctx: NightContext, history: History, progress: Progress, summary: dict
            ) -> list[ik.DropFile]:
    """3. Move the ready drop files into raw/nightly/<night>/ (pipeline.nightly.intake)."""
    p, np_ = ctx.paths, ctx.nightly
    try:
        found, _ = ik.scan_drop(p.drop, np_.suffixes)
    except OSError as exc:
        raise NightFailed(f"cannot read the drop folder {p.drop}: {exc.strerror or exc}") \
            from None
    progress.step("intake", len(found))
    try:
        items = ik.take_in(p.drop, p.raw_dest, suffixes=np_.suffixes,
                           known=ik.known_content(p.project, history.ledger, p.inventory),
                           min_age_s=np_.min_age_minutes * 60.0,
                           footer_grace_s=np_.footer_grace_hours * 3600.0,
                           now_s=ctx.started.timestamp(),
                           on_file=lambda it: progress.advance(
                               f"{Path(it.drop_path).name} {it.action}"))
    except ik.DiskFullError as exc:
        raise NightFailed(f"disk full: {exc.strerror}; no partial copy was left in raw/, files "
                          f"already moved are complete there, the others are still in "
                          f"{p.drop}") from None
    except OSError as exc:
        raise NightFailed(f"intake failed: {exc}") from None
    progress.close()
    summary.update(outcome.intake_entries(items))
    for it in summary["intake_problems"]:
        progress.log(f"{it['action']}: {it['drop_path']}: {it['reason']}")
    return items


def _warm_up(ctx: NightContext, history: History, progress: Progress) -> None:
    """4. Read the logs no night reported into the ingest cache (pipeline.nightly.warmup);
    only when dvc runs and nightly.prewarm_workers > 0 (then the context holds `ingest`)."""
    p, np_, ingest = ctx.paths, ctx.nightly, ctx.params.ingest
    if not ctx.run_dvc or ingest is None:
        return
    fresh = [str(f) for f in unreported_logs(p.project, p.raw_root, np_.suffixes,
                                             history.ledger)]
    if not fresh:
        return
    try:
        prewarm(fresh, ingest, p.ingest_cache, np_.prewarm_workers, progress)
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise NightFailed(f"disk full while reading new logs into the ingest cache: "
                              f"{exc}; raw/ and the drop folder are unchanged") from None
        progress.log(f"warm-up skipped ({exc}); dvc repro reads the files itself")
    except AircapError as exc:
        progress.log(f"warm-up skipped ({exc}); dvc repro reads the files itself")
    finally:
        clean_prewarm(p.ingest_cache)


def _dvc_repro(ctx: NightContext, lock: JobLock, progress: Progress, summary: dict
               ) -> DvcResult:
    """5. `dvc repro` (pipeline.nightly.dvcrun), its output kept in the history's logs; a
    whole dvc.lock saved before and after (the copy a cut one is restored from)."""
    p = ctx.paths
    special = special_files(p.raw)
    if special:
        raise NightFailed(f"{len(special)} entr(y/ies) under raw/ are not regular files or "
                          f"folders, and dvc would block hashing them (a FIFO waits for a "
                          f"writer forever); remove them: {', '.join(special[:5])}")
    with contextlib.suppress(OSError):
        guard.save_good_lock(p.project, p.history)
    names = stage_names(p.project)
    progress.step("dvc repro (stages)", len(names) or None)
    try:
        res = run_dvc_repro(p.project, args=ctx.dvc_args, timeout_s=ctx.nightly.dvc_timeout_s,
                            on_child=lock.set_child,
                            on_stage=lambda name, ran: progress.advance(
                                f"{name} {'running' if ran else 'unchanged'}"))
    except FileNotFoundError as exc:
        raise NightFailed(f"cannot start dvc: {exc}") from None
    progress.close()
    log_path = p.logs / f"{ctx.night}-{time.strftime('%H%M%S')}-dvc.log"
    with contextlib.suppress(OSError):   # control characters of file names escaped
        atomic_write_text(log_path, "\n".join(printable(line) for line in res.lines) + "\n")
    summary["dvc"] = outcome.dvc_entry(res, str(log_path.relative_to(p.project)))
    if res.returncode != 0:
        raise NightFailed(outcome.dvc_failure(res, log_path))
    with contextlib.suppress(OSError):
        guard.save_good_lock(p.project, p.history)
    return res


def _prune_caches(ctx: NightContext, res: DvcResult, progress: Progress, summary: dict
                  ) -> None:
    """After a good `dvc repro`: the caches of the stages that ran (cache_root/<stage>) lose
    the entries unused for cache_max_age_days. A stage that ran has just used every entry
    the current data needs, so the rest only serves older data or parameters; a skipped
    stage read nothing, and its cache is left as it is, however old. The knee curves'
    folder (cache_root/knee, pipeline.cache.curves) is pruned when every stage using it ran."""
    np_ = ctx.nightly
    if not (np_.cache_max_age_days > 0 and res.stages_run):
        return
    pruned = Pruned()
    try:
        folders = list(res.stages_run)
        if set(KNEE_USERS) <= set(res.stages_run):     # the knee curves' shared folder
            folders.append(KNEE_FOLDER)
        for stage in folders:
            pruned.add(prune_cache(ctx.paths.cache_root / stage,
                                   np_.cache_max_age_days * 86400.0, ctx.started.timestamp()))
    except OSError as exc:
        progress.log(f"cache pruning stopped: {exc}")
    summary["cache_pruned"] = pruned.as_dict()
    if pruned.entries:
        progress.log(f"cache: removed {pruned.entries} entr(y/ies) not used for "
                     f"{np_.cache_max_age_days:g} days ({pruned.bytes / 2**20:.1f} MiB)")


def _report(ctx: NightContext, history: History, items: list[ik.DropFile],
            progress: Progress, summary: dict, t0: float) -> NightResult:
    """6. Trends, nightly.json, nights.json and, last, the ledger (pipeline.nightly.outcome
    says what; pipeline.nightly.summary writes)."""
    p = ctx.paths
    progress.step("trends and summary", 3)
    tables = read_tables(p.project, ctx.nightly)
    progress.advance("tables read")
    trends = night_trends(tables, ctx.params.trends, ctx.nightly, _knee_memo(ctx))
    write_trends(p.trends_csv, trends)
    progress.advance("trends.csv")
    files = outcome.night_files(tables, outcome.taken_relative(items, p.project),
                                history.ledger)
    counts = outcome.night_counts(files, items, summary, tables["inventory"], trends)
    status, code, message = outcome.verdict(counts, items)
    alarms = trends[trends["alarm"]].to_dict("records") if len(trends) else []
    summary.update(status=status, exit_status=code, message=message, counts=counts,
                   files=files, alarms=alarms,
                   headline=outcome.headline(tables["knee"], trends, tables["runs_k"]),
                   finished_at=dt.datetime.now().astimezone().isoformat(timespec="seconds"),
                   seconds=round(time.monotonic() - t0, 3))
    write_json(p.summary_json, summary)
    progress.advance("nightly.json")
    update_nights(p.nights, ctx.night, {
        "finished_at": summary["finished_at"], "exit_status": code, "counts": counts,
        "files": [{"file": f["file"], "sha256": f["sha256"], "status": f["status"]}
                  for f in files]})
    update_ledger(p.ledger, {f["sha256"]: {"night": ctx.night, "file": f["file"],
                                           "run_id": f["run_id"]} for f in files})
    guard.mark_reported(p.history)
    progress.close()
    return NightResult(code, message, summary, p.result_paths())


def _knee_memo(ctx: NightContext):
    """The knee curves' memo of the stages (cache_root/knee, pipeline.cache.curves) when a
    stage has made that folder, else None: the trends stage has just fitted the night's knee
    curves there, so the night's own trend table reads them instead of fitting them again
    (and importing lmfit); a job whose stages never ran leaves no folder behind."""
    folder = ctx.paths.cache_root / KNEE_FOLDER
    if not folder.is_dir():
        return None
    from pipeline.cache.curves import knee_memo
    return knee_memo(folder)


# --------------------------------------------------------------------------- a crash

def one_line(exc: BaseException, limit: int = 300) -> str:
    """`Type: message` of an exception on one line, control characters escaped, cut."""
    text = printable(f"{type(exc).__name__}: {exc}".replace("\n", " "))
    return text if len(text) <= limit else text[:limit] + "..."


def crash_log(folder: Path, night: str, exc: BaseException) -> str:
    """Write the traceback of `exc` to folder/<night>-<HHMMSS>-<pid>-crash.log (atomically);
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
