"""Ingest: every rig-log format into one validated run table (see docs/ingest.md).

    from pipeline.ingest import IngestParams, ingest_paths, load_runs

The names are imported on first use (PEP 562): the stages that only read an ingest folder's
inventory (`pipeline.ingest.inventory`: kinematics, fit, validate, trends, the report) do not
import the readers of every log format with it (pipeline.ingest.api, ~0.15 s per process).
"""
from __future__ import annotations

__all__ = ["IngestParams", "IngestSummary", "find_inputs", "ingest_file", "ingest_paths",
           "load_runs"]


def __getattr__(name: str):
    if name == "IngestParams":
        from pipeline.ingest.params import IngestParams

        return IngestParams
    if name in __all__:
        from pipeline.ingest import api

        return getattr(api, name)
    raise AttributeError(f"module 'pipeline.ingest' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
