dialect: diadem
columns:
  x_m:    {name: Position}                       # units from the units row
  p_a_pa: {name: pA, reference: gauge}
  p_b_pa: {name: pB, reference: gauge}
  p_s_pa: {name: pS, reference: gauge}
  valve:  {derive: motion}                       # the export holds no command
