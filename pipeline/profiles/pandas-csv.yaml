# pandas DataFrame.to_csv: ',' between fields, '.' decimals, the index as an unnamed first
# column (or a named time index). Columns named with their unit map by themselves: t_s /
# t_ms / time_s; x_m / x_mm; p_a_pa, p_a_bar, ... (absolute, the project's convention);
# p_a_gauge_pa, p_a_gauge_bar, ... (gauge); valve. Name other columns under columns.
dialect: pandas-csv
description: pandas to_csv (units in the column names)
csv:
  header_row: 0
  delimiter: ","
  decimal: "."
  comment: "#"
auto_columns: true
