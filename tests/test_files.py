"""Atomic file writes."""

import errno
import os

import pytest

from sagmcs.files import atomic_write


def test_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    path = tmp_path / "keep.png"
    path.write_bytes(b"old")

    def boom(f):
        f.write(b"partial")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(path, boom)
    assert path.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["keep.png"]


def test_write_creates_parent_dirs_and_normal_permissions(tmp_path):
    path = atomic_write(tmp_path / "a" / "b.bin", lambda f: f.write(b"data"))
    assert path.read_bytes() == b"data" and os.listdir(path.parent) == ["b.bin"]
    assert path.stat().st_mode & 0o644 == 0o644


def test_a_full_disk_during_the_write_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    """A checkpoint written when the disk fills up: the previous file stays whole."""
    path = tmp_path / "latest.pt"
    path.write_bytes(b"previous checkpoint")

    def full(f):
        f.write(b"half a checkpoint")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError, match="No space left"):
        atomic_write(path, full)
    assert path.read_bytes() == b"previous checkpoint"
    assert os.listdir(tmp_path) == ["latest.pt"]
