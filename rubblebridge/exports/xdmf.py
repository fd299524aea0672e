"""XDMF (version 2) description of a run archive's impact trajectory, for ParaView and VisIt.

The file ``RUN.xdmf`` beside ``RUN.h5md`` holds no particle data: every array is an HDF5
reference into the archive (``RUN.h5md:/particles/trajectory/...``), one snapshot a hyperslab of
the H5MD time series, so it costs a few kB and stays valid as long as the archive sits beside it.
The snapshots form a temporal collection of ``Polyvertex`` point sets (one vertex per SPH
particle, target and projectile), with the fields, all SI:

- per snapshot: velocity (m/s), damage, pressure (Pa), density (kg/m^3), energy (J/kg),
  plastic_strain, eroded, gravity_acceleration (m/s^2), whichever the archive holds;
- constant: mass (kg), h (m), pebble_id, material_id, body_id (0 target, 1 projectile), flags,
  and ``fragment_id`` of the analysis stage (the fragment each particle belongs to at the end
  state, -1 none) when the archive has been analysed.

Positions are stored in nm in the archive (H5MD ``unit = "nm"``); the geometry is a XDMF
``Function`` (``$0 * 1e-9``) of the stored hyperslab, so viewers see metres. Written by ``run``
after the impact and analysis stages and by ``rubblebridge export xdmf RUN.h5md`` (for old
archives); atomically (a temporary file renamed).
"""

from __future__ import annotations

import os
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import h5py
import numpy as np

from ..errors import InputError
from .write import write_text

__all__ = ["write_xdmf", "xdmf_path"]

TRAJ = "particles/trajectory"
FRAGMENT_ID = "stages/analysis/output/particles/fragment_id"
_UNIT_SCALE = {"nm": 1e-9, "m": 1.0}


def xdmf_path(archive: str | os.PathLike) -> Path:
    """``RUN.h5md`` -> ``RUN.xdmf`` (same folder)."""
    p = Path(archive)
    return p.with_suffix(".xdmf")


def _number_type(dtype: np.dtype) -> tuple[str, int]:
    dt = np.dtype(dtype)
    if dt.kind == "f":
        return "Float", dt.itemsize
    if dt.kind == "i":
        return ("Char", 1) if dt.itemsize == 1 else ("Int", dt.itemsize)
    if dt.kind == "u":
        return ("UChar", 1) if dt.itemsize == 1 else ("UInt", dt.itemsize)
    if dt.kind == "b":
        return "UChar", 1
    raise InputError(f"xdmf: no XDMF number type for dtype {dt}")


def _hdf_item(ref: str, shape: tuple[int, ...], dtype: np.dtype) -> str:
    nt, prec = _number_type(dtype)
    dims = " ".join(map(str, shape))
    return (f'<DataItem Dimensions="{dims}" NumberType="{nt}" Precision="{prec}" Format="HDF">'
            f"{escape(ref)}</DataItem>")


def _slab(ref: str, shape: tuple[int, ...], dtype: np.dtype, frame: int) -> str:
    """Row ``frame`` of a dataset of shape (F, N[, 3]) as a hyperslab (start, stride, count)."""
    rest = shape[1:]
    start = " ".join(["%d" % frame] + ["0"] * len(rest))
    stride = " ".join(["1"] * len(shape))
    count = " ".join(["1"] + [str(n) for n in rest])
    dims = " ".join(str(n) for n in rest)
    return (f'<DataItem ItemType="HyperSlab" Dimensions="{dims}" Type="HyperSlab">'
            f'<DataItem Dimensions="3 {len(shape)}" Format="XML">{start} {stride} {count}</DataItem>'
            f"{_hdf_item(ref, shape, dtype)}</DataItem>")


def _attribute(name: str, item: str, ncomp: int) -> str:
    kind = "Vector" if ncomp == 3 else "Scalar"
    return f'<Attribute Name={quoteattr(name)} AttributeType="{kind}" Center="Node">{item}</Attribute>'


def write_xdmf(archive: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """Write the XDMF description of ``archive``'s trajectory to ``out`` (default
    :func:`xdmf_path`); returns its path. An archive without a trajectory is an InputError."""
    archive = Path(archive)
    out = Path(out) if out is not None else xdmf_path(archive)
    try:
        rel = os.path.relpath(archive.resolve(), out.resolve().parent)
    except ValueError:  # another drive (Windows)
        rel = str(archive.resolve())
    if not archive.is_file():
        raise InputError(f"{archive}: no such run archive")
    try:
        f = h5py.File(archive, "r")
    except OSError:
        raise InputError(f"{archive}: not an HDF5 file, so not a run archive") from None
    with f:
        g = f.get(TRAJ)
        if g is None or "position" not in g:
            raise InputError(f"{archive}: no impact trajectory ({TRAJ}/position); run the impact stage first")
        pos = g["position/value"]
        n_frames, n = pos.shape[0], pos.shape[1]
        times = g["position/time"][()]
        scale = _UNIT_SCALE.get(str(pos.attrs.get("unit", "m")))
        if scale is None:
            raise InputError(f"{archive}: position unit {pos.attrs.get('unit')!r} is not one of {sorted(_UNIT_SCALE)}")
        series, static = [], []
        for name in sorted(g):
            o = g[name]
            if isinstance(o, h5py.Group) and "value" in o and name != "position":
                v = o["value"]
                if v.shape[0] >= n_frames and v.shape[1:2] == (n,) and v.ndim in (2, 3):
                    series.append((name, v.shape, v.dtype))
            elif isinstance(o, h5py.Dataset) and o.shape == (n,):
                static.append((name, f"{TRAJ}/{name}", o.shape, o.dtype))
        if FRAGMENT_ID in f and f[FRAGMENT_ID].shape == (n,):
            static.append(("fragment_id", FRAGMENT_ID, (n,), f[FRAGMENT_ID].dtype))
        pos_shape, pos_dtype = pos.shape, pos.dtype
    lines = ['<?xml version="1.0" ?>', '<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>', '<Xdmf Version="2.0">', "<Domain>",
             f'<Grid Name="impact" GridType="Collection" CollectionType="Temporal">']
    const = [_attribute(name, _hdf_item(f"{rel}:/{path}", shape, dt), 1) for name, path, shape, dt in static]
    for k in range(n_frames):
        geo = (f'<DataItem ItemType="Function" Function="$0 * {_plain(scale)}" Dimensions="{n} 3">'
               f"{_slab(f'{rel}:/{TRAJ}/position/value', pos_shape, pos_dtype, k)}</DataItem>")
        lines += [f'<Grid Name="snapshot_{k:05d}" GridType="Uniform">', f'<Time Value="{float(times[k])!r}"/>',
                  f'<Topology TopologyType="Polyvertex" NumberOfElements="{n}" NodesPerElement="1"/>',
                  f'<Geometry GeometryType="XYZ">{geo}</Geometry>']
        for name, shape, dt in series:
            ncomp = shape[2] if len(shape) == 3 else 1
            lines.append(_attribute(name, _slab(f"{rel}:/{TRAJ}/{name}/value", shape, dt, k), ncomp))
        lines += const + ["</Grid>"]
    lines += ["</Grid>", "</Domain>", "</Xdmf>", ""]
    return write_text(out, "\n".join(lines))


def _plain(x: float) -> str:
    """A number without exponent (XDMF2's expression parser reads no ``1e-9``)."""
    return np.format_float_positional(float(x), trim="-")
