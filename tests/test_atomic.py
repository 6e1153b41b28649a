"""Atomic writes: the old file survives a failed write (e.g. a full disk)."""

import errno
import os

import numpy as np
import pytest

from radmesh.atomic import atomic_savez, atomic_write_text
from radmesh.errors import RunError


def test_atomic_roundtrip(tmp_path):
    p = tmp_path / "sub" / "a.npz"
    atomic_savez(p, x=np.arange(5))
    assert np.load(p)["x"].tolist() == [0, 1, 2, 3, 4]
    assert [q.name for q in p.parent.iterdir()] == ["a.npz"]


def test_full_disk_keeps_previous_file(tmp_path, monkeypatch):
    p = tmp_path / "log.txt"
    atomic_write_text(p, "old")

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(RunError, match="disk is full"):
        atomic_write_text(p, "new")
    assert p.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["log.txt"]  # no temp file left behind
