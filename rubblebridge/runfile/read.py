"""Reading run files: TOML text with limits (size, nesting, integer width, string length, NUL)
and dotted-key overrides (``overrides`` of the Python API, ``--set KEY=VALUE`` of the CLI).

Part of :mod:`rubblebridge.runfile` (which re-exports every name here).
"""

from __future__ import annotations

import copy
import re
import tomllib
from pathlib import Path
from typing import Any, Mapping

from ..errors import InputError, show
from ..options import INT_MAX

#: deepest nesting of tables and lists a run file may use
MAX_DEPTH = 16
#: longest string value (paths included; Linux PATH_MAX is 4096 bytes)
MAX_STRING = 4096
#: largest run file read, bytes
MAX_FILE_BYTES = 4 * 2**20


def _key_text(key: str) -> str:
    return key if len(key) <= 40 and re.fullmatch(r"[\w.\-\[\]]*", key) else show(key, 40)


def check_values(data: Any, where: str = "") -> None:
    """Refuse what no option can take, wherever it is: nesting deeper than MAX_DEPTH,
    integers beyond 64 bits, strings longer than MAX_STRING, NUL characters."""
    stack = [(data, where, 0)]
    while stack:
        value, key, depth = stack.pop()
        name = key or "run file"
        if depth > MAX_DEPTH:
            head = ".".join(re.split(r"(?=\[)|\.", key)[:2])
            raise InputError(f"{_key_text(head)}: nested deeper than {MAX_DEPTH} tables/lists "
                             f"(at {show(key, 60)})")
        if isinstance(value, Mapping):
            for k, v in value.items():
                if len(k) > 100:
                    raise InputError(f"{_key_text(key + '.' + k if key else k)}: key longer than 100 characters")
                stack.append((v, f"{key}.{k}" if key else k, depth + 1))
        elif isinstance(value, (list, tuple)):
            if len(value) > 100_000:
                raise InputError(f"{_key_text(name)}: a list of {len(value)} entries (at most 100000)")
            stack.extend((v, f"{key}[{i}]", depth + 1) for i, v in enumerate(value))
        elif isinstance(value, bool):
            continue
        elif isinstance(value, int) and not -INT_MAX - 1 <= value <= INT_MAX:
            raise InputError(f"{_key_text(name)} = {show(value)}: must be a 64-bit integer (|n| < 2**63)")
        elif isinstance(value, str):
            if len(value) > MAX_STRING and key != "description":
                raise InputError(f"{_key_text(name)} = {show(value)}: longer than {MAX_STRING} characters")
            if "\0" in value:
                raise InputError(f"{_key_text(name)} = {show(value)}: must not contain NUL characters")


def _path_text(p: Path) -> str:
    text = str(p)
    return text if len(text) <= 80 else "..." + text[-77:]


def _key_at(text: str, lineno: int) -> str:
    """The dotted key assigned on line ``lineno`` (1-based) of TOML ``text``, '' if none."""
    table = ""
    for i, line in enumerate(text.splitlines()[:lineno], start=1):
        m = re.match(r"\s*(\[+)\s*([\w.\-\"' ]+?)\s*\]+", line)
        if m and "=" not in line.split("]")[0]:
            table = m.group(2).replace('"', "").replace("'", "").replace(" ", "")
            if i == lineno:   # the header itself: name the table as written ([x] or [[x]])
                return _key_text(f"{m.group(1)}{table}{']' * len(m.group(1))}")
        elif i == lineno:
            k = re.match(r"\s*([\w.\-]+)\s*=", line)
            if k:
                return _key_text(f"{table}.{k.group(1)}" if table else k.group(1))
            return _key_text(f"[{table}]") if table else ""
    return ""


def read_toml(path: str | Path, what: str = "run file") -> tuple[str, dict]:
    """(text, data) of a TOML file; a missing, non-text or broken file is an InputError.
    UTF-8 with or without a byte-order mark; messages name the line and its key."""
    p = Path(path)
    name = _path_text(p)
    try:
        if not p.exists():
            raise InputError(f"{name}: {what} not found")
        if p.is_dir():
            raise InputError(f"{name}: is a directory, not a {what}")
        if p.stat().st_size > MAX_FILE_BYTES:
            raise InputError(f"{name}: {p.stat().st_size} bytes; a {what} has at most {MAX_FILE_BYTES}")
        raw = p.read_bytes()
    except OSError as e:
        raise InputError(f"{name}: cannot read the {what} ({e.strerror or e})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        key = _key_at(raw[: e.start].decode("utf-8", "replace") + "\n", line)
        raise InputError(f"{name}: line {line}{' (' + key + ')' if key else ''}: not UTF-8 text "
                         f"(byte 0x{raw[e.start]:02x} at offset {e.start})") from None
    if "\0" in text:
        line = text[: text.index("\0")].count("\n") + 1
        raise InputError(f"{name}: line {line}: NUL character; a {what} is UTF-8 text")
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        key = _key_at(text, int(m.group(1))) if m else ""
        raise InputError(f"{name}: broken TOML{' at ' + key if key else ''}: {e}") from None
    except RecursionError:
        line = max(range(len(text.splitlines()) or 1),
                   key=lambda i: sum(map((text.splitlines() or [""])[i].count, "[{"))) + 1
        key = _key_at(text, line)
        raise InputError(f"{name}: line {line}{' (' + key + ')' if key else ''}: nested deeper than "
                         f"{MAX_DEPTH} tables/lists") from None
    except ValueError as e:  # an integer of more than 4300 digits
        m = re.search(r"\d{4300,}", text)
        line = text[: m.start()].count("\n") + 1 if m else 0
        key = _key_at(text, line) if line else ""
        raise InputError(f"{name}: line {line}{' (' + key + ')' if key else ''}: an integer of more than "
                         f"4300 digits (must be a 64-bit integer, |n| < 2**63): {str(e).split(':')[0]}") from None


_DOTTED = re.compile(r"[A-Za-z0-9_\-]+(\.[A-Za-z0-9_\-]+)*")


def apply_overrides(data: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict:
    """Copy of ``data`` with dotted keys set (``{"impact.radius": 4.0}``)."""
    if not overrides:
        return dict(data)
    check_values(data)
    out = copy.deepcopy(dict(data))
    for dotted, value in overrides.items():
        if not isinstance(dotted, str) or not _DOTTED.fullmatch(dotted):
            raise InputError(f"override {show(dotted)}: must be a dotted run-file key such as impact.speed")
        check_values(value, dotted)
        parts = dotted.split(".")
        d = out
        for p in parts[:-1]:
            d = d.setdefault(p, {})
            if not isinstance(d, dict):
                raise InputError(f"{dotted}: cannot override inside a non-table")
        d[parts[-1]] = value
    return out


def parse_override(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` of ``--set``: VALUE read as a TOML value (``3e3``, ``true``, ``[1, 0, 0]``,
    ``"x"``), else taken as a string."""
    key, sep, value = str(text).partition("=")
    key = key.strip()
    if not sep or not _DOTTED.fullmatch(key):
        raise InputError(f"--set {show(text)}: must be KEY=VALUE with a dotted run-file key (impact.speed=3000)")
    value = value.strip()
    try:
        parsed = tomllib.loads(f"v = {value}")["v"] if "\n" not in value else value
    except tomllib.TOMLDecodeError:
        parsed = value
    except (ValueError, RecursionError):  # an integer of > 4300 digits, nesting beyond the parser
        raise InputError(f"--set {key}: value {show(value)} is an integer of more than 4300 digits or nested "
                         f"deeper than {MAX_DEPTH} lists/tables") from None
    return key, parsed
