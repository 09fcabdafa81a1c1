# NI DIAdem CSV export: channel names in the first row, their units in the second row,
# ';' between fields and ',' as decimal mark (a German Windows). Units are read from the
# units row unless the profile gives them.
dialect: diadem
description: DIAdem CSV export (names, then units in a second row)
csv:
  header_row: 0
  units_row: 1
  delimiter: ";"
  decimal: ","
  comment: null
time: {name: Time}
