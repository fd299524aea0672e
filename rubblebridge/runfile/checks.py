"""Pre-run checks of a parsed run file: sizes and particle counts within memory, the mesh
path, the shape (read, edits applied), the archive path and its disk, each backend's own
option checks and the analysis gravity backend.

Part of :mod:`rubblebridge.runfile` (which re-exports every name here).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator, Mapping

from ..errors import InputError, show
from .schema import BACKEND_SECTIONS

if TYPE_CHECKING:  # pragma: no cover
    from ..model import Material

#: memory estimates (bytes per item) for the size checks: SPH particle (engine + archive
#: copies), pebble (aggregator), sample point of the excision estimator
BYTES_PER_PARTICLE = 2048
BYTES_PER_PEBBLE = 4096
BYTES_PER_SAMPLE = 64
#: particle ids are 32-bit in the archive and in LAMMPS
MAX_PARTICLES = 2**31 - 1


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
    from ..backends import FillerOptions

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
    from ..options import C_LIGHT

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
    shape = options.get("shape")
    sv = (shape_volume, "shape.path") if shape_volume is not None else _shape_volume(shape)
    if peb is not None and sv is not None and sv[0] > 0:
        r_eq = (3.0 * sv[0] / (4.0 * math.pi)) ** (1.0 / 3.0)
        if peb.r_max > r_eq:
            raise InputError(f"pebbles.r_max = {peb.r_max:g} m: must not exceed the target's volume-equivalent "
                             f"radius {r_eq:.4g} m (from {sv[1].split(' = ')[0]}); a rubble pile's pebbles are "
                             "well below it (R / 2 or less)")
    counts = particle_estimate(options, shape_volume)
    if counts is None:
        return
    fill, imp = options["fill"], options.get("impact")
    n_t, n_p = counts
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


def check(cfg: RunConfig) -> tuple[str, ...]:
    """What a run would refuse before computing anything, beyond :func:`parse`: the shape
    (the mesh file is read, edits applied) with its particle count, the archive path and the
    analysis gravity backend (the ``[campaign]`` table: :func:`rubblebridge.pipeline.study.check_study`).
    Returns cfg.stages."""
    opts = cfg.options
    check_archive_path(opts["output"].path or cfg.archive_path(), "output.path" if opts["output"].path else "name")
    if "analysis" in opts:
        name = opts["analysis"].gravity_backend
        if name not in ("none", "default"):  # default: the role's default, else the host's exact sum
            from ..plugins import get_registry

            reg = get_registry()
            avail = [i.name for i in reg.infos("gravity") if i.available]
            if name not in avail:
                raise InputError(f"analysis.gravity_backend = {show(name)}: must be an installed gravity "
                                 f"backend or 'none'; installed: {', '.join(avail) or '(none)'}; or 'default'")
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
    from ..plugins import get_registry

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
        if out.exists():   # what `run` would refuse when it opens the archive
            from ..archive.h5util import has_hdf5_signature

            if not has_hdf5_signature(out):
                raise InputError(f"{key} = {shown}: an existing file that is not a run archive (HDF5); "
                                 "name a new file or an archive to resume")
    except OSError as e:
        raise InputError(f"{key} = {shown}: {e.strerror or e}") from None


@contextlib.contextmanager
def _quiet(*names: str) -> Iterator[None]:
    """The named loggers at WARNING meanwhile: a check reports a bad value in one line, with no
    progress lines of the work it did to find it before (the run itself logs them)."""
    loggers = [logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(max(lg.getEffectiveLevel(), logging.WARNING))
    try:
        yield
    finally:
        for lg, lv in zip(loggers, levels):
            lg.setLevel(lv)


def _load_shape(opts: Any, base_dir: Path):
    """The shape of a run (mesh read, edits applied); any failure is an InputError naming shape.path."""
    from ..shapes import load_shape

    try:
        with _quiet("rubblebridge.edits", "rubblebridge.shapes", "trimesh"):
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
