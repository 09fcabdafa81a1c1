"""PLC CSV export: every legal variant parses to the same table; bad exports are named."""
from __future__ import annotations

import io

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.errors import InputFileError
from pipeline.formats.plc_csv import DEFAULT_ORDER, SLICE_BYTES, read_plc_csv, write_plc_csv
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
    if not v["reservoir"]:  # no pR column in the header row (metadata may say anything)
        header = next(line for line in data.removeprefix(b"\xef\xbb\xbf").split(b"\n")
                      if not line.startswith(b"#"))
        assert b"pR" not in header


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
@pytest.mark.parametrize("slice_bytes", [SLICE_BYTES, 1, 17])
def test_bad_exports_are_named(text, match, slice_bytes):
    # slice_bytes=1: every line is parsed on its own; 17: slices of one or two lines
    with pytest.raises(InputFileError, match=match) as info:
        read_plc_csv(io.BytesIO(text.encode()), "bad.csv", slice_bytes=slice_bytes)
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


# ----------------------------------------------------------------------- slices and threads
# The data rows are parsed in slices of whole lines, in threads. Whatever the slicing, the
# table and every error message must be the same as for one slice.

ROWS = [f"{i};{i % 7};1,{i};2;3;{i % 2}" for i in range(40)]


def _read_text(text: str, slice_bytes: int, threads: int = 2):
    return read_plc_csv(io.BytesIO(text.encode()), "s.csv", slice_bytes=slice_bytes,
                        threads=threads)


def _same_run(a, b):
    assert np.array_equal(a.t_ns, b.t_ns) and np.array_equal(a.valve, b.valve)
    for name in SIGNALS:
        np.testing.assert_array_equal(a.signals[name], b.signals[name])
    assert a.damage == b.damage and a.notes == b.notes


@settings(max_examples=40, deadline=None)
@given(slice_bytes=st.integers(1, 400), threads=st.sampled_from([1, 2, 3]),
       blank_after=st.sets(st.integers(0, 39), max_size=4), crlf=st.booleans(),
       cut=st.booleans(), extra_column=st.booleans())
def test_any_slicing_gives_the_table_of_one_slice(slice_bytes, threads, blank_after, crlf, cut,
                                                  extra_column):
    header = "Time [ms];Position [mm];pA [bar];pB [bar];pS [bar];Valve"
    rows = list(ROWS)
    if extra_column:  # a column that is not a rig column: read with usecols, checked exactly
        header += ";Comment"
        rows = [r + ";ok" for r in rows]
    lines = []
    for i, r in enumerate(rows):
        lines.append(r)
        if i in blank_after:
            lines.append("")
    text = "# run_id=r\n" + header + "\n" + "\n".join(lines) + "\n"
    if cut:  # the last row loses its last fields and its line end
        text = text.rstrip("\n")
        text = text[:text.rindex(";")]
    if crlf:
        text = text.replace("\n", "\r\n")
    whole = _read_text(text, SLICE_BYTES, threads=1)
    assert whole.n_samples == 40 - cut
    _same_run(_read_text(text, slice_bytes, threads), whole)


@pytest.mark.parametrize("slice_bytes", [SLICE_BYTES, 1, 30, 100])
@pytest.mark.parametrize("bad, match", [
    (lambda r: r[:25] + ["25;1;1;1;1;0;9"] + r[26:], r"^s.csv: line 28 has 7 field\(s\)"),
    # a long row that makes up for a short one in the same slice is still found
    (lambda r: r[:25] + ["25;1;1;1;1;0;9", "26;1;1;1;0"] + r[27:],
     r"line 28 has 7 field\(s\); the header row has 6 \(separator ';'\); 2 such line"),
    (lambda r: r[:30] + ["30;1;x;1;1;0"] + r[31:], r"not a number|first on line 33: 'x'"),
    (lambda r: r[:30] + [";1;1;1;1;0"] + r[31:], r"column Time: 1 empty .* data row 31"),
    (lambda r: r[:33] + ["33;1;1;1;1;2,5"] + r[34:], r"column Valve: value 2.5 on data row 34"),
    (lambda r: r[:33] + ["33;1;1;1;1;1e30"] + r[34:],
     r"column Valve: value 1e\+30 on data row 34 is out of range"),
    (lambda r: r[:20] + ["1e20;1;1;1;1;0"] + r[21:],
     r"column Time: value 1e\+20 on data row 21 is out of range"),
    # the earliest bad row is named, whatever its column
    (lambda r: r[:30] + ["30;1;1;1;1;0", "31;1;1;1;1;0", "32;1;1;x;1;0", "33;y;1;1;1;0"] + r[34:],
     r"first on line 35: 'x' \(could not convert string to float: '[xy]'\)$"),
])
def test_errors_name_the_line_in_the_file_whatever_the_slicing(slice_bytes, bad, match):
    header = "# run_id=r\nTime [ms];Position [mm];pA [bar];pB [bar];pS [bar];Valve\n"
    rows = [f"{i};1;1;1;1;{i % 2}" for i in range(40)]
    with pytest.raises(InputFileError, match=match):
        _read_text(header + "\n".join(bad(rows)) + "\n", slice_bytes)


def test_a_non_number_is_named_with_its_line_from_a_file(tmp_path):
    from pipeline.formats.sniff import read_log
    rows = [f"{i};1;1;1;1;0" for i in range(9000)]
    rows[8321] = "8321;1;1;1.5x;1;0"  # past the first 64 KiB, where the decimal mark is sniffed
    path = tmp_path / "big.csv"
    path.write_text(HEADER + "\n".join(rows) + "\n", encoding="utf-8")
    with pytest.raises(InputFileError,
                       match=r"decimal='\.'\): first on line 8324: '1\.5x' \(could not convert"):
        read_log(path)


def test_a_file_read_through_its_memory_map_in_small_slices_gives_the_same_table(tmp_path):
    # The file's pages are released (madvise) slice by slice; slices of one page or less
    # start and end inside pages, and the two threads release neighbouring pages.
    data = _csv(META, COLS)
    path = tmp_path / "m.csv"
    path.write_bytes(data)
    whole = read_plc_csv(io.BytesIO(data), "m.csv")
    for slice_bytes in (100, 4096, 5000):
        with open(path, "rb") as fh:
            _same_run(read_plc_csv(fh, "m.csv", slice_bytes=slice_bytes, threads=2), whole)
    _check(whole, META, COLS)
