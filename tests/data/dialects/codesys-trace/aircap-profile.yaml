dialect: codesys-trace
columns:
  x_m:    {name: PLC_PRG.rPosition, unit: mm}
  p_a_pa: {name: PLC_PRG.rPressA, unit: kPa, reference: gauge}
  p_b_pa: {name: PLC_PRG.rPressB, unit: kPa, reference: gauge}
  p_s_pa: {name: PLC_PRG.rPressS, unit: kPa, reference: gauge}
  valve:  {name: PLC_PRG.xValve}
