"""pipeline/formats/plc_csv.py on CSV text written by hand as rig-log-format.md section 3 shows
(issue 28 item 5: kills what tests/test_formats_csv.py let survive)."""
from __future__ import annotations

import io

import pytest

from pipeline.errors import InputFileError
from pipeline.formats.plc_csv import read_plc_csv

HEAD = ("# run_id=r1\n# experiment=step\n# exhaust=atmosphere\n# supply_gauge_pa=500000\n"
        "Time [ms];Position [mm];pA [bar];pB [bar];pS [bar];Valve\n")


def test_a_non_number_is_named_in_a_comma_decimal_file():
    """Comma decimals everywhere, one 'x' in pA on the third data row: the message names the
    'x' and its line, not a comma-decimal value of an earlier column."""
    rows = "0;0,12;1,5;5,01;5,02;0\n2;0,13;1,5;5,01;5,02;0\n4;0,14;x;5,01;5,02;1\n"
    with pytest.raises(InputFileError, match=r"decimal=','\): first on line 8: 'x'"):
        read_plc_csv(io.BytesIO((HEAD + rows).encode()), "hand.csv")


# --- the seed-1 draw's survivors (docs/mutation.md)

ROWS = "0;0.12;1.5;5.01;5.02;0\n2;0.13;1.5;5.01;5.02;0\n"


def test_a_metadata_value_may_hold_an_equals_sign():
    run = read_plc_csv(io.BytesIO(("# note = p=5 bar\n" + HEAD + ROWS).encode()), "hand.csv")
    assert run.meta["note"] == "p=5 bar" and run.meta["run_id"] == "r1"


def test_an_empty_time_or_valve_cell_names_its_file_line():
    """4 comment lines and the header: data row 2 is line 7 of the file."""
    for row, column in (("2;0.13;1.5;5.01;5.02;\n", "Valve"), (";0.13;1.5;5.01;5.02;0\n", "Time")):
        text = HEAD + "0;0.12;1.5;5.01;5.02;0\n" + row + "4;0.14;1.5;5.01;5.02;1\n"
        with pytest.raises(InputFileError, match=rf"column {column}: 1 empty or non-numeric "
                                                 r"value\(s\), first on data row 2 \(line 7 "):
            read_plc_csv(io.BytesIO(text.encode()), "hand.csv")


@pytest.mark.parametrize("t_ms", ["9223372036854.775807", "-9223372036854.775807"])
def test_a_time_at_the_int64_limit_is_out_of_range_not_wrapped(t_ms):
    """A logger whose clock word is stuck at the int64 limit (2^63 - 1 ns, written in ms):
    refused by name, not wrapped to -2^63 ns (seed-1 survivor plc_csv.py:115, the limit
    2^62 -> 2^63, let it through to the int64 cast)."""
    text = HEAD + ROWS + f"{t_ms};0.14;1.5;5.01;5.02;1\n"
    with pytest.raises(InputFileError, match="column Time: value .* on data row 3 is out of range"):
        read_plc_csv(io.BytesIO(text.encode()), "hand.csv")


def test_slice_reader_read_of_zero_bytes_reads_nothing_as_a_file_does():
    from pipeline.formats.plc_csv import _SliceReader
    r = _SliceReader(memoryview(b"abc\ndef\n"))
    assert r.read(0) == b"" and r.read(2) == b"ab" and r.read(0) == b""
    assert r.read() == b"c\ndef\n" and r.read() == b"" and r.read(5) == b""


# --- the seed-2 draw's survivors (docs/mutation.md)


def test_the_last_line_cut_short_is_named_by_its_file_line():
    """A file cut while being written: its last line (line 8: 4 comments, the header, two
    rows) has 3 of 6 fields and no line end; it is dropped and named."""
    run = read_plc_csv(io.BytesIO((HEAD + ROWS + "4;0.14;1.5").encode()), "hand.csv")
    assert run.n_samples == 2
    assert run.damage == ["last line 8 is cut short (3 of 6 fields, no line end): dropped"]


def test_the_writer_returns_the_number_of_sample_rows():
    import numpy as np
    from pipeline.formats.plc_csv import write_plc_csv
    cols = {"t_ns": np.arange(3, dtype=np.int64) * 1_000_000, "x_m": np.zeros(3),
            **{k: np.full(3, 2e5) for k in ("p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa")},
            "valve": np.zeros(3, dtype=np.int8)}
    assert write_plc_csv(io.StringIO(), {"run_id": "r1"}, cols) == 3
