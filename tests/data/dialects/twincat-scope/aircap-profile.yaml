dialect: twincat-scope
columns:
  x_m:    {name: rPosition, unit: mm}
  p_a_pa: {name: rPressA, unit: bar, reference: gauge}
  p_b_pa: {name: rPressB, unit: bar, reference: gauge}
  p_s_pa: {name: rPressS, unit: bar, reference: gauge}
  valve:  {name: xValve}
