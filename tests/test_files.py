"""Atomic writes: interleaved writers of one path (the ranks of a torchrun job) and failures mid-write."""

import pytest

from maskcontrol.errors import InputError
from maskcontrol.files import atomic_output, atomic_write


def test_interleaved_writers_of_one_path_both_succeed(tmp_path):
    # Two ranks writing pipeline.json at once used to share one temporary name: the second rename failed.
    path = tmp_path / "pipeline.json"
    with atomic_output(path) as first, atomic_output(path) as second:
        assert first != second and first.suffix == second.suffix == ".json"
        first.write_text("rank 0")
        second.write_text("rank 1")
    assert path.read_text() == "rank 0"  # the outer context renames last: the last rename wins
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipeline.json"]


def test_failure_leaves_old_content_and_no_temporary(tmp_path):
    path = tmp_path / "out.npy"
    atomic_write(path, b"old")
    with pytest.raises(RuntimeError), atomic_output(path) as partial:
        partial.write_bytes(b"half")
        raise RuntimeError("writer crashed")
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.npy"]


def test_text_is_utf8_and_bad_targets_are_input_errors(tmp_path):
    atomic_write(tmp_path / "a.txt", "é")
    assert (tmp_path / "a.txt").read_bytes() == "é".encode()
    with pytest.raises(InputError, match="does not exist"):
        atomic_write(tmp_path / "missing" / "a.txt", "x")
    with pytest.raises(InputError, match="is a folder"):
        atomic_write(tmp_path, "x")
