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
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import importlib
import json
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from .errors import InputError, show
from .model import Material
from .options import INT_MAX, Options, opt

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
    from .errors import BackendNotFound
    from .plugins import get_registry  # noqa: PLC0415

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
OTHER_SECTIONS = ("material", "output", "campaign")
ALL_SECTIONS = (*SECTION_OPTIONS, *BACKEND_SECTIONS, *OTHER_SECTIONS)

#: which tables feed each stage (a stage is recomputed when one of them changes)
STAGE_INPUTS: dict[str, tuple[str, ...]] = {
    "pebbles": ("seed", "material", "pebbles"),
    "aggregate": ("aggregate",),
    "excise": ("shape", "excise", "fill.dx", "fill.h_factor"),
    "fill": ("fill",),
    "impact": ("impact", "solver", "gravity"),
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

#: deepest nesting of tables and lists a run file may use
MAX_DEPTH = 16
#: longest string value (paths included; Linux PATH_MAX is 4096 bytes)
MAX_STRING = 4096
#: largest run file read, bytes
MAX_FILE_BYTES = 4 * 2**20
#: memory estimates (bytes per item) for the size checks: SPH particle (engine + archive
#: copies), pebble (aggregator), sample point of the excision estimator
BYTES_PER_PARTICLE = 2048
BYTES_PER_PEBBLE = 4096
BYTES_PER_SAMPLE = 64
#: particle ids are 32-bit in the archive and in LAMMPS
MAX_PARTICLES = 2**31 - 1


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


def _physical_memory() -> int:
    """Bytes of physical memory (0 when unknown)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return 0


def _check_count(key: str, count: float, what: str, per_item: int) -> None:
    """``count`` items of ``per_item`` bytes must fit in memory (and 32-bit ids)."""
    mem = _physical_memory()
    if not math.isfinite(count) or count > MAX_PARTICLES:
        raise InputError(f"{key}: gives ~{count:.3g} {what}, more than 2**31 - 1 (32-bit particle ids)")
    if mem and count * per_item > mem:
        raise InputError(f"{key}: gives ~{count:.3g} {what} (~{count * per_item / 2**30:.3g} GiB), more than "
                         f"this machine's {mem / 2**30:.3g} GiB of memory holds")


def _site_volume(fill: Any) -> float | None:
    """m^3 per particle site of the ``[fill]`` options (None without them)."""
    from .backends import FillerOptions

    return float(fill.site_volume()) if isinstance(fill, FillerOptions) else None


def _shape_volume(shape: Any) -> tuple[float, str] | None:
    """(volume m^3, the key that sets it) of a shape table, without reading a mesh."""
    if shape is None:
        return None
    if shape.scale_to_volume is not None:
        return shape.scale_to_volume, f"shape.scale_to_volume = {shape.scale_to_volume:g} m^3"
    if shape.scale_to_radius is not None:
        return 4.0 / 3.0 * math.pi * shape.scale_to_radius**3, f"shape.scale_to_radius = {shape.scale_to_radius:g} m"
    if shape.kind == "sphere" and shape.radius is not None:
        return 4.0 / 3.0 * math.pi * shape.radius**3, f"shape.radius = {shape.radius:g} m"
    if shape.kind == "ellipsoid" and shape.semi_axes is not None:
        return (4.0 / 3.0 * math.pi * math.prod(shape.semi_axes),
                f"shape.semi_axes = {[float(f'{a:.4g}') for a in shape.semi_axes]} m")
    return None


def particle_estimate(options: Mapping[str, Any], shape_volume: float | None = None) -> tuple[float, float] | None:
    """(target, projectile) particle counts expected from the shape volume (or ``shape_volume``,
    m^3), the bulk porosity and the lattice site volume; None when unknown."""
    v_site = _site_volume(options.get("fill"))
    if v_site is None:
        return None
    vol = shape_volume if shape_volume is not None else (_shape_volume(options.get("shape")) or (None,))[0]
    porosity = float(options["fill"].expected_porosity())
    porosity = porosity if 0.0 <= porosity < 1.0 else 0.0
    imp = options.get("impact")
    n_t = vol * (1.0 - porosity) / v_site if vol is not None else 0.0
    n_p = 4.0 / 3.0 * math.pi * imp.radius**3 / v_site if imp is not None else 0.0
    return n_t, n_p


def _check_sizes(options: Mapping[str, Any], material: Material, shape_volume: float | None = None) -> None:
    """Plausibility of sizes and counts: particles from volume / dx^3 within memory,
    pebble and sample counts, a projectile of at least one lattice spacing, the material's
    sound speed below c. ``shape_volume``: the volume of a mesh shape once read (m^3)."""
    from .options import C_LIGHT

    c = material.longitudinal_wave_speed
    if not (math.isfinite(c) and c < C_LIGHT):
        raise InputError(f"material: sound speed sqrt((K + 4 G / 3) / rho0) = {c:.3g} m/s must be below "
                         "the speed of light c = 299792458 m/s")
    peb = options.get("pebbles")
    if peb is not None:
        _check_count(f"pebbles.n = {peb.n}", peb.n, "pebbles", BYTES_PER_PEBBLE)
    ex = options.get("excise")
    if ex is not None:
        _check_count(f"excise.n_estimate = {ex.n_estimate}", ex.n_estimate, "sample points", BYTES_PER_SAMPLE)
    counts = particle_estimate(options, shape_volume)
    if counts is None:
        return
    fill, imp = options["fill"], options.get("impact")
    n_t, n_p = counts
    shape = options.get("shape")
    if shape_volume is not None:
        source = f"shape.path volume {shape_volume:.4g} m^3"
    else:
        source = (_shape_volume(shape) or (0, ""))[1]
    if n_t and source:
        _check_count(f"fill.dx = {fill.dx:g} m with {source}", n_t + n_p,
                     "particles (shape volume x (1 - bulk_porosity) / dx^3 + projectile)", BYTES_PER_PARTICLE)
    if imp is not None:
        _check_count(f"impact.radius = {imp.radius:g} m with fill.dx = {fill.dx:g} m", n_p,
                     "projectile particles", BYTES_PER_PARTICLE)
        if imp.radius < fill.dx:
            raise InputError(f"impact.radius = {imp.radius:g} m: must be >= the lattice spacing fill.dx = "
                             f"{fill.dx:g} m (a projectile of at least a few particles)")


def _check_mesh_path(shape: Any, base_dir: Path) -> None:
    """A mesh path must name a readable file of a known format (read by :func:`check`)."""
    path = getattr(shape, "path", None)
    if not path:
        return
    mesh = Path(path)
    mesh = mesh if mesh.is_absolute() else Path(base_dir) / mesh
    if len(str(mesh)) > 4000 or any(len(part) > 255 for part in mesh.parts):
        raise InputError(f"shape.path = {show(path)}: path too long (at most 255 characters per name)")
    try:
        is_file = mesh.is_file()
        is_dir = not is_file and mesh.is_dir()
    except OSError as e:
        raise InputError(f"shape.path = {show(path)}: cannot be read ({e.strerror})") from None
    if is_dir:
        raise InputError(f"shape.path = {show(path)}: is a folder, not a mesh file")
    if not is_file:
        raise InputError(f"shape.path = {show(path)}: no such file (looked for {show(str(mesh))})")
    ext = "".join(mesh.suffixes[-1:]).lower()
    known = (".obj", ".tab", ".txt", ".dat", ".plt", ".ply", ".stl", ".off", ".glb", ".gltf")
    if ext not in known:
        raise InputError(f"shape.path = {show(path)}: unknown mesh format {ext or '(no extension)'!r}; "
                         "use .obj, .tab, .txt (nv nf), .ply or .stl")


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
    from .plugins import get_registry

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


_MATERIAL_STRINGS = ("name", "eos", "strength")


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


def _path_text(p: Path) -> str:
    text = str(p)
    return text if len(text) <= 80 else "..." + text[-77:]


def _key_at(text: str, lineno: int) -> str:
    """The dotted key assigned on line ``lineno`` (1-based) of TOML ``text``, '' if none."""
    table = ""
    for i, line in enumerate(text.splitlines()[:lineno], start=1):
        m = re.match(r"\s*\[+\s*([\w.\-\"' ]+?)\s*\]+", line)
        if m and "=" not in line.split("]")[0]:
            table = m.group(1).replace('"', "").replace("'", "").replace(" ", "")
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


def check(cfg: RunConfig) -> tuple[str, ...]:
    """What a run would refuse before computing anything, beyond :func:`parse`: the shape
    (the mesh file is read, edits applied) with its particle count, the archive path and the
    analysis gravity backend (the ``[campaign]`` table: :func:`rubblebridge.analysis.campaign.check_campaign`).
    Returns cfg.stages."""
    opts = cfg.options
    check_archive_path(opts["output"].path or cfg.archive_path(), "output.path" if opts["output"].path else "name")
    if "analysis" in opts:
        name = opts["analysis"].gravity_backend
        if name != "none":
            from .plugins import get_registry

            reg = get_registry()
            avail = [i.name for i in reg.infos("gravity") if i.available]
            if name not in avail and not (name == "kdtree" and "direct" in avail):
                raise InputError(f"analysis.gravity_backend = {show(name)}: must be an installed gravity "
                                 f"backend or 'none'; installed: {', '.join(avail) or '(none)'}")
    shape_opts = opts.get("shape")
    volume = None
    if shape_opts is not None and (shape_opts.kind == "mesh" or shape_opts.edits) and "excise" in cfg.stages:
        volume = float(_load_shape(shape_opts, cfg.base_dir).volume)
        _check_sizes(opts, cfg.material, shape_volume=volume)
    _check_backends(cfg)
    _check_disk(cfg, volume)
    return cfg.stages


#: archive bytes per particle and snapshot (positions, velocities, damage, strain, ... as float64)
BYTES_PER_SNAPSHOT_PARTICLE = 128


def _check_disk(cfg: RunConfig, shape_volume: float | None) -> None:
    """The trajectory, (n_snapshots + 1) x particles, must fit on the archive's disk."""
    solver = cfg.options.get("solver")
    n_snap = getattr(solver, "n_snapshots", None)
    counts = particle_estimate(cfg.options, shape_volume)
    if not isinstance(n_snap, int) or counts is None or "impact" not in cfg.stages:
        return
    need = (n_snap + 1) * sum(counts) * BYTES_PER_SNAPSHOT_PARTICLE
    import shutil

    where = next((q for q in Path(cfg.archive_path()).absolute().parents if q.is_dir()), None)
    try:
        free = shutil.disk_usage(where).free if where is not None else 0
    except OSError:
        return
    if free and need > free:
        raise InputError(f"solver.n_snapshots = {n_snap}: the trajectory of ~{sum(counts):.3g} particles needs "
                         f"~{need / 2**30:.3g} GiB, more than the {free / 2**30:.3g} GiB free at {show(str(where))}")


def _check_backends(cfg: RunConfig) -> None:
    """Each backend of a stage that can run accepts its options (its constructor's own checks)."""
    from .plugins import get_registry

    stage_of = {"aggregate": "aggregate", "fill": "fill", "solver": "impact", "gravity": "impact"}
    for section, role in BACKEND_SECTIONS.items():
        name = cfg.backends.get(section)
        if name is None or section not in cfg.options or stage_of.get(section, section) not in cfg.stages:
            continue
        try:
            get_registry().get(role, name, where=section)(cfg.options[section])
        except InputError as e:
            msg = str(e)
            if msg.startswith(f"{role}."):   # "filler.profile = ..." -> "fill.profile = ..."
                msg = section + msg[len(role):]
            raise InputError(msg if re.match(rf"{section}\b", msg) else f"{section}: {msg}") from None


def check_archive_path(path: str | Path, key: str = "output.path") -> None:
    """An archive path must name a file (not ``/``, not an existing folder) in a folder."""
    text = str(path)
    shown = show(text)
    if text.strip() in ("", "/", ".", "..") or text.endswith(("/", os.sep)):
        raise InputError(f"{key} = {shown}: must name an archive file, not a folder")
    out = Path(text)
    if len(text) > 4000 or any(len(part) > 255 for part in out.parts):
        raise InputError(f"{key} = {shown}: too long (at most 255 characters per name)")
    try:
        if out.is_dir():
            raise InputError(f"{key} = {shown}: is an existing folder; must name an archive file")
        parent = next((q for q in out.absolute().parents if q.exists()), None)
        if parent is not None and not parent.is_dir():
            raise InputError(f"{key} = {shown}: {show(str(parent))} is a file, not a folder")
    except OSError as e:
        raise InputError(f"{key} = {shown}: {e.strerror or e}") from None


def _load_shape(opts: Any, base_dir: Path):
    """The shape of a run (mesh read, edits applied); any failure is an InputError naming shape.path."""
    from .shapes import load_shape

    try:
        return load_shape(opts, base_dir)
    except InputError as e:
        msg = str(e)
        for p in sorted({str(opts.path), str(Path(base_dir) / str(opts.path))}, key=len, reverse=True):
            if msg.startswith(p + ": "):  # the reader names the file: say it once, as the key
                msg = msg[len(p) + 2:]
        raise InputError(msg if msg.startswith("shape") else f"shape.path = {show(opts.path)}: {msg}") from None
    except (OSError, ValueError, TypeError, IndexError, KeyError, MemoryError) as e:
        raise InputError(f"shape.path = {show(opts.path)}: not a readable mesh ({type(e).__name__}: "
                         f"{show(str(e), 100)})") from None
