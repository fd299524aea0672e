"""Reading and checking the impact trajectory of a run archive (H5MD ``/particles/trajectory``)
and its observables: snapshots (SI, checksums verified), static fields, time series, the carry of
a live snapshot. Live trajectories are read from their per-snapshot files, packed ones from the
main file (layouts: :mod:`rubblebridge.trajectory`, which writes them).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any, Iterator

import h5py
import numpy as np

from ..errors import ArchiveError, InputError
from .h5util import ROW_CRC, check_group, data_crc, one_line, plain, read_checked
from ..model import Snapshot

POSITION_UNIT, POSITION_SCALE = "nm", 1e9  # stored = metres * POSITION_SCALE
TRAJECTORY_STAGE = "impact"  #: the stage whose output includes /particles and /observables
SNAP_RE = re.compile(r"^s(\d+)\.h5$")

SNAPSHOT_FIELDS = {  # name -> unit (SI), stored as H5MD time series
    "density": "kg m-3", "energy": "J kg-1", "damage": "1", "pressure": "Pa",
    "plastic_strain": "1", "eroded": "1", "gravity_acceleration": "m s-2",
}
STATIC_FIELDS = {"mass": "kg", "h": "m", "body_id": "1", "pebble_id": "1", "material_id": "1", "flags": "1"}


class TrajectoryReader:
    """Read-side trajectory methods of :class:`~rubblebridge.archive.Archive` (it needs
    ``path``, ``exists``, ``open`` and ``_where``)."""

    path: Path

    @property
    def snapshot_dir(self) -> Path:
        """Folder of the live trajectory's per-snapshot files."""
        return self.path.with_name(self.path.name + ".snapshots")

    def _count_live(self) -> int:
        try:
            names = os.listdir(self.snapshot_dir)
        except OSError:
            return 0
        have = {int(m.group(1)) for m in map(SNAP_RE.match, names) if m}
        n = 0
        while n in have:
            n += 1
        return n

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
        check_group(f["particles"], w)
        check_group(p, w)
        for name in STATIC_FIELDS:
            read_checked(p[name], w)
        groups = [p[k] for k in p if isinstance(p[k], h5py.Group)]
        for g in groups:
            check_group(g, w)
            for k in g:
                if isinstance(g[k], h5py.Dataset) and k in ("step", "time"):
                    if g[k].is_virtual:
                        check_group(g[k], w, members=False)
                    else:
                        read_checked(g[k], w)
        n = self._length(f)
        if plain(p.attrs.get("layout")) == "packed":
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
        if plain(p.attrs.get("layout")) == "live":
            return self._count_live()
        return int(p["position/step"].shape[0])

    def _read_observables(self, f: h5py.File) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        o = f.get("observables")
        if o is None:
            return out
        w = self._where()
        check_group(o, w)
        for name in o:
            check_group(o[name], w)
            out.setdefault("time_s", read_checked(o[name]["time"], w))
            out[name] = read_checked(o[name]["value"], w)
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
            return {k: read_checked(p[k], self._where()) for k in STATIC_FIELDS}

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
                check_group(g, self._where())
                if int(g.attrs["trajectory_snapshots"]) != n:
                    raise ArchiveError(f"{self.path}: /particles/trajectory holds {n} snapshots, the "
                                       f"{TRAJECTORY_STAGE} stage committed {int(g.attrs['trajectory_snapshots'])}")
            i = index if index >= 0 else n + index
            if not 0 <= i < n:
                raise ArchiveError(f"{self.path}: snapshot {index} out of range (have {n})")
            return self._snapshot_in(f, i)

    def _snapshot_in(self, f: h5py.File, i: int) -> Snapshot:
        p = f["particles/trajectory"]
        if plain(p.attrs.get("layout")) == "live":
            path = self.snapshot_dir / f"s{i}.h5"
            try:
                with h5py.File(path, "r") as s:
                    check_group(s, str(path))
                    rows = {name: read_checked(s[name], str(path))[0] for name in s
                            if name not in ("step", "time")}
                    step = int(read_checked(s["step"], str(path))[0])
                    t = float(read_checked(s["time"], str(path))[0])
            except OSError as e:
                raise ArchiveError(f"{path}: snapshot {i} unreadable ({one_line(e)})") from None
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
                    raise ArchiveError(f"{w}: {d.name} row {i}: unreadable ({one_line(e)})") from None
                crc = np.asarray(d.attrs.get(ROW_CRC, []))
                if i >= len(crc) or int(crc[i]) != data_crc(np.asarray(v, np.float64)):
                    raise ArchiveError(f"{w}: {d.name} row {i} (snapshot {i}): data checksum mismatch "
                                       "(corrupted or changed outside rubblebridge)")
                rows[name] = v
            step, t = int(p["position/step"][i]), float(p["position/time"][i])
        kw: dict[str, Any] = {"step": step, "time": t, "position": rows["position"] / POSITION_SCALE,
                              "velocity": rows["velocity"]}
        for name in SNAPSHOT_FIELDS:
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
            if p is None or plain(p.attrs.get("layout")) != "live":
                return {}
            n = self._count_live()
        i = index if index >= 0 else n + index
        if not 0 <= i < n:
            raise ArchiveError(f"{self.path}: snapshot {index} out of range (have {n})")
        path = self.snapshot_dir / f"s{i}.h5"
        try:
            with h5py.File(path, "r") as s:
                check_group(s, str(path))
                return json.loads(plain(s.attrs.get("carry", "{}")))
        except (OSError, ValueError) as e:
            raise ArchiveError(f"{path}: snapshot {i} unreadable ({one_line(e)})") from None

    def snapshots(self) -> Iterator[Snapshot]:
        for i in range(self.n_snapshots()):
            yield self.snapshot(i)
