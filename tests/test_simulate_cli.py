"""`aircap simulate` / `aircap emulate`: the virtual rig writes the rig's own log format."""
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from pipeline.cli import main
from pipeline.model.params import model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.model.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]


def read_blocks(path):
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        cols = {k: [] for k in ("t_ns", "x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa", "valve")}
        for schema, channel, message, proto in reader.iter_decoded_messages():
            assert schema.name == "aircap.RigBlock" and channel.topic == "/rig/block"
            assert message.log_time == proto.t_ns[0]
            for k in cols:
                cols[k].extend(getattr(proto, k))
    return meta, {k: np.array(v) for k, v in cols.items()}


def test_list_names_the_scenarios_and_sets(capsys):
    assert main(["simulate", "--list", "--params", str(ROOT / "params.yaml")]) == 0
    out = capsys.readouterr().out
    for name in ("cyclic-atmosphere", "cyclic-reservoir", "step-sweep", "table1",
                 "paper-figures  (default)"):
        assert name in out


def test_simulate_writes_block_layout_mcap_decodable_by_protobuf(tmp_path, params):
    assert main(["simulate", "--scenario", "cyclic-reservoir", "--out", str(tmp_path),
                 "--params", str(ROOT / "params.yaml")]) == 0
    files = sorted(tmp_path.glob("*.mcap"))
    assert [f.name for f in files] == ["sim_cyclic-reservoir_ps5bar.mcap"]
    meta, cols = read_blocks(files[0])
    run = meta["run"]
    assert run["source"] == "sim" and run["experiment"] == "cyclic"
    assert run["exhaust"] == "reservoir" and float(run["supply_gauge_pa"]) == 5e5
    assert run["model_parameter_set"] == "paper-figures"
    sim = simulate(model_params(params), scenario_specs(params, "cyclic-reservoir")[0])
    np.testing.assert_array_equal(cols["x_m"], sim.x_m)
    np.testing.assert_array_equal(cols["p_r_pa"], sim.p_r_pa)
    np.testing.assert_array_equal(cols["valve"], sim.valve)
    dt = np.diff(cols["t_ns"])
    assert (dt == 1_000_000).all()


def test_model_param_override_changes_the_run_and_bad_keys_fail(tmp_path, capsys):
    args = ["simulate", "--scenario", "cyclic-atmosphere", "--params", str(ROOT / "params.yaml")]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "b"), "--model-param", "Av_m2=2.0e-6"]) == 0
    _, a = read_blocks(next((tmp_path / "a").glob("*.mcap")))
    _, b = read_blocks(next((tmp_path / "b").glob("*.mcap")))
    assert np.abs(np.diff(b["x_m"])).max() < np.abs(np.diff(a["x_m"])).max() * 0.9
    assert main(args + ["--out", str(tmp_path / "c"), "--model-param", "nope=1"]) == 2
    assert "unknown parameter(s) nope" in capsys.readouterr().err
    assert main(args + ["--out", str(tmp_path / "d"), "--model-param", "M_kg=-1"]) == 2
    assert main(["simulate", "--scenario", "nope", "--out", str(tmp_path),
                 "--params", str(ROOT / "params.yaml")]) == 2


def test_shipped_raw_logs_are_what_aircap_emulate_writes(tmp_path):
    """raw/emulated is the output of the documented command: same files, same metadata, and
    the same samples up to one quantization step where a last-bit change of the integrator
    moves a value across a step. raw/ is written by the compiled dopri5 kernel (no BLAS, no
    fast-math): on this AMD EPYC and under OPENBLAS_CORETYPE=Prescott the files came out
    byte-identical (bench/check_blas.py). Held to a tolerance all the same, so that a machine
    whose libm rounds pow/exp differently fails only beyond one quantization step (when raw/
    was LSODA's, a Xeon kept 98.1 % of the stick-slip run's x_m): shares 95 %, differences
    one step."""
    from pipeline.formats.sniff import read_log

    shipped = sorted((ROOT / "raw" / "emulated").iterdir())
    assert main(["emulate", "--out", str(tmp_path), "--params", str(ROOT / "params.yaml")]) == 0
    made = sorted(tmp_path.iterdir())
    assert [p.name for p in made] == [p.name for p in shipped]
    assert {p.suffix for p in made} == {".mcap", ".csv"}
    assert sum(p.stat().st_size for p in made) < 5 * 2**20
    for a, b in zip(shipped, made):
        if "unknown-unit" in a.name:  # rejected on purpose: compare the text
            assert a.read_bytes().split(b"\n")[:12] == b.read_bytes().split(b"\n")[:12]
            continue
        ra, rb = read_log(a), read_log(b)
        assert ra.meta == rb.meta and ra.format == rb.format
        np.testing.assert_array_equal(ra.t_ns, rb.t_ns)
        np.testing.assert_array_equal(ra.valve, rb.valve)
        for name, step in (("x_m", 0.35 / 6000), ("p_a_pa", 1e6 / 6000), ("p_r_pa", 1e6 / 6000)):
            xa, xb = ra.signals[name], rb.signals[name]
            same = (xa == xb) | (np.isnan(xa) & np.isnan(xb))
            assert same.mean() >= 0.95, (a.name, name, same.mean())
            assert (np.abs(xa - xb)[~same] <= step * 1.01).all(), (a.name, name)


def test_solver_switch_runs_lsoda_beside_the_compiled_default_and_stays_close(tmp_path):
    args = ["simulate", "--scenario", "cyclic-reservoir", "--params", str(ROOT / "params.yaml")]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "b"), "--solver", "lsoda"]) == 0
    _, a = read_blocks(next((tmp_path / "a").glob("*.mcap")))
    _, b = read_blocks(next((tmp_path / "b").glob("*.mcap")))
    assert not np.array_equal(a["x_m"], b["x_m"])          # another integrator ran
    assert np.max(np.abs(a["x_m"] - b["x_m"])) < 5e-5
    with pytest.raises(SystemExit):
        main(args + ["--out", str(tmp_path / "c"), "--solver", "euler"])
