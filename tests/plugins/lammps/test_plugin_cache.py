"""The compiled-plugin cache keeps the most recently used source versions only."""

from __future__ import annotations

import fcntl
import os

import pytest

build = pytest.importorskip("rubblebridge_lammps.build")


def _entries(root, n):
    out = []
    for i in range(n):
        d = root / "lammps-plugin" / f"key{i}"
        d.mkdir(parents=True)
        (d / "rubble.so").write_bytes(b"x")
        os.utime(d, (1000.0 + i, 1000.0 + i))   # key{n-1} is the most recently used
        out.append(d)
    return out


def test_prune_keeps_the_most_recent(tmp_path, monkeypatch):
    monkeypatch.setenv("RUBBLEBRIDGE_CACHE", str(tmp_path))
    d = _entries(tmp_path, 5)
    removed = build.prune(keep=2)
    assert sorted(p.name for p in removed) == ["key0", "key1", "key2"]
    assert [p.exists() for p in d] == [False, False, False, True, True]


def test_prune_leaves_an_entry_being_built(tmp_path, monkeypatch):
    monkeypatch.setenv("RUBBLEBRIDGE_CACHE", str(tmp_path))
    d = _entries(tmp_path, 3)
    with open(d[0] / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)        # another process is compiling key0
        os.utime(d[0], (1000.0, 1000.0))        # (creating the lock touched the folder)
        removed = build.prune(keep=1)
    assert [p.name for p in removed] == ["key1"]
    assert d[0].exists() and d[2].exists()


def test_use_stamps_the_entry(tmp_path, monkeypatch):
    monkeypatch.setenv("RUBBLEBRIDGE_CACHE", str(tmp_path))
    path = tmp_path / "lammps-plugin" / "k" / "rubble.so"
    path.parent.mkdir(parents=True)
    path.write_bytes(b"x")
    os.utime(path.parent, (1000.0, 1000.0))
    build._stamp(path)
    assert path.parent.stat().st_mtime > 1e9
