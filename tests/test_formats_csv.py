"""PLC CSV export: every legal variant parses to the same table; bad exports are named."""
from __future__ import annotations

import io

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.errors import InputFileError
from pipeline.formats.plc_csv import DEFAULT_ORDER, read_plc_csv, write_plc_csv
from pipeline.formats.sniff import sniff
from test_ingest_support import synthetic_run

SIGNALS = ("x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")
META, COLS = synthetic_run(300, rng=np.random.default_rng(21))
META_NO_PR, COLS_NO_PR = synthetic_run(300, rng=np.random.default_rng(22), reservoir=False)


def _csv(meta, cols, **kw) -> bytes:
    s = io.StringIO()
    write_plc_csv(s, meta, cols, **kw)
    return s.getvalue().encode("utf-8")


def _check(run, meta, cols):
    assert run.format == "plc-csv" and not run.t_absolute
    assert run.meta == {k: v.strip() for k, v in meta.items()}
    assert np.array_equal(run.t_ns, cols["t_ns"] - cols["t_ns"][0])
    assert np.array_equal(run.valve, cols["valve"])
    for name in SIGNALS:
        # unit conversions round at the last bit: 1e-9 m and 1e-6 Pa are far below any sensor
        np.testing.assert_allclose(run.signals[name], cols[name], rtol=1e-12,
                                   atol=1e-6 if name != "x_m" else 1e-9)


variants = st.fixed_dictionaries({
    "format": st.sampled_from([(";", ","), (";", "."), (",", ".")]),
    "time_unit": st.sampled_from(["ms", "s"]),
    "position_unit": st.sampled_from(["mm", "m"]),
    "pressure_unit": st.sampled_from(["bar", "kPa", "Pa", "MPa"]),
    "order": st.permutations(DEFAULT_ORDER),
    "reservoir": st.booleans(),
    "crlf": st.booleans(),
    "bom": st.booleans(),
    "extra_meta": st.dictionaries(st.from_regex(r"[a-z][a-z0-9_]{0,8}", fullmatch=True),
                                  st.text(st.characters(blacklist_categories=("Cc", "Cs"),
                                                        blacklist_characters="\n\r"),
                                           max_size=12).map(str.strip),
                                  max_size=3),
})


@settings(max_examples=60, deadline=None)
@given(variants)
def test_every_csv_variant_parses_to_the_same_table(v):
    meta, cols = (META, COLS) if v["reservoir"] else (META_NO_PR, COLS_NO_PR)
    meta = {**{k: x for k, x in v["extra_meta"].items() if k not in meta}, **meta}
    sep, decimal = v["format"]
    data = _csv(meta, cols, sep=sep, decimal=decimal, time_unit=v["time_unit"],
                position_unit=v["position_unit"], pressure_unit=v["pressure_unit"],
                column_order=v["order"])
    if v["crlf"]:
        data = data.replace(b"\n", b"\r\n")
    if v["bom"]:
        data = b"\xef\xbb\xbf" + data
    assert sniff(data[:4096]) == "plc-csv"
    run = read_plc_csv(io.BytesIO(data), "v.csv")
    _check(run, meta, cols)
    if not v["reservoir"]:
        assert b"pR" not in data


def test_the_spec_example_parses():
    text = ("# rig_id=rig-01\n# run_id=rig-01_20261212T0312_step_p250\n# experiment=step\n"
            "# exhaust=reservoir\n# supply_gauge_pa=500000\n# reservoir_initial_gauge_pa=250000\n"
            "Time [ms];Position [mm];pA [bar];pB [bar];pR [bar];pS [bar];Valve\n"
            "0;0,12;0,00;5,01;2,50;5,02;0\n2;0,12;0,00;5,01;2,50;5,02;0\n")
    run = read_plc_csv(io.BytesIO(text.encode()), "spec.csv")
    assert run.meta["run_id"] == "rig-01_20261212T0312_step_p250"
    assert run.t_ns.tolist() == [0, 2_000_000]
    assert run.signals["x_m"].tolist() == pytest.approx([0.00012, 0.00012], rel=1e-15)
    assert run.signals["p_b_pa"].tolist() == [501000.0 + 101325.0] * 2
    assert run.signals["p_a_pa"].tolist() == [101325.0] * 2


HEADER = "# run_id=r\nTime [ms];Position [mm];pA [bar];pB [bar];pS [bar];Valve\n"


@pytest.mark.parametrize("text, match", [
    ("# run_id=r\nTime [ms];Position [in];pA [bar];pB [bar];pS [bar];Valve\n0;1;1;1;1;0\n",
     r"column 'Position' has unknown unit \[in\]"),
    ("# run_id=r\nTime [ms];Position [mm];pA [psi];pB [bar];pS [bar];Valve\n0;1;1;1;1;0\n",
     r"column 'pA' has unknown unit \[psi\]"),
    ("# run_id=r\nTime;Position [mm];pA [bar];pB [bar];pS [bar];Valve\n0;1;1;1;1;0\n",
     r"column 'Time' has no unit"),
    ("# run_id=r\nTime [ms];Position [mm];pA [bar];pS [bar];Valve\n0;1;1;1;0\n",
     r"missing column\(s\) pB"),
    ("# run_id=r\nTime [ms];Position [mm];pA [bar];pA [bar];pB [bar];pS [bar];Valve\n",
     r"column 'pA' appears twice"),
    (HEADER + "0;1;1;1;1;0\n1;1;abc;1;1;0\n", r"do not parse as numbers"),
    (HEADER + "0;1;1;1;1;0\n1;1;1;1;1;0;7;8\n2;1;1;1;1;0\n", r"line 4 has 8 field\(s\); the header row has 6"),
    (HEADER + "0;1;1;1;1;0\n1;1;1\n2;1;1;1;1;0\n", r"line 4 has 3 field\(s\)"),
    (HEADER + "0;1;1;1;1;0\n;1;1;1;1;0\n", r"column Time: 1 empty or non-numeric value"),
    (HEADER + "0;1;1;1;1;0\n1;1;1;1;1;0,5\n", r"column Valve: value 0.5 on data row 2"),
    ("# run_id=r\n# only metadata\n", r"no header row"),
    ("# run_id=r\n# p_atm_pa=1 bar\n" + HEADER[11:] + "0;1;1;1;1;0\n", r"p_atm_pa='1 bar'"),
])
def test_bad_exports_are_named(text, match):
    with pytest.raises(InputFileError, match=match) as info:
        read_plc_csv(io.BytesIO(text.encode()), "bad.csv")
    assert str(info.value).startswith("bad.csv: ")


def test_non_utf8_header_is_named():
    data = "# operator=J\xf6rg\n".encode("latin-1") + HEADER.encode()
    with pytest.raises(InputFileError, match="line 1 is not UTF-8"):
        read_plc_csv(io.BytesIO(data), "latin.csv")


def test_dropouts_are_empty_fields_and_come_back_as_nan():
    cols = {k: v.copy() for k, v in COLS.items()}
    cols["p_a_pa"][7] = np.nan
    run = read_plc_csv(io.BytesIO(_csv(META, cols)), "d.csv")
    assert np.isnan(run.signals["p_a_pa"][7]) and np.isfinite(run.signals["p_a_pa"][8])


def test_writer_refuses_comma_as_both_separator_and_decimal():
    with pytest.raises(ValueError, match="separator must be ';'"):
        write_plc_csv(io.StringIO(), META, COLS, sep=",", decimal=",")
    with pytest.raises(ValueError, match="pressure unit 'psi'"):
        write_plc_csv(io.StringIO(), META, COLS, pressure_unit="psi")
    with pytest.raises(ValueError, match="not a permutation"):
        write_plc_csv(io.StringIO(), META, COLS, column_order=["t_ns"])
    with pytest.raises(ValueError, match="cannot be written"):
        write_plc_csv(io.StringIO(), {"notes": "two\nlines"}, COLS)


def test_a_last_row_cut_short_is_dropped_and_reported():
    data = _csv(META, COLS)
    cut = data[:data.rindex(b";", 0, len(data) - 2)]  # the last row loses its last fields
    run = read_plc_csv(io.BytesIO(cut), "cut.csv")
    assert run.n_samples == 299 and len(run.damage) == 1
    assert "is cut short" in run.damage[0] and run.recovered_fraction == pytest.approx(299 / 300)


@pytest.mark.parametrize("rows, match", [
    ("0;1;1;1;1;0\n1;1;1;1;1;0;7;8\n2;1;1;1;1;0\n", r"line 4 has 8 field\(s\)"),
    ("0;1;1;1;1;0\n1;1;x;1;1;0\n", r"could not convert string to float: 'x'"),
])
def test_files_parsed_from_their_path_report_the_same_errors(tmp_path, rows, match):
    from pipeline.formats.sniff import read_log
    path = tmp_path / "f.csv"
    path.write_text(HEADER + rows, encoding="utf-8")
    with pytest.raises(InputFileError, match=match):
        read_log(path)
    path.write_text(HEADER + "0;1;1;1;1;0\n1;2;1;1;1;1\n", encoding="utf-8")
    assert read_log(path).signals["x_m"].tolist() == [0.001, 0.002]
