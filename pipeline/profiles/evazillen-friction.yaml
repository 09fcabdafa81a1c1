# The friction measurements of the CC0 dataset EvaZillen/3D-printed-pneumatic-actuator (TU
# Delft; results_pneumatic-actuator/data/friction/*.csv): no header row, one TAB between
# fields, CRLF, '.' decimals; 7 columns: time [ms], laser [V], pressure [V], force [V],
# position [mm] (laser; zero = start position), pressure [bar gauge] (the chamber), force [N].
# No valve command (an external drive moves the piston): derived from the motion. No second
# chamber, supply or reservoir sensor. The data: tests/data/evazillen/README.md. Run metadata: the run_id from the file name; give
# supply_gauge_pa in a sidecar <file>.run.yaml (the file name says it: KDN_7bar.csv).
dialect: csv
description: EvaZillen 3D-printed pneumatic actuator, friction data (TU Delft, CC0)
csv:
  header: false
  delimiter: "\t"
  decimal: "."
  comment: null
time: {column: 1, unit: ms}
columns:
  x_m:    {column: 5, unit: mm}
  p_a_pa: {column: 6, unit: bar, reference: gauge}
  p_b_pa: {absent: true}
  p_s_pa: {absent: true}
  valve:  {derive: motion}
metadata:
  run_id: "evazillen_{stem}"
  rig_id: evazillen-actuator
  experiment: cyclic
  exhaust: atmosphere
  source: rig
  stroke_m: 0.040        # the drive's travel, about 40 mm (-3 to +37 mm in every file)
