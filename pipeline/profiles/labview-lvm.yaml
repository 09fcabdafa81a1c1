# LabVIEW Measurement File (.lvm), text: a file header and a segment header each ended by
# ***End_of_Header***, then the row "X_Value<tab>name<tab>...<tab>Comment" and tab-separated
# samples; X_Value is the time in s (one X column: "X_Columns One").
dialect: labview-lvm
description: LabVIEW Measurement File (.lvm), one X column
csv:
  header_match: '^X_Value\t'
  delimiter: "\t"
  decimal: "."            # Decimal_Separator in the file header
  comment: null
time: {name: X_Value, unit: s}
