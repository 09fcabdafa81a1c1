"""Read the processed tables into one `Inputs` object (the report's only file access besides
writing its outputs). Every input may be absent or unreadable: then its field holds an
`Absent` with the reason, and the report shows "not available: <reason>" in its place.

Layout read (as the stages write it):
  INGEST/inventory.csv, INGEST/runs/<run_id>.parquet          aircap ingest
  KINEMATICS/runs.csv, strokes.csv, stick_slip.csv, velocity/<run_id>.parquet   aircap kinematics
  KINEMATICS/cutoff_effect.csv (optional: event counts at other velocity cut-offs)
  FIT/steps.csv, knee.csv (knee_slowdown.csv: C_re at other slowdowns, optional) aircap fit
  VALIDATION/validation.json, metrics.json                     validation (issue 6)
"""
from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.errors import AircapError
from pipeline.formats import csvcells
from pipeline.ingest.inventory import FULL_TEXT_NAME
from pipeline.formats.parquet import read_run, read_run_meta


@dataclass(frozen=True)
class Absent:
    """An input the report could not use, and why (shown as "not available: <reason>")."""

    reason: str

    def __bool__(self) -> bool:  # `if inputs.steps:` reads as "is it there"
        return False


@dataclass
class Inputs:
    """Everything the report shows, as read from disk. Tables are DataFrames or Absent.

    samples / velocity / meta: run_id -> sample table (schema columns), velocity table
    (t_s, x_hat_m, v_m_s, flags) and run metadata, for the runs whose files could be read
    (load_inputs gives LazyFrames: a table is read when it is used, a few are kept);
    run_problems: run_id -> why its samples or velocity are missing.
    files: (path as given, sha256, size_bytes) of every file read, in reading order.
    """

    inventory: pd.DataFrame | Absent
    kin_runs: pd.DataFrame | Absent
    strokes: pd.DataFrame | Absent
    stick_slip: pd.DataFrame | Absent
    steps: pd.DataFrame | Absent
    knee: pd.DataFrame | Absent
    validation: dict | Absent
    metrics: dict | Absent
    trends: pd.DataFrame | Absent = field(
        default_factory=lambda: Absent("no trends folder was given to `aircap report`"))
    cutoff_effect: pd.DataFrame | Absent = field(     # KINEMATICS/cutoff_effect.csv (optional)
        default_factory=lambda: Absent("kinematics wrote no cutoff_effect.csv"))
    knee_slowdown: pd.DataFrame | Absent = field(     # FIT/knee_slowdown.csv (optional)
        default_factory=lambda: Absent("fit wrote no knee_slowdown.csv"))
    samples: Mapping[str, pd.DataFrame] = field(default_factory=dict)   # LazyFrames when read
    velocity: Mapping[str, pd.DataFrame] = field(default_factory=dict)
    meta: dict[str, dict] = field(default_factory=dict)
    run_problems: dict[str, str] = field(default_factory=dict)
    files: list[tuple[str, str, int]] = field(default_factory=list)


def _sha256(path: Path) -> tuple[str, int]:
    h, size = hashlib.sha256(), 0
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            h.update(chunk)
            size += len(chunk)
    return h.hexdigest(), size


class LazyFrames(Mapping):
    """run_id -> DataFrame, read from its file when asked; only the `keep` most recently used
    are held, so the report keeps a few runs in memory however many the project has.
    Membership (`in`, keys) does not read anything."""

    def __init__(self, loader: Callable[[Path], pd.DataFrame], keep: int = 2):
        self._paths: dict[str, Path] = {}
        self._loader = loader
        self._keep = keep
        self._recent: OrderedDict[str, pd.DataFrame] = OrderedDict()

    def add(self, key: str, path: Path) -> None:
        self._paths[key] = path

    def path(self, key: str) -> Path:
        """The file `key` is read from."""
        return self._paths[key]

    def __getitem__(self, key: str) -> pd.DataFrame:
        if key in self._recent:
            self._recent.move_to_end(key)
            return self._recent[key]
        df = self._loader(self._paths[key])
        self._recent[key] = df
        while len(self._recent) > self._keep:
            self._recent.popitem(last=False)
        return df

    def __contains__(self, key: object) -> bool:
        return key in self._paths

    def __getstate__(self) -> dict:
        # to a worker process: the paths, not the tables held here (it reads what it uses)
        return {**self.__dict__, "_recent": OrderedDict()}

    def __iter__(self) -> Iterator[str]:
        return iter(self._paths)

    def __len__(self) -> int:
        return len(self._paths)


def _read_samples(path: Path) -> pd.DataFrame:
    return read_run(path)[1]


class _Reader:
    def __init__(self):
        self.files: list[tuple[str, str, int]] = []

    def _record(self, path: Path) -> None:
        sha, size = _sha256(path)
        self.files.append((str(path), sha, size))

    def csv(self, path: Path, made_by: str, required: tuple[str, ...] = ()) -> pd.DataFrame | Absent:
        if not path.is_file():
            return Absent(f"{path} does not exist (run `{made_by}` first)")
        try:
            df = csvcells.read_csv(path, keep_default_na=True)   # formula quotes off
        except pd.errors.EmptyDataError:
            return Absent(f"{path} is empty")
        except (OSError, UnicodeDecodeError, pd.errors.ParserError) as exc:
            return Absent(f"{path} is not a readable CSV file ({exc})")
        missing = [c for c in required if c not in df.columns]
        if missing:
            return Absent(f"{path} lacks column(s) {', '.join(missing)}")
        self._record(path)
        return df

    def json(self, path: Path, made_by: str) -> dict | Absent:
        if not path.is_file():
            return Absent(f"{path} does not exist (run `{made_by}` first)")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            return Absent(f"{path} is not readable JSON ({exc})")
        if not isinstance(data, dict):
            return Absent(f"{path}: expected a JSON object at the top level, got "
                          f"{type(data).__name__}")
        self._record(path)
        return data


def load_inputs(ingest_dir: str | Path | None, kinematics_dir: str | Path | None,
                fit_dir: str | Path | None, validation_dir: str | Path | None,
                trends_dir: str | Path | None = None) -> Inputs:
    """Read every input the report uses. A folder given as None is reported as not given.

    Never raises for a missing or malformed input (its field becomes Absent with the reason);
    raises OSError only for failures of the file system itself while hashing a file it read.
    """
    r = _Reader()

    def folder(d, what):
        return None if d is None else Path(d)

    ing, kin, fit, val = (folder(d, n) for d, n in ((ingest_dir, "ingest"),
                                                   (kinematics_dir, "kinematics"),
                                                   (fit_dir, "fit"),
                                                   (validation_dir, "validation")))

    def not_given(name):
        return Absent(f"no {name} folder was given to `aircap report`")

    inventory = (r.csv(ing / "inventory.csv", "aircap ingest",
                       ("file", "run_id", "status", "reason", "source"))
                 if ing else not_given("ingest"))
    full_text = ing / FULL_TEXT_NAME if ing else None
    if isinstance(inventory, pd.DataFrame) and full_text is not None and full_text.is_file():
        long = r.json(full_text, "aircap ingest")        # the cells the CSV cut, whole
        if isinstance(long, dict):
            inventory = csvcells.restore_long_cells(inventory, long.get("cells", []), "file")
    kin_runs = (r.csv(kin / "runs.csv", "aircap kinematics", ("run_id", "status"))
                if kin else not_given("kinematics"))
    strokes = (r.csv(kin / "strokes.csv", "aircap kinematics",
                     ("run_id", "stroke", "direction", "peak_v_m_s"))
               if kin else not_given("kinematics"))
    stick_slip = (r.csv(kin / "stick_slip.csv", "aircap kinematics",
                        ("run_id", "kind", "t_start_s", "t_end_s"))
                  if kin else not_given("kinematics"))
    steps = (r.csv(fit / "steps.csv", "aircap fit", ("run_id", "tau_c_s", "status"))
             if fit else not_given("fit"))
    knee = (r.csv(fit / "knee.csv", "aircap fit", ("p_s_gauge_pa", "status"))
            if fit else not_given("fit"))
    validation = (r.json(val / "validation.json", "the validation stage (issue 6)")
                  if val else not_given("validation"))
    metrics = (r.json(val / "metrics.json", "the validation stage (issue 6)")
               if val else not_given("validation"))
    inputs = Inputs(inventory, kin_runs, strokes, stick_slip, steps, knee, validation,
                    metrics)
    if kin is not None and (kin / "cutoff_effect.csv").is_file():
        inputs.cutoff_effect = r.csv(kin / "cutoff_effect.csv", "aircap kinematics",
                                     ("run_id", "cutoff_hz", "stick_slip_events"))
    if fit is not None and (fit / "knee_slowdown.csv").is_file():
        inputs.knee_slowdown = r.csv(fit / "knee_slowdown.csv", "aircap fit",
                                     ("source", "p_s_gauge_pa", "slowdown", "c_re", "status"))
    if trends_dir is not None:
        inputs.trends = r.csv(Path(trends_dir) / "trends.csv", "aircap nightly --trends-only",
                              ("night", "source", "rig_id", "quantity", "condition", "value",
                               "alarm"))
    samples = LazyFrames(_read_samples)
    velocity = LazyFrames(pd.read_parquet)
    inputs.samples, inputs.velocity = samples, velocity
    if isinstance(inventory, pd.DataFrame):
        for rec in inventory.to_dict("records"):
            run_id = rec.get("run_id")
            if rec.get("status") == "rejected" or not isinstance(run_id, str):
                continue
            run_file = rec.get("run_file")
            if not isinstance(run_file, str) or not run_file:
                run_file = f"runs/{run_id}.parquet"
            path = ing / run_file
            try:
                meta = read_run_meta(path)      # the samples are read when a figure needs them
            except AircapError as exc:
                inputs.run_problems[run_id] = f"samples not readable: {exc}"
                continue
            r._record(path)
            inputs.meta[run_id] = meta
            samples.add(run_id, path)
    if kin is not None and isinstance(kin_runs, pd.DataFrame):
        for run_id in sorted(inputs.samples):
            path = kin / "velocity" / f"{run_id}.parquet"
            if not path.is_file():
                inputs.run_problems.setdefault(run_id, f"no velocity table {path}")
                continue
            try:
                pq.read_schema(path)
            except (OSError, ValueError, pa.ArrowException) as exc:
                inputs.run_problems.setdefault(run_id, f"velocity table {path} unreadable "
                                                       f"({exc})")
                continue
            r._record(path)
            velocity.add(run_id, path)
    inputs.files = r.files
    return inputs


# --------------------------------------------------------------------------- views
# The few places where the report depends on the exact columns and keys of the stage outputs.
# New columns of steps.csv / knee.csv / validation.json are wired in here: the optional ones
# are added as NaN when a stage does not write them (yet), and the report says "not
# available" for them instead of inventing a number.

STEP_OPTIONAL_COLUMNS = ("tau_c_censored", "tau_c_lower_bound_s", "tau_c_method", "knee_role",
                         "confidence", "t63_s", "r2", "flags", "reason", "source", "rig_id",
                         "ingest_status")


def _truthy(v) -> bool:
    return str(v).strip().lower() in ("true", "1", "yes")


def step_table(inputs: Inputs) -> pd.DataFrame | Absent:
    """steps.csv of the runs that were read (rows of files rejected at ingest dropped: they
    are in the rejected-files table), with every optional column present, in numeric order
    of origin (simulation first), supply pressure and p_r0."""
    s = inputs.steps
    if isinstance(s, Absent):
        return s
    s = s.copy()
    has_censored = "tau_c_censored" in s.columns
    has_role = "knee_role" in s.columns
    for c in STEP_OPTIONAL_COLUMNS:
        if c not in s.columns:
            s[c] = float("nan")
    bad = (s["status"] == "ingest_rejected") | (s["ingest_status"].astype(str) == "rejected")
    s = s[~bad]
    for c in ("p_s_gauge_pa", "p_r0_gauge_pa", "tau_c_s", "tau_c_lo_s", "tau_c_hi_s"):
        if c in s.columns:
            s[c] = pd.to_numeric(s[c], errors="coerce")
        else:
            s[c] = float("nan")
    # derived, for the figures and tables: censored (NaN when steps.csv does not say), the
    # value to draw (a censored run's lower bound T), whether the run enters the knee
    s["censored"] = s["tau_c_censored"].map(_truthy) if has_censored else float("nan")
    lb = pd.to_numeric(s["tau_c_lower_bound_s"], errors="coerce")
    s["tau_c_plot_s"] = s["tau_c_s"].where(~(s["censored"] == True), lb)  # noqa: E712
    s["in_knee"] = (s["knee_role"].isin(["measured", "censored"]) if has_role
                    else s["status"] == "ok")
    s["_sim"] = (s["source"] != "sim").astype(int)
    s = s.sort_values(["_sim", "source", "rig_id", "p_s_gauge_pa", "p_r0_gauge_pa", "run_id"],
                      kind="stable", na_position="last").drop(columns="_sim")
    return s.reset_index(drop=True)


def paper_rows(inputs: Inputs) -> dict[str, dict]:
    """validation.json's paper table (paper.rows, earlier paper.after), key -> row ({} when
    not available)."""
    v = inputs.validation
    if not isinstance(v, dict) or not isinstance(v.get("paper"), dict):
        return {}
    rows = v["paper"].get("rows", v["paper"].get("after"))     # layout of issue 17 / before
    if not isinstance(rows, list):
        return {}
    return {str(r.get("key")): r for r in rows if isinstance(r, dict) and r.get("key")}
