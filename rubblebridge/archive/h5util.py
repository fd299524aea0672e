"""HDF5 helpers of the run archive: checksums (CRC-32 of data and attributes, group member
lists), generic (frozen) dataclass serialisation, durable writes. Used by :mod:`rubblebridge.archive`."""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
import zlib
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from ..errors import ArchiveError

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def has_hdf5_signature(path: str | os.PathLike) -> bool:
    """True when the file starts like an HDF5 file (the signature at offset 0, 512, 1024, ...)."""
    try:
        with open(path, "rb") as fh:
            off = 0
            while True:
                fh.seek(off)
                head = fh.read(8)
                if len(head) < 8:
                    return False
                if head == HDF5_SIGNATURE:
                    return True
                off = 512 if off == 0 else off * 2
    except OSError:
        return False

CRC, MEMBERS, ROW_CRC, ROW_DATA_CRC = "__crc32__", "__members__", "__row_crc32__", "__data_crc32__"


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


def data_crc(value: np.ndarray) -> int:
    a = np.ascontiguousarray(value)
    return zlib.crc32(memoryview(a).cast("B")) if a.size else zlib.crc32(repr(a.shape).encode())


def seal_group(g: h5py.Group, members: bool = True) -> None:
    """Record the children's names and a CRC of the attributes (call after the last change)."""
    if members:
        g.attrs[MEMBERS] = json.dumps(sorted(g.keys()))
    g.attrs[CRC] = np.int64(_attrs_crc(g))


def seal_dataset(d: h5py.Dataset, data: np.ndarray | None = None) -> None:
    """CRC of ``data`` (what was written; read back when None) and the attributes."""
    if d.is_virtual or ROW_CRC in d.attrs:  # virtual: checked in the source files; rows: per row
        d.attrs[CRC] = np.int64(_attrs_crc(d))
        return
    if data is None:
        data = d[()]
    d.attrs[CRC] = np.int64(_attrs_crc(d, data_crc(np.asarray(data, dtype=d.dtype))))


def _stored_crc(obj: h5py.HLObject, where: str) -> int:
    c = obj.attrs.get(CRC)
    if c is None:
        if plain(obj.file.attrs.get("format", "")) == "rubblebridge-archive-1":
            raise ArchiveError(f"{where}: written by an older rubblebridge (archive format 1, no checksums); "
                               "recompute it with 'rubblebridge run'")
        raise ArchiveError(f"{where}: {obj.name} carries no checksum (damaged or not written by rubblebridge)")
    return int(np.asarray(c).ravel()[0]) if np.ndim(c) else int(c)


def check_group(g: h5py.Group, where: str, members: bool = True) -> None:
    if _stored_crc(g, where) != _attrs_crc(g):
        raise ArchiveError(f"{where}: {g.name}: attribute checksum mismatch (corrupted attributes)")
    if members and MEMBERS in g.attrs:
        missing = [m for m in json.loads(plain(g.attrs[MEMBERS])) if m not in g]
        if missing:
            raise ArchiveError(f"{where}: {g.name.rstrip('/')}/{missing[0]} is missing")


def read_checked(d: h5py.Dataset, where: str, sel: Any = ()) -> np.ndarray:
    """Read a whole sealed dataset and verify its checksum (and Fletcher32)."""
    try:
        data = d[sel]
    except OSError as e:
        raise ArchiveError(f"{where}: {d.name}: unreadable ({one_line(e)})") from None
    if ROW_CRC in d.attrs:
        if _stored_crc(d, where) != _attrs_crc(d):
            raise ArchiveError(f"{where}: {d.name}: attribute checksum mismatch (corrupted attributes)")
        rows = np.asarray(d.attrs[ROW_CRC])
        if sel == () and (len(rows) != len(data) or any(int(c) != data_crc(np.asarray(r, np.float64))
                                                         for c, r in zip(rows, data))):
            raise ArchiveError(f"{where}: {d.name}: data checksum mismatch (corrupted or changed outside "
                               "rubblebridge)")
        return data
    if not d.is_virtual and _stored_crc(d, where) != _attrs_crc(d, data_crc(np.asarray(data, dtype=d.dtype))):
        raise ArchiveError(f"{where}: {d.name}: data checksum mismatch (corrupted or changed outside rubblebridge)")
    return data


def one_line(e: BaseException) -> str:
    return " ".join(str(e).split())[:300]


# --------------------------------------------------------------------------- generic dataclass I/O


def is_scalar(v: Any) -> bool:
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
            seal_dataset(d)
        elif is_scalar(v):
            group.attrs[key] = v
        elif isinstance(v, (tuple, list)) and all(is_scalar(e) for e in v) and v and \
                len({type(e) for e in v}) == 1 and not isinstance(v[0], str):
            group.attrs[key] = np.asarray(v)
            group.attrs[f"__seq__{key}"] = "tuple" if isinstance(v, tuple) else "list"
        else:
            write_object(group.create_group(key), v)
    if nones:
        group.attrs["__none__"] = json.dumps(nones)
    seal_group(group)


def plain(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, bytes):
        return v.decode()
    return v


def read_object(group: h5py.Group, where: str = "archive") -> Any:
    """Inverse of :func:`write_object`; verifies every checksum on the way."""
    check_group(group, where)
    kind = plain(group.attrs.get("__type__", "dict"))
    items: dict[str, Any] = {}
    for key, v in group.attrs.items():
        if key.startswith("__"):
            continue
        seq = group.attrs.get(f"__seq__{key}")
        if seq is not None:
            vals = [plain(e) for e in np.asarray(v)]
            items[key] = tuple(vals) if plain(seq) == "tuple" else vals
        else:
            items[key] = plain(v)
    for key in json.loads(plain(group.attrs.get("__none__", "[]"))):
        items[key] = None
    for key, v in group.items():
        items[key] = read_object(v, where) if isinstance(v, h5py.Group) else read_checked(v, where)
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
        raise ArchiveError(f"{where}: {group.name}: cannot rebuild {qual}: {one_line(e)}") from None


# --------------------------------------------------------------------------- helpers


def fsync_dir(path: Path) -> None:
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


def fsync_file(path: Path) -> None:
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())


def jsonable(v: Any) -> Any:
    v = plain(v)
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, float) and not np.isfinite(v):
        return None if np.isnan(v) else (1e308 if v > 0 else -1e308)
    return v
