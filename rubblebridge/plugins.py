"""Plugin manager and backend registry (no global manager is built at import).

The manager is created on first use by :func:`get_registry`. It loads the
plugins of the ``rubblebridge`` entry-point group (the default plugins are
registered that way too); ``RUBBLEBRIDGE_DISABLE_PLUGIN_AUTOLOAD=1`` skips the
entry points of third-party distributions and loads only the plugins shipped in the
``rubblebridge`` distribution itself (:func:`shipped_plugins`, read from its entry points).
The registry also holds the CLI commands plugins add and picks each role's default
backend (:meth:`Registry.default`: the available one with the highest ``default_priority``).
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
from .backends import ROLES, Backend
from .errors import BackendNotFound, BackendUnavailable, PluginError
from .registers import BackendRegister, Command, CommandRegister  # noqa: F401 (re-exported)

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "rubblebridge"
DISABLE_AUTOLOAD_ENV = "RUBBLEBRIDGE_DISABLE_PLUGIN_AUTOLOAD"
#: the distribution whose own entry points are its shipped plugins
DISTRIBUTION = "rubblebridge"


def shipped_plugins() -> tuple[md.EntryPoint, ...]:
    """The entry points of the ``rubblebridge`` group that the ``rubblebridge`` distribution
    itself declares (its pyproject.toml): the plugins shipped with it, loaded even when
    autoload is disabled. Empty when the distribution is not installed."""
    try:
        dist = md.distribution(DISTRIBUTION)
    except md.PackageNotFoundError:  # pragma: no cover - run from a bare source tree
        return ()
    return tuple(ep for ep in dist.entry_points if ep.group == ENTRY_POINT_GROUP)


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


class Registry:
    """Backends by role and name, with availability."""

    def __init__(self, pm: pluggy.PluginManager, entries: dict, broken: dict[str, str],
                 commands: dict[str, "Command"] | None = None, exports: dict[str, "Command"] | None = None):
        self.pm = pm
        #: CLI subcommands added by plugins, by name, in registration order
        self.commands: dict[str, Command] = dict(commands or {})
        #: ``rubblebridge export`` formats added by plugins, by name
        self.exports: dict[str, Command] = dict(exports or {})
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

    def defaults(self, role: str) -> list[BackendInfo]:
        """The backends of ``role`` that declare a ``default_priority``, highest first
        (ties: by name), available or not."""
        ranked = [i for i in self.infos(role) if getattr(i.cls, "default_priority", None) is not None]
        return sorted(ranked, key=lambda i: (-i.cls.default_priority, i.name))

    def default(self, role: str) -> str | None:
        """The default backend of ``role``: the available one with the highest
        ``default_priority``; when none of them is available, the lowest-ranked one (its
        ``get`` names what is missing); None when no backend of the role declares a priority."""
        ranked = self.defaults(role)
        for info in ranked:
            if info.available:
                return info.name
        return ranked[-1].name if ranked else None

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

    The plugins shipped in this distribution are always loaded; other distributions' entry
    points are loaded unless ``autoload`` is False (default: the environment variable
    ``RUBBLEBRIDGE_DISABLE_PLUGIN_AUTOLOAD`` unset). A plugin that fails to
    import is reported (not fatal) so one broken plugin does not hide the others.
    """
    if autoload is None:
        autoload = not os.environ.get(DISABLE_AUTOLOAD_ENV)
    pm = pluggy.PluginManager("rubblebridge")
    pm.add_hookspecs(hookspecs)
    broken: dict[str, str] = {}
    shipped = shipped_plugins()
    for ep in shipped:
        try:
            mod = ep.load()
        except Exception as e:  # a shipped plugin missing its engine must not break the host
            broken[ep.value] = f"{type(e).__name__}: {e}"
            log.debug("shipped plugin %s failed to import: %s", ep.value, e)
            continue
        if pm.get_plugin(ep.value) is None:
            pm.register(mod, name=ep.value)
    if autoload:
        ours = {ep.value for ep in shipped}
        for ep in _entry_points():
            if ep.value in ours or pm.get_plugin(ep.value) is not None:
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
    commands = CommandRegister()
    for impl in reversed(pm.hook.rubblebridge_add_commands.get_hookimpls()):
        commands._plugin = impl.plugin_name
        try:
            impl.function(commands=commands)
        except PluginError:
            raise
        except Exception as e:  # its commands are missing; the other plugins' work
            broken[impl.plugin_name] = f"{type(e).__name__}: {e}"
            log.warning("plugin %s failed in rubblebridge_add_commands: %s", impl.plugin_name, e)
    return Registry(pm, register._entries, broken, commands._commands, commands._exports)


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
