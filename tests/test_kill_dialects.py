"""pipeline/formats/dialects.py and profile.py on a profile and CSV text written by hand
(issue 28 item 5: kills what tests/test_profiles*.py let survive)."""
from __future__ import annotations

import pytest

from pipeline.errors import InputFileError
from pipeline.formats.dialects import read_profiled_csv
from pipeline.formats.profile import ColumnSpec, Profile, ProfileError, parse_profile

PROFILE = """
dialect: pandas-csv
csv: {header_row: 0, delimiter: ",", decimal: "."}
time: {name: t, unit: s}
columns:
  x_m: {name: x, unit: mm}
  p_a_pa: {name: pa, unit: bar, reference: gauge}
  p_b_pa: {name: pb, unit: bar, reference: gauge}
  p_s_pa: {name: ps, unit: bar, reference: gauge}
  valve: {name: v}
metadata: {run_id: r1, experiment: cyclic, exhaust: atmosphere, supply_gauge_pa: "500000"}
"""
CSV = "t,x,pa,pb,ps,v\n0,1,1,5,5,0\n0.01,2,1,5,5,1\n"


def _read(text, profile=PROFILE):
    return read_profiled_csv(text.encode(), "hand.csv", parse_profile(profile, "hand.yaml"))


def test_the_hand_profile_reads():
    run = _read(CSV)
    assert run.valve.tolist() == [0, 1]


def test_an_empty_valve_cell_is_an_error_an_empty_pressure_is_not():
    run = _read("t,x,pa,pb,ps,v\n0,1,,5,5,0\n0.01,2,1,5,5,1\n")
    assert run.valve.tolist() == [0, 1]
    with pytest.raises(InputFileError, match="v"):
        _read("t,x,pa,pb,ps,v\n0,1,1,5,5,\n0.01,2,1,5,5,1\n")


def test_a_column_number_beyond_the_rows_names_its_field():
    prof = PROFILE.replace("p_s_pa: {name: ps, unit: bar, reference: gauge}",
                           "p_s_pa: {column: 9, unit: bar, reference: gauge}")
    with pytest.raises(InputFileError, match=r"\(field 9\) is beyond the 6 fields"):
        _read(CSV, prof)


def test_no_header_row_names_the_profiles_line():
    prof = PROFILE.replace("header_row: 0", "header_row: 7")
    with pytest.raises(InputFileError, match=r"no header row at line 8 \(profile csv.header_row\)"):
        _read(CSV, prof)


def test_column_spec_source_names_what_it_reads():
    assert ColumnSpec("x_m", column=3).source() == "column 3"
    assert ColumnSpec("x_m", name="Pos").source() == "Pos"
    assert ColumnSpec("x_m", topic="/j", field="position[0]").source() == "/j:position[0]"


# --- the seed-1 draw's survivors (docs/mutation.md), on text written by hand


def test_lines_after_the_end_marker_are_counted_in_the_note():
    prof = PROFILE.replace('decimal: "."', 'decimal: ".", end_marker: EOF')
    run = _read(CSV + "EOF\nx\n\ny\n", prof)               # two non-blank lines after it
    assert run.n_samples == 2
    assert "2 line(s) after the end marker 'EOF' (line 4) ignored" in run.notes


def test_a_units_row_shorter_than_the_header_leaves_the_last_columns_without_a_unit():
    """A lab's units row often stops before the valve column (it has no unit): the valve is
    read as a number, the columns before it take their units from the row."""
    prof = (PROFILE.replace('decimal: "."', 'decimal: ".", units_row: 1')
            .replace("time: {name: t, unit: s}", "time: {name: t}")
            .replace("x_m: {name: x, unit: mm}", "x_m: {name: x}"))
    run = _read("t,x,pa,pb,ps,v\ns,mm,bar,bar,bar\n0,1,1,5,5,0\n0.01,2,1,5,5,1\n", prof)
    assert run.t_ns.tolist() == [0, 10_000_000]
    assert run.signals["x_m"].tolist() == pytest.approx([0.001, 0.002])
    assert run.valve.tolist() == [0, 1]


def test_time_per_channel_without_a_time_section_is_in_milliseconds():
    """A scope export (a time column before each channel) and a profile without `time:`:
    the times are ms, as in TwinCAT's Scope View."""
    prof = (PROFILE.replace("dialect: pandas-csv\n", "").replace("time: {name: t, unit: s}\n", "")
            .replace('csv: {header_row: 0, delimiter: ",", decimal: "."}',
                     'csv: {delimiter: ";", time_per_channel: true, comment: null}'))
    text = ("Name;x;Name;pa;Name;pb;Name;ps;Name;v\nUnit;mm;Unit;bar;Unit;bar;Unit;bar;Unit;\n"
            "\n0;1;0;1;0;5;0;5;0;0\n10;2;10;1;10;5;10;5;10;1\n")
    run = _read(text, prof)
    assert run.t_ns.tolist() == [0, 10_000_000]
    assert run.valve.tolist() == [0, 1]


def test_a_metadata_value_may_hold_an_equals_sign():
    run = _read("# operator = a=b\n# run_id = r2\n" + CSV,
                PROFILE.replace("header_row: 0", "header_row: 2"))
    assert run.meta["operator"] == "a=b"


def test_a_profile_maps_only_its_columns_unless_it_asks_for_auto_columns():
    """Without `auto_columns` (and a dialect that sets it) a column the profile does not map
    is ignored, even one named like a rig field (seed-1 survivor profile.py:423, the default
    False -> True)."""
    prof = PROFILE.replace("dialect: pandas-csv\n", "")
    assert parse_profile(prof, "hand.yaml").auto_columns is False
    text = "t,x,pa,pb,ps,v,p_r_pa\n0,1,1,5,5,0,200000\n0.01,2,1,5,5,1,200000\n"
    run = _read(text, prof)
    assert all(v != v for v in run.signals["p_r_pa"])           # not read: NaN
    assert "1 column(s) not mapped by the profile ignored: p_r_pa" in run.notes
    auto = _read(text, prof + "auto_columns: true\n")
    assert auto.signals["p_r_pa"].tolist() == [200000.0, 200000.0]


# --- the seed-2 draw's survivors (docs/mutation.md)


def test_an_end_marker_on_the_last_line_leaves_no_note():
    prof = PROFILE.replace('decimal: "."', 'decimal: ".", end_marker: EOF')
    run = _read(CSV + "EOF\n\n", prof)
    assert run.n_samples == 2 and not any("end marker" in n for n in run.notes)


def test_true_and_false_values_are_lists_of_strings():
    prof = PROFILE.replace('decimal: "."',
                           'decimal: ".", true_values: ["on"], false_values: ["off"]')
    run = _read("t,x,pa,pb,ps,v\n0,1,1,5,5,off\n0.01,2,1,5,5,on\n", prof)
    assert run.valve.tolist() == [0, 1]
    for bad in ('true_values: "on"', 'true_values: [1]'):
        with pytest.raises(ProfileError, match=r"csv.true_values.*must be a list of strings"):
            parse_profile(PROFILE.replace('decimal: "."', 'decimal: ".", ' + bad), "hand.yaml")


def test_a_profile_built_in_code_maps_only_its_columns():
    """Profile(...) made directly (not parsed) has auto_columns False by default: the column
    named like a rig field is ignored (seed-2 survivor profile.py:120)."""
    parsed = parse_profile(PROFILE.replace("dialect: pandas-csv\n", ""), "hand.yaml")
    built = Profile(parsed.path, parsed.dialect, csv=parsed.csv, time=parsed.time,
                    columns=parsed.columns, metadata=parsed.metadata)
    assert built.auto_columns is False
    text = "t,x,pa,pb,ps,v,p_r_pa\n0,1,1,5,5,0,200000\n0.01,2,1,5,5,1,200000\n"
    run = read_profiled_csv(text.encode(), "hand.csv", built)
    assert all(v != v for v in run.signals["p_r_pa"])


def test_text_that_is_not_utf8_names_its_line():
    data = (CSV + "0.02,3,1,5,5,\xff\n").encode("latin-1")          # line 4 holds a 0xff byte
    with pytest.raises(InputFileError, match=r"line 4 is not utf-8 text \(the profile's "
                                             r"csv.encoding\)"):
        read_profiled_csv(data, "hand.csv", parse_profile(
            PROFILE.replace('decimal: "."', 'decimal: ".", encoding: utf-8'), "hand.yaml"))


def test_a_units_row_beyond_the_file_names_the_header_line():
    prof = PROFILE.replace("header_row: 0", "header_row: 1, units_row: 3")
    with pytest.raises(InputFileError, match=r"no units row 3 line\(s\) below the header row "
                                             r"\(line 2; profile csv.units_row\)"):
        _read("# run_id = r1\n" + CSV, prof)


def test_times_start_at_zero_unless_the_profile_keeps_them_as_written():
    text = "t,x,pa,pb,ps,v\n5,1,1,5,5,0\n5.01,2,1,5,5,1\n"
    assert _read(text).t_ns.tolist() == [0, 10_000_000]
    kept = _read(text, PROFILE.replace("time: {name: t, unit: s}",
                                       "time: {name: t, unit: s, origin: as-written}"))
    assert kept.t_ns.tolist() == [5_000_000_000, 5_010_000_000]
