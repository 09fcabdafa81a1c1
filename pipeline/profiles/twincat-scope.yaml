# TwinCAT 3 Scope View, "Export" to CSV: a block of per-channel attributes (Name, SymbolName,
# Unit, ScaleFactor, ...), a blank line, then one (time, value) column pair per channel.
# Times are ms from the start of the export; each channel has its own time column (channels
# of other sample times have other lengths and are joined on the position's times).
# Your profile: dialect: twincat-scope, then columns: {x_m: {name: <the channel's Name>, ...}}.
dialect: twincat-scope
description: TwinCAT 3 Scope View CSV export (one time column per channel)
csv:
  header_match: '^Name[;\t,][^;\t,]*[;\t,]Name[;\t,]'   # the channel row, not the file's Name row
  decimal: "."            # an export with DecimalMark ',' : csv: {decimal: ","}
  time_per_channel: true
  end_marker: EOF         # written with the export option ContainEOF
  comment: null
time: {unit: ms}
join: {tolerance_ms: 0.5}
