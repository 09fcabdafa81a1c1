"""pipeline/formats/atomic.py beyond the error path (tests/test_kill_survivors.py): names,
modes, place_file and file_sha256 (issue 28 item 5: the mutation run's fast test set)."""
from __future__ import annotations

import hashlib
import os
import stat

import pytest

from pipeline.formats import atomic
from pipeline.formats.atomic import (atomic_open, atomic_write_bytes, atomic_write_text,
                                     cut_name, file_sha256, place_file)


def test_cut_name_counts_file_system_bytes_and_never_splits_a_character():
    assert cut_name("abcdef", 4) == "abcd"
    assert cut_name("abc", 3) == "abc" and cut_name("abc", 10) == "abc"
    assert cut_name("ääx", 3) == "ä"              # 2 bytes each: the second does not fit
    assert cut_name("ääx", 4) == "ää"
    assert cut_name("日本語", 8) == "日本"         # 3 bytes each
    assert cut_name("", 5) == "" and cut_name("abc", 0) == ""


def test_temporary_name_is_hidden_beside_the_target_and_bounded(tmp_path):
    assert atomic._tmp_prefix("out.csv") == ".out.csv."
    long = "x" * 200
    assert atomic._tmp_prefix(long) == "." + "x" * atomic._TMP_NAME_BYTES + "."
    assert atomic._TMP_NAME_BYTES == 120
    seen = []
    target = tmp_path / "sub" / "out.csv"
    with atomic_open(target, "w") as fh:            # the folder is made
        seen = [p.name for p in target.parent.iterdir()]
        fh.write("a")
    assert len(seen) == 1 and seen[0].startswith(".out.csv.") and seen[0].endswith(".tmp")
    assert [p.name for p in target.parent.iterdir()] == ["out.csv"]


def test_outputs_are_ordinary_files_under_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
        os.umask(0o077)
        atomic_write_bytes(tmp_path / "b.bin", b"x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "b.bin").stat().st_mode) == 0o600
    assert atomic._umask() == old                   # reading the umask leaves it as it was


def test_atomic_write_text_is_utf8_and_keeps_newlines(tmp_path):
    atomic_write_text(tmp_path / "t.csv", "a;ä\r\nb\n")
    assert (tmp_path / "t.csv").read_bytes() == "a;ä\r\nb\n".encode("utf-8")
    atomic_write_text(tmp_path / "t.csv", "new")       # replaces
    assert (tmp_path / "t.csv").read_text() == "new"


def test_place_file_links_when_it_can_and_replaces(tmp_path):
    src = tmp_path / "src.bin"
    src.write_bytes(b"payload")
    dst = tmp_path / "d" / "dst.bin"
    place_file(src, dst)
    assert dst.read_bytes() == b"payload" and os.path.samefile(src, dst)   # a hard link
    place_file(src, dst)                          # already that file: nothing happens
    assert dst.read_bytes() == b"payload"
    other = tmp_path / "other.bin"
    other.write_bytes(b"second")
    place_file(other, dst)
    assert dst.read_bytes() == b"second" and os.path.samefile(other, dst)
    assert sorted(p.name for p in dst.parent.iterdir()) == ["dst.bin"]


def test_place_file_copies_when_it_cannot_link(tmp_path, monkeypatch):
    src = tmp_path / "src.bin"
    src.write_bytes(b"payload")

    def no_link(*_a, **_k):
        raise OSError("cross-device link")
    monkeypatch.setattr(os, "link", no_link)
    place_file(src, tmp_path / "dst.bin")
    assert (tmp_path / "dst.bin").read_bytes() == b"payload"
    assert not os.path.samefile(src, tmp_path / "dst.bin")


def test_place_file_removes_its_temporary_on_failure(tmp_path):
    with pytest.raises(OSError):
        place_file(tmp_path / "missing.bin", tmp_path / "dst.bin")
    assert list(tmp_path.iterdir()) == []


def test_file_sha256_over_several_blocks(tmp_path):
    data = os.urandom((1 << 20) * 2 + 17)
    p = tmp_path / "big.bin"
    p.write_bytes(data)
    assert file_sha256(p) == hashlib.sha256(data).hexdigest()
    (tmp_path / "empty").write_bytes(b"")
    assert file_sha256(tmp_path / "empty") == hashlib.sha256(b"").hexdigest()


def test_missing_folders_are_made_at_any_depth(tmp_path):
    atomic_write_text(tmp_path / "a" / "b" / "c.txt", "x")
    atomic_write_text(tmp_path / "a" / "b" / "d.txt", "y")       # the folder exists now
    assert (tmp_path / "a" / "b" / "c.txt").read_text() == "x"
    src = tmp_path / "src"
    src.write_bytes(b"z")
    place_file(src, tmp_path / "p" / "q" / "r.bin")
    place_file(src, tmp_path / "p" / "q" / "s.bin")
    assert (tmp_path / "p" / "q" / "s.bin").read_bytes() == b"z"
