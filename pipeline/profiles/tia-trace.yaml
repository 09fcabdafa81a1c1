# TIA Portal trace, exported as CSV: one header row of quoted cells, a time column
# "Time [ms]" and one column per recorded signal ('"DB_Cyl".rPosition' is written
# """DB_Cyl"".rPosition"), ';' between fields. Map each signal under columns.
dialect: tia-trace
description: TIA Portal trace CSV export (quoted header cells, Time [ms])
csv:
  delimiter: ";"
  quotechar: '"'
  comment: null
time: {name: "Time [ms]", unit: ms}
