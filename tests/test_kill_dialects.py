"""pipeline/formats/dialects.py and profile.py on a profile and CSV text written by hand
(issue 28 item 5: kills what tests/test_profiles*.py let survive)."""
from __future__ import annotations

import pytest

from pipeline.errors import InputFileError
from pipeline.formats.dialects import read_profiled_csv
from pipeline.formats.profile import ColumnSpec, parse_profile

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
