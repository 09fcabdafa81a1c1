"""Ingest end to end: statuses and reasons, raw/ untouched, cache, exit codes, simulator."""
from __future__ import annotations

import argparse
import hashlib
import io
import os
import re
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.errors import ParamsError
from pipeline.formats.logrun import LogRun
from pipeline.formats.mcap_sample import write_sample_mcap
from pipeline.formats.parquet import read_run
from pipeline.formats.plc_csv import write_plc_csv
from pipeline.ingest import IngestParams, ingest_paths, load_runs
from pipeline.ingest.checks import normalize
from pipeline.ingest.inventory import INVENTORY_COLUMN_NAMES, read_inventory
from pipeline.schema import SAMPLE_COLUMN_NAMES
from pipeline.stages import ingest as stage
from test_ingest_support import T0_NS, block_bytes, synthetic_run

PARAMS = IngestParams()
SIGNALS = ("x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")


def _sha_tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _write(path: Path, kind: str, meta, cols, **kw) -> Path:
    if kind == "block":
        path.write_bytes(block_bytes(meta, cols, **kw))
    elif kind == "sample":
        buf = io.BytesIO()
        write_sample_mcap(buf, meta, cols, **kw)
        path.write_bytes(buf.getvalue())
    else:
        s = io.StringIO()
        write_plc_csv(s, meta, cols, **kw)
        path.write_text(s.getvalue(), encoding="utf-8")
    return path


def _raw_folder(root: Path) -> tuple[Path, dict[str, tuple[str, str]]]:
    """A raw/ folder with good and bad files; returns it and {file: (status, reason regex)}."""
    raw = root / "raw"
    (raw / "sub").mkdir(parents=True)
    rng = np.random.default_rng(42)
    expect = {}

    def run(run_id, **kw):
        return synthetic_run(3000, rng=rng, run_id=run_id, **kw)

    m, c = run("good-block")
    _write(raw / "a_block.mcap", "block", m, c, chunk_size=30_000)
    expect["a_block.mcap"] = ("ok", "^$")
    m, c = run("good-sample", reservoir=False)
    _write(raw / "b_sample.mcap", "sample", m, c, pressure_reference="gauge")
    expect["b_sample.mcap"] = ("ok", "^$")
    m, c = run("good-csv")
    _write(raw / "c.csv", "csv", m, c)
    expect["c.csv"] = ("ok", "^$")
    _write(raw / "sub" / "dup.mcap", "block", m, c)  # same run_id as c.csv, later in order
    expect["sub/dup.mcap"] = ("rejected", r"run_id 'good-csv' is already used by .*c\.csv")
    m, c = run("truncated")
    data = block_bytes(m, c, chunk_size=30_000)
    (raw / "e_trunc.mcap").write_bytes(data[: len(data) * 2 // 3])
    expect["e_trunc.mcap"] = ("recovered", r"truncated at byte \d+ inside a Chunk record")
    m, c = run("flipped")
    data = bytearray(block_bytes(m, c, chunk_size=30_000))
    data[len(data) // 2] ^= 0x08
    (raw / "f_flip.mcap").write_bytes(bytes(data))
    expect["f_flip.mcap"] = ("recovered", r"chunk at byte \d+ (fails its CRC|does not decomp)")
    m, c = run("../escape")
    _write(raw / "g_traversal.mcap", "block", m, c)
    expect["g_traversal.mcap"] = ("rejected", r"run_id '\.\./escape' is not a plain name")
    m, c = run("gauge-as-abs")
    c = {k: (v - 101325.0 if k.startswith("p_") else v) for k, v in c.items()}
    _write(raw / "h_gauge.mcap", "block", m, c)
    expect["h_gauge.mcap"] = ("rejected", r"p_s_pa: median .* gauge values labelled absolute")
    m, c = run("no-meta")
    del m["experiment"], m["supply_gauge_pa"]
    _write(raw / "i_nometa.mcap", "block", m, c)
    expect["i_nometa.mcap"] = ("rejected", r"missing required run metadata: experiment, "
                                           r"supply_gauge_pa")
    m, c = run("unit-psi")
    _write(raw / "j_psi.csv", "csv", m, c)
    (raw / "j_psi.csv").write_text((raw / "j_psi.csv").read_text().replace("pA [bar]",
                                                                           "pA [psi]"))
    expect["j_psi.csv"] = ("rejected", r"column 'pA' has unknown unit \[psi\]")
    m, c = run("far-out")
    c["x_m"] = c["x_m"] * 1000.0  # mm written as m
    _write(raw / "k_mm.mcap", "block", m, c)
    expect["k_mm.mcap"] = ("rejected", r"column x_m: \d+ value\(s\) outside \[0, stroke_m=0.3\]")
    (raw / "l_random.mcap").write_bytes(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())
    expect["l_random.mcap"] = ("rejected", r"neither MCAP .* nor a PLC CSV")
    (raw / "m_empty.csv").write_bytes(b"")
    expect["m_empty.csv"] = ("rejected", r"is empty \(0 bytes\)")
    (raw / "n_dir.mcap").mkdir()
    expect["n_dir.mcap"] = ("rejected", r"is a directory, not a log file")
    m, c = run("short")
    _write(raw / "o_short.mcap", "block", m, {k: v[:20] for k, v in c.items()})
    expect["o_short.mcap"] = ("rejected", r"run too short: 20 sample\(s\)")
    (raw / "README.txt").write_text("not a log")
    (raw / ".hidden.mcap").write_bytes(b"x")
    return raw, expect


def test_ingest_folder_statuses_reasons_and_raw_untouched(tmp_path):
    raw, expect = _raw_folder(tmp_path)
    before = _sha_tree(raw)
    out = tmp_path / "out"
    summary = ingest_paths([raw], out, PARAMS, cache_dir=tmp_path / "cache")
    assert _sha_tree(raw) == before
    inv = read_inventory(out / "inventory.csv")
    assert tuple(inv.columns) == INVENTORY_COLUMN_NAMES
    got = {str(Path(f).relative_to(raw)): (s, r) for f, s, r in
           zip(inv["file"], inv["status"], inv["reason"])}
    assert set(got) == set(expect)
    for name, (status, pattern) in expect.items():
        assert got[name][0] == status, (name, got[name])
        assert re.search(pattern, got[name][1]), (name, got[name][1])
    assert summary.exit_status == 1
    assert any("README.txt" in i for i in summary.ignored)
    assert any(".hidden.mcap" in i for i in summary.ignored)
    # every ok/recovered run is on disk, schema-valid, and nothing else is
    kept = inv[inv["status"] != "rejected"]
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(
        f"{r}.parquet" for r in kept["run_id"])
    for row, meta, samples in load_runs(out):
        assert tuple(samples.columns) == SAMPLE_COLUMN_NAMES
        assert samples["t_s"].iloc[0] == 0.0 and meta["run_id"] == row["run_id"]
        assert meta["ingest_status"] == row["status"]
    by_run = kept.set_index("run_id")
    rec = by_run.loc["truncated"]
    assert 0.55 < rec["recovered_fraction"] < 0.75 and rec["n_samples"] < 3000
    assert by_run.loc["good-block", "t0_ns"] == T0_NS
    assert by_run.loc["good-block", "sample_rate_hz"] == pytest.approx(1000.0)
    assert by_run.loc["good-block", "meta_operator"] == "Ana; <b>x</b>"
    assert '"custom_key": "kept"' in by_run.loc["good-block", "meta_extra"]
    assert pd.isna(by_run.loc["good-csv", "t0_ns"])
    sha = hashlib.sha256((raw / "a_block.mcap").read_bytes()).hexdigest()
    assert by_run.loc["good-block", "sha256"] == sha


def test_round_trip_keeps_the_arrays_exactly(tmp_path):
    meta, cols = synthetic_run(2500, rng=np.random.default_rng(3))
    _write(tmp_path / "r.mcap", "block", meta, cols, samples_per_block=333)
    ingest_paths([tmp_path / "r.mcap"], tmp_path / "out", PARAMS)
    got_meta, samples = read_run(tmp_path / "out" / "runs" / "syn-01.parquet")
    for name in SIGNALS:
        assert np.array_equal(samples[name].to_numpy(), cols[name], equal_nan=True)
    assert np.array_equal(samples["valve"].to_numpy(), cols["valve"])
    assert np.array_equal(samples["t_s"].to_numpy(), (cols["t_ns"] - cols["t_ns"][0]) / 1e9)
    assert {k: got_meta[k] for k in meta} == meta and got_meta["t0_ns"] == str(T0_NS)


def test_simulator_to_mcap_to_ingest_reproduces_the_simulator_exactly(tmp_path):
    from pipeline.model.params import model_params
    from pipeline.model.scenarios import scenario_specs
    from pipeline.model.simulate import simulate
    from pipeline.params import load_params

    params = load_params(Path(__file__).resolve().parent.parent / "params.yaml")
    model = model_params(params)
    specs = scenario_specs(params, "step-sweep")
    picked = [specs[0], specs[len(specs) // 2], specs[-1]]
    sims = {}
    for spec in picked:
        sim = simulate(model, spec)
        sims[spec.run_id] = sim
        cols = {"t_ns": T0_NS + np.rint(sim.t_s * 1e9).astype(np.int64), "x_m": sim.x_m,
                "p_a_pa": sim.p_a_pa, "p_b_pa": sim.p_b_pa, "p_r_pa": sim.p_r_pa,
                "p_s_pa": sim.p_s_pa, "valve": sim.valve}
        _write(tmp_path / f"{spec.run_id}.mcap", "block", sim.meta, cols)
    summary = ingest_paths([tmp_path], tmp_path / "out", PARAMS)
    assert summary.exit_status == 0, summary.inventory[["file", "reason"]].to_dict("records")
    for row, meta, samples in load_runs(tmp_path / "out"):
        sim = sims[row["run_id"]]
        assert row["source"] == "sim" and row["experiment"] == "step"
        for name in SIGNALS:
            assert np.array_equal(samples[name].to_numpy(), getattr(sim, name))
        assert np.array_equal(samples["valve"].to_numpy(), sim.valve)
        assert np.array_equal(samples["t_s"].to_numpy(), sim.t_s)


# --------------------------------------------------------------------------- checks


def _logrun(cols, meta, fmt="mcap-block"):
    return LogRun(format=fmt, meta=dict(meta), t_ns=np.asarray(cols["t_ns"]), t_absolute=True,
                  signals={k: np.asarray(cols[k], dtype=float) for k in SIGNALS},
                  valve=np.asarray(cols["valve"], dtype=np.int64))


def _mutated(fn, n=1000, **kw):
    meta, cols = synthetic_run(n, rng=np.random.default_rng(9), **kw)
    cols = {k: v.copy() for k, v in cols.items()}
    fn(meta, cols)
    return normalize(_logrun(cols, meta), PARAMS, "x.mcap")


@pytest.mark.parametrize("mutate, status, pattern", [
    (lambda m, c: None, "ok", None),
    (lambda m, c: c["t_ns"].__setitem__(slice(500, 502), c["t_ns"][499]), "rejected",
     r"time not increasing: 2 repeated and 0 backward step\(s\), first at sample 500"),
    (lambda m, c: c["t_ns"].__setitem__(700, c["t_ns"][100]), "rejected",
     r"time not increasing: 0 repeated and 1 backward"),
    (lambda m, c: c["p_a_pa"].__setitem__(3, np.inf), "rejected",
     r"column p_a_pa: 1 infinite value\(s\), first at sample 3"),
    (lambda m, c: c["p_b_pa"].__setitem__(slice(0, 10), np.nan), "ok", None),
    (lambda m, c: c["p_a_pa"].__setitem__([3, 4], [np.inf, -np.inf]), "rejected",
     r"column p_a_pa: 2 infinite value\(s\), first at sample 3"),
    (lambda m, c: c["p_b_pa"].__setitem__(slice(0, 100), np.nan), "rejected",
     r"column p_b_pa: 100 missing value\(s\) \(10.00%\).*max_dropout_fraction"),
    (lambda m, c: c["x_m"].__setitem__(slice(None), np.nan), "rejected",
     r"column x_m: no position values at all"),
    (lambda m, c: c["p_r_pa"].__setitem__(12, -5.0), "rejected",
     r"column p_r_pa: 1 negative absolute pressure\(s\), first at sample 12"),
    (lambda m, c: c["p_s_pa"].__setitem__(slice(None), c["p_s_pa"] * 1000), "rejected",
     r"above max_abs_pressure_pa"),
    (lambda m, c: c["p_s_pa"].__setitem__(slice(None), c["p_s_pa"] + 101325.0), "rejected",
     r"absolute values labelled gauge"),
    (lambda m, c: [c[k].__setitem__(slice(None), c[k] - 101325.0) for k in
                   ("p_a_pa", "p_b_pa")], "rejected", r"vented chamber's median pressure"),
    (lambda m, c: c["x_m"].__setitem__(5, 0.35), "rejected",
     r"column x_m: 1 value\(s\) outside \[0, stroke_m=0.3\] \+- 0.01 m, first at sample 5"),
    (lambda m, c: (m.pop("stroke_m"), c["x_m"].__setitem__(5, 3.5)), "rejected",
     r"outside \+-position_limit_m=2 m \(no stroke_m\)"),
    (lambda m, c: c["valve"].__setitem__(9, 2), "rejected",
     r"column valve: 1 value\(s\) other than 0/1, first at sample 9 \(value 2\)"),
    (lambda m, c: m.__setitem__("experiment", "ramp"), "rejected", r"experiment='ramp'"),
    (lambda m, c: m.__setitem__("run_id", "a/b"), "rejected", r"run_id 'a/b' is not a plain"),
    (lambda m, c: m.__setitem__("supply_gauge_pa", "5 bar"), "rejected",
     r"supply_gauge_pa='5 bar' is not a number"),
    (lambda m, c: m.__setitem__("source", "simulated"), "rejected", r"source='simulated'"),
])
def test_checks(mutate, status, pattern):
    result = _mutated(mutate)
    assert result.status == status, result.reasons
    if pattern:
        assert any(re.search(pattern, r) for r in result.reasons), result.reasons
        assert result.samples is None
    else:
        assert result.samples is not None and len(result.samples) == 1000


def test_finite_values_whose_sum_overflows_are_neither_infinite_nor_missing():
    def huge(meta, cols):
        cols["p_r_pa"][[7, 8]] = 1.7e308

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning either
        result = _mutated(huge)
    assert result.findings["n_dropouts"] == 0
    assert [r for r in result.reasons if "p_r_pa" in r] == [
        "column p_r_pa: 2 value(s) above max_abs_pressure_pa=5e+06, first at sample 7 "
        "(1.7e+308 Pa): wrong unit?"]


def test_exact_duplicates_are_removed_and_the_run_is_marked_recovered():
    meta, cols = synthetic_run(1000, rng=np.random.default_rng(1))
    idx = np.r_[0:600, 400:600, 600:1000]  # a block of 200 samples logged twice
    dup = {k: v[idx] for k, v in cols.items()}
    result = normalize(_logrun(dup, meta), PARAMS, "dup.mcap")
    assert result.status == "recovered"
    assert result.findings["n_duplicates_removed"] == 200
    assert any("removed 200 duplicated sample(s)" in r for r in result.reasons)
    assert np.array_equal(result.samples["p_a_pa"].to_numpy(), cols["p_a_pa"])


def test_gaps_jitter_and_rate_are_measured():
    meta, cols = synthetic_run(2000, rng=np.random.default_rng(2))
    keep = np.r_[0:1000, 1250:2000]  # 250 ms missing
    jitter = np.random.default_rng(3).integers(-20_000, 20_000, keep.size)
    cols = {k: v[keep] for k, v in cols.items()}
    cols["t_ns"] = cols["t_ns"] + jitter
    result = normalize(_logrun(cols, meta), PARAMS, "gap.mcap")
    f = result.findings
    assert result.status == "ok" and f["n_gaps"] == 1
    assert f["longest_gap_s"] == pytest.approx(0.251, abs=1e-4)
    assert f["sample_rate_hz"] == pytest.approx(1000.0, rel=1e-3)
    assert 1e-5 < f["dt_jitter_s"] < 2e-5  # std of a difference of two U(-20, 20) us: 16 us
    assert any("1 gap(s) longer than 3.0 x the median" in n for n in result.notes)


def test_params_are_checked():
    from pipeline.params import build
    with pytest.raises(ParamsError, match=r"ingest.gap_factor=1.0 must be > 1"):
        build(IngestParams, {"gap_factor": 1.0}, "ingest")
    with pytest.raises(ParamsError, match=r"unknown parameter\(s\) tolerance"):
        build(IngestParams, {"tolerance": 1.0}, "ingest")
    with pytest.raises(ParamsError, match=r"max_dropout_fraction=1.5 must be in \[0, 1\]"):
        build(IngestParams, {"max_dropout_fraction": 1.5}, "ingest")


# --------------------------------------------------------------------------- cache, files


def test_unchanged_files_come_from_the_cache_without_being_read(tmp_path, monkeypatch):
    raw = tmp_path / "raw"
    raw.mkdir()
    for i in range(3):
        meta, cols = synthetic_run(1500, rng=np.random.default_rng(i), run_id=f"r{i}")
        _write(raw / f"r{i}.mcap", "block", meta, cols)
    cache = tmp_path / "cache"
    first = ingest_paths([raw], tmp_path / "out", PARAMS, cache_dir=cache)
    assert first.cache_hits == 0 and first.exit_status == 0
    inv1 = (tmp_path / "out" / "inventory.csv").read_bytes()

    import pipeline.ingest.api as api
    calls = []
    real_read, real_hash = api.read_log, api.file_sha256
    monkeypatch.setattr(api, "read_log", lambda *a, **k: calls.append(a) or real_read(*a, **k))
    monkeypatch.setattr(api, "file_sha256", lambda p: calls.append(p) or real_hash(p))
    import shutil
    shutil.rmtree(tmp_path / "out")  # what dvc repro does to a stage's outputs
    second = ingest_paths([raw], tmp_path / "out", PARAMS, cache_dir=cache)
    assert second.cache_hits == 3 and calls == []
    assert (tmp_path / "out" / "inventory.csv").read_bytes() == inv1
    assert len(list((tmp_path / "out" / "runs").glob("*.parquet"))) == 3

    meta, cols = synthetic_run(1500, rng=np.random.default_rng(7), run_id="r1")
    _write(raw / "r1.mcap", "block", meta, cols)  # changed content
    (raw / "r0.mcap").unlink()                    # and one file gone
    third = ingest_paths([raw], tmp_path / "out", PARAMS, cache_dir=cache)
    assert third.cache_hits == 1 and len(calls) == 2  # r1 hashed and read again
    assert sorted(p.name for p in (tmp_path / "out" / "runs").iterdir()) == ["r1.parquet",
                                                                            "r2.parquet"]
    # other parameters: nothing reused
    fourth = ingest_paths([raw], tmp_path / "out", IngestParams(gap_factor=5.0),
                          cache_dir=cache)
    assert fourth.cache_hits == 0


def test_unreadable_and_missing_files_are_rejected_with_the_os_reason(tmp_path, monkeypatch):
    meta, cols = synthetic_run(1000)
    good = _write(tmp_path / "locked.mcap", "block", meta, cols)
    os.symlink(tmp_path / "nowhere.mcap", tmp_path / "dangling.mcap")
    real_open = os.open

    def no_permission(path, *a, **k):  # root may open anything: the refusal is simulated
        if str(path).endswith("locked.mcap"):
            raise PermissionError(13, "Permission denied", str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(os, "open", no_permission)
    summary = ingest_paths([good, tmp_path / "dangling.mcap", tmp_path / "absent.csv"],
                           tmp_path / "out", PARAMS)
    reasons = dict(zip(summary.inventory["file"], summary.inventory["reason"]))
    assert reasons[str(good)] == "cannot be opened (Permission denied)"
    assert reasons[str(tmp_path / "dangling.mcap")] == "cannot be opened (No such file or directory)"
    assert reasons[str(tmp_path / "absent.csv")] == "cannot be opened (No such file or directory)"
    assert (summary.inventory["status"] == "rejected").all()
    (tmp_path / "given.mcap").mkdir()
    summary = ingest_paths([tmp_path / "given.mcap"], tmp_path / "out2", PARAMS)
    assert summary.inventory["reason"].tolist() == ["is a directory, not a log file"]


# --------------------------------------------------------------------------- command


def _args(*argv):
    p = argparse.ArgumentParser()
    stage.add_arguments(p)
    return p.parse_args([str(a) for a in argv])


def test_command_exit_status(tmp_path, capsys):
    params = tmp_path / "params.yaml"
    params.write_text("ingest:\n  min_samples: 10\n")
    raw = tmp_path / "raw"
    raw.mkdir()
    meta, cols = synthetic_run(1000)
    _write(raw / "ok.csv", "csv", meta, cols, sep=",", decimal=".")
    assert stage.run(_args(raw, "--out", tmp_path / "o1", "--params", params)) == 0
    (raw / "bad.mcap").write_bytes(b"\x89MCAP0\r\n garbage")
    assert stage.run(_args(raw, "--out", tmp_path / "o2", "--params", params)) == 1
    err = capsys.readouterr().err
    assert "rejected: " in err and "bad.mcap" in err and "1 ok, 0 recovered, 1 rejected" in err
    assert stage.run(_args(raw, "--out", tmp_path / "o3", "--params", params,
                           "--exit-zero")) == 0
    assert (tmp_path / "o3" / "inventory.csv").is_file()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert stage.run(_args(empty, "--out", tmp_path / "o4", "--params", params)) == 2
    params.write_text("ingest:\n  gap_factor: 0.5\n")
    with pytest.raises(ParamsError, match="gap_factor"):  # cli.main turns this into exit 2
        stage.run(_args(raw, "--out", tmp_path / "o5", "--params", params))
    params.write_text("other: {}\n")   # the defaults fill what a file leaves out, not a typo
    with pytest.raises(ParamsError, match="unknown block.*other"):
        stage.run(_args(raw, "--out", tmp_path / "o6", "--params", params))


def test_random_damage_never_raises_out_of_ingest(tmp_path):
    """Cuts, bit flips and overwritten spans, in both MCAP layouts and CSV: always a row."""
    from pipeline.ingest.api import ingest_file

    meta, cols = synthetic_run(1200, rng=np.random.default_rng(4))
    sources = {"block.mcap": block_bytes(meta, cols, samples_per_block=100, chunk_size=8_000)}
    buf = io.BytesIO()
    write_sample_mcap(buf, meta, cols, chunk_size=8_000)
    sources["sample.mcap"] = buf.getvalue()
    s = io.StringIO()
    write_plc_csv(s, meta, cols)
    sources["plc.csv"] = s.getvalue().encode()
    rng = np.random.default_rng(12)
    for name, data in sources.items():
        for trial in range(40):
            bad = bytearray(data)
            kind = trial % 3
            if kind == 0:
                bad = bad[: int(rng.integers(0, len(bad)))]
            elif kind == 1:
                for pos in rng.integers(0, len(bad), 3):
                    bad[pos] ^= 1 << int(rng.integers(0, 8))
            else:
                start = int(rng.integers(0, len(bad)))
                span = rng.integers(0, 256, 64, dtype=np.uint8).tobytes()
                bad[start:start + 64] = span
            path = tmp_path / f"{trial}_{name}"
            path.write_bytes(bytes(bad))
            row, meta_out, samples = ingest_file(path, PARAMS)
            assert row["status"] in ("ok", "recovered", "rejected")
            assert (samples is None) == (row["status"] == "rejected")
            if samples is not None:
                assert len(samples) <= 1200
            else:
                assert row["reason"]
