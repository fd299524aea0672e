"""The impact trajectory of a run archive (H5MD ``/particles/trajectory``) and its observables.

While a run is live each snapshot is one file ``<archive>.snapshots/s<k>.h5`` (written to a
temporary name, fsynced, renamed) and the main file's datasets are HDF5 virtual datasets over
them (printf mapping: the k-th file is the k-th row), so a snapshot costs the same whatever is
stored and a kill leaves snapshots 0..k-1 complete. :meth:`TrajectoryMixin.pack_trajectory`
copies the rows into the main file once (the stored chunks as they are) and removes the folder.
Mixed into :class:`rubblebridge.archive.Archive` (it needs ``path``, ``open``, ``transaction``, ``_where``);
reading and checking: :mod:`rubblebridge.trajectory_read`.
"""

from __future__ import annotations

import json
import os
import shutil
from bisect import bisect_left
from typing import Any, Mapping

import h5py
import numpy as np

from ..errors import ArchiveError
from .h5util import (ROW_CRC, ROW_DATA_CRC, check_group, data_crc, fsync_dir, fsync_file, plain,
                     read_checked, seal_dataset, seal_group)
from ..model import Body, Snapshot
from .trajectory_read import (SNAP_RE, SNAPSHOT_FIELDS, STATIC_FIELDS, POSITION_SCALE,  # noqa: F401 (re-exported)
                              POSITION_UNIT, TRAJECTORY_STAGE, TrajectoryReader)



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


class TrajectoryMixin(TrajectoryReader):
    """Trajectory and observables methods of :class:`~rubblebridge.archive.Archive` (the
    writing here, the reading in :class:`~rubblebridge.trajectory_read.TrajectoryReader`)."""

    _live: list[int] | None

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
                seal_group(e)
            seal_group(b)
            for name, unit in STATIC_FIELDS.items():
                d = p.create_dataset(name, data=getattr(body, name), fletcher32=True)
                d.attrs["unit"] = unit
                seal_dataset(d)
            for name, (value, unit) in fields.items():
                if name != "box_edges":
                    self._vds_group(p.create_group(name), name, value.shape, unit, pattern)
            seal_group(p)
            f["particles"].attrs["note"] = "H5MD particles group"
            seal_group(f["particles"])
        self._live = []
        self._write_live(first, carry)

    @staticmethod
    def _vds_group(g: h5py.Group, source: str, row_shape, unit: str, pattern: str) -> None:
        for ds, dt, shape, src in (("step", np.int64, (), "step"), ("time", np.float64, (), "time"),
                                   ("value", np.float64, tuple(row_shape), source)):
            d = _create_vds(g, ds, shape, dt, pattern, src)
            d.attrs["unit"] = "s" if ds == "time" else unit if ds == "value" else "1"
            seal_dataset(d)
        seal_group(g)

    @staticmethod
    def _fields(snap: Snapshot, periodic: bool, edges: np.ndarray) -> dict[str, tuple[np.ndarray, str]]:
        fields = {"position": (snap.position * POSITION_SCALE, POSITION_UNIT), "velocity": (snap.velocity, "m s-1")}
        for name, unit in SNAPSHOT_FIELDS.items():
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
            if plain(p.attrs.get("layout", "")) != "live":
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
                seal_dataset(ds, data)
            for name, (value, unit) in fields.items():
                arr = np.ascontiguousarray(value, dtype=np.float64)[None]
                ds = g.create_dataset(name, data=arr, chunks=arr.shape, fletcher32=True)
                ds.attrs["unit"] = unit
                ds.attrs[ROW_DATA_CRC] = np.int64(data_crc(arr))  # becomes the row's CRC when packed
                seal_dataset(ds, arr)
            seal_group(g)
        fsync_file(tmp)
        os.replace(tmp, d / f"s{keep}.h5")
        fsync_dir(d)
        steps.append(int(snap.step))

    def truncate_trajectory(self, n: int) -> None:
        """Keep the first ``n`` snapshots of a live trajectory (newest removed first, so a kill
        leaves a prefix)."""
        with self.open() as f:
            p = f.get("particles/trajectory")
            if p is None or plain(p.attrs.get("layout", "")) != "live":
                raise ArchiveError(f"{self.path}: only a live trajectory can be truncated")
        steps = self._live_steps()
        for j in range(len(steps) - 1, max(n, 0) - 1, -1):
            (self.snapshot_dir / f"s{j}.h5").unlink(missing_ok=True)
        del steps[max(n, 0):]
        fsync_dir(self.snapshot_dir)

    def pack_trajectory(self) -> None:
        """Copy a live trajectory's snapshot files into ordinary datasets of the main file (one
        transaction) and remove the folder; a packed trajectory is left as it is."""
        if not self.exists:
            return
        with self.transaction() as f:
            packed = self._pack(f)
            # a run killed after committing the packed file but before removing the folder left it
            stale = "particles/trajectory" in f and \
                plain(f["particles/trajectory"].attrs.get("layout", "")) != "live"
        if packed or (stale and self.snapshot_dir.exists()):
            self._remove_live()

    def _pack(self, f: h5py.File) -> bool:
        if "particles/trajectory" not in f:
            return False
        p = f["particles/trajectory"]
        if plain(p.attrs.get("layout", "")) != "live":
            return False
        n = self._count_live()
        d = self.snapshot_dir
        groups = {name: p[name] for name in p if isinstance(p[name], h5py.Group) and name != "box"}
        if "box/edges" in p:
            groups["box_edges"] = p["box/edges"]
        for name, g in groups.items():
            row = g["value"].shape[1:]
            units = {k: plain(g[k].attrs.get("unit", "1")) for k in ("step", "time", "value")}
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
                check_group(s, str(snap_file))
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
                        v = read_checked(src, str(snap_file))[0]
                    else:  # a field the first snapshot had and this one lacks
                        v = np.full(dst.shape[1:], np.nan)
                    dst[k] = v
                    crcs[name][k] = data_crc(np.asarray(v, np.float64))
        for name, g in groups.items():
            g["step"][...] = steps
            g["time"][...] = times
            seal_dataset(g["step"], steps)
            seal_dataset(g["time"], times)
            g["value"].attrs[ROW_CRC] = crcs[name]
            seal_dataset(g["value"])  # rows carry their own CRCs
            seal_group(g)
        p.attrs["layout"] = "packed"
        del p.attrs["snapshot_dir"]
        if "box/edges" in p:
            seal_group(p["box"])
        seal_group(p)
        return True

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
                seal_group(g)
            if "observables" in f:
                del f["observables"]
            o = f.create_group("observables")
            for name, v in series.items():
                if name == "time_s":
                    continue
                g = o.create_group(name)
                for ds, data in (("step", np.arange(len(t))), ("time", t), ("value", np.asarray(v))):
                    seal_dataset(g.create_dataset(ds, data=data), data)
                seal_group(g)
            seal_group(o)
        if packed:
            self._remove_live()

