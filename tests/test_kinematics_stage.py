"""`aircap kinematics INGEST_DIR --out DIR` end to end on a small hand-made ingest folder."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import yaml

from pipeline.analysis.kinematics_synth import Stick, measure_position, synthetic_run
from pipeline.analysis.velocity import FLAG_DROPOUT
from pipeline.cli import main
from pipeline.formats.parquet import write_run
from pipeline.schema import samples_frame


def _ingest_dir(tmp_path):
    d = tmp_path / "ingest"
    (d / "runs").mkdir(parents=True)
    rows = []
    for k, fs in enumerate((100.0, 500.0)):
        run = synthetic_run(fs, n_strokes=6, sticks=(Stick(2, 0.5, 0.1),))
        x = measure_position(run.x_m, np.random.default_rng(k))
        x[50:53] = np.nan                                  # a dropout
        n = run.t_s.size
        p = np.full(n, 2.0e5)
        frame = samples_frame(run.t_s, x, p, p, np.linspace(2e5, 4e5, n), np.full(n, 6e5),
                              run.valve)
        run_id = f"syn-{int(fs)}"
        meta = {"run_id": run_id, "experiment": "cyclic", "exhaust": "reservoir",
                "supply_gauge_pa": "500000", "stroke_m": "0.35", "reservoir_volume_m3": "0.002",
                "source": "emulated"}
        write_run(d / "runs" / f"{run_id}.parquet", meta, frame)
        rows.append({"file": f"raw/{run_id}.mcap", "run_id": run_id, "status": "ok",
                     "reason": "", "run_file": f"runs/{run_id}.parquet"})
    rows.append({"file": "raw/bad.csv", "run_id": "", "status": "rejected",
                 "reason": "unknown unit [psig]", "run_file": ""})
    pd.DataFrame(rows).to_csv(d / "inventory.csv", index=False)
    return d


def test_stage_writes_tables_and_velocity(tmp_path):
    ingest = _ingest_dir(tmp_path)
    out = tmp_path / "kin"
    params = tmp_path / "params.yaml"
    repo_params = yaml.safe_load(open("params.yaml", encoding="utf-8"))
    params.write_text(yaml.safe_dump({"kinematics": repo_params["kinematics"],
                                     "parallel": repo_params["parallel"]}))
    rc = main(["kinematics", str(ingest), "--out", str(out), "--params", str(params)])
    assert rc == 1                                          # one run was rejected at ingest
    strokes = pd.read_csv(out / "strokes.csv")
    events = pd.read_csv(out / "stick_slip.csv")
    runs = pd.read_csv(out / "runs.csv")
    for col in ("run_id", "stroke", "direction", "full", "peak_v_m_s", "mean_v_m_s",
                "stick_slip_s", "stalled", "t_start_s", "t_end_s", "travel_m", "t90_s",
                "p_r_start_pa", "p_r_end_pa", "p_r_rise_pa", "m_captured_kg"):
        assert col in strokes.columns
    assert strokes.groupby("run_id").size().to_dict() == {"syn-100": 6, "syn-500": 6}
    assert strokes["full"].all() and not strokes["stalled"].any()
    assert (strokes["m_captured_kg"] > 0).all()
    assert events["kind"].tolist() == ["stick-slip", "stick-slip"]
    assert events["stroke"].tolist() == [2, 2]
    assert runs["status"].tolist() == ["ok", "ok", "ingest_rejected"]
    assert runs.loc[2, "file"] == "raw/bad.csv"
    ok = runs[runs["status"] == "ok"]
    assert (ok["v_noise_floor_m_s"] < 0.005).all() and (ok["dropouts"] == 3).all()
    np.testing.assert_allclose(ok["sample_rate_hz"], [100.0, 500.0])
    # the filter's cut-off and its effect on the event count: every capture run at each cut-off
    cut = pd.read_csv(out / "cutoff_effect.csv")
    assert cut.groupby("run_id")["cutoff_hz"].apply(list).to_dict() == {
        r: [6.0, 8.0, 10.0, 12.0, 15.0] for r in ("syn-100", "syn-500")}
    conf = cut[cut["configured"]].set_index("run_id")
    assert conf["cutoff_hz"].tolist() == [8.0, 8.0]
    assert (conf["stick_slip_events"] == ok.set_index("run_id")["stick_slip_events"]).all()
    # the other rows really are analyses at their cut-offs: the event durations differ
    assert cut.groupby("run_id")["stick_slip_s"].nunique().min() >= 2, cut
    assert (ok["cutoff_hz"] == 8.0).all()
    vel = pq.read_table(out / "velocity" / "syn-100.parquet").to_pandas()
    assert list(vel.columns) == ["t_s", "x_hat_m", "v_m_s", "flags"]
    assert vel["v_m_s"].isna().sum() == 3 and (vel["flags"][50:53] & FLAG_DROPOUT).all()
    assert main(["kinematics", str(ingest), "--out", str(out), "--params", str(params),
                 "--exit-zero"]) == 0
    # a bad parameter override: could not run
    rc = main(["kinematics", str(ingest), "--out", str(out), "--params", str(params),
               "--set", "kinematics.velocity.cutoff_hz=-2"])
    assert rc == 2


def test_stage_missing_inventory_is_exit_2(tmp_path, capsys):
    rc = main(["kinematics", str(tmp_path), "--out", str(tmp_path / "o")])
    assert rc == 2
    assert "no inventory" in capsys.readouterr().err


def test_worker_processes_give_the_same_tables(tmp_path):
    """--workers 2 (the default: runs in two processes) and --workers 1: identical outputs."""
    ingest = _ingest_dir(tmp_path)
    params = tmp_path / "params.yaml"
    repo_params = yaml.safe_load(open("params.yaml", encoding="utf-8"))
    params.write_text(yaml.safe_dump({"kinematics": repo_params["kinematics"],
                                     "parallel": repo_params["parallel"]}))
    outs = {}
    for w in (1, 2):
        out = tmp_path / f"kin{w}"
        assert main(["kinematics", str(ingest), "--out", str(out), "--params", str(params),
                     "--workers", str(w), "--exit-zero"]) == 0
        outs[w] = out
    for name in ("strokes.csv", "stick_slip.csv", "runs.csv", "velocity/syn-100.parquet",
                 "velocity/syn-500.parquet"):
        assert (outs[1] / name).read_bytes() == (outs[2] / name).read_bytes(), name
    assert main(["kinematics", str(ingest), "--out", str(tmp_path / "k0"), "--params",
                 str(params), "--workers", "0"]) == 2
