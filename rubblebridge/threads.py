"""numba thread limits for backends (a host helper: plugins share it instead of each
spelling it out)."""

from __future__ import annotations

import contextlib
import sys


@contextlib.contextmanager
def numba_threads_at_most(n: int):
    """Inside, numba runs at most ``max(1, n)`` threads (never more than it had); the old
    count is restored after. Does nothing while numba is not imported."""
    numba = sys.modules.get("numba")
    if numba is None:
        yield
        return
    have = numba.get_num_threads()
    want = max(1, min(have, int(n)))
    if want == have:
        yield
        return
    numba.set_num_threads(want)
    try:
        yield
    finally:
        numba.set_num_threads(have)
