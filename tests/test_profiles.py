"""Rig profiles (issue 26, items 1 and 4): validation that names the key, shipped profiles by
name, folder profiles, sidecar metadata, the cache key, --profile on ingest and analyze, and
rejections that say what to write."""
from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import pytest
import yaml

from pipeline.formats.profile import (ProfileError, parse_profile, resolve_profile,
                                      shipped_profiles)
from pipeline.ingest import IngestParams, ingest_paths
from pipeline.stages import analyze as analyze_stage
from pipeline.stages import ingest as ingest_stage

ROOT = Path(__file__).resolve().parents[1]
TIA = ROOT / "tests/data/dialects/tia-trace"


@pytest.mark.parametrize("text, key, problem", [
    ("dialect: tia-portal\n", "dialect", "not a dialect; expected one of"),
    ("dialect: csv\ncolums: {}\n", "colums", "unknown key"),
    ("csv: {delimiter: '|'}\n", "csv.delimiter", "expected one of"),
    ("csv: {decimal: ',', delimiter: ','}\n", "csv.decimal", "also the delimiter"),
    ("csv: {header_row: -1}\n", "csv.header_row", "integer >= 0"),
    ("csv: {header_match: '(['}\n", "csv.header_match", "not a regular expression"),
    ("time: {name: t, unit: hours}\n", "time.unit", "unknown unit 'hours'"),
    ("time: {name: t}\n", "time.unit", "missing"),
    ("columns: {x: {name: a}}\n", "columns.x", "not a rig field"),
    ("columns: {x_m: {unit: mm}}\n", "columns.x_m.name", "missing"),
    ("columns: {x_m: {name: a, unit: furlong}}\n", "columns.x_m.unit", "unknown unit"),
    ("columns: {p_a_pa: {name: a, unit: bar, reference: relative}}\n",
     "columns.p_a_pa.reference", "gauge or absolute"),
    ("columns: {x_m: {name: a, unit: mm, reference: gauge}}\n", "columns.x_m.reference",
     "only pressures"),
    ("columns: {x_m: {name: a, unit: mm, scale: 0}}\n", "columns.x_m.scale", "must not be 0"),
    ("columns: {x_m: {name: a, unit: mm, scale: big}}\n", "columns.x_m.scale", "a number"),
    ("columns: {valve: {derive: guess}}\n", "columns.valve.derive", "expected 'motion'"),
    ("columns: {x_m: {derive: motion}}\n", "columns.x_m.derive", "only the valve"),
    ("columns: {valve: {name: v, threshold: high}}\n", "columns.valve.threshold", "a number"),
    ("dialect: ros2\ncolumns: {x_m: {name: a}}\n", "columns.x_m", "needs 'topic' and 'field'"),
    ("dialect: ros2\ncsv: {decimal: ','}\n", "csv", "MCAP"),
    ("join: {tolerance_ms: -1}\n", "join.tolerance_ms", ">= 0"),
    ("metadata: {rig_id: [1, 2]}\n", "metadata.rig_id", "plain value"),
])
def test_profile_errors_name_the_key(text, key, problem):
    with pytest.raises(ProfileError) as exc:
        parse_profile(text, "lab.yaml")
    assert exc.value.key == key
    assert problem in str(exc.value) and str(exc.value).startswith("lab.yaml: " + key)


def test_yaml_syntax_error_names_the_line():
    with pytest.raises(ProfileError, match=r"lab.yaml: is not valid YAML \(line 2\)"):
        parse_profile("dialect: csv\ncolumns: {x_m: {name: a[0]}\n", "lab.yaml")


def test_shipped_profiles_load_by_name_and_a_user_profile_overrides_its_dialect():
    for name in shipped_profiles():
        assert resolve_profile(name).dialect == (name if name != "evazillen-friction" else "csv")
    prof = parse_profile("dialect: twincat-scope\ncsv: {decimal: ','}\n", "p.yaml")
    assert prof.csv.decimal == "," and prof.csv.time_per_channel   # the rest from the dialect
    ros = parse_profile("dialect: ros2\ncolumns:\n  p_b_pa: null\n  p_r_pa: {topic: /r, field: "
                        "fluid_pressure, unit: Pa, reference: absolute}\n", "p.yaml")
    assert "p_b_pa" not in ros.columns and ros.columns["p_r_pa"].topic == "/r"
    assert ros.columns["x_m"].topic == "/joint_states"
    with pytest.raises(ProfileError, match="not a shipped profile"):
        resolve_profile("no-such-profile")


def _tia_copy(folder: Path, *, profile: bool = True, sidecar: bool = True) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    log = folder / "cyl_trace.csv"
    shutil.copy(TIA / "cyl_trace.csv", log)
    if profile:
        shutil.copy(TIA / "aircap-profile.yaml", folder / "aircap-profile.yaml")
    if sidecar:
        shutil.copy(TIA / "cyl_trace.csv.run.yaml", folder / "cyl_trace.csv.run.yaml")
    return log


def test_folder_profile_above_the_log_is_used_and_the_nearest_wins(tmp_path):
    raw = tmp_path / "raw"
    log = _tia_copy(raw / "rig-03" / "2026-12-12", profile=False)
    shutil.copy(TIA / "aircap-profile.yaml", raw / "rig-03" / "aircap-profile.yaml")
    row = ingest_paths([raw], tmp_path / "out", IngestParams()).inventory.iloc[0]
    assert row["status"] == "ok", row["reason"]
    # a nearer profile that maps a column the file does not have: that one is used
    (log.parent / "aircap-profile.yaml").write_text(
        (TIA / "aircap-profile.yaml").read_text().replace("rPressS", "rPressX"))
    row = ingest_paths([raw], tmp_path / "out2", IngestParams()).inventory.iloc[0]
    assert row["status"] == "rejected"
    assert "columns.p_s_pa.name '\"DB_Cyl\".rPressX' is not in the header row (line 1)" \
        in row["reason"]
    assert "'\"DB_Cyl\".rPressS'" in row["reason"]         # the columns found are listed


def test_invalid_folder_profile_rejects_its_files_naming_the_key(tmp_path):
    log = _tia_copy(tmp_path / "raw" / "rig-03")
    (log.parent / "aircap-profile.yaml").write_text("dialect: tia-trace\ncolumns: {x_m: "
                                                    "{name: a, unit: inch}}\n")
    row = ingest_paths([tmp_path / "raw"], tmp_path / "out", IngestParams()).inventory.iloc[0]
    assert row["status"] == "rejected"
    assert "its folder profile is not valid" in row["reason"]
    assert "columns.x_m.unit: unknown unit 'inch'" in row["reason"]


def test_sidecar_fills_metadata_and_must_not_contradict_the_log(tmp_path):
    log = _tia_copy(tmp_path / "raw")
    side = log.with_name(log.name + ".run.yaml")
    meta = yaml.safe_load(side.read_text())
    row = ingest_paths([tmp_path / "raw"], tmp_path / "o1", IngestParams()).inventory.iloc[0]
    assert row["status"] == "ok" and row["meta_stroke_m"] == str(meta["stroke_m"])
    # the profile's metadata is a default; the sidecar wins over it
    prof_text = (TIA / "aircap-profile.yaml").read_text() + "metadata: {stroke_m: 0.5, bore_m: 0.04}\n"
    (log.parent / "aircap-profile.yaml").write_text(prof_text)
    side_meta = dict(meta)
    side_meta.pop("bore_m")
    side.write_text(yaml.safe_dump(side_meta))
    row = ingest_paths([tmp_path / "raw"], tmp_path / "o2", IngestParams()).inventory.iloc[0]
    assert row["meta_stroke_m"] == str(meta["stroke_m"]) and row["meta_bore_m"] == "0.04"
    assert "run metadata from the profile: bore_m" in row["notes"]
    # without the sidecar the run has no run_id: rejected, naming the key
    side.unlink()
    row = ingest_paths([tmp_path / "raw"], tmp_path / "o3", IngestParams()).inventory.iloc[0]
    assert row["status"] == "rejected" and "run_id" in row["reason"]
    # a log with its own metadata that the sidecar contradicts
    text = "# run_id=lab_run_1\n" + (TIA / "cyl_trace.csv").read_text()
    log.write_text(text)
    (log.parent / "aircap-profile.yaml").write_text(
        (TIA / "aircap-profile.yaml").read_text() + "csv: {comment: '#'}\n")
    side.write_text(yaml.safe_dump(meta))
    row = ingest_paths([tmp_path / "raw"], tmp_path / "o4", IngestParams()).inventory.iloc[0]
    assert row["status"] == "rejected"
    assert ("metadata run_id='lab_run_1' in the log but run_id='emu-01_fixture_tia-trace' in "
            "cyl_trace.csv.run.yaml") in row["reason"]


def test_cache_key_covers_the_profile_and_the_sidecar(tmp_path):
    log = _tia_copy(tmp_path / "raw")
    cache = tmp_path / "cache"
    first = ingest_paths([tmp_path / "raw"], tmp_path / "o", IngestParams(), cache_dir=cache)
    assert first.inventory.iloc[0]["status"] == "ok" and first.cache_hits == 0
    again = ingest_paths([tmp_path / "raw"], tmp_path / "o", IngestParams(), cache_dir=cache)
    assert again.cache_hits == 1
    side = log.with_name(log.name + ".run.yaml")
    meta = yaml.safe_load(side.read_text())
    side.write_text(yaml.safe_dump({**meta, "run_id": "renamed_by_sidecar"}))
    changed = ingest_paths([tmp_path / "raw"], tmp_path / "o", IngestParams(), cache_dir=cache)
    assert changed.cache_hits == 0
    assert changed.inventory.iloc[0]["run_id"] == "renamed_by_sidecar"
    (log.parent / "aircap-profile.yaml").write_text(
        (TIA / "aircap-profile.yaml").read_text().replace("rPressS", "rPressX"))
    changed = ingest_paths([tmp_path / "raw"], tmp_path / "o", IngestParams(), cache_dir=cache)
    assert changed.cache_hits == 0 and changed.inventory.iloc[0]["status"] == "rejected"


def _run(stage, argv) -> int:
    parser = argparse.ArgumentParser()
    stage.add_arguments(parser)
    return stage.run(parser.parse_args(argv))


def test_profile_option_on_ingest_and_analyze(tmp_path, capsys):
    log = _tia_copy(tmp_path / "raw", profile=False)
    assert _run(ingest_stage, [str(log), "--out", str(tmp_path / "a")]) == 1   # rejected
    assert _run(ingest_stage, [str(log), "--out", str(tmp_path / "b"), "--profile",
                               str(TIA / "aircap-profile.yaml")]) == 0
    # a shipped dialect by name: its default columns are not this file's -> rejected, saying so
    assert _run(ingest_stage, [str(log), "--out", str(tmp_path / "c"), "--profile",
                               "tia-trace"]) == 1
    assert "maps no source to x_m" in capsys.readouterr().err
    assert _run(ingest_stage, [str(log), "--out", str(tmp_path / "d"), "--profile",
                               str(tmp_path / "missing.yaml")]) == 2
    assert "--profile" in capsys.readouterr().err
    status = _run(analyze_stage, [str(log), "--out", str(tmp_path / "e"), "--profile",
                                  str(TIA / "aircap-profile.yaml")])
    assert status in (0, 1)   # cyclic run: no step fits
    assert (tmp_path / "e" / "strokes.csv").is_file()
    import pandas as pd
    strokes = pd.read_csv(tmp_path / "e" / "strokes.csv")
    assert len(strokes) >= 2      # out and back in 6.5 s


def test_plc_csv_with_a_missing_column_names_the_profile_key(tmp_path):
    path = tmp_path / "plc.csv"
    path.write_text("# run_id=x\nTime [ms];Position [mm];Druck A [bar];pB [bar];pS [bar];Valve\n"
                    "0;1;0;0;0;0\n")
    row = ingest_paths([path], tmp_path / "o", IngestParams()).inventory.iloc[0]
    assert "missing column(s) pA" in row["reason"]
    assert "columns.p_a_pa: {name: ...}" in row["reason"]


@pytest.mark.parametrize("with_profile", [True, False])
def test_p_atm_from_the_sidecar_converts_gauge_pressures(tmp_path, with_profile):
    """A gauge export whose ambient pressure is in the sidecar: the pressures are made
    absolute with it (profile read and a plain PLC export alike)."""
    if with_profile:
        log = _tia_copy(tmp_path / "raw")
    else:
        log = tmp_path / "raw" / "plc.csv"
        log.parent.mkdir()
        log.write_text((ROOT / "raw/emulated/emu-01_20261212T0322_step_ps5_pr0.csv").read_text()
                       .replace("# p_atm_pa=101325\n", ""))
    side = log.with_name(log.name + ".run.yaml")
    base = yaml.safe_load(side.read_text()) if side.is_file() else {}
    base.pop("p_atm_pa", None)
    side.write_text(yaml.safe_dump(base))
    o1 = ingest_paths([tmp_path / "raw"], tmp_path / "o1", IngestParams())
    side.write_text(yaml.safe_dump({**base, "p_atm_pa": 95000}))
    o2 = ingest_paths([tmp_path / "raw"], tmp_path / "o2", IngestParams())
    from pipeline.formats.parquet import read_run
    r1, r2 = o1.inventory.iloc[0], o2.inventory.iloc[0]
    assert r1["status"] != "rejected" and r2["status"] != "rejected", (r1["reason"], r2["reason"])
    _, s1 = read_run(tmp_path / "o1" / r1["run_file"])
    _, s2 = read_run(tmp_path / "o2" / r2["run_file"])
    for p in ("p_a_pa", "p_b_pa", "p_s_pa"):
        assert (s1[p] - s2[p]).abs().max() == pytest.approx(101325.0 - 95000.0, abs=1e-6)
    assert "made absolute with p_atm_pa=95000" in r2["notes"]
