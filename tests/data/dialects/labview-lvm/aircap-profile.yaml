dialect: labview-lvm
columns:
  x_m:    {name: Position, unit: mm, scale: 35.0}     # 35 mm per volt
  p_a_pa: {name: Pressure A, unit: bar, reference: gauge}
  p_b_pa: {name: Pressure B, unit: bar, reference: gauge}
  p_s_pa: {name: Pressure S, unit: bar, reference: gauge}
  valve:  {name: Valve, threshold: 12.0}               # coil voltage, 24 V = extend
