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
