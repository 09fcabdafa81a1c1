"""The fit stage's per-run work on a run that is not a step run: its metadata only (issue 29:
a one-hour cyclic log's samples were read for nothing, 0.38 s per log-hour)."""
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

import pipeline.stages.fit as fit_stage
from pipeline.errors import AircapError
from pipeline.formats.parquet import write_run

ROOT = Path(__file__).resolve().parents[1]


def _run(path: Path, experiment: str) -> Path:
    n = 50
    samples = pd.DataFrame({"t_s": np.arange(n) * 1e-3, "x_m": np.zeros(n),
                            "p_a_pa": np.full(n, 1e5), "p_b_pa": np.full(n, 1e5),
                            "p_r_pa": np.full(n, 1e5), "p_s_pa": np.full(n, 5e5),
                            "valve": np.zeros(n, np.int8)})
    write_run(path, {"run_id": path.stem, "experiment": experiment, "source": "emulated"},
              samples)
    return path


def test_a_cyclic_run_is_skipped_without_reading_its_samples(tmp_path, monkeypatch):
    read = []
    original = fit_stage.read_run
    monkeypatch.setattr(fit_stage, "read_run", lambda *a, **k: read.append(a) or original(*a, **k))
    params = fit_stage.fit_params(yaml.safe_load((ROOT / "params.yaml").read_text()))
    assert fit_stage._cached_fit(None, _run(tmp_path / "c.parquet", "cyclic"), params) is None
    assert read == []
    # a step run is read (and fitted: here too short, which is an error of its own)
    try:
        fit_stage._cached_fit(None, _run(tmp_path / "s.parquet", "step"), params)
    except AircapError:              # only whether its samples were read counts here
        pass
    assert len(read) == 1
