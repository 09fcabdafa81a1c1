"""One module per command / DVC stage: read params, read inputs, call the analysis, write outputs."""
