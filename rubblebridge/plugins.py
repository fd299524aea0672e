"""Plugin manager and backend registry (no global manager is built at import).

The manager is created on first use by :func:`get_registry`. It loads the
plugins of the ``rubblebridge`` entry-point group (the default plugins are
registered that way too); ``RUBBLEBRIDGE_DISABLE_PLUGIN_AUTOLOAD=1`` skips the
entry points of third-party distributions and loads only the built-in defaults.
"""

from __future__ import annotations

import importlib
import importlib.metadata as md
import logging
import os
from dataclasses import dataclass
from typing import Any, Iterable

import pluggy

from . import hookspecs
from .backends import ROLES, Backend, contract_problem
from .errors import BackendNotFound, BackendUnavailable, PluginError

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "rubblebridge"
DISABLE_AUTOLOAD_ENV = "RUBBLEBRIDGE_DISABLE_PLUGIN_AUTOLOAD"
#: plugins shipped in this distribution (loaded even when autoload is disabled)
DEFAULT_PLUGINS = ("rubblebridge_direct", "rubblebridge_kdtree", "rubblebridge_rebound",
                   "rubblebridge_lattice", "rubblebridge_reference", "rubblebridge_lammps")


@dataclass(frozen=True)
class BackendInfo:
    role: str
    name: str
    cls: type[Backend]
    plugin: str
    available: bool
    missing: str | None  # the module that failed to import, if any
    reason: str | None = None  # the backend's own unavailable_reason(), if any

    @property
    def why(self) -> str:
        """Why it is unavailable, in words ("" when available)."""
        if self.missing is not None:
            return f"missing {self.missing}"
        return self.reason or ""


def _missing_requirement(cls: type[Backend]) -> str | None:
    for mod in getattr(cls, "requires", ()):
        try:
            importlib.import_module(mod)
        except Exception:  # ImportError, or a broken install raising anything else
            return mod
    return None


def _unavailable_reason(cls: type[Backend]) -> str | None:
    """A backend's own availability check beyond imports (e.g. a compiler to build a plugin):
    the optional classmethod ``unavailable_reason() -> str | None``."""
    check = getattr(cls, "unavailable_reason", None)
    if check is None:
        return None
    try:
        return check() or None
    except Exception as e:  # a broken check makes the backend unavailable, not the registry
        return f"availability check failed: {type(e).__name__}: {e}"


class BackendRegister:
    """Handed to ``rubblebridge_add_backends``; collects backend classes."""

    def __init__(self) -> None:
        self._entries: dict[tuple[str, str], tuple[type[Backend], str]] = {}
        self._plugin = "?"

    def add(self, cls: type[Backend]) -> None:
        role = getattr(cls, "role", None)
        name = getattr(cls, "name", None)
        if role not in ROLES:
            raise PluginError(f"plugin {self._plugin}: {cls!r} has role {role!r}; must be one of {ROLES}")
        if not isinstance(name, str) or not name:
            raise PluginError(f"plugin {self._plugin}: {cls!r} has no name")
        problem = contract_problem(cls)
        if problem is not None:
            raise PluginError(f"plugin {self._plugin}: {role} backend {name!r}: {problem}")
        key = (role, name)
        if key in self._entries and self._entries[key][0] is not cls:
            raise PluginError(f"{role} backend {name!r} registered twice "
                              f"(by {self._entries[key][1]} and {self._plugin})")
        self._entries[key] = (cls, self._plugin)

    def add_aggregator(self, cls: type[Backend]) -> None:
        self._check_role(cls, "aggregator"); self.add(cls)

    def add_filler(self, cls: type[Backend]) -> None:
        self._check_role(cls, "filler"); self.add(cls)

    def add_solver(self, cls: type[Backend]) -> None:
        self._check_role(cls, "solver"); self.add(cls)

    def add_gravity(self, cls: type[Backend]) -> None:
        self._check_role(cls, "gravity"); self.add(cls)

    def add_reaccumulator(self, cls: type[Backend]) -> None:
        self._check_role(cls, "reaccumulator"); self.add(cls)

    def _check_role(self, cls: type[Backend], role: str) -> None:
        if getattr(cls, "role", None) != role:
            raise PluginError(f"plugin {self._plugin}: add_{role}({cls.__name__}) but its role is "
                              f"{getattr(cls, 'role', None)!r}")


class Registry:
    """Backends by role and name, with availability."""

    def __init__(self, pm: pluggy.PluginManager, entries: dict, broken: dict[str, str]):
        self.pm = pm
        self._infos: dict[tuple[str, str], BackendInfo] = {}
        for (role, name), (cls, plugin) in entries.items():
            missing = _missing_requirement(cls)
            reason = _unavailable_reason(cls) if missing is None else None
            self._infos[(role, name)] = BackendInfo(role, name, cls, plugin, missing is None and reason is None,
                                                    missing, reason)
        self.broken_plugins = broken

    def infos(self, role: str | None = None) -> list[BackendInfo]:
        return sorted((i for i in self._infos.values() if role in (None, i.role)),
                      key=lambda i: (ROLES.index(i.role), i.name))

    def names(self, role: str) -> list[str]:
        return [i.name for i in self.infos(role)]

    def get(self, role: str, name: str, where: str | None = None) -> type[Backend]:
        """The class of a backend; ``where`` names the run-file table in messages."""
        where = where or role
        if role not in ROLES:
            raise BackendNotFound(f"role {role!r}: unknown; roles are {', '.join(ROLES)}")
        info = self._infos.get((role, name))
        if info is None:
            raise BackendNotFound(f"{where}.backend = {name!r}: unknown {role} backend; "
                                  + self._listing(role))
        if not info.available:
            need = (f"needs the package providing {info.missing!r}" if info.missing is not None
                    else info.reason)
            raise BackendUnavailable(f"{where}.backend = {name!r}: not available, {need}; " + self._listing(role))
        return info.cls

    def _listing(self, role: str) -> str:
        avail = [i.name for i in self.infos(role) if i.available]
        unavail = [f"{i.name} ({i.why})" for i in self.infos(role) if not i.available]
        text = f"available: {', '.join(avail) or '(none)'}"
        if unavail:
            text += f"; unavailable: {', '.join(unavail)}"
        if self.broken_plugins:
            text += "; plugins that failed to load: " + ", ".join(
                f"{k} ({v})" for k, v in self.broken_plugins.items())
        return text


def _entry_points() -> Iterable[md.EntryPoint]:
    return md.entry_points(group=ENTRY_POINT_GROUP)


def build_registry(extra_plugins: Iterable[Any] = (), autoload: bool | None = None) -> Registry:
    """Create a plugin manager, load plugins, collect backends.

    Default plugins are imported directly; other distributions' entry points are
    loaded unless ``autoload`` is False (default: the environment variable
    ``RUBBLEBRIDGE_DISABLE_PLUGIN_AUTOLOAD`` unset). A plugin that fails to
    import is reported (not fatal) so one broken plugin does not hide the others.
    """
    if autoload is None:
        autoload = not os.environ.get(DISABLE_AUTOLOAD_ENV)
    pm = pluggy.PluginManager("rubblebridge")
    pm.add_hookspecs(hookspecs)
    broken: dict[str, str] = {}
    for modname in DEFAULT_PLUGINS:
        try:
            mod = importlib.import_module(modname)
        except Exception as e:  # a default plugin missing its engine must not break the host
            broken[modname] = f"{type(e).__name__}: {e}"
            log.debug("default plugin %s failed to import: %s", modname, e)
            continue
        if pm.get_plugin(modname) is None:
            pm.register(mod, name=modname)
    if autoload:
        for ep in _entry_points():
            if ep.value in DEFAULT_PLUGINS or pm.get_plugin(ep.value) is not None:
                continue
            try:
                mod = ep.load()
            except Exception as e:
                broken[ep.name] = f"{type(e).__name__}: {e}"
                log.warning("plugin %s (%s) failed to load: %s", ep.name, ep.value, e)
                continue
            if pm.get_plugin(ep.value) is None and not pm.is_registered(mod):
                pm.register(mod, name=ep.value)
    for plugin in extra_plugins:
        pm.register(plugin)
    pm.check_pending()
    register = BackendRegister()
    # call each implementation ourselves (in pluggy's order) to know who registered what
    for impl in reversed(pm.hook.rubblebridge_add_backends.get_hookimpls()):
        register._plugin = impl.plugin_name
        try:
            impl.function(register=register)
        except PluginError:
            raise
        except Exception as e:
            broken[impl.plugin_name] = f"{type(e).__name__}: {e}"
            log.warning("plugin %s failed in rubblebridge_add_backends: %s", impl.plugin_name, e)
    return Registry(pm, register._entries, broken)


_registry: Registry | None = None


def get_registry() -> Registry:
    """The process-wide registry, built on first use."""
    global _registry
    if _registry is None:
        _registry = build_registry()
    return _registry


def reset_registry() -> None:
    """Forget the registry (tests; after installing a plugin at run time)."""
    global _registry
    _registry = None
