"""Nightly rig analysis: drop-folder intake, a job lock, `dvc repro`, trends and a summary.

Modules: params (the `nightly:` block), intake (ready/not-ready rules, atomic moves into raw/),
lock (one job at a time; leftovers of a killed job), dvcrun (`dvc repro` as a child process),
trends (per-rig values per night and drift alarms; pure), summary (reports/nightly.json and
the history ledger), progress (bars on a terminal, log lines otherwise), job (the whole night).
Operations guide: docs/nightly.md.
"""
