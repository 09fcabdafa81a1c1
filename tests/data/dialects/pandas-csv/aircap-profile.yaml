dialect: pandas-csv
