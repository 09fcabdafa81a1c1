dialect: tia-trace
columns:
  x_m:    {name: '"DB_Cyl".rPosition', unit: mm}
  p_a_pa: {name: '"DB_Cyl".rPressA', unit: bar, reference: gauge}
  p_b_pa: {name: '"DB_Cyl".rPressB', unit: bar, reference: gauge}
  p_s_pa: {name: '"DB_Cyl".rPressS', unit: bar, reference: gauge}
  valve:  {name: '"DB_Cyl".xValve'}
