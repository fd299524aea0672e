"""Shared pieces of the exports: atomic HDF5 and text writes, the bodies' extent."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator

import h5py
import numpy as np


@contextlib.contextmanager
def atomic_h5(out: Path) -> Iterator[h5py.File]:
    """An HDF5 file written to a temporary name and renamed onto ``out`` when complete."""
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=out.name + ".", suffix=".tmp", dir=out.parent)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            yield f
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text(out: Path, text: str) -> Path:
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=out.name + ".", suffix=".tmp", dir=out.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


def body_extent(position: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre of the bounding box (3,) m and its largest side (m, at least 1 m)."""
    lo, hi = position.min(axis=0), position.max(axis=0)
    return 0.5 * (lo + hi), float(max(1.0, (hi - lo).max()))
