"""File formats at the edges: rig logs (MCAP block and sample layouts, PLC CSV), Parquet."""
