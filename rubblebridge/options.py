"""Validated options dataclasses.

Every stage and every backend declares its options as a frozen dataclass deriving
from :class:`Options`. Fields carry their constraints in ``metadata`` (use
:func:`opt`), so that run-file validation produces messages that name the key,
the bad value and the allowed range or choices::

    @dataclass(frozen=True)
    class KDTreeOptions(GravityOptions):
        theta: float = opt(0.6, gt=0.0, doc="opening angle", unit="1")
        n_emax: int = opt(8, ge=1, doc="max particles per leaf")

``KDTreeOptions.from_mapping({"theta": -1}, where="gravity")`` raises
:class:`~rubblebridge.errors.InputError`: ``gravity.theta = -1: must be > 0``.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar, Mapping

from .errors import InputError, show

_MISSING = dataclasses.MISSING

#: integers must fit a signed 64-bit integer (numpy, HDF5 and the engines store them so)
INT_MIN, INT_MAX = -(2**63), 2**63 - 1
#: speed of light, m/s
from .constants import C_LIGHT  # noqa: E402 (re-exported)
#: physical plausibility by unit: (low, high, text): a non-zero |value| must lie in [low, high)
#: (checked for every option with that ``unit``, on top of its own range); a rubble pile is far
#: larger than a micrometre and far smaller than 1e8 m
UNIT_LIMITS: dict[str, tuple[float, float, str]] = {
    "m/s": (0.0, C_LIGHT, "below the speed of light c = 299792458 m/s"),
    "m": (1e-6, 1e8, "between 1e-6 m and 1e8 m (100 000 km, beyond any small body)"),
    "m^2": (0.0, 1e16, "below 1e16 m^2"),
    "m^3": (1e-18, 1e24, "between 1e-18 m^3 and 1e24 m^3"),
    "kg": (0.0, 1e25, "below 1e25 kg (above the Earth's mass)"),
    "kg/m^3": (1e-2, 1e5, "between 0.01 and 1e5 kg/m^3 (above any solid)"),
    "s": (0.0, 3.2e9, "below 3.2e9 s (100 years)"),
    "t_ff": (0.0, 1e5, "below 1e5 free-fall times"),
    "Pa": (0.0, 1e15, "below 1e15 Pa"),
    "m^3 kg^-1 s^-2": (0.0, 1e6, "below 1e6 m^3 kg^-1 s^-2"),
    "J m^-2": (0.0, 1e9, "below 1e9 J m^-2"),
    "J kg^-1 K^-1": (0.0, 1e6, "below 1e6 J kg^-1 K^-1"),
    "deg": (0.0, 1e4, "below 1e4 degrees"),
}
#: a float option with no upper bound of its own and no unit in UNIT_LIMITS (a dimensionless
#: factor, or a length in lattice spacings, free-fall times, ...) must stay below this magnitude
DIMENSIONLESS_LIMIT = 1e6


def opt(default: Any = _MISSING, *, gt=None, ge=None, lt=None, le=None, choices=None,
        doc: str = "", unit: str = "", default_factory: Any = _MISSING, length=None, scale_free: bool = False):
    """A dataclass field with validation metadata.

    gt/ge/lt/le: numeric bounds; choices: allowed values; length: required
    sequence length; doc/unit: for the reference documentation. Floats are also held to the
    plausibility of their unit (:data:`UNIT_LIMITS`) or, without an upper bound and a listed
    unit, to :data:`DIMENSIONLESS_LIMIT`; ``scale_free``: only the direction of the vector
    matters (it is normalised safely), no magnitude limit.
    """
    meta = {"gt": gt, "ge": ge, "lt": lt, "le": le, "choices": choices, "doc": doc,
            "unit": unit, "length": length, "scale_free": scale_free}
    if default_factory is not _MISSING:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


def _range_text(meta: Mapping[str, Any]) -> str:
    parts = []
    if meta.get("gt") is not None:
        parts.append(f"> {meta['gt']}")
    if meta.get("ge") is not None:
        parts.append(f">= {meta['ge']}")
    if meta.get("lt") is not None:
        parts.append(f"< {meta['lt']}")
    if meta.get("le") is not None:
        parts.append(f"<= {meta['le']}")
    return " and ".join(parts)


def _dimensionless_ceiling(meta: Mapping[str, Any]) -> bool:
    """Whether DIMENSIONLESS_LIMIT applies: no upper bound of its own, no unit in UNIT_LIMITS,
    not scale-free."""
    return ((meta.get("unit") or "") not in UNIT_LIMITS and not meta.get("scale_free")
            and meta.get("lt") is None and meta.get("le") is None)


def _plausible_text(meta: Mapping[str, Any], tp: Any) -> str:
    """The range as checked: the option's own bounds and its unit's (or the dimensionless) limit."""
    text = _range_text(meta)
    if "float" not in str(tp):
        return text
    limit = UNIT_LIMITS.get(meta.get("unit") or "")
    if limit is not None:
        extra = f"|x| < {limit[1]:g}" + (f", 0 or |x| >= {limit[0]:g}" if limit[0] > 0 else "")
    elif _dimensionless_ceiling(meta):
        extra = f"|x| < {DIMENSIONLESS_LIMIT:g}"
    else:
        return text
    return f"{text} and {extra}" if text else extra


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Check/convert ``value`` against the annotation ``tp``; raise InputError."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, key)
            except InputError as e:  # try the next member
                errors.append(str(e))
        if len(errors) == 1:  # X | None: X's own message says more
            raise InputError(errors[0])
        allowed = " or ".join(_type_name(a) for a in args if a is not type(None))
        raise InputError(f"{key} = {show(value)}: must be {allowed}")
    if origin is typing.Literal:
        if not isinstance(value, (str, int, float, bool)) or value not in args:
            raise InputError(f"{key} = {show(value)}: must be one of {list(args)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise InputError(f"{key} = {show(value)}: must be true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer() and abs(value) < 2**53:
                return int(value)
            raise InputError(f"{key} = {show(value)}: must be an integer")
        if not INT_MIN <= value <= INT_MAX:
            raise InputError(f"{key} = {show(value)}: must be a 64-bit integer (|n| < 2**63)")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{key} = {show(value)}: must be a number")
        try:
            number = float(value)
        except OverflowError:
            raise InputError(f"{key} = {show(value)}: must be a finite number (|x| < 1.8e308)") from None
        if not math.isfinite(number):
            raise InputError(f"{key} = {show(value)}: must be finite")
        return number
    if tp is str:
        if not isinstance(value, str):
            raise InputError(f"{key} = {show(value)}: must be a string")
        return value
    if origin in (tuple, list) or tp in (tuple, list):
        if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
            raise InputError(f"{key} = {show(value)}: must be a list")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise InputError(f"{key} = {show(value)}: must have {len(args)} entries")
            return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        inner = args[0] if args else Any
        out = [_coerce(v, inner, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if (origin is tuple or tp is tuple) else out
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise InputError(f"{key} = {show(value)}: must be a table")
        return dict(value)
    if isinstance(tp, type) and issubclass(tp, Options):
        if not isinstance(value, Mapping):
            raise InputError(f"{key} = {show(value)}: must be a table")
        return tp.from_mapping(value, where=key)
    if isinstance(tp, type):
        if not isinstance(value, tp):
            raise InputError(f"{key} = {show(value)}: must be {_type_name(tp)}")
    return value


def _check_bounds(value: Any, meta: Mapping[str, Any], key: str) -> None:
    choices = meta.get("choices")
    if choices is not None and (not isinstance(value, (str, int, float, bool, type(None)))
                                or value not in choices):
        raise InputError(f"{key} = {show(value)}: must be one of {list(choices)}")
    length = meta.get("length")
    if length is not None and value is not None and len(value) != length:
        raise InputError(f"{key} = {show(value)}: must have {length} entries")
    limit = UNIT_LIMITS.get(meta.get("unit") or "")
    vals = value if isinstance(value, (tuple, list)) else (value,)
    for v in vals:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        bad = ((meta.get("gt") is not None and not v > meta["gt"])
               or (meta.get("ge") is not None and not v >= meta["ge"])
               or (meta.get("lt") is not None and not v < meta["lt"])
               or (meta.get("le") is not None and not v <= meta["le"]))
        if bad:
            raise InputError(f"{key} = {show(value)}: must be {_range_text(meta)}")
        if limit is not None and v != 0 and not limit[0] <= abs(v) < limit[1]:
            text = _range_text(meta)
            zero_ok = limit[0] > 0 and meta.get("gt") is None
            raise InputError(f"{key} = {show(value)}: must be {text + ' and ' if text else ''}"
                             f"{'0 or ' if zero_ok else ''}{limit[2]} in magnitude")
        if isinstance(v, float) and _dimensionless_ceiling(meta) and not abs(v) < DIMENSIONLESS_LIMIT:
            text = _range_text(meta)
            raise InputError(f"{key} = {show(value)}: must be {text + ' and ' if text else ''}below "
                             f"{DIMENSIONLESS_LIMIT:g} in magnitude")


@dataclass(frozen=True)
class Options:
    """Base of all options dataclasses: strict construction from a mapping."""

    #: keys a run-file table may carry that are not options of this class
    _reserved: ClassVar[tuple[str, ...]] = ("backend",)

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            coerced = _coerce(value, hints.get(f.name, Any), f.name)
            if coerced is not value:
                object.__setattr__(self, f.name, coerced)
            _check_bounds(coerced, f.metadata, f.name)
        self.validate()

    def validate(self) -> None:
        """Cross-field checks; override and raise InputError."""

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any] | None, *, where: str = "") -> "Options":
        """Build from a run-file table. Unknown keys are refused with the valid ones."""
        mapping = dict(mapping or {})
        for r in cls._reserved:
            mapping.pop(r, None)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(mapping) - names, key=str)
        prefix = f"{where}." if where else ""
        if unknown:
            bad = unknown[0] if len(str(unknown[0])) <= 40 else show(unknown[0], 40)
            raise InputError(
                f"{prefix}{bad}: unknown key; valid keys are: {', '.join(sorted(names)) or '(none)'}")
        required = [f.name for f in dataclasses.fields(cls)
                    if f.default is _MISSING and f.default_factory is _MISSING and f.init]
        missing = [k for k in required if k not in mapping]
        if missing:
            doc = next((f.metadata.get("doc") for f in dataclasses.fields(cls) if f.name == missing[0]), "")
            raise InputError(f"{prefix}{missing[0]}: required key missing" + (f" ({doc})" if doc else ""))
        try:
            return cls(**mapping)
        except InputError as e:
            raise InputError(_prefixed(str(e), where, names)) from None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.to_dict() if isinstance(v, Options) else (list(v) if isinstance(v, tuple) else v)
        return out

    def replace(self, **changes: Any) -> "Options":
        return dataclasses.replace(self, **changes)

    @classmethod
    def describe(cls) -> list[dict[str, Any]]:
        """Reference documentation rows: name, type, default, unit, range, doc."""
        hints = typing.get_type_hints(cls)
        rows = []
        for f in dataclasses.fields(cls):
            default = f.default if f.default is not _MISSING else (
                f.default_factory() if f.default_factory is not _MISSING else None)
            rows.append({"key": f.name, "type": _type_name(hints.get(f.name)), "default": default,
                         "unit": f.metadata.get("unit", ""), "range": _plausible_text(f.metadata, hints.get(f.name)),
                         "choices": f.metadata.get("choices"), "doc": f.metadata.get("doc", "")})
        return rows


def _prefixed(msg: str, where: str, names: set[str]) -> str:
    """``msg`` with its leading key made a full run-file key: ``theta = ...`` ->
    ``gravity.theta = ...``; a message that already starts with ``where`` is kept, and one
    that names the table by another word (``edit: give both ...``) gets ``where`` instead."""
    if not where or msg.startswith(where) and msg[len(where):len(where) + 1] in (".", ":", " ", "[", ""):
        return msg
    head = re.match(r"[A-Za-z_][\w]*", msg)
    word = head.group(0) if head else ""
    if word in names:
        return f"{where}.{msg}"
    if word and msg[len(word):len(word) + 1] == ":":  # "impact: ..." / "edit: ..." -> "<where>: ..."
        return where + msg[len(word):]
    return f"{where}: {msg}"
