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

Code: this module (files, transactions, stages, verification), :mod:`rubblebridge.archive.trajectory`
(writing the H5MD trajectory and observables), :mod:`rubblebridge.archive.trajectory_read` (reading and
checking them), :mod:`rubblebridge.archive.h5util` (checksums, dataclass I/O).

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

    Snapshots go to ``<path>.snapshots/s<k>.h5``, one HDF5 file per snapshot,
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
    dataset, a pipeline stage group deleted or added outside rubblebridge (the root's
    checksummed ``__stages__`` attribute lists the stages present after every write), or a
    stage marked complete without its output raises
    :class:`~rubblebridge.errors.ArchiveError` naming the object. A completed
    impact stage records the number of snapshots, the last step and time, so a
    dropped snapshot is detected.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import time
from pathlib import Path
from typing import Any, Iterator, Mapping

import h5py
import numpy as np

from ..errors import ArchiveError, InputError
from .h5util import (check_group, fsync_dir, fsync_file, is_scalar, jsonable, one_line, plain, seal_group,
                     has_hdf5_signature, read_object, write_object)
from ..runfile.schema import STAGES  # the pipeline's stages, in order
from .trajectory import POSITION_SCALE, POSITION_UNIT, TRAJECTORY_STAGE, TrajectoryMixin  # noqa: F401 (re-exported)

log = logging.getLogger("rubblebridge.archive")

FORMAT = "rubblebridge-archive-2"
#: root attribute (covered by the root's checksum): JSON list of the pipeline stages under /stages
STRUCTURE = "__stages__"


class NotAnArchive(InputError, ArchiveError):
    """The path exists but is not an HDF5 file at all (bad input: exit 2)."""


# --------------------------------------------------------------------------- archive


class Archive(TrajectoryMixin):
    """A run archive at ``path`` (created on the first write)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._live: list[int] | None = None  # steps of the live snapshot files (writer's cache)

    # -- low level -----------------------------------------------------------
    @property
    def exists(self) -> bool:
        return self.path.exists()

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
                               f"({one_line(e)})") from None
        try:
            yield f
        except (OSError, KeyError) as e:
            raise ArchiveError(f"{self.path}: damaged archive ({type(e).__name__}: {one_line(e)})") from None
        finally:
            f.close()

    def has_hdf5_signature(self) -> bool:
        """True when the file starts like an HDF5 file (signature at offset 0, 512, 1024, ...):
        a file that does and still cannot be opened is a damaged archive, not a wrong file."""
        return has_hdf5_signature(self.path)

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
                self._record_structure(f)
                seal_group(f, members=False)
                f.flush()
            fsync_file(tmp)
            os.replace(tmp, self.path)
            fsync_dir(self.path.parent)
            ok = True
        finally:
            if not ok and tmp.exists():
                tmp.unlink()

    @staticmethod
    def _record_structure(f: h5py.File) -> None:
        """The pipeline stages present, in the root's checksummed attributes: a stage group deleted
        or added outside rubblebridge (or /stages itself deleted) no longer matches."""
        st = f.get("stages")
        f.attrs[STRUCTURE] = json.dumps([s for s in STAGES if st is not None and s in st])

    def _check_structure(self, f: h5py.File) -> None:
        recorded = f.attrs.get(STRUCTURE)
        if recorded is None:  # an archive of an older rubblebridge: nothing recorded
            return
        want = json.loads(plain(recorded))
        st = f.get("stages")
        have = [s for s in STAGES if st is not None and s in st]
        if have != want:
            gone, extra = [s for s in want if s not in have], [s for s in have if s not in want]
            what = (f"stage group(s) {', '.join('/stages/' + s for s in gone)} deleted" if gone else "") + \
                ("; " if gone and extra else "") + \
                (f"stage group(s) {', '.join('/stages/' + s for s in extra)} added" if extra else "")
            raise ArchiveError(f"{self.path}: {what} outside rubblebridge (the archive recorded stages "
                               f"{', '.join(want) or 'none'}); 'rubblebridge run' recomputes them")

    def repair_structure(self) -> None:
        """Before a run: a stage group added outside rubblebridge is removed (a deleted one is
        recomputed by the run as any missing stage is); both are logged."""
        with self.open() as f:
            try:
                self._check_structure(f)
                return
            except ArchiveError as e:
                log.warning("%s", e)
            want = json.loads(plain(f.attrs[STRUCTURE]))
            extra = [s for s in STAGES if "stages" in f and s in f["stages"] and s not in want]
        if extra:
            with self.transaction() as f:
                for s in extra:
                    del f["stages"][s]

    @staticmethod
    def _init_file(f: h5py.File) -> None:
        from ..version import __version__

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
                f.attrs[k] = v if is_scalar(v) else json.dumps(v)

    def provenance(self) -> dict[str, Any]:
        with self.open() as f:
            check_group(f, self._where(), members=False)
            return {k: plain(v) for k, v in f.attrs.items() if not k.startswith("__")}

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
            s.attrs[k] = v if is_scalar(v) else np.asarray(v)
        seal_group(s)
        if output is not None:
            write_object(g.create_group("output"), output)
        for k, v in (extra or {}).items():
            write_object(g.create_group(k), v)
        seal_group(g)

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
            h = plain(g.attrs.get("config_hash"))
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
            check_group(g, w)
            complete = bool(g.attrs.get("complete", False))
            if "summary" in g:
                check_group(g["summary"], w)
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
            check_group(g, self._where())
            return read_object(g[what], self._where())

    def summaries(self) -> dict[str, dict[str, Any]]:
        """{stage: summary} for every pipeline stage present, in pipeline order (checksums
        verified; groups under /stages that are not pipeline stages are skipped with a warning)."""
        out: dict[str, dict[str, Any]] = {}
        if not self.exists:
            return out
        with self.open() as f:
            check_group(f, self._where(), members=False)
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
                check_group(g, self._where())
                check_group(g["summary"], self._where())
                out[s] = {k: jsonable(v) for k, v in g["summary"].attrs.items() if not k.startswith("__")}
                out[s]["complete"] = bool(g.attrs.get("complete", False))
        return out

    def verify(self) -> list[str]:
        """Check every checksum, every stage and every snapshot; raises ArchiveError on the first
        problem. Returns what was checked (one line per item)."""
        checked = []
        with self.open() as f:
            check_group(f, self._where(), members=False)
            checked.append("provenance")
            self._check_structure(f)
            checked.append("stage list")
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
