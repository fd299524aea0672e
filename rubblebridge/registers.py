"""What a plugin's hooks are handed (:mod:`rubblebridge.hookspecs`): the
:class:`BackendRegister` of ``rubblebridge_add_backends`` and the :class:`CommandRegister` of
``rubblebridge_add_commands``. The registry (:mod:`rubblebridge.plugins`) reads them."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Callable

from .backends import ROLES, Backend, contract_problem
from .errors import PluginError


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


_COMMAND_NAME = re.compile(r"[a-z][a-z0-9_-]{0,39}")


@dataclass(frozen=True)
class Command:
    """A ``rubblebridge NAME ...`` subcommand added by a plugin: ``configure(parser)`` adds
    its arguments to an argparse parser, ``main(args) -> int`` runs it (the exit status)."""

    name: str
    configure: Callable[[Any], None]
    main: Callable[[Any], int]
    help: str
    plugin: str


class CommandRegister:
    """Handed to ``rubblebridge_add_commands``; collects CLI subcommands."""

    def __init__(self) -> None:
        self._commands: dict[str, Command] = {}
        self._exports: dict[str, Command] = {}
        self._plugin = "?"

    def add_export(self, fmt: str, configure: Callable[[Any], None], main: Callable[[Any], int],
                   help: str = "") -> None:
        """Add ``rubblebridge export <fmt> ...`` (the host owns ``export``; its own formats are
        xdmf, swift and miluphcuda); a format taken by another plugin is a PluginError naming both."""
        self._check("export format", fmt, configure, main)
        if fmt in self._exports and self._exports[fmt].plugin != self._plugin:
            raise PluginError(f"export format {fmt!r} registered twice (by {self._exports[fmt].plugin} and "
                              f"{self._plugin}); uninstall one of them")
        self._exports[fmt] = Command(fmt, configure, main, str(help or ""), self._plugin)

    def _check(self, what_name: str, name: str, configure: Any, main: Any) -> None:
        if not isinstance(name, str) or not _COMMAND_NAME.fullmatch(name):
            raise PluginError(f"plugin {self._plugin}: {what_name} name {name!r}: must be 1-40 lower-case letters, "
                              "digits, '-' or '_', starting with a letter")
        for what, fn in (("configure", configure), ("main", main)):
            if not callable(fn):
                raise PluginError(f"plugin {self._plugin}: {what_name} {name!r}: {what} = {fn!r} is not callable")

    def add(self, name: str, configure: Callable[[Any], None], main: Callable[[Any], int], help: str = "") -> None:
        """Add ``rubblebridge <name>``; a name taken by another plugin is a PluginError naming both."""
        self._check("command", name, configure, main)
        if name in self._commands and self._commands[name].plugin != self._plugin:
            raise PluginError(f"command {name!r} registered twice (by {self._commands[name].plugin} and "
                              f"{self._plugin}); uninstall one of them")
        self._commands[name] = Command(name, configure, main, str(help or ""), self._plugin)
