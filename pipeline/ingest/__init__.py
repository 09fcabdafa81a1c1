"""Ingest: every rig-log format into one validated run table (see docs/ingest.md).

    from pipeline.ingest import IngestParams, ingest_paths, load_runs
"""
from pipeline.ingest.api import IngestSummary, find_inputs, ingest_file, ingest_paths, load_runs
from pipeline.ingest.params import IngestParams

__all__ = ["IngestParams", "IngestSummary", "find_inputs", "ingest_file", "ingest_paths",
           "load_runs"]
