"""Content keys and the memo protocol: how pure analysis lets a stage cache its per-run work.

Analysis code stays pure: it never opens a file. Where a result depends only on its inputs
(one run's samples, a model, a parameter set) and is costly, the analysis asks a `Memo` for it:

    result = memo("trace", (digest(exp_run), digest(sim_run), kin), lambda: compute(...))

`no_memo` (the default) just computes. A stage that wants the work cached across nights
passes a memo that stores results under `content_key(name, key)` (pipeline.cache.runcache
.DiskMemo). A result must be a deterministic function of the key's parts, so a cached result
is the same as a recomputed one.
"""
from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import hashlib
import json
import math
from collections.abc import Iterator, Mapping
from typing import Any, Callable, Protocol, TypeVar

import numpy as np
import pandas as pd

T = TypeVar("T")


class Memo(Protocol):
    def __call__(self, name: str, key: tuple, compute: Callable[[], T]) -> T: ...


def no_memo(name: str, key: tuple, compute: Callable[[], T]) -> T:
    """The memo that caches nothing."""
    return compute()


_ACTIVE: contextvars.ContextVar = contextvars.ContextVar("aircap_active_memo", default=no_memo)


@contextlib.contextmanager
def memo_scope(memo: Memo) -> Iterator[Memo]:
    """Make `memo` the `active_memo()` inside the block (in this process and thread): for
    analysis reached through functions that take no memo (validate's what-if sweeps, whose
    step fits ask active_memo), so the caller that has one lends it for one piece of work."""
    token = _ACTIVE.set(memo)
    try:
        yield memo
    finally:
        _ACTIVE.reset(token)


def active_memo() -> Memo:
    """The memo of the innermost memo_scope, else no_memo."""
    return _ACTIVE.get()


def worker_memo(memo: Memo) -> Memo:
    """For one piece of work (maybe in another process): a copy of a counting memo with
    counts of its own, so that they can travel back with the result (`memo_counts`) and be
    added up by the caller (`add_memo_counts`); any other memo as it is."""
    return memo.worker_copy() if hasattr(memo, "worker_copy") else memo


def memo_counts(memo: Memo) -> tuple[dict, dict]:
    """(hits, misses) per result name of a counting memo; ({}, {}) for one that does not count."""
    return dict(getattr(memo, "hits", {})), dict(getattr(memo, "misses", {}))


def add_memo_counts(memo: Memo, counts: tuple[dict, dict]) -> None:
    """Add a worker's (hits, misses) to the caller's counting memo (if it counts)."""
    for c, into in zip(counts, (getattr(memo, "hits", None), getattr(memo, "misses", None))):
        if into is not None:
            for k, v in c.items():
                into[k] = into.get(k, 0) + v


def _feed(h, value: Any) -> None:
    """Feed `value` into hash `h` unambiguously (type tag, length, content)."""
    if value is None or isinstance(value, (bool, int, str)):
        h.update(f"{type(value).__name__}:{value!r};".encode())
    elif isinstance(value, float):
        h.update(f"f:{'nan' if math.isnan(value) else value.hex()};".encode())
    elif isinstance(value, (np.floating, np.integer, np.bool_)):
        _feed(h, value.item())
    elif isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        if a.dtype == object:
            _feed(h, a.tolist())
            return
        h.update(f"nd:{a.dtype.str}:{a.shape};".encode())
        h.update(a.view(np.uint8).reshape(-1).data if a.size else b"")
    elif isinstance(value, pd.DataFrame):
        h.update(f"df:{len(value)}:{len(value.columns)};".encode())
        for name in value.columns:
            _feed(h, str(name))
            col = value[name]
            if col.dtype == object or isinstance(col.dtype, pd.StringDtype):
                _feed(h, [None if v is None or (isinstance(v, float) and math.isnan(v))
                          else str(v) for v in col.tolist()])
            else:
                _feed(h, col.to_numpy())
    elif isinstance(value, pd.Series):
        _feed(h, value.to_frame())
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        h.update(f"dc:{type(value).__qualname__};".encode())
        for f in dataclasses.fields(value):
            _feed(h, f.name)
            _feed(h, getattr(value, f.name))
    elif isinstance(value, Mapping):
        h.update(f"dict:{len(value)};".encode())
        for k in sorted(value, key=str):
            _feed(h, str(k))
            _feed(h, value[k])
    elif isinstance(value, (list, tuple)):
        h.update(f"seq:{len(value)};".encode())
        for v in value:
            _feed(h, v)
    else:
        raise TypeError(f"content_key: cannot hash a {type(value).__name__} ({value!r:.80})")


def content_key(*parts: Any) -> str:
    """sha256 hex digest over `parts`: strings, numbers, None, numpy arrays, DataFrames,
    dataclasses, dicts, lists and tuples of these. Equal content gives an equal key (floats by
    their exact bits); a type it cannot hash raises TypeError instead of guessing."""
    h = hashlib.sha256()
    for p in parts:
        _feed(h, p)
    return h.hexdigest()


def json_key(value: Any) -> str:
    """A short, readable, stable text of a JSON-able value (for keys made of small mappings)."""
    return json.dumps(value, sort_keys=True, default=str)
