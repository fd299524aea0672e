"""Typed exceptions. The CLI maps :class:`InputError` and :class:`Unsupported` to exit code 2,
every other :class:`RubbleBridgeError` to exit code 1."""

from __future__ import annotations

import math
import reprlib

#: longest message an InputError keeps (the middle of a longer one is cut)
MESSAGE_LIMIT = 300
#: longest value shown in a message
VALUE_LIMIT = 80


def show(value: object, limit: int = VALUE_LIMIT) -> str:
    """``repr(value)`` for a message, at most ``limit`` characters.

    Safe for any run-file value: a huge integer becomes ``<integer of N digits>``
    (``repr`` refuses more than 4300 digits), deep nesting and long strings are cut."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 200:
        digits = int(math.log10(abs(value))) + 1
        return f"{'-' if value < 0 else ''}<integer of ~{digits} digits>"
    r = reprlib.Repr()
    r.maxlevel, r.maxstring, r.maxother, r.maxlist, r.maxtuple, r.maxdict = 2, limit, limit, 6, 6, 4
    r.maxlong = 60
    try:
        text = r.repr(value)
    except (ValueError, RecursionError, TypeError):  # pragma: no cover - defensive
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 4] + "..." + text[-1:]


def clip(message: str, limit: int = MESSAGE_LIMIT) -> str:
    """``message`` on one line, its middle cut so that it has at most ``limit`` characters."""
    text = " ".join(str(message).split())
    if len(text) <= limit:
        return text
    keep = limit - 5
    return text[: keep * 2 // 3] + " ... " + text[-(keep - keep * 2 // 3):]


class RubbleBridgeError(Exception):
    """Base class of all rubblebridge errors."""


class InputError(RubbleBridgeError, ValueError):
    """Bad user input: a run file, an option, an array handed to the API.

    The message names the key, the bad value and the allowed range or choices; it is kept on
    one line of at most :data:`MESSAGE_LIMIT` characters.
    """

    def __init__(self, message: object = "", *args: object):
        super().__init__(clip(str(message)), *args)


class BackendNotFound(InputError, LookupError):
    """No backend of that role and name is installed (the message lists the installed ones)."""


class BackendUnavailable(InputError):
    """The backend is registered but its optional requirement does not import."""


class PluginError(RubbleBridgeError):
    """A plugin failed to load or registered something invalid."""


class SolverError(RubbleBridgeError):
    """An engine failed during a run (NaN, energy blow-up, engine error)."""

    def __init__(self, message: str, *, step: int | None = None, particle: int | None = None):
        super().__init__(message)
        self.step = step
        self.particle = particle


class Unsupported(RubbleBridgeError):
    """A backend cannot express what it was asked for (a verification problem, a set-up
    feature); the message says what and why. ``rubblebridge verify`` records it as a skip
    (neither pass nor failure); elsewhere the CLI reports it as bad input (exit 2): choose
    another backend or change the run file."""


class ArchiveError(RubbleBridgeError):
    """A run archive is missing, unreadable or inconsistent with the run file."""
