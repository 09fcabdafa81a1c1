# CODESYS (V2.3 / Automation Builder) "Trace in ASCII-File": line 1 the trace's name, line 2
# the project file, line 3 the variable names after the first column, then one line per
# sample, values separated by blanks. The first column is the time in ms when the trace has
# a sampling rate (its name as in your file: "Cycle" without one, then give time.unit for
# your task cycle).
dialect: codesys-trace
description: CODESYS trace saved as ASCII file (blank-separated, names on line 3)
csv:
  header_row: 2
  delimiter: whitespace
  comment: null
time: {name: Cycle, unit: ms}
