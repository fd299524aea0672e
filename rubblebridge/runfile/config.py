"""Run files: TOML, one table per stage, validated at the boundary.

::

    seed = 42
    name = "quickstart"            # optional; default: the file's stem

    [material]                     # optional; name = "olivine" plus overrides (SI)
    [pebbles]   n = 400  alpha = 2.5  r_min = 2.0  r_max = 6.0
    [aggregate] backend = "rebound"  restitution = 0.4
    [shape]     kind = "sphere"  radius = 30.0
    [excise]    target_void_fraction = 0.15
    [fill]      backend = "lattice"  dx = 1.5  bulk_porosity = 0.30
    [impact]    radius = 3.0  speed = 5500.0  angle_deg = 0
    [solver]    backend = "lammps-smd"  t_end = 0.02
    [gravity]   backend = "kdtree"  theta = 0.6     # or backend = "none"
    [analysis]  link_length_factor = 1.0
    [output]    path = "runs/quickstart.h5"

Messages name the key, the bad value and the allowed range or choices. A run file may
omit the tables of stages it does not run (``RunConfig.stages`` lists the stages it can run).
Numbers are checked for their type, range and physical plausibility (speeds below c,
particle counts within the machine's memory) before anything runs; :func:`check` adds what
needs a file: it loads the shape, checks the archive path and the analysis gravity backend.

The jobs live in :mod:`.schema` (tables, stages, default backends), :mod:`.read`
(TOML reading, overrides) and :mod:`.checks` (pre-run checks); this module parses a
run file into a :class:`RunConfig` and re-exports their public names.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..errors import InputError, show
from ..model import Material
from ..options import INT_MAX
from .checks import (BYTES_PER_PARTICLE, BYTES_PER_PEBBLE, BYTES_PER_SAMPLE,  # noqa: F401 (re-exported)
                             BYTES_PER_SNAPSHOT_PARTICLE, MAX_PARTICLES, _check_mesh_path, _check_sizes,
                             _physical_memory, check, check_archive_path, particle_estimate)
from .read import (MAX_DEPTH, MAX_FILE_BYTES, MAX_STRING, _key_at, _key_text,  # noqa: F401
                           apply_overrides, check_values, parse_override, read_toml)
from .schema import (ALL_SECTIONS, BACKEND_SECTIONS, OPTIONAL_STAGE_SECTIONS,  # noqa: F401
                             OTHER_SECTIONS, SECTION_OPTIONS, STAGE_INPUTS, STAGE_TABLES, STAGES, TOP_LEVEL_KEYS,
                             OutputOptions, _load_options_class, _runnable, default_backend)

@dataclass(frozen=True)
class RunConfig:
    """A validated run file. ``tables`` holds the raw tables, ``options`` the
    validated Options per table, ``backends`` the backend name per backend table
    (``None`` for gravity = "none")."""

    seed: int
    name: str
    base_dir: Path
    text: str
    tables: dict
    options: dict
    backends: dict
    material: Material
    path: Path | None = None
    overrides: dict = field(default_factory=dict)
    #: the stages this run file can run, in order (a prefix of STAGES)
    stages: tuple[str, ...] = STAGES
    #: stage -> why it cannot run (a table it needs is left out)
    missing: dict = field(default_factory=dict)

    def blocked(self, until: str | None = None) -> tuple[str, str] | None:
        """(stage, why) of the first stage up to ``until`` (default: all) that this run file
        cannot run because a table it needs is left out; None when all can run."""
        for stage, why in self.missing.items():
            if until is None or STAGES.index(stage) <= STAGES.index(until):
                return stage, why
        return None

    def stage_hash(self, stage: str) -> str:
        """Hash of everything that feeds ``stage`` (its inputs and all earlier stages')."""
        parts: dict[str, Any] = {}
        for s in STAGES[: STAGES.index(stage) + 1]:
            for key in STAGE_INPUTS[s]:
                if key == "seed":
                    parts[key] = self.seed
                elif "." in key:
                    t, k = key.split(".")
                    parts[key] = self.tables.get(t, {}).get(k)
                else:
                    parts[key] = self.tables.get(key, {})
        blob = json.dumps(parts, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def archive_path(self, output: str | Path | None = None) -> Path:
        """``output``, else ``[output].path``, else ``runs/<name>.h5md`` (relative to the
        current directory, like every output path)."""
        return Path(output or self.options["output"].path or f"runs/{self.name}.h5md")


def _check_table(name: str, value: Any) -> dict:
    if not isinstance(value, Mapping):
        raise InputError(f"{name} = {show(value)}: must be a table ([{name}])")
    return dict(value)


def parse(data: Mapping[str, Any], *, base_dir: str | Path = ".", text: str = "", name: str = "run",
          path: Path | None = None, sections: tuple[str, ...] | None = None) -> RunConfig:
    """Validate a run-file mapping. ``sections``: validate only these tables (others must still be known)."""
    data = dict(data)
    for key, value in data.items():
        if key in TOP_LEVEL_KEYS:
            continue
        if key not in ALL_SECTIONS:
            if isinstance(value, Mapping):
                raise InputError(f"[{_key_text(key)}]: unknown section; valid sections are: "
                                 f"{', '.join(ALL_SECTIONS)}")
            raise InputError(f"{_key_text(key)}: unknown top-level key; valid keys are: {', '.join(TOP_LEVEL_KEYS)} "
                             f"and the sections {', '.join(ALL_SECTIONS)}")
    check_values(data)
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= INT_MAX:
        raise InputError(f"seed = {show(seed)}: must be an integer >= 0 and < 2**63")
    run_name = data.get("name", name)
    if (not isinstance(run_name, str) or not run_name or len(run_name) > 200
            or any(c in run_name for c in "/\\\0") or not run_name.isprintable()):
        raise InputError(f"name = {show(run_name)}: must be a non-empty string of at most 200 printable "
                         "characters without path separators")
    if not isinstance(data.get("description", ""), str):
        raise InputError(f"description = {show(data['description'])}: must be a string")
    tables = {k: _check_table(k, v) for k, v in data.items() if k in ALL_SECTIONS}
    material = _material(tables.get("material"))
    options: dict[str, Any] = {"output": OutputOptions.from_mapping(tables.get("output"), where="output")}
    backends: dict[str, str | None] = {}
    absent: dict[str, str] = {}   # table left out whose defaults do not make a valid table -> why
    from ..plugins import get_registry

    _check_edits(tables.get("shape", {}).get("edits"))
    wanted = set(sections) if sections is not None else None
    for section in SECTION_OPTIONS:
        if wanted is not None and section not in wanted:
            continue
        cls = _load_options_class(section)
        if section in tables:
            options[section] = cls.from_mapping(tables[section], where=section)
        else:
            try:
                options[section] = cls.from_mapping({}, where=section)
            except InputError as e:  # a left-out table: the stages that need it cannot run
                absent[section] = str(e)
    _check_mesh_path(options.get("shape"), Path(base_dir))
    for section, role in BACKEND_SECTIONS.items():
        if section in OPTIONAL_STAGE_SECTIONS and section not in tables:
            backends[section] = None
            continue
        table = tables.get(section, {})
        bname = table.get("backend") if "backend" in table else default_backend(section)
        if not isinstance(bname, str) or not bname:
            raise InputError(f"{section}.backend = {show(bname)}: must be the name of a {role} backend "
                             f"(rubblebridge backends lists them)")
        if section == "gravity" and bname == "none":
            backends[section] = None
            extra = sorted(set(table) - {"backend"})
            if extra:
                raise InputError(f"gravity.{_key_text(extra[0])}: no options allowed with backend = \"none\"")
            continue
        backends[section] = bname
        if wanted is not None and section not in wanted:
            continue
        cls = get_registry().get(role, bname, where=section)  # BackendNotFound lists the installed ones
        if section in tables:
            options[section] = cls.Options.from_mapping(table, where=section)  # messages name section.key
        else:
            try:
                options[section] = cls.Options.from_mapping({}, where=section)
            except InputError as e:
                absent[section] = str(e)
    if wanted is None:
        _check_sizes(options, material)
    stages, missing = _runnable(absent, off=[s for s in OPTIONAL_STAGE_SECTIONS if s not in tables])
    return RunConfig(seed=seed, name=run_name, base_dir=Path(base_dir), text=text, tables=tables,
                     options=options, backends=backends, material=material, path=path,
                     stages=stages, missing=missing)


def _check_edits(edits: Any) -> None:
    """``shape.edits``: a list of tables, each with a string ``type`` (looked up by name)."""
    if edits is None:
        return
    if not isinstance(edits, (list, tuple)):
        raise InputError(f"shape.edits = {show(edits)}: must be a list of edit tables "
                         "[{type = 'crater_fill' | 'level', ...}]")
    for i, e in enumerate(edits):
        if isinstance(e, Mapping) and not isinstance(e.get("type", ""), str):
            raise InputError(f"shape.edits[{i}].type = {show(e['type'])}: must be 'crater_fill' or 'level'")


_MATERIAL_STRINGS = ("name", "eos", "strength", "tensile_failure")


def _material(table: Mapping[str, Any] | None) -> Material:
    """``[material]``: values checked for their type here (names are strings, the rest finite numbers)."""
    fields = {f.name for f in dataclasses.fields(Material)}
    for key, value in (table or {}).items():
        if key not in fields:
            continue  # Material.from_mapping names it as unknown
        if key in _MATERIAL_STRINGS:
            if not isinstance(value, str):
                raise InputError(f"material.{_key_text(key)} = {show(value)}: must be a string")
        elif isinstance(value, bool) or not isinstance(value, (int, float)) or (
                isinstance(value, int) and abs(value) > 1e300) or not math.isfinite(value):
            raise InputError(f"material.{_key_text(key)} = {show(value)}: must be a finite number")
    material = Material.from_mapping(table, where="material")
    if not material.rho0 < 1e5:
        raise InputError(f"material.rho0 = {material.rho0:g}: must be below 1e5 kg/m^3 (above any solid)")
    return material


def load(path: str | Path, overrides: Mapping[str, Any] | None = None, *, static: bool = True,
         **kw: Any) -> RunConfig:
    """Read and validate a run file. ``overrides``: {"impact.speed": 3000.0, ...};
    ``static``: also run :func:`check` (load the shape file, check the archive path)."""
    p = Path(path)
    text, data = read_toml(p)
    data = apply_overrides(data, overrides or {})
    cfg = parse(data, base_dir=p.parent, text=text, name=p.stem, path=p, **kw)
    cfg = dataclasses.replace(cfg, overrides=dict(overrides or {}))
    if static:
        check(cfg)
    return cfg
