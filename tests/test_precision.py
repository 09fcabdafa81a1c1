"""The output precision rule (pipeline/formats/precision.py): 9 significant digits in the CSV
tables and JSON outputs, so that last-bit differences between machines do not reach the bytes."""
import json
import math

import numpy as np
import pandas as pd

from pipeline.formats.precision import FLOAT_FORMAT, SIGNIFICANT_DIGITS, round_json


def test_round_json_rounds_every_float_and_keeps_the_rest():
    data = {"a": 0.1 + 0.2, "n": 3, "ok": True, "none": None, "s": "x",
            "nested": [{"v": 1.0000000001234}, (2.5e-7 * 3,)], "np": np.float64(1 / 3),
            "inf": math.inf}
    out = round_json(data)
    assert out["a"] == 0.3 and out["nested"][0]["v"] == 1.0 and out["np"] == 0.333333333
    assert out["nested"][1] == [7.5e-7]
    assert out["n"] == 3 and out["ok"] is True and out["none"] is None and out["s"] == "x"
    assert out["inf"] == math.inf
    assert type(out["n"]) is int and type(out["ok"]) is bool


def test_a_last_bit_apart_gives_the_same_written_bytes():
    rng = np.random.default_rng(1)
    v = rng.normal(size=2000) * 10.0 ** rng.integers(-9, 9, 2000)
    w = np.nextafter(v, np.inf)                      # one ulp up: another machine's last bit
    a = pd.DataFrame({"v": v}).to_csv(index=False, float_format=FLOAT_FORMAT)
    b = pd.DataFrame({"v": w}).to_csv(index=False, float_format=FLOAT_FORMAT)
    differ = sum(x != y for x, y in zip(a.splitlines(), b.splitlines()))
    assert differ <= 2                              # only a value on a rounding boundary
    ja, jb = round_json(v.tolist()), round_json(w.tolist())
    assert sum(x != y for x, y in zip(ja, jb)) <= 2
    digits = [len(s.lstrip("-").split("e")[0].replace(".", "").lstrip("0"))
              for s in a.splitlines()[1:]]
    assert max(digits) == SIGNIFICANT_DIGITS


def test_the_fit_and_validate_writers_use_the_rule(tmp_path):
    from pipeline.stages.fit import write_tables
    from pipeline.stages.validate import write_outputs

    t = pd.DataFrame({"tau_c_s": [0.1 + 0.2, 1 / 3]})
    write_tables(tmp_path, t, t)
    assert (tmp_path / "knee.csv").read_text().splitlines()[1:] == ["0.3", "0.333333333"]
    write_outputs(tmp_path, {"x": 1 / 3}, {"y": [0.1 + 0.2]}, {"p.csv": t})
    assert json.loads((tmp_path / "validation.json").read_text()) == {"x": 0.333333333}
    assert json.loads((tmp_path / "metrics.json").read_text()) == {"y": [0.3]}
    assert (tmp_path / "plots" / "p.csv").read_text().splitlines()[2] == "0.333333333"


def test_floats_in_object_columns_are_rounded_too(tmp_path):
    from pipeline.formats.precision import csv_ready

    t = pd.DataFrame({"v": [0.1 + 0.2, None, "text"]})
    assert t["v"].dtype == object
    text = csv_ready(t).to_csv(index=False, float_format=FLOAT_FORMAT)
    assert text.splitlines()[1:] == ["0.3", '""', "text"]   # None: an empty quoted cell
