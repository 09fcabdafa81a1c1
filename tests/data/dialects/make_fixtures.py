"""Write the dialect fixtures of tests/test_profiles_dialects.py (run once; outputs committed).

    .venv/bin/python tests/data/dialects/make_fixtures.py

Source: the first 6.5 s (two strokes out, one back) of the SYNTHETIC emulated run
raw/emulated/emu-01_20261212T0300_cyclic_atmosphere.mcap, every 5th sample (10 ms). Each
fixture is written in the layout of one tool's export, as described in the document named
in tests/data/README.md, with its rig profile (aircap-profile.yaml in its folder) and a
sidecar <file>.run.yaml holding the run metadata (the exports have none of their own).
"""
from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from pipeline.formats.sniff import read_log
from pipeline.schema import PA_PER_BAR

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
SOURCE = ROOT / "raw/emulated/emu-01_20261212T0300_cyclic_atmosphere.mcap"


def signals():
    run = read_log(SOURCE)
    keep = slice(0, 3251, 5)
    t_s = (run.t_ns[keep] - run.t_ns[0]) / 1e9
    p_atm = float(run.meta["p_atm_pa"])
    gauge_bar = {k: (run.signals[k][keep] - p_atm) / PA_PER_BAR for k in ("p_a_pa", "p_b_pa", "p_s_pa")}
    return t_s, run.signals["x_m"][keep] * 1e3, gauge_bar, run.valve[keep].astype(int), run.meta


def sidecar(path: Path, dialect: str, meta: dict) -> None:
    keys = ("rig_id", "experiment", "exhaust", "supply_gauge_pa", "stroke_m", "bore_m",
            "p_atm_pa", "source")
    side = {k: meta[k] for k in keys}
    side["run_id"] = f"emu-01_fixture_{dialect}"
    side["notes"] = ("SYNTHETIC: the emulated run emu-01_20261212T0300_cyclic_atmosphere "
                     f"written in the {dialect} layout (tests/data/dialects/make_fixtures.py)")
    path.with_name(path.name + ".run.yaml").write_text(yaml.safe_dump(side, sort_keys=False))


def num(x: float, nd: int = 5) -> str:
    return f"{x:.{nd}f}".rstrip("0").rstrip(".") if "." in f"{x:.{nd}f}" else f"{x:.{nd}f}"


def write(folder: str, name: str, text: str, profile: str, meta: dict) -> None:
    d = HERE / folder
    d.mkdir(exist_ok=True)
    (d / name).write_bytes(text.encode("utf-8"))
    (d / "aircap-profile.yaml").write_text(profile)
    sidecar(d / name, folder, meta)


def main() -> None:
    t_s, x_mm, p, valve, meta = signals()
    t_ms = t_s * 1e3
    n = t_s.size
    chans = [("rPosition", x_mm), ("rPressA", p["p_a_pa"]), ("rPressB", p["p_b_pa"]),
             ("rPressS", p["p_s_pa"]), ("xValve", valve)]

    # TwinCAT 3 Scope View export (layout of pytcs' real TC3 exports): ';', '.' decimals, CRLF
    attrs = ["Name", "SymbolComment", "Data-Type", "SampleTime[ms]", "VariableSize",
             "SymbolBased", "SymbolName", "Unit", "ScaleFactor", "Offset"]
    rows = [["Name", "cyl_scope"], ["File", r"C:\TwinCAT\Scope\cyl_scope.csv"],
            ["Starttime of export", "134101501200000000", "Samstag, 12. Dezember 2026",
             "03:00:00.000"], [], []]
    for a in attrs:
        row = []
        for cname, _ in chans:
            value = {"Name": cname, "SymbolComment": "", "Data-Type": "BIT" if cname == "xValve"
                     else "REAL64", "SampleTime[ms]": "10", "VariableSize": "8",
                     "SymbolBased": "True", "SymbolName": f"MAIN.{cname}",
                     "Unit": "mm" if cname == "rPosition" else "(None)" if cname == "xValve"
                     else "bar", "ScaleFactor": "1", "Offset": "0"}[a]
            row += [a, value]
        rows.append(row)
    rows.append([])
    for i in range(n):
        row = []
        for cname, values in chans:
            row += [num(t_ms[i], 3), str(int(values[i])) if cname == "xValve" else num(values[i])]
        rows.append(row)
    text = "\r\n".join(";".join(r) for r in rows) + "\r\n"
    write("twincat-scope", "cyl_scope.csv", text, """\
dialect: twincat-scope
columns:
  x_m:    {name: rPosition, unit: mm}
  p_a_pa: {name: rPressA, unit: bar, reference: gauge}
  p_b_pa: {name: rPressB, unit: bar, reference: gauge}
  p_s_pa: {name: rPressS, unit: bar, reference: gauge}
  valve:  {name: xValve}
""", meta)

    # TIA Portal trace CSV (rig-log-format.md section 4 names; quoted header cells; TRUE/FALSE)
    buf = io.StringIO()
    w = csv.writer(buf, delimiter=";", quotechar='"', quoting=csv.QUOTE_ALL, lineterminator="\r\n")
    w.writerow(["Time [ms]"] + [f'"DB_Cyl".{c}' for c, _ in chans])
    for i in range(n):
        w.writerow([num(t_ms[i], 3)] + [("TRUE" if v[i] else "FALSE") if c == "xValve"
                                        else num(v[i]) for c, v in chans])
    write("tia-trace", "cyl_trace.csv", buf.getvalue(), """\
dialect: tia-trace
columns:
  x_m:    {name: '"DB_Cyl".rPosition', unit: mm}
  p_a_pa: {name: '"DB_Cyl".rPressA', unit: bar, reference: gauge}
  p_b_pa: {name: '"DB_Cyl".rPressB', unit: bar, reference: gauge}
  p_s_pa: {name: '"DB_Cyl".rPressS', unit: bar, reference: gauge}
  valve:  {name: '"DB_Cyl".xValve'}
""", meta)

    # CODESYS "Trace in ASCII-File": name, project, variable names, blank-separated values;
    # pressures in kPa (the PLC's scaling)
    lines = ["CYL_TRACE", r"D:\PROJECTS\CYLINDER.PRO",
             "Cycle " + " ".join(f"PLC_PRG.{c}" for c, _ in chans)]
    for i in range(n):
        vals = [str(int(v[i])) if c == "xValve" else num(v[i] * 100.0 if c.startswith("rPress")
                                                        else v[i]) for c, v in chans]
        lines.append(" ".join([num(t_ms[i], 3)] + vals))
    write("codesys-trace", "cyl_trace.csv", "\n".join(lines) + "\n", """\
dialect: codesys-trace
columns:
  x_m:    {name: PLC_PRG.rPosition, unit: mm}
  p_a_pa: {name: PLC_PRG.rPressA, unit: kPa, reference: gauge}
  p_b_pa: {name: PLC_PRG.rPressB, unit: kPa, reference: gauge}
  p_s_pa: {name: PLC_PRG.rPressS, unit: kPa, reference: gauge}
  valve:  {name: PLC_PRG.xValve}
""", meta)

    # LabVIEW Measurement File (NI, "The LabVIEW Measurement File Format"), one X column;
    # position as a 0-10 V potentiometer signal (35 mm/V), the valve coil as 0/24 V
    head = ["LabVIEW Measurement\t", "Writer_Version\t2", "Reader_Version\t2",
            "Separator\tTab", "Decimal_Separator\t.", "Multi_Headings\tNo",
            "X_Columns\tOne", "Time_Pref\tRelative", "Operator\taircap fixture",
            "Date\t2026/12/12", "Time\t03:00:00.000", "***End_of_Header***", "",
            "Channels\t5", "Samples\t" + "\t".join([str(n)] * 5),
            "Date\t" + "\t".join(["2026/12/12"] * 5), "Time\t" + "\t".join(["03:00:00"] * 5),
            "Y_Unit_Label\tVolts\tbar\tbar\tbar\tVolts",
            "X_Dimension\t" + "\t".join(["Time"] * 5), "X0\t" + "\t".join(["0.0"] * 5),
            "Delta_X\t" + "\t".join(["0.01"] * 5), "***End_of_Header***",
            "X_Value\tPosition\tPressure A\tPressure B\tPressure S\tValve\tComment"]
    for i in range(n):
        head.append("\t".join([num(t_s[i], 5), num(x_mm[i] / 35.0, 6), num(p["p_a_pa"][i]),
                               num(p["p_b_pa"][i]), num(p["p_s_pa"][i]),
                               "24" if valve[i] else "0"]))
    write("labview-lvm", "cyl.lvm", "\r\n".join(head) + "\r\n", """\
dialect: labview-lvm
columns:
  x_m:    {name: Position, unit: mm, scale: 35.0}     # 35 mm per volt
  p_a_pa: {name: Pressure A, unit: bar, reference: gauge}
  p_b_pa: {name: Pressure B, unit: bar, reference: gauge}
  p_s_pa: {name: Pressure S, unit: bar, reference: gauge}
  valve:  {name: Valve, threshold: 12.0}               # coil voltage, 24 V = extend
""", meta)

    # DIAdem CSV export: names, then units; ';' and ',' decimals; no valve channel
    lines = ["Time;Position;pA;pB;pS", "s;mm;bar;bar;bar"]
    for i in range(n):
        lines.append(";".join(num(v, 5).replace(".", ",") for v in
                              (t_s[i], x_mm[i], p["p_a_pa"][i], p["p_b_pa"][i], p["p_s_pa"][i])))
    write("diadem", "cyl_diadem.csv", "\r\n".join(lines) + "\r\n", """\
dialect: diadem
columns:
  x_m:    {name: Position}                       # units from the units row
  p_a_pa: {name: pA, reference: gauge}
  p_b_pa: {name: pB, reference: gauge}
  p_s_pa: {name: pS, reference: gauge}
  valve:  {derive: motion}                       # the export holds no command
""", meta)

    # pandas DataFrame.to_csv with its default RangeIndex
    frame = pd.DataFrame({"t_s": t_s, "x_mm": x_mm, "p_a_gauge_bar": p["p_a_pa"],
                          "p_b_gauge_bar": p["p_b_pa"], "p_s_gauge_bar": p["p_s_pa"],
                          "valve": valve})
    write("pandas-csv", "cyl_pandas.csv", frame.to_csv(float_format="%.6g"), """\
dialect: pandas-csv
""", meta)


if __name__ == "__main__":
    main()
