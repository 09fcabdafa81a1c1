"""The typed context of one night, parsed once at the edge (`night_context`).

`aircap nightly` hands the job the whole params.yaml mapping; everything the night needs
from it is parsed here, before the lock is taken or a file is touched, into frozen
dataclasses that the steps of pipeline.nightly.job receive instead of the raw mapping:

  NightParams   the `nightly` block (every key present), what the trends use of `fit`
                (fit.knee, and fit.kappa, the heat capacity ratio of eq. 2: no default)
                and the `ingest` block when the warm-up runs;
  NightPaths    every file and folder of the night, resolved in the project;
  NightContext  the night's label and start time, the two above, and how dvc is run.

A missing or malformed key is a ParamsError naming it (`nightly: missing parameter
min_age_minutes`, `params.yaml fit.kappa is missing ...`), so the job stops with status 2
before anything runs instead of failing after intake and dvc (issue 28).
"""
from __future__ import annotations

import dataclasses
import datetime as dt
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

from pipeline.errors import AircapError, ParamsError
from pipeline.nightly.params import NightlyParams, nightly_params
from pipeline.params import block, build

if TYPE_CHECKING:   # imported where parsed: `aircap` builds every parser, keep it light
    from pipeline.analysis.knee import KneeParams
    from pipeline.ingest import IngestParams

NIGHT_FORMAT = re.compile(r"^\d{4}-\d{2}-\d{2}$")   # the night label, YYYY-MM-DD


class NightLabelError(AircapError):
    """--night is not a YYYY-MM-DD label."""


@dataclass(frozen=True)
class TrendSettings:
    """What the trend table needs from params.yaml `fit`: the knee settings (`fit.knee`)
    and the heat capacity ratio `fit.kappa` of C_re (eq. 2)."""

    knee: KneeParams
    kappa: float


@dataclass(frozen=True)
class NightParams:
    """The parameters of one night. `ingest` is parsed only when the warm-up runs
    (nightly.prewarm_workers > 0 and dvc runs), else None."""

    nightly: NightlyParams
    trends: TrendSettings
    ingest: IngestParams | None = None


@dataclass(frozen=True)
class NightPaths:
    """The files and folders of one night (absolute; nightly.* paths joined to the project)."""

    project: Path
    drop: Path
    raw: Path              # the project's raw/ (checked for FIFOs before dvc)
    raw_root: Path         # nightly.raw_subdir: where taken-in logs go
    raw_dest: Path         # raw_root/<night>
    history: Path          # nightly.history_dir
    ledger: Path
    nights: Path
    logs: Path
    trends_csv: Path
    summary_json: Path
    inventory: Path        # the ingest stage's inventory.csv
    ingest_cache: Path
    cache_root: Path

    def result_paths(self) -> dict[str, str]:
        """The paths NightResult names (the summary, the history folder, trends.csv)."""
        return {"summary": str(self.summary_json), "history": str(self.history),
                "trends": str(self.trends_csv)}


@dataclass(frozen=True)
class NightContext:
    """One night: its label, start time (local, aware), parameters, paths, and dvc."""

    night: str
    started: dt.datetime
    params: NightParams
    paths: NightPaths
    run_dvc: bool = True
    dvc_args: tuple[str, ...] = ()

    @property
    def nightly(self) -> NightlyParams:
        return self.params.nightly


def night_label(now: dt.datetime, rollover_hour: int) -> str:
    """YYYY-MM-DD of the night a job started at `now` (local) belongs to: before
    `rollover_hour` it is the previous day's night."""
    day = now.date() - (dt.timedelta(days=1) if now.hour < rollover_hour else dt.timedelta())
    return day.isoformat()


def trend_settings(params: Mapping[str, Any]) -> TrendSettings:
    """TrendSettings from the whole params.yaml mapping. Raises ParamsError naming the key.

    fit.knee is parsed as the fit stage parses it; fit.kappa must be given (no default fills
    it in, issue 28) and be a number. Its range is checked where the fit block has its home
    (pipeline.analysis.fitparams.FitParams, in the fit stage, which dvc runs before the
    trends); that module is not imported here, as it pulls in scipy.optimize.
    """
    from pipeline.analysis.knee import KneeParams

    fit_block = block(dict(params), "fit")
    knee = build(KneeParams, dict(fit_block.get("knee") or {}), "fit.knee")
    if "kappa" not in fit_block:
        raise ParamsError("params.yaml fit.kappa is missing: the trends' C_re needs the heat "
                          "capacity ratio of eq. 2")
    kappa = fit_block["kappa"]
    if isinstance(kappa, bool) or not isinstance(kappa, (int, float)):
        raise ParamsError(f"fit.kappa: expected a number, got {kappa!r}")
    return TrendSettings(knee=knee, kappa=float(kappa))


def _complete_nightly(params: Mapping[str, Any]) -> NightlyParams:
    """The `nightly` block with every key present (the packaged defaults hold them all, so
    only a mapping not made by load_params can lack one): no dataclass default fills in."""
    given = block(dict(params), "nightly")
    missing = [f.name for f in dataclasses.fields(NightlyParams) if f.name not in given]
    if missing:
        raise ParamsError(f"nightly: missing parameter {', '.join(missing)}")
    return nightly_params(params)


def night_params(params: Mapping[str, Any], *, run_dvc: bool = True) -> NightParams:
    """NightParams from the whole params.yaml mapping. Raises ParamsError naming the key."""
    nightly = _complete_nightly(params)
    trends = trend_settings(params)
    ingest = None
    if run_dvc and nightly.prewarm_workers > 0:
        from pipeline.ingest import IngestParams

        ingest = build(IngestParams, block(dict(params), "ingest"), "ingest")
    return NightParams(nightly=nightly, trends=trends, ingest=ingest)


def night_paths(project: Path, drop: Path, nightly: NightlyParams, night: str) -> NightPaths:
    """The night's paths in `project` (already resolved)."""
    history = project / nightly.history_dir
    raw_root = project / nightly.raw_subdir
    return NightPaths(
        project=project, drop=drop, raw=project / "raw", raw_root=raw_root,
        raw_dest=raw_root / night, history=history, ledger=history / "ledger.json",
        nights=history / "nights.json", logs=history / "logs",
        trends_csv=history / "trends.csv", summary_json=project / nightly.summary_json,
        inventory=project / nightly.ingest_dir / "inventory.csv",
        ingest_cache=project / nightly.ingest_cache, cache_root=project / nightly.cache_root)


def night_context(project: str | Path, drop: str | Path, params: Mapping[str, Any], *,
                  night: str | None = None, now: dt.datetime | None = None,
                  run_dvc: bool = True, dvc_args: tuple[str, ...] = ()) -> NightContext:
    """The context of the night that starts `now` (default: the clock). Raises ParamsError
    (a key missing or malformed) or NightLabelError (`night` not YYYY-MM-DD); reads nothing."""
    parsed = night_params(params, run_dvc=run_dvc)
    if night is not None and not NIGHT_FORMAT.match(night):
        raise NightLabelError(f"--night {night!r} is not YYYY-MM-DD")
    now = now or dt.datetime.now().astimezone()
    night = night or night_label(now, parsed.nightly.night_rollover_hour)
    paths = night_paths(Path(project).resolve(), Path(drop), parsed.nightly, night)
    return NightContext(night=night, started=now, params=parsed, paths=paths,
                        run_dvc=run_dvc, dvc_args=tuple(dvc_args))
