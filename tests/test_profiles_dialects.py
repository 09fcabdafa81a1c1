"""Each shipped CSV dialect reads its fixture through its profile (issue 26, items 1 and 3).

The fixtures in tests/data/dialects/<dialect>/ are the SYNTHETIC emulated run
emu-01_20261212T0300_cyclic_atmosphere written in each tool's layout (make_fixtures.py; the
documents they follow are in tests/data/README.md), each with its folder profile and sidecar.
The TwinCAT Scope tests also read two real TC3 exports from pytcs (BSD-3-Clause).
"""
from __future__ import annotations

import gzip
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline.formats.dialects import read_profiled_csv
from pipeline.formats.parquet import read_run
from pipeline.formats.profile import parse_profile, resolve_profile, shipped_profiles
from pipeline.formats.sniff import read_log
from pipeline.ingest import IngestParams, ingest_paths

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
DIALECTS = ("twincat-scope", "tia-trace", "codesys-trace", "labview-lvm", "diadem", "pandas-csv")
SOURCE = ROOT / "raw/emulated/emu-01_20261212T0300_cyclic_atmosphere.mcap"


@pytest.fixture(scope="module")
def source():
    """The emulated run the fixtures were written from, at the fixtures' samples (10 ms)."""
    run = read_log(SOURCE)
    keep = slice(0, 3251, 5)
    return ((run.t_ns[keep] - run.t_ns[0]), {k: v[keep] for k, v in run.signals.items()},
            run.valve[keep])


@pytest.fixture(scope="module")
def ingested(tmp_path_factory):
    out = tmp_path_factory.mktemp("ingest")
    summary = ingest_paths([DATA / "dialects"], out, IngestParams())
    return out, summary.inventory.set_index("file")


def test_every_shipped_profile_has_a_fixture():
    assert set(shipped_profiles()) == set(DIALECTS) | {"ros2", "evazillen-friction"}
    for d in DIALECTS:
        assert (DATA / "dialects" / d / "aircap-profile.yaml").is_file()


@pytest.mark.parametrize("dialect", DIALECTS)
def test_dialect_reads_through_its_folder_profile(dialect, ingested, source):
    out, inv = ingested
    rows = inv[[Path(f).parent.name == dialect for f in inv.index]]
    assert len(rows) == 1
    row = rows.iloc[0]
    assert row["status"] == "ok", row["reason"]
    assert row["format"] == f"profile-{dialect}"
    assert row["run_id"] == f"emu-01_fixture_{dialect}"      # from the sidecar
    assert "from " in row["notes"] and ".run.yaml" in row["notes"]
    meta, samples = read_run(out / row["run_file"])
    t_ns, sig, valve = source
    assert len(samples) == t_ns.size
    np.testing.assert_allclose(samples["t_s"], t_ns / 1e9, atol=1e-6)
    np.testing.assert_allclose(samples["x_m"], sig["x_m"], atol=2e-6)     # 5 decimals of mm
    for p in ("p_a_pa", "p_b_pa", "p_s_pa"):
        np.testing.assert_allclose(samples[p], sig[p], atol=2.0)          # 1e-5 bar
    assert samples["p_r_pa"].isna().all()
    if dialect == "diadem":   # no command in the export: derived, and marked so
        assert meta["valve_source"] == "derived-from-motion"
        assert "derived from the motion" in row["notes"]
        edges = np.flatnonzero(np.diff(samples["valve"].to_numpy()))
        true_edges = np.flatnonzero(np.diff(valve))
        # the derived command switches where the motion starts: within 0.2 s of the command
        assert len(edges) == len(true_edges) == 3     # out, back, out
        assert np.all(np.abs(t_ns[edges] - t_ns[true_edges]) < 0.2e9)
    else:
        assert meta["valve_source"] == "measured"
        np.testing.assert_array_equal(samples["valve"], valve)


def test_lvm_threshold_and_scale_are_applied():
    """The LVM fixture holds the position in volts (35 mm/V) and the valve coil voltage."""
    prof = resolve_profile(DATA / "dialects/labview-lvm/aircap-profile.yaml")
    path = DATA / "dialects/labview-lvm/cyl.lvm"
    run = read_profiled_csv(path.read_bytes(), str(path), prof)
    assert run.signals["x_m"].max() == pytest.approx(0.35, abs=1e-4)
    assert set(np.unique(run.valve)) == {0, 1}
    unscaled = parse_profile((DATA / "dialects/labview-lvm/aircap-profile.yaml").read_text()
                             .replace("scale: 35.0", "scale: 1.0"), "p.yaml")
    assert read_profiled_csv(path.read_bytes(), str(path), unscaled).signals["x_m"].max() \
        == pytest.approx(0.01, abs=1e-4)


# --------------------------------------------------------------------------- real exports

TC3 = DATA / "twincat-scope"
TC3_PROFILE = """
dialect: twincat-scope
columns:
  x_m:    {name: var_REAL64, unit: mm}
  p_a_pa: {name: var_INT16, unit: kPa, reference: gauge}
  p_b_pa: {name: var_UINT16, unit: kPa, reference: absolute}
  p_s_pa: {name: var_UINT32, unit: Pa, reference: absolute, scale: 2.0, offset: 1.0}
  valve:  {name: var_BIT}
"""


def test_real_twincat_export_reads_channels_by_name():
    """pytcs' tc3_scope_3_4_3145_3_noOS.csv (TwinCAT 3.4.3145, ';' separated, CRLF): each
    channel is a ramp of its time in ms (pytcs asserts value = time index), 1000 samples."""
    path = TC3 / "tc3_scope_3_4_3145_3_noOS.csv"
    run = read_profiled_csv(path.read_bytes(), str(path), parse_profile(TC3_PROFILE, "p.yaml"))
    assert run.n_samples == 1000
    np.testing.assert_array_equal(run.t_ns, np.arange(1000) * 1_000_000)
    np.testing.assert_allclose(run.signals["x_m"], np.arange(1000) * 1e-3)
    # var_INT16 counts up like the others; gauge kPa -> absolute Pa
    np.testing.assert_allclose(run.signals["p_a_pa"], np.arange(1000) * 1e3 + 101325.0)
    np.testing.assert_allclose(run.signals["p_s_pa"], np.arange(1000) * 2.0 + 1.0)
    assert run.valve[0] == 0 and (run.valve[1:] == 1).all()      # var_BIT: 0, then 1
    assert any("not mapped" in n for n in run.notes)


def test_real_twincat_export_joins_channels_of_other_sample_times(tmp_path):
    """pytcs' default export (tab separated, decimal comma, 'EOF' line): func_OS is sampled at
    0.2 ms, func_freesample at 5 ms; both are joined on var_REAL64's 1 ms times within
    join.tolerance_ms, the 5 ms channel leaving 4 of 5 samples empty (said in the notes)."""
    path = tmp_path / "tc3_default.csv"
    path.write_bytes(gzip.decompress((TC3 / "tc3_scope_3_4_3145_3-default.csv.gz").read_bytes()))
    text = TC3_PROFILE.replace("var_INT16", "func_OS").replace("var_UINT16", "func_freesample")
    with pytest.raises(Exception, match=r"'0,2', not a number .*csv.decimal"):
        read_profiled_csv(path.read_bytes(), str(path), parse_profile(text, "p.yaml"))
    prof = parse_profile(text + 'csv: {decimal: ","}\n', "p.yaml")
    run = read_profiled_csv(path.read_bytes(), str(path), prof)
    assert run.n_samples == 1000
    t_ms = run.t_ns / 1e6
    np.testing.assert_allclose(run.signals["p_a_pa"] - 101325.0, t_ms * 1e3)   # func_OS = t
    p_b = run.signals["p_b_pa"]
    assert np.isnan(p_b).sum() == 800
    assert any("800 of 1000 samples have no value within join.tolerance_ms" in n
               for n in run.notes)


def test_unknown_export_says_what_a_profile_must_map(tmp_path):
    """Without a profile a dialect fixture is rejected naming the first row as read, the
    required fields and the profile keys (item 4)."""
    for d in ("tia-trace", "diadem"):
        src = next(p for p in (DATA / "dialects" / d).iterdir() if p.suffix == ".csv")
        shutil.copy(src, tmp_path / src.name)
    summary = ingest_paths([tmp_path], tmp_path / "out", IngestParams())
    inv = summary.inventory
    assert (inv["status"] == "rejected").all()
    for reason in inv["reason"]:
        assert "the first row as read" in reason
        assert "x_m, p_a_pa, p_b_pa, p_s_pa, valve" in reason
        assert "columns: {x_m: {name: ..., unit: mm}" in reason
        assert "aircap-profile.yaml" in reason
    tia = inv[inv["file"].str.endswith("cyl_trace.csv")]["reason"].iloc[0]
    assert '"DB_Cyl"".rPosition' in tia


@pytest.mark.parametrize("dialect, name", [("labview-lvm", "cyl.lvm"),
                                           ("twincat-scope", "cyl_scope.csv"),
                                           ("pandas-csv", "cyl_pandas.csv")])
def test_unknown_export_names_the_dialect_its_first_lines_give_away(tmp_path, dialect, name):
    shutil.copy(DATA / "dialects" / dialect / name, tmp_path / name)
    row = ingest_paths([tmp_path], tmp_path / "out", IngestParams()).inventory.iloc[0]
    assert row["status"] == "rejected" and f"dialect: {dialect};" in row["reason"]
