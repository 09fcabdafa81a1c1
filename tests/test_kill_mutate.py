"""bench/mutate.py's own bookkeeping (issue 28 item 5): the equivalent-mutant table names
mutants that exist, each module's tests exist, and a mutant changes its one node."""
from __future__ import annotations

import ast
import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("aircap_bench_mutate", ROOT / "bench" / "mutate.py")
mutate = importlib.util.module_from_spec(_spec)
sys.modules["aircap_bench_mutate"] = mutate      # dataclasses look their module up there
_spec.loader.exec_module(mutate)


def test_every_equivalent_entry_names_the_mutants_of_one_line_of_the_current_source():
    lines: dict[tuple, set] = {k: set() for k in mutate.EQUIVALENT}
    for path in {k[0] for k in mutate.EQUIVALENT}:
        for m in mutate.enumerate_mutants(path):
            key = mutate.equivalent_key(m)
            if key is not None:
                lines[key].add(m.line)
    stale = [k for k, at in lines.items() if not at]
    assert not stale, f"EQUIVALENT entries that match no mutant (the line changed?): {stale}"
    # a line's text standing twice in a module needs its occurrence in the key, else one
    # entry would excuse a mutant of the other line too
    ambiguous = {k: sorted(at) for k, at in lines.items() if len(at) > 1}
    assert not ambiguous, f"EQUIVALENT entries that match several lines: {ambiguous}"
    assert all(reason.strip() for reason in mutate.EQUIVALENT.values())


def test_the_same_line_twice_is_told_apart_by_its_occurrence():
    """checks.py holds `if not np.all(dt > 0):` twice: before the duplicates are removed
    (equivalent at dt > 1) and after (killed by a 1 ns step): only the first is excused."""
    ms = [m for m in mutate.enumerate_mutants("pipeline/ingest/checks.py")
          if m.source == "if not np.all(dt > 0):" and m.what == "0 -> 1"]
    assert [m.occurrence for m in ms] == [0, 1]
    assert [mutate.is_equivalent(m) for m in ms] == [True, False]


def test_every_module_and_its_tests_exist():
    for path, tests in mutate.MODULES.items():
        assert (ROOT / path).is_file(), path
        for t in tests:
            assert (ROOT / t.split("::")[0]).is_file(), (path, t)


def test_a_mutant_differs_from_the_original_in_its_one_node():
    path = "pipeline/analysis/sampling.py"
    ms = mutate.enumerate_mutants(path)
    assert ms and all(m.source for m in ms)
    original = ast.unparse(ast.parse((ROOT / path).read_text()))
    for m in ms:
        src = mutate.mutated_source(m)
        assert src != original, m
        diff = [(a, b) for a, b in zip(original.splitlines(), src.splitlines()) if a != b]
        assert len(diff) == 1, (m, diff)
    eq = [m for m in mutate.enumerate_mutants("pipeline/formats/atomic.py")
          if mutate.is_equivalent(m)]
    assert len(eq) == 3


def test_a_mutant_is_made_from_the_scratch_text_and_refused_when_that_text_moved_on():
    """Mutants are applied to the copy's text (the source drawn from): an edit of the real
    tree during a run must not shift them onto other nodes unnoticed."""
    import pytest
    path = "pipeline/analysis/sampling.py"
    text = (ROOT / path).read_text()
    m = mutate.enumerate_mutants(path)[0]
    assert mutate.mutated_source(m, text) == mutate.mutated_source(m)
    for moved in ("# a line above\n" + text,        # the same nodes, one line lower
                  "x = 1\n" + text):                 # other nodes at the same indices
        with pytest.raises(RuntimeError, match="changed since the draw"):
            mutate.mutated_source(m, moved)
