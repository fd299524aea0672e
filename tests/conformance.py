"""Kept for old imports: the conformance bases live in :mod:`rubblebridge.testing`."""

from rubblebridge.testing import *  # noqa: F401,F403
from rubblebridge.testing import G, small_pebbles, sphere_excised, tiny_impact  # noqa: F401
