"""rubblebridge: rubble-pile asteroid simulants and hypervelocity impact simulations.

Public API::

    import rubblebridge
    grav = rubblebridge.backend("gravity", "kdtree", theta=0.6)
    acc, pot = grav.compute(positions, masses)        # SI
    rubblebridge.backends()                           # [(role, name, available, missing), ...]
    run = rubblebridge.Run.from_toml("inputs/quickstart.toml")
    run.execute()
"""

from __future__ import annotations

from typing import Any

from .errors import (ArchiveError, BackendNotFound, BackendUnavailable, InputError, PluginError,
                     RubbleBridgeError, SolverError)
from .hookspecs import hookimpl, hookspec

# Import the submodule ``rubblebridge.backends`` (role base classes) *before* the
# function ``backends()`` below is defined: the import system binds a submodule
# to its parent's attribute only on first import, so the public function wins.
from . import backends as _backends_module  # noqa: F401,E402

from .version import __version__  # noqa: E402

__all__ = ["backend", "backends", "hookimpl", "hookspec", "Run", "RubbleBridgeError", "InputError",
           "BackendNotFound", "BackendUnavailable", "PluginError", "SolverError", "ArchiveError",
           "__version__"]


def backend(role: str, name: str, **options: Any):
    """A configured backend instance: ``backend("gravity", "direct", G=rubblebridge.constants.G_SI)``.

    Unknown names raise :class:`BackendNotFound` listing the installed backends;
    unknown or out-of-range options raise :class:`InputError`.
    """
    from .plugins import get_registry

    cls = get_registry().get(role, name)
    return cls(cls.Options.from_mapping(options, where=role))


def backends(role: str | None = None) -> list[tuple[str, str, bool, str | None]]:
    """(role, name, available, missing requirement) for every registered backend."""
    from .plugins import get_registry

    return [(i.role, i.name, i.available, i.missing) for i in get_registry().infos(role)]


def __getattr__(name: str) -> Any:  # lazy: keep `import rubblebridge` light
    if name == "Run":
        from .pipeline.run import Run

        return Run
    raise AttributeError(f"module 'rubblebridge' has no attribute {name!r}")
