"""aircap: analysis of pneumatic rigs that capture cylinder exhaust air in a reservoir.

Layers, one direction (see docs/architecture.md):
  cli, stages        command line and DVC stages: read params, read inputs, call analysis, write
  formats, report    file formats at the edges (MCAP, CSV, Parquet, HTML/PDF)
  model, analysis    pure computation on arrays and tables; never opens a file
"""

__version__ = "0.1.0"
