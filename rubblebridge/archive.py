"""The run archive: one HDF5 file per run (plus a snapshot folder while a run is live).

Layout::

    /                         attrs: format, rubblebridge_version, seed, run_file (text),
                              run_file_path, package_versions (JSON), git_revision, created
    /h5md                     H5MD 1.1 metadata (author, creator)
    /particles/trajectory     H5MD particle group of the impact (target + projectile):
        box                   attrs dimension=3, boundary
        position/{step,time,value}   value (T, N, 3); see POSITION_UNIT below
        velocity/{step,time,value}   m s-1
        density, energy, damage, pressure, plastic_strain, eroded, gravity_acceleration
                              time series {step,time,value} (SI units in attrs['unit'])
        mass, h, body_id, pebble_id, material_id, flags   fixed in time (N,)
    /observables/<name>       solver time series (H5MD observables: step,time,value)
    /stages/<stage>           attrs: complete (bool), config_hash; subgroups:
        summary               attrs: flat numbers with units in the key names
        output                the stage's frozen dataclass, serialised generically

``MDAnalysis.Universe(path)`` opens the file (the H5MD group is named
``trajectory`` as MDAnalysis expects). MDAnalysis knows no metre length unit, so
positions in the H5MD group are stored in nanometres (``unit = "nm"``) and
velocities in ``m s-1``; :meth:`Archive.snapshots` converts back: every array
rubblebridge returns is SI.

Writes and their cost
    Small writes (provenance, stage outputs, summaries, the start of a trajectory)
    are atomic transactions: the main file is copied to ``<path>.tmp``, changed,
    fsynced and renamed over the original. The main file never holds snapshot data
    while a run is live, so this copy does not grow with the trajectory.

    Snapshots go to ``<path>.snapshots/s<k>.h5``, one small HDF5 file per snapshot,
    written to a temporary name, fsynced and renamed: a snapshot costs the same
    whatever is already stored, and a process killed at any moment leaves the
    snapshots 0..k-1 complete. The main file's ``/particles/trajectory`` datasets
    are HDF5 *virtual datasets* over those files (printf-style mapping: the k-th
    file is the k-th row), so h5py and MDAnalysis read the live run as one
    trajectory. :meth:`Archive.pack_trajectory` (called when the impact stage
    completes) copies the rows into ordinary datasets of the main file once and
    removes the folder, so a finished archive is again a single file that can be
    copied on its own.

Integrity
    Every dataset carries ``__crc32__`` (zlib CRC-32 of its bytes and its
    attributes; for trajectory values one CRC per row) and chunked arrays carry
    the HDF5 Fletcher32 filter; every group written carries ``__crc32__`` over its
    attributes and ``__members__``, the names of its children. Reads verify what
    they read; :meth:`Archive.verify` checks everything. A mismatch, a missing
    dataset, or a stage marked complete without its output raises
    :class:`~rubblebridge.errors.ArchiveError` naming the object. A completed
    impact stage records the number of snapshots, the last step and time, so a
    dropped snapshot is detected.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import json
import logging
import os
import re
import shutil
import time
import zlib
from bisect import bisect_left
from pathlib import Path
from typing import Any, Iterator, Mapping

import h5py
import numpy as np

from .errors import ArchiveError, InputError
from .model import Body, Snapshot
from .runfile import STAGES  # the pipeline's stages, in order

log = logging.getLogger("rubblebridge.archive")

FORMAT = "rubblebridge-archive-2"
POSITION_UNIT, POSITION_SCALE = "nm", 1e9  # stored = metres * POSITION_SCALE
TRAJECTORY_STAGE = "impact"  #: the stage whose output includes /particles and /observables

CRC, MEMBERS, ROW_CRC, ROW_DATA_CRC = "__crc32__", "__members__", "__row_crc32__", "__data_crc32__"
_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_SNAP_RE = re.compile(r"^s(\d+)\.h5$")

_SNAPSHOT_FIELDS = {  # name -> unit (SI), stored as H5MD time series
    "density": "kg m-3", "energy": "J kg-1", "damage": "1", "pressure": "Pa",
    "plastic_strain": "1", "eroded": "1", "gravity_acceleration": "m s-2",
}
_STATIC_FIELDS = {"mass": "kg", "h": "m", "body_id": "1", "pebble_id": "1", "material_id": "1", "flags": "1"}


class NotAnArchive(InputError, ArchiveError):
    """The path exists but is not an HDF5 file at all (bad input: exit 2)."""


# --------------------------------------------------------------------------- checksums


def _payload(v: Any) -> bytes:
    """Canonical bytes of an attribute value as h5py returns it."""
    if isinstance(v, str):
        return b"s" + v.encode("utf-8", "surrogatepass")
    if isinstance(v, bytes):
        return b"b" + v
    a = np.asarray(v)
    if a.dtype.kind in "OUS":
        return b"o" + json.dumps([e.decode("utf-8", "replace") if isinstance(e, bytes) else e
                                  for e in np.ravel(a).tolist()], default=str).encode()
    a = np.ascontiguousarray(a)
    return a.dtype.str.encode() + repr(a.shape).encode() + a.tobytes()


def _attrs_crc(obj: h5py.HLObject, crc: int = 0) -> int:
    for k in sorted(obj.attrs.keys()):
        if k == CRC:
            continue
        crc = zlib.crc32(_payload(obj.attrs[k]), zlib.crc32(k.encode() + b"\0", crc))
    return crc


def _data_crc(value: np.ndarray) -> int:
    a = np.ascontiguousarray(value)
    return zlib.crc32(memoryview(a).cast("B")) if a.size else zlib.crc32(repr(a.shape).encode())


def _seal_group(g: h5py.Group, members: bool = True) -> None:
    """Record the children's names and a CRC of the attributes (call after the last change)."""
    if members:
        g.attrs[MEMBERS] = json.dumps(sorted(g.keys()))
    g.attrs[CRC] = np.int64(_attrs_crc(g))


def _seal_dataset(d: h5py.Dataset, data: np.ndarray | None = None) -> None:
    """CRC of ``data`` (what was written; read back when None) and the attributes."""
    if d.is_virtual or ROW_CRC in d.attrs:  # virtual: checked in the source files; rows: per row
        d.attrs[CRC] = np.int64(_attrs_crc(d))
        return
    if data is None:
        data = d[()]
    d.attrs[CRC] = np.int64(_attrs_crc(d, _data_crc(np.asarray(data, dtype=d.dtype))))


def _stored_crc(obj: h5py.HLObject, where: str) -> int:
    c = obj.attrs.get(CRC)
    if c is None:
        if _plain(obj.file.attrs.get("format", "")) == "rubblebridge-archive-1":
            raise ArchiveError(f"{where}: written by an older rubblebridge (archive format 1, no checksums); "
                               "recompute it with 'rubblebridge run'")
        raise ArchiveError(f"{where}: {obj.name} carries no checksum (damaged or not written by rubblebridge)")
    return int(np.asarray(c).ravel()[0]) if np.ndim(c) else int(c)


def _check_group(g: h5py.Group, where: str, members: bool = True) -> None:
    if _stored_crc(g, where) != _attrs_crc(g):
        raise ArchiveError(f"{where}: {g.name}: attribute checksum mismatch (corrupted attributes)")
    if members and MEMBERS in g.attrs:
        missing = [m for m in json.loads(_plain(g.attrs[MEMBERS])) if m not in g]
        if missing:
            raise ArchiveError(f"{where}: {g.name.rstrip('/')}/{missing[0]} is missing")


def _read_checked(d: h5py.Dataset, where: str, sel: Any = ()) -> np.ndarray:
    """Read a whole sealed dataset and verify its checksum (and Fletcher32)."""
    try:
        data = d[sel]
    except OSError as e:
        raise ArchiveError(f"{where}: {d.name}: unreadable ({_one_line(e)})") from None
    if ROW_CRC in d.attrs:
        if _stored_crc(d, where) != _attrs_crc(d):
            raise ArchiveError(f"{where}: {d.name}: attribute checksum mismatch (corrupted attributes)")
        rows = np.asarray(d.attrs[ROW_CRC])
        if sel == () and (len(rows) != len(data) or any(int(c) != _data_crc(np.asarray(r, np.float64))
                                                         for c, r in zip(rows, data))):
            raise ArchiveError(f"{where}: {d.name}: data checksum mismatch (corrupted or changed outside "
                               "rubblebridge)")
        return data
    if not d.is_virtual and _stored_crc(d, where) != _attrs_crc(d, _data_crc(np.asarray(data, dtype=d.dtype))):
        raise ArchiveError(f"{where}: {d.name}: data checksum mismatch (corrupted or changed outside rubblebridge)")
    return data


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())[:300]


# --------------------------------------------------------------------------- generic dataclass I/O


def _is_scalar(v: Any) -> bool:
    return isinstance(v, (bool, int, float, str, np.bool_, np.integer, np.floating))


def write_object(group: h5py.Group, obj: Any) -> None:
    """Serialise a (frozen) dataclass, dict, array or scalar tree into ``group`` (sealed)."""
    if dataclasses.is_dataclass(obj):
        group.attrs["__type__"] = f"{type(obj).__module__}:{type(obj).__qualname__}"
        items = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    elif isinstance(obj, Mapping):
        group.attrs["__type__"] = "dict"
        items = dict(obj)
    elif isinstance(obj, (tuple, list)):
        group.attrs["__type__"] = "tuple" if isinstance(obj, tuple) else "list"
        items = {str(i): v for i, v in enumerate(obj)}
    else:
        raise ArchiveError(f"cannot serialise {type(obj).__name__}")
    nones = []
    for key, v in items.items():
        key = str(key)
        if v is None:
            nones.append(key)
        elif isinstance(v, np.ndarray):
            checked = v.ndim >= 1 and v.size > 0 and v.dtype.kind in "biuf"
            d = group.create_dataset(key, data=v, fletcher32=checked or None)
            _seal_dataset(d)
        elif _is_scalar(v):
            group.attrs[key] = v
        elif isinstance(v, (tuple, list)) and all(_is_scalar(e) for e in v) and v and \
                len({type(e) for e in v}) == 1 and not isinstance(v[0], str):
            group.attrs[key] = np.asarray(v)
            group.attrs[f"__seq__{key}"] = "tuple" if isinstance(v, tuple) else "list"
        else:
            write_object(group.create_group(key), v)
    if nones:
        group.attrs["__none__"] = json.dumps(nones)
    _seal_group(group)


def _plain(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, bytes):
        return v.decode()
    return v


def read_object(group: h5py.Group, where: str = "archive") -> Any:
    """Inverse of :func:`write_object`; verifies every checksum on the way."""
    _check_group(group, where)
    kind = _plain(group.attrs.get("__type__", "dict"))
    items: dict[str, Any] = {}
    for key, v in group.attrs.items():
        if key.startswith("__"):
            continue
        seq = group.attrs.get(f"__seq__{key}")
        if seq is not None:
            vals = [_plain(e) for e in np.asarray(v)]
            items[key] = tuple(vals) if _plain(seq) == "tuple" else vals
        else:
            items[key] = _plain(v)
    for key in json.loads(_plain(group.attrs.get("__none__", "[]"))):
        items[key] = None
    for key, v in group.items():
        items[key] = read_object(v, where) if isinstance(v, h5py.Group) else _read_checked(v, where)
    if kind == "dict":
        return items
    if kind in ("tuple", "list"):
        try:
            seq = [items[str(i)] for i in range(len(items))]
        except KeyError as e:
            raise ArchiveError(f"{where}: {group.name}: element {e} is missing") from None
        return tuple(seq) if kind == "tuple" else seq
    module, _, qual = kind.partition(":")
    try:
        cls: Any = importlib.import_module(module)
        for part in qual.split("."):
            cls = getattr(cls, part)
    except (ImportError, AttributeError) as e:
        raise ArchiveError(f"archive holds a {kind} that cannot be imported: {e}") from None
    names = {f.name for f in dataclasses.fields(cls)}
    try:
        return cls(**{k: v for k, v in items.items() if k in names})
    except (TypeError, ValueError) as e:
        raise ArchiveError(f"{where}: {group.name}: cannot rebuild {qual}: {_one_line(e)}") from None


# --------------------------------------------------------------------------- helpers


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())


def _create_vds(group: h5py.Group, name: str, row_shape: tuple[int, ...], dtype, pattern: str, source: str
                ) -> h5py.Dataset:
    """A virtual dataset (unlimited, ``row_shape`` per row) whose k-th row is dataset ``source``
    (shape (1, *row_shape)) of the file ``pattern`` with ``%b`` replaced by k."""
    from h5py import h5d, h5p, h5s, h5t

    rank = 1 + len(row_shape)
    vspace = h5s.create_simple((0, *row_shape), (h5s.UNLIMITED, *row_shape))
    vspace.select_hyperslab((0,) * rank, (h5s.UNLIMITED,) + (1,) * len(row_shape), stride=(1,) * rank,
                            block=(1, *row_shape))
    dcpl = h5p.create(h5p.DATASET_CREATE)
    dcpl.set_virtual(vspace, pattern.encode(), source.encode(), h5s.create_simple((1, *row_shape)))
    tid = h5t.py_create(np.dtype(dtype))
    h5d.create(group.id, name.encode(), tid, h5s.create_simple((0, *row_shape), (h5s.UNLIMITED, *row_shape)),
               dcpl=dcpl)
    return group[name]


# --------------------------------------------------------------------------- archive


class Archive:
    """A run archive at ``path`` (created on the first write)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._live: list[int] | None = None  # steps of the live snapshot files (writer's cache)

    # -- low level -----------------------------------------------------------
    @property
    def exists(self) -> bool:
        return self.path.exists()

    @property
    def snapshot_dir(self) -> Path:
        """Folder of the live trajectory's per-snapshot files."""
        return self.path.with_name(self.path.name + ".snapshots")

    def _where(self) -> str:
        return str(self.path)

    @contextlib.contextmanager
    def open(self) -> Iterator[h5py.File]:
        """Read-only access (h5py errors inside become ArchiveError)."""
        if not self.path.exists():
            raise ArchiveError(f"{self.path}: no such run archive")
        try:
            f = h5py.File(self.path, "r")
        except OSError as e:
            if self.path.is_dir() or not self.has_hdf5_signature():
                raise NotAnArchive(f"{self.path}: not a readable HDF5 archive: not an HDF5 file at all (a run "
                                   "archive is written by 'rubblebridge run')") from None
            raise ArchiveError(f"{self.path}: not a readable HDF5 archive, damaged or truncated "
                               f"({_one_line(e)})") from None
        try:
            yield f
        except (OSError, KeyError) as e:
            raise ArchiveError(f"{self.path}: damaged archive ({type(e).__name__}: {_one_line(e)})") from None
        finally:
            f.close()

    def has_hdf5_signature(self) -> bool:
        """True when the file starts like an HDF5 file (signature at offset 0, 512, 1024, ...):
        a file that does and still cannot be opened is a damaged archive, not a wrong file."""
        try:
            with open(self.path, "rb") as fh:
                off = 0
                while True:
                    fh.seek(off)
                    head = fh.read(8)
                    if len(head) < 8:
                        return False
                    if head == _HDF5_SIGNATURE:
                        return True
                    off = 512 if off == 0 else off * 2
        except OSError:
            return False

    @contextlib.contextmanager
    def transaction(self) -> Iterator[h5py.File]:
        """Atomic read-write access to the main file: changes appear all at once or not at all."""
        tmp = self.path.with_name(self.path.name + ".tmp")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            with self.open() as f:  # fails cleanly on a file that is not an archive
                pass
            shutil.copyfile(self.path, tmp)
        elif tmp.exists():
            tmp.unlink()
        ok = False
        try:
            with h5py.File(tmp, "a") as f:
                if "format" not in f.attrs:
                    self._init_file(f)
                yield f
                _seal_group(f, members=False)
                f.flush()
            _fsync_file(tmp)
            os.replace(tmp, self.path)
            _fsync_dir(self.path.parent)
            ok = True
        finally:
            if not ok and tmp.exists():
                tmp.unlink()

    @staticmethod
    def _init_file(f: h5py.File) -> None:
        from . import __version__

        f.attrs["format"] = FORMAT
        f.attrs["rubblebridge_version"] = __version__
        f.attrs["created"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        h = f.require_group("h5md")
        h.attrs["version"] = np.array([1, 1], dtype=np.int32)
        h.require_group("author").attrs["name"] = "rubblebridge"
        c = h.require_group("creator")
        c.attrs["name"] = "rubblebridge"
        c.attrs["version"] = __version__

    # -- provenance ------------------------------------------------------------
    def write_provenance(self, **attrs: Any) -> None:
        with self.transaction() as f:
            for k, v in attrs.items():
                f.attrs[k] = v if _is_scalar(v) else json.dumps(v)

    def provenance(self) -> dict[str, Any]:
        with self.open() as f:
            _check_group(f, self._where(), members=False)
            return {k: _plain(v) for k, v in f.attrs.items() if not k.startswith("__")}

    # -- stages ----------------------------------------------------------------
    def write_stage(self, stage: str, output: Any, summary: Mapping[str, Any], config_hash: str,
                    complete: bool = True, extra: Mapping[str, Any] | None = None) -> None:
        """Replace the stage group with ``output`` (a dataclass) and ``summary``.

        Completing the trajectory stage packs a live trajectory into the main file and
        records its snapshot count, last step and last time."""
        packed = False
        with self.transaction() as f:
            if complete and stage == TRAJECTORY_STAGE:
                packed = self._pack(f)
            self._write_stage(f, stage, output, summary, config_hash, complete, extra)
        if packed:
            self._remove_live()

    def _write_stage(self, f, stage, output, summary, config_hash, complete=True, extra=None):
        stages = f.require_group("stages")
        if stage in stages:
            del stages[stage]
        g = stages.create_group(stage)
        g.attrs["complete"] = bool(complete)
        g.attrs["config_hash"] = config_hash
        g.attrs["written"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        if complete and stage == TRAJECTORY_STAGE:
            self._commit_trajectory(f, g)
        s = g.create_group("summary")
        for k, v in summary.items():
            if v is None:
                continue
            s.attrs[k] = v if _is_scalar(v) else np.asarray(v)
        _seal_group(s)
        if output is not None:
            write_object(g.create_group("output"), output)
        for k, v in (extra or {}).items():
            write_object(g.create_group(k), v)
        _seal_group(g)

    @staticmethod
    def _commit_trajectory(f: h5py.File, g: h5py.Group) -> None:
        """Record in the stage group ``g`` how many snapshots the (packed) trajectory holds."""
        if "particles/trajectory/position" not in f:
            return
        p = f["particles/trajectory"]
        n = int(p["position/step"].shape[0])
        g.attrs["trajectory_snapshots"] = n
        if n:
            g.attrs["trajectory_last_step"] = int(p["position/step"][n - 1])
            g.attrs["trajectory_last_time_s"] = float(p["position/time"][n - 1])

    def invalidate_from(self, stage: str) -> None:
        """Delete the outputs of ``stage`` and every later stage."""
        later = STAGES[STAGES.index(stage):]
        with self.transaction() as f:
            for s in later:
                if "stages" in f and s in f["stages"]:
                    del f["stages"][s]
            if STAGES.index(stage) <= STAGES.index(TRAJECTORY_STAGE):
                for grp in ("particles", "observables"):
                    if grp in f:
                        del f[grp]
        if STAGES.index(stage) <= STAGES.index(TRAJECTORY_STAGE):
            self._remove_live()

    def stage_status(self, stage: str, check: bool = True) -> tuple[bool, str | None]:
        """(complete, config_hash) of a stage; (False, None) when absent. With ``check`` a
        stage whose data fail :meth:`stage_problem` counts as not complete."""
        if not self.exists:
            return False, None
        with self.open() as f:
            g = f.get(f"stages/{stage}")
            if g is None:
                return False, None
            h = _plain(g.attrs.get("config_hash"))
            complete = bool(g.attrs.get("complete", False))
        if check and complete and self.stage_problem(stage) is not None:
            return False, h
        return complete, h

    def stage_problem(self, stage: str) -> str | None:
        """Why the archive's copy of ``stage`` cannot be trusted, or None when it is sound
        (or absent). Checks the stage's checksums, that a complete stage has its output,
        and for the trajectory stage the snapshots (count, last step and time, every row's CRC:
        a read of the whole trajectory, ~1 s per GB)."""
        try:
            self._check_stage(stage, full=True)
        except ArchiveError as e:
            return str(e)
        return None

    def _check_stage(self, stage: str, full: bool = False) -> None:
        if not self.exists:
            return
        with self.open() as f:
            g = f.get(f"stages/{stage}")
            if g is None:
                return
            w = self._where()
            _check_group(g, w)
            complete = bool(g.attrs.get("complete", False))
            if "summary" in g:
                _check_group(g["summary"], w)
            if complete and "output" not in g:
                raise ArchiveError(f"{w}: stage {stage!r} is marked complete but {g.name}/output is missing")
            if "output" in g:
                read_object(g["output"], w)
            committed = g.attrs.get("trajectory_snapshots")
            if committed is not None:
                n = self._check_trajectory(f, full=full, expect=(stage, int(committed)))
                if n:
                    last = self._snapshot_in(f, n - 1)
                    if last.step != int(g.attrs["trajectory_last_step"]) or \
                            last.time != float(g.attrs["trajectory_last_time_s"]):
                        raise ArchiveError(f"{w}: the last snapshot (step {last.step}, t = {last.time:.6g} s) is "
                                           f"not the one the {stage} stage committed (step "
                                           f"{int(g.attrs['trajectory_last_step'])})")
                if "observables" in f:
                    self._read_observables(f)

    def read_stage(self, stage: str, what: str = "output") -> Any:
        with self.open() as f:
            g = f.get(f"stages/{stage}")
            if g is None or what not in g:
                raise ArchiveError(f"{self.path}: stage {stage!r} has no {what} (run that stage first)")
            _check_group(g, self._where())
            return read_object(g[what], self._where())

    def summaries(self) -> dict[str, dict[str, Any]]:
        """{stage: summary} for every pipeline stage present, in pipeline order (checksums
        verified; groups under /stages that are not pipeline stages are skipped with a warning)."""
        out: dict[str, dict[str, Any]] = {}
        if not self.exists:
            return out
        with self.open() as f:
            _check_group(f, self._where(), members=False)
            st = f.get("stages")
            if st is None:
                return out
            unknown = sorted(set(st) - set(STAGES))
            if unknown:
                log.warning("%s: ignoring unknown group(s) under /stages: %s", self.path, ", ".join(unknown))
            for s in STAGES:
                if s not in st:
                    continue
                g = st[s]
                if not isinstance(g, h5py.Group) or "summary" not in g:
                    raise ArchiveError(f"{self.path}: /stages/{s}/summary is missing")
                _check_group(g, self._where())
                _check_group(g["summary"], self._where())
                out[s] = {k: _jsonable(v) for k, v in g["summary"].attrs.items() if not k.startswith("__")}
                out[s]["complete"] = bool(g.attrs.get("complete", False))
        return out

    def verify(self) -> list[str]:
        """Check every checksum, every stage and every snapshot; raises ArchiveError on the first
        problem. Returns what was checked (one line per item)."""
        checked = []
        with self.open() as f:
            _check_group(f, self._where(), members=False)
            checked.append("provenance")
            names = list(f.get("stages", {}))
        for s in STAGES:
            if s in names:
                self._check_stage(s, full=True)
                checked.append(f"stage {s}")
        with self.open() as f:
            if "particles/trajectory" in f:
                n = self._check_trajectory(f, full=True)
                checked.append(f"trajectory ({n} snapshots)")
            if "observables" in f:
                checked.append(f"observables ({len(self._read_observables(f))} series)")
        for s in sorted(set(names) - set(STAGES)):
            checked.append(f"ignored unknown group /stages/{s}")
        return checked

    # -- trajectory (H5MD) -----------------------------------------------------
    def _pattern(self) -> str:
        return self.snapshot_dir.name.replace("%", "%%") + "/s%b.h5"

    def _remove_live(self) -> None:
        shutil.rmtree(self.snapshot_dir, ignore_errors=True)
        self._live = None

    def start_trajectory(self, body: Body, first: Snapshot, box=None, periodic=(False, False, False),
                         carry: Mapping[str, Any] | None = None) -> None:
        """Create ``/particles/trajectory`` with the static fields and the first snapshot
        (``carry``: see :meth:`append_snapshot`)."""
        self._remove_live()
        fields = self._fields(first, box is not None and any(periodic), np.zeros(3))
        with self.transaction() as f:
            for grp in ("particles", "observables"):
                if grp in f:
                    del f[grp]
            p = f.require_group("particles").create_group("trajectory")
            p.attrs["layout"] = "live"
            p.attrs["snapshot_dir"] = self.snapshot_dir.name
            b = p.create_group("box")
            b.attrs["dimension"] = 3
            b.attrs["boundary"] = np.array([b"periodic" if q else b"none" for q in periodic])
            pattern = self._pattern()
            if box is not None and any(periodic):
                lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
                e = b.create_group("edges")
                b.attrs["edges_m"] = hi - lo
                e.attrs["lo_m"] = lo
                self._vds_group(e, "box_edges", (3,), POSITION_UNIT, pattern)
                _seal_group(e)
            _seal_group(b)
            for name, unit in _STATIC_FIELDS.items():
                d = p.create_dataset(name, data=getattr(body, name), fletcher32=True)
                d.attrs["unit"] = unit
                _seal_dataset(d)
            for name, (value, unit) in fields.items():
                if name != "box_edges":
                    self._vds_group(p.create_group(name), name, value.shape, unit, pattern)
            _seal_group(p)
            f["particles"].attrs["note"] = "H5MD particles group"
            _seal_group(f["particles"])
        self._live = []
        self._write_live(first, carry)

    @staticmethod
    def _vds_group(g: h5py.Group, source: str, row_shape, unit: str, pattern: str) -> None:
        for ds, dt, shape, src in (("step", np.int64, (), "step"), ("time", np.float64, (), "time"),
                                   ("value", np.float64, tuple(row_shape), source)):
            d = _create_vds(g, ds, shape, dt, pattern, src)
            d.attrs["unit"] = "s" if ds == "time" else unit if ds == "value" else "1"
            _seal_dataset(d)
        _seal_group(g)

    @staticmethod
    def _fields(snap: Snapshot, periodic: bool, edges: np.ndarray) -> dict[str, tuple[np.ndarray, str]]:
        fields = {"position": (snap.position * POSITION_SCALE, POSITION_UNIT), "velocity": (snap.velocity, "m s-1")}
        for name, unit in _SNAPSHOT_FIELDS.items():
            v = getattr(snap, name)
            if v is not None:
                fields[name] = (v.astype(np.float64) if v.dtype == np.bool_ else v, unit)
        if periodic:
            fields["box_edges"] = (edges * POSITION_SCALE, POSITION_UNIT)
        return fields

    def append_snapshot(self, snap: Snapshot, carry: Mapping[str, Any] | None = None) -> None:
        """Append one snapshot (atomic; its cost does not depend on the snapshots already
        stored); replaces an existing snapshot of the same or a later step. ``carry``: JSON-able
        bookkeeping committed with the snapshot (e.g. the stage's wall time so far), read back
        by :meth:`snapshot_carry` when an interrupted stage resumes."""
        with self.open() as f:
            p = f.get("particles/trajectory")
            if p is None:
                raise ArchiveError("append_snapshot before start_trajectory")
            if _plain(p.attrs.get("layout", "")) != "live":
                raise ArchiveError(f"{self.path}: the trajectory is packed (its stage is complete); "
                                   "start a new one to append")
        self._write_live(snap, carry)

    def _live_steps(self) -> list[int]:
        """Steps of the live snapshot files 0..n-1 (cached; re-read when the folder changed)."""
        d = self.snapshot_dir
        c = self._live
        if c is not None and (not c or (d / f"s{len(c) - 1}.h5").exists()) and not (d / f"s{len(c)}.h5").exists():
            return c
        steps = []
        for k in range(self._count_live()):
            with h5py.File(d / f"s{k}.h5", "r") as g:
                steps.append(int(g.attrs["step"]))
        self._live = steps
        return steps

    def _count_live(self) -> int:
        try:
            names = os.listdir(self.snapshot_dir)
        except OSError:
            return 0
        have = {int(m.group(1)) for m in map(_SNAP_RE.match, names) if m}
        n = 0
        while n in have:
            n += 1
        return n

    def _write_live(self, snap: Snapshot, carry: Mapping[str, Any] | None = None) -> None:
        with self.open() as f:
            p = f["particles/trajectory"]
            periodic = "edges" in p["box"]
            edges = np.asarray(p["box"].attrs.get("edges_m", np.zeros(3)), float)
        steps = self._live_steps()
        keep = bisect_left(steps, snap.step)  # a resumed solver may re-emit a step: truncate from it
        d = self.snapshot_dir
        d.mkdir(parents=True, exist_ok=True)
        for j in range(len(steps) - 1, keep - 1, -1):  # newest first: a kill leaves a prefix
            (d / f"s{j}.h5").unlink(missing_ok=True)
        del steps[keep:]
        tmp = d / f".s{keep}.tmp"
        fields = self._fields(snap, periodic, edges)
        with h5py.File(tmp, "w") as g:
            g.attrs["index"] = keep
            g.attrs["step"] = int(snap.step)
            g.attrs["time"] = float(snap.time)
            g.attrs["carry"] = json.dumps(dict(carry or {}), default=float)
            for name, data in (("step", np.array([snap.step], np.int64)), ("time", np.array([snap.time], float))):
                ds = g.create_dataset(name, data=data)
                _seal_dataset(ds, data)
            for name, (value, unit) in fields.items():
                arr = np.ascontiguousarray(value, dtype=np.float64)[None]
                ds = g.create_dataset(name, data=arr, chunks=arr.shape, fletcher32=True)
                ds.attrs["unit"] = unit
                ds.attrs[ROW_DATA_CRC] = np.int64(_data_crc(arr))  # becomes the row's CRC when packed
                _seal_dataset(ds, arr)
            _seal_group(g)
        _fsync_file(tmp)
        os.replace(tmp, d / f"s{keep}.h5")
        _fsync_dir(d)
        steps.append(int(snap.step))

    def truncate_trajectory(self, n: int) -> None:
        """Keep the first ``n`` snapshots of a live trajectory (newest removed first, so a kill
        leaves a prefix)."""
        with self.open() as f:
            p = f.get("particles/trajectory")
            if p is None or _plain(p.attrs.get("layout", "")) != "live":
                raise ArchiveError(f"{self.path}: only a live trajectory can be truncated")
        steps = self._live_steps()
        for j in range(len(steps) - 1, max(n, 0) - 1, -1):
            (self.snapshot_dir / f"s{j}.h5").unlink(missing_ok=True)
        del steps[max(n, 0):]
        _fsync_dir(self.snapshot_dir)

    def pack_trajectory(self) -> None:
        """Copy a live trajectory's snapshot files into ordinary datasets of the main file (one
        transaction) and remove the folder; a packed trajectory is left as it is."""
        if not self.exists:
            return
        with self.transaction() as f:
            packed = self._pack(f)
        if packed:
            self._remove_live()

    def _pack(self, f: h5py.File) -> bool:
        if "particles/trajectory" not in f:
            return False
        p = f["particles/trajectory"]
        if _plain(p.attrs.get("layout", "")) != "live":
            return False
        n = self._count_live()
        d = self.snapshot_dir
        groups = {name: p[name] for name in p if isinstance(p[name], h5py.Group) and name != "box"}
        if "box/edges" in p:
            groups["box_edges"] = p["box/edges"]
        for name, g in groups.items():
            row = g["value"].shape[1:]
            units = {k: _plain(g[k].attrs.get("unit", "1")) for k in ("step", "time", "value")}
            for k in ("step", "time", "value"):
                del g[k]
            g.create_dataset("step", shape=(n,), dtype=np.int64, maxshape=(None,))
            g.create_dataset("time", shape=(n,), dtype=np.float64, maxshape=(None,))
            g.create_dataset("value", shape=(n, *row), dtype=np.float64, maxshape=(None, *row),
                             chunks=(1, *row) if n else None, fletcher32=True if n else None)
            for k in ("step", "time", "value"):
                g[k].attrs["unit"] = units[k]
        crcs = {name: np.zeros(n, np.int64) for name in groups}
        steps, times = np.zeros(n, np.int64), np.zeros(n)
        for k in range(n):
            snap_file = d / f"s{k}.h5"
            with h5py.File(snap_file, "r") as s:
                _check_group(s, str(snap_file))
                steps[k], times[k] = int(s.attrs["step"]), float(s.attrs["time"])
                for name, g in groups.items():
                    dst = g["value"]
                    src = s.get(name)
                    if src is not None and ROW_DATA_CRC in src.attrs and src.chunks == (1, *dst.shape[1:]):
                        # the stored chunk as it is (Fletcher32 included): no decoding, no re-encoding;
                        # a row changed since it was written keeps its old CRC, so reads still catch it
                        mask, raw = src.id.read_direct_chunk((0,) * src.ndim)
                        dst.id.write_direct_chunk((k,) + (0,) * (src.ndim - 1), raw, mask)
                        crcs[name][k] = int(src.attrs[ROW_DATA_CRC])
                        continue
                    if src is not None:
                        v = _read_checked(src, str(snap_file))[0]
                    else:  # a field the first snapshot had and this one lacks
                        v = np.full(dst.shape[1:], np.nan)
                    dst[k] = v
                    crcs[name][k] = _data_crc(np.asarray(v, np.float64))
        for name, g in groups.items():
            g["step"][...] = steps
            g["time"][...] = times
            _seal_dataset(g["step"], steps)
            _seal_dataset(g["time"], times)
            g["value"].attrs[ROW_CRC] = crcs[name]
            _seal_dataset(g["value"])  # rows carry their own CRCs
            _seal_group(g)
        p.attrs["layout"] = "packed"
        del p.attrs["snapshot_dir"]
        if "box/edges" in p:
            _seal_group(p["box"])
        _seal_group(p)
        return True

    def _check_trajectory(self, f: h5py.File, full: bool = False, expect: tuple[str, int] | None = None) -> int:
        """Check the trajectory's structure (and with ``full`` every row); returns its length.
        ``expect``: (stage, snapshot count it committed)."""
        w = self._where()
        p = f.get("particles/trajectory")
        if p is None:
            raise ArchiveError(f"{w}: /particles/trajectory is missing")
        if expect is not None and "position" in p:
            n = self._length(f)
            if n != expect[1]:
                raise ArchiveError(f"{w}: /particles/trajectory holds {n} snapshots, the {expect[0]} stage "
                                   f"committed {expect[1]}")
        _check_group(f["particles"], w)
        _check_group(p, w)
        for name in _STATIC_FIELDS:
            _read_checked(p[name], w)
        groups = [p[k] for k in p if isinstance(p[k], h5py.Group)]
        for g in groups:
            _check_group(g, w)
            for k in g:
                if isinstance(g[k], h5py.Dataset) and k in ("step", "time"):
                    if g[k].is_virtual:
                        _check_group(g[k], w, members=False)
                    else:
                        _read_checked(g[k], w)
        n = self._length(f)
        if _plain(p.attrs.get("layout")) == "packed":
            for g in [g for g in groups if "value" in g]:
                rows = np.asarray(g["value"].attrs.get(ROW_CRC, []))
                if len(rows) != g["value"].shape[0] or g["value"].shape[0] != n or g["step"].shape[0] != n:
                    raise ArchiveError(f"{w}: {g.name}/value holds {g['value'].shape[0]} rows, its checksums "
                                       f"{len(rows)}, the trajectory {n}")
        if full:
            for k in range(n):
                self._snapshot_in(f, k)
        return n

    def _length(self, f: h5py.File) -> int:
        p = f["particles/trajectory"]
        if _plain(p.attrs.get("layout")) == "live":
            return self._count_live()
        return int(p["position/step"].shape[0])

    def write_timeseries(self, series: Mapping[str, np.ndarray]) -> None:
        """Solver time series as H5MD observables (``time_s`` is the time axis). When the impact
        stage is already marked complete (an importer writes it first), this last write also packs
        and commits the trajectory."""
        if not series:
            return
        t = np.asarray(series.get("time_s", np.arange(len(next(iter(series.values()))))), float)
        packed = False
        with self.transaction() as f:
            g = f.get(f"stages/{TRAJECTORY_STAGE}")
            if g is not None and bool(g.attrs.get("complete", False)) and self._pack(f):
                packed = True
                self._commit_trajectory(f, g)
                _seal_group(g)
            if "observables" in f:
                del f["observables"]
            o = f.create_group("observables")
            for name, v in series.items():
                if name == "time_s":
                    continue
                g = o.create_group(name)
                for ds, data in (("step", np.arange(len(t))), ("time", t), ("value", np.asarray(v))):
                    _seal_dataset(g.create_dataset(ds, data=data), data)
                _seal_group(g)
            _seal_group(o)
        if packed:
            self._remove_live()

    def _read_observables(self, f: h5py.File) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        o = f.get("observables")
        if o is None:
            return out
        w = self._where()
        _check_group(o, w)
        for name in o:
            _check_group(o[name], w)
            out.setdefault("time_s", _read_checked(o[name]["time"], w))
            out[name] = _read_checked(o[name]["value"], w)
        return out

    def timeseries(self) -> dict[str, np.ndarray]:
        with self.open() as f:
            return self._read_observables(f)

    def n_snapshots(self) -> int:
        if not self.exists:
            return 0
        with self.open() as f:
            if "particles/trajectory/position" not in f:
                return 0
            return self._length(f)

    def static_fields(self) -> dict[str, np.ndarray]:
        with self.open() as f:
            p = f.get("particles/trajectory")
            if p is None:
                raise ArchiveError(f"{self.path}: no trajectory (run the impact stage)")
            return {k: _read_checked(p[k], self._where()) for k in _STATIC_FIELDS}

    def snapshot(self, index: int = -1) -> Snapshot:
        """One snapshot (SI, checksums verified), index as in a Python list. When the impact
        stage is complete, a trajectory shorter than it committed is an ArchiveError."""
        with self.open() as f:
            p = f.get("particles/trajectory")
            if p is None or "position" not in p:
                raise ArchiveError(f"{self.path}: no trajectory (run the impact stage)")
            n = self._length(f)
            g = f.get(f"stages/{TRAJECTORY_STAGE}")
            if g is not None and "trajectory_snapshots" in g.attrs:
                _check_group(g, self._where())
                if int(g.attrs["trajectory_snapshots"]) != n:
                    raise ArchiveError(f"{self.path}: /particles/trajectory holds {n} snapshots, the "
                                       f"{TRAJECTORY_STAGE} stage committed {int(g.attrs['trajectory_snapshots'])}")
            i = index if index >= 0 else n + index
            if not 0 <= i < n:
                raise ArchiveError(f"{self.path}: snapshot {index} out of range (have {n})")
            return self._snapshot_in(f, i)

    def _snapshot_in(self, f: h5py.File, i: int) -> Snapshot:
        p = f["particles/trajectory"]
        if _plain(p.attrs.get("layout")) == "live":
            path = self.snapshot_dir / f"s{i}.h5"
            try:
                with h5py.File(path, "r") as s:
                    _check_group(s, str(path))
                    rows = {name: _read_checked(s[name], str(path))[0] for name in s
                            if name not in ("step", "time")}
                    step = int(_read_checked(s["step"], str(path))[0])
                    t = float(_read_checked(s["time"], str(path))[0])
            except OSError as e:
                raise ArchiveError(f"{path}: snapshot {i} unreadable ({_one_line(e)})") from None
        else:
            w = self._where()
            rows = {}
            for name in p:
                g = p[name]
                if not isinstance(g, h5py.Group) or "value" not in g:
                    continue
                d = g["value"]
                try:
                    v = d[i]
                except OSError as e:
                    raise ArchiveError(f"{w}: {d.name} row {i}: unreadable ({_one_line(e)})") from None
                crc = np.asarray(d.attrs.get(ROW_CRC, []))
                if i >= len(crc) or int(crc[i]) != _data_crc(np.asarray(v, np.float64)):
                    raise ArchiveError(f"{w}: {d.name} row {i} (snapshot {i}): data checksum mismatch "
                                       "(corrupted or changed outside rubblebridge)")
                rows[name] = v
            step, t = int(p["position/step"][i]), float(p["position/time"][i])
        kw: dict[str, Any] = {"step": step, "time": t, "position": rows["position"] / POSITION_SCALE,
                              "velocity": rows["velocity"]}
        for name in _SNAPSHOT_FIELDS:
            if name in rows and not np.all(np.isnan(rows[name])):
                kw[name] = rows[name].astype(bool) if name == "eroded" else rows[name]
        for name in ("density", "energy", "damage"):
            kw.setdefault(name, np.zeros(kw["position"].shape[0]))
        try:
            return Snapshot(**kw)
        except InputError as e:
            raise ArchiveError(f"{self.path}: snapshot {i} is invalid ({e})") from None

    def snapshot_carry(self, index: int = -1) -> dict[str, Any]:
        """The ``carry`` stored with a live snapshot ({} for a packed trajectory or none stored)."""
        with self.open() as f:
            p = f.get("particles/trajectory")
            if p is None or _plain(p.attrs.get("layout")) != "live":
                return {}
            n = self._count_live()
        i = index if index >= 0 else n + index
        if not 0 <= i < n:
            raise ArchiveError(f"{self.path}: snapshot {index} out of range (have {n})")
        path = self.snapshot_dir / f"s{i}.h5"
        try:
            with h5py.File(path, "r") as s:
                _check_group(s, str(path))
                return json.loads(_plain(s.attrs.get("carry", "{}")))
        except (OSError, ValueError) as e:
            raise ArchiveError(f"{path}: snapshot {i} unreadable ({_one_line(e)})") from None

    def snapshots(self) -> Iterator[Snapshot]:
        for i in range(self.n_snapshots()):
            yield self.snapshot(i)


def _jsonable(v: Any) -> Any:
    v = _plain(v)
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, float) and not np.isfinite(v):
        return None if np.isnan(v) else (1e308 if v > 0 else -1e308)
    return v
