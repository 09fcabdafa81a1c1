"""Nightly rig analysis: drop-folder intake, a job lock, `dvc repro`, trends and a summary.

Modules: job (the orchestration of one night), context (params, paths and label of the night
as frozen dataclasses, parsed once), params (the `nightly:` block), housekeeping (what a
killed job left), guard (files a kill may have cut), intake (ready/not-ready rules, atomic
moves into raw/), warmup (the ingest-cache warm-up), lock (one job at a time), dvcrun (`dvc
repro` as a child process), results (the pipeline's tables and the trend table), trends
(per-rig values per night and drift alarms; pure), outcome (what nightly.json says; pure),
summary (writing nightly.json and the history ledger), progress (bars or log lines).
Operations guide: docs/nightly.md.
"""
