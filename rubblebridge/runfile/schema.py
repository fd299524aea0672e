"""Run-file schema: the tables, which stage reads which, and the default backend of a table.

Part of :mod:`rubblebridge.runfile` (which re-exports every name here).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Mapping

from ..errors import InputError
from ..options import Options, opt

#: stage tables whose options live in a module of the host
SECTION_OPTIONS: dict[str, tuple[str, str]] = {
    "pebbles": ("rubblebridge.pebbles", "PebbleOptions"),
    "shape": ("rubblebridge.shapes", "ShapeOptions"),
    "excise": ("rubblebridge.excise", "ExciseOptions"),
    "impact": ("rubblebridge.projectile", "ImpactOptions"),
    "analysis": ("rubblebridge.analysis", "AnalysisOptions"),
}


#: tables that name a backend: table -> role (the plugins choose the default, see default_backend)
BACKEND_SECTIONS: dict[str, str] = {
    "aggregate": "aggregator",
    "fill": "filler",
    "solver": "solver",
    "gravity": "gravity",
    "reaccumulate": "reaccumulator",  # optional stage: on only with a [reaccumulate] table
}


def default_backend(section: str) -> str:
    """The backend of a table without ``backend =``: the available backend of its role with
    the highest ``default_priority`` (:meth:`rubblebridge.plugins.Registry.default`)."""
    from ..errors import BackendNotFound
    from ..plugins import get_registry  # noqa: PLC0415

    role = BACKEND_SECTIONS[section]
    reg = get_registry()
    name = reg.default(role)
    if name is None:
        raise BackendNotFound(f"{section}.backend: not given, and no installed {role} backend is a default "
                              f"(declares default_priority); name one: {reg._listing(role)}")
    return name


#: backend tables of optional stages: absent table -> stage off (backend None, nothing validated)
OPTIONAL_STAGE_SECTIONS = ("reaccumulate",)
TOP_LEVEL_KEYS = ("seed", "name", "description")
OTHER_SECTIONS = ("material", "output", "campaign", "study")
ALL_SECTIONS = (*SECTION_OPTIONS, *BACKEND_SECTIONS, *OTHER_SECTIONS)


#: which tables feed each stage (a stage is recomputed when one of them changes)
STAGE_INPUTS: dict[str, tuple[str, ...]] = {
    # the pebbles and the fill read the grain density only (material.rho0, or the named material's);
    # the strength and the rest of the material feed the impact
    "pebbles": ("seed", "material.name", "material.rho0", "pebbles"),
    "aggregate": ("aggregate",),
    "excise": ("shape", "excise", "fill.dx", "fill.h_factor"),
    "fill": ("fill",),
    "impact": ("material", "impact", "solver", "gravity"),
    "analysis": ("analysis",),
    "reaccumulate": ("reaccumulate",),  # optional: runs only with a [reaccumulate] table
}


STAGES = tuple(STAGE_INPUTS)


#: the tables each stage needs (a table left out may only be left out if it has no required key)
STAGE_TABLES: dict[str, tuple[str, ...]] = {
    "pebbles": ("pebbles",),
    "aggregate": ("aggregate",),
    "excise": ("shape", "excise", "fill"),   # the contact gap is the filler's h
    "fill": ("fill",),
    "impact": ("impact", "solver", "gravity"),
    "analysis": ("analysis",),
    "reaccumulate": ("reaccumulate",),
}


@dataclass(frozen=True)
class OutputOptions(Options):
    """``[output]``: where the archive and figures go."""

    path: str = opt("", doc="archive path (relative to the current directory); default runs/<name>.h5md")
    figures: bool = opt(True, doc="write the standard figures (PNG + CSV) next to the archive")


def _load_options_class(section: str) -> type[Options]:
    module, name = SECTION_OPTIONS[section]
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise InputError(f"[{section}]: this installation cannot read that table ({e})") from None


def _runnable(absent: Mapping[str, str], off: Any = ()) -> tuple[tuple[str, ...], dict[str, str]]:
    """(stages that can run, {first stage that cannot: why}); optional stages that are ``off``
    (their table left out) are not listed."""
    can: list[str] = []
    for stage in STAGES:
        if stage in off:
            continue
        gone = [t for t in STAGE_TABLES.get(stage, (stage,)) if t in absent]
        if gone:
            return tuple(can), {stage: f"the run file has no [{gone[0]}] table ({absent[gone[0]]})"}
        can.append(stage)
    return tuple(can), {}
