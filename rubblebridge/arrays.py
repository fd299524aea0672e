"""Validated, read-only arrays for the frozen data classes (:mod:`rubblebridge.model`,
:class:`~rubblebridge.geometry.Shape`): shape, dtype and finite values are checked at
construction, and a bad array is an :class:`~rubblebridge.errors.InputError` naming the field."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .errors import InputError


def frozen_array(name: str, value: Any, dtype, shape: tuple, *, finite: bool = True) -> np.ndarray:
    """Validate and freeze an array. ``shape`` uses -1 for 'any' (checked against N later)."""
    try:
        a = np.array(value, dtype=dtype, copy=True)
    except (TypeError, ValueError) as e:
        raise InputError(f"{name}: cannot convert to {np.dtype(dtype).name} array: {e}") from None
    if a.ndim != len(shape) or any(s not in (-1, t) for s, t in zip(shape, a.shape)):
        raise InputError(f"{name}: shape {a.shape}: must be {tuple('N' if s == -1 else s for s in shape)}")
    if finite and a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise InputError(f"{name}: contains NaN or inf")
    a.setflags(write=False)
    return a


def check_lengths(obj: Any, names: tuple[str, ...], n: int) -> None:
    """Each array field ``names`` of ``obj`` (None skipped) must have length ``n``."""
    for nm in names:
        a = getattr(obj, nm)
        if a is not None and a.shape[0] != n:
            raise InputError(f"{type(obj).__name__}.{nm}: length {a.shape[0]}: must be {n} to match the other arrays")


def freeze_fields(obj: Any, spec: Mapping[str, tuple]) -> None:
    """Replace each field of a frozen dataclass named in ``spec`` ({name: (dtype, shape)}) by
    its validated read-only array."""
    for nm, (dtype, shape) in spec.items():
        v = getattr(obj, nm)
        if v is not None:
            object.__setattr__(obj, nm, frozen_array(f"{type(obj).__name__}.{nm}", v, dtype, shape))
