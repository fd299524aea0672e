"""Mesh files: reading (OBJ, PDS plate ``.tab``, ``nv nf`` text, PLY/STL through trimesh),
checking and repairing closed triangle meshes (MODEL.md §5).

:func:`read_mesh` returns a :class:`~rubblebridge.geometry.Shape` in metres (``units``
km or m); :func:`check_mesh` refuses or repairs what a body shape cannot be.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from .errors import InputError
from .geometry import Shape, mesh_volume_centroid

log = logging.getLogger("rubblebridge.shapes")

UNITS = {"m": 1.0, "km": 1000.0}


def _read_obj_like(text: str, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """OBJ / PDS plate text: ``v x y z`` and ``f i j k`` rows (any leading white space)."""
    verts, faces = [], []
    for ln, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s[0] == "#":
            continue
        tok = s.split()
        if tok[0] == "v":
            try:
                verts.append([float(t) for t in tok[1:4]])
            except ValueError:
                raise InputError(f"{path}: line {ln}: cannot read vertex {s!r}") from None
            if len(tok) < 4:
                raise InputError(f"{path}: line {ln}: vertex needs 3 coordinates: {s!r}")
        elif tok[0] == "f":
            try:
                idx = [int(t.split("/")[0]) for t in tok[1:]]
            except ValueError:
                raise InputError(f"{path}: line {ln}: cannot read face {s!r}") from None
            if len(idx) < 3:
                raise InputError(f"{path}: line {ln}: face needs at least 3 vertices: {s!r}")
            nv = len(verts)
            idx = [i + nv + 1 if i < 0 else i for i in idx]  # negative = relative (1-based after shift)
            for k in range(1, len(idx) - 1):  # fan triangulation of polygons
                faces.append([idx[0], idx[k], idx[k + 1]])
    return np.array(verts, float).reshape(-1, 3), np.array(faces, np.int64).reshape(-1, 3)


def _read_nvnf(text: str, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Text with a first line ``nv nf`` then nv vertex rows and nf face rows."""
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    try:
        nv, nf = (int(t) for t in lines[0].split()[:2])
        v = np.array([[float(t) for t in ln.split()[:3]] for ln in lines[1:1 + nv]])
        f = np.array([[int(float(t)) for t in ln.split()[:3]] for ln in lines[1 + nv:1 + nv + nf]], np.int64)
    except (ValueError, IndexError) as e:
        raise InputError(f"{path}: not a valid 'nv nf' shape file: {e}") from None
    if v.shape != (nv, 3) or f.shape != (nf, 3):
        raise InputError(f"{path}: header says {nv} vertices / {nf} faces but the file holds "
                         f"{len(v)} / {len(f)}")
    return v, f


def _fix_index_base(faces: np.ndarray, nv: int, path: Path, one_based_default: bool) -> np.ndarray:
    if faces.size == 0:
        return faces
    lo, hi = int(faces.min()), int(faces.max())
    if hi >= nv + 1 or lo < 0:
        raise InputError(f"{path}: face index range [{lo}, {hi}] does not fit {nv} vertices")
    if hi == nv:            # must be 1-based
        if lo == 0:
            raise InputError(f"{path}: face indices run from 0 to {nv} for {nv} vertices (mixed 0/1-based)")
        return faces - 1
    if lo == 0:             # must be 0-based
        if one_based_default:
            log.warning("%s: face indices start at 0; reading them as 0-based", path)
        return faces
    if one_based_default:
        return faces - 1
    log.warning("%s: ambiguous face index base (range %d..%d for %d vertices); assuming 1-based", path, lo, hi, nv)
    return faces - 1


def _sniff_nvnf(text: str) -> bool:
    for line in text.splitlines():
        s = line.split()
        if not s or s[0].startswith("#"):
            continue
        return len(s) == 2 and all(t.isdigit() for t in s)
    return False


MAX_HOLE_EDGES = 12  #: holes with at most this many boundary edges are filled by repair


def _boundary_loops(faces: np.ndarray) -> list[list[int]] | None:
    """Boundary loops as vertex lists following the boundary half-edges; None if non-manifold."""
    he = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(he, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    if np.any(counts > 2):
        return None
    open_he = he[counts[inv.ravel()] == 1]
    nxt: dict[int, int] = {}
    for a, b in open_he:
        if a in nxt:
            return None  # boundary vertex visited twice: not a simple loop
        nxt[int(a)] = int(b)
    loops, seen = [], set()
    for start in list(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt.get(v, -1)
            if v == -1:
                return None
        loops.append(loop)
    return loops


def _orient_faces(faces: np.ndarray) -> np.ndarray | None:
    """Flip faces to a consistent winding by breadth-first propagation; None if non-orientable."""
    from collections import deque
    faces = faces.copy()
    edge_faces: dict[tuple[int, int], list[int]] = {}
    for f, tri in enumerate(faces):
        for k in range(3):
            a, b = int(tri[k]), int(tri[(k + 1) % 3])
            edge_faces.setdefault((min(a, b), max(a, b)), []).append(f)
    done = np.zeros(len(faces), bool)
    for seed in range(len(faces)):
        if done[seed]:
            continue
        done[seed] = True
        queue = deque([seed])
        while queue:
            f = queue.popleft()
            tri = faces[f]
            for k in range(3):
                a, b = int(tri[k]), int(tri[(k + 1) % 3])
                for g in edge_faces[(min(a, b), max(a, b))]:
                    if g == f:
                        continue
                    t2 = faces[g]
                    same = any(int(t2[m]) == a and int(t2[(m + 1) % 3]) == b for m in range(3))
                    if not done[g]:
                        if same:
                            faces[g] = t2[::-1]
                        done[g] = True
                        queue.append(g)
                    elif same:
                        return None
    return faces


def check_mesh(vertices: np.ndarray, faces: np.ndarray, where: str, repair: bool = True
               ) -> tuple[np.ndarray, np.ndarray]:
    """Validate a triangle mesh: non-empty, watertight, consistently outward.

    Drops unreferenced vertices. With ``repair``, a mesh that is not watertight or
    not consistently wound is repaired with a warning where that is safe: merge
    duplicate vertices, drop degenerate and duplicate faces, fill holes of at most
    ``MAX_HOLE_EDGES`` edges (fan around the hole's centroid), make the winding
    consistent. Otherwise raises InputError naming the problem.
    """
    import trimesh
    if len(vertices) == 0 or len(faces) == 0:
        raise InputError(f"{where}: empty mesh ({len(vertices)} vertices, {len(faces)} faces); "
                         "is this a triangle mesh file in OBJ/PLY/STL, PDS .tab or 'nv nf' format?")
    if not np.all(np.isfinite(vertices)):
        raise InputError(f"{where}: vertex coordinates contain NaN or inf")
    used = np.unique(faces)
    if len(used) < len(vertices):
        remap = np.full(len(vertices), -1, np.int64)
        remap[used] = np.arange(len(used))
        log.info("%s: dropped %d unreferenced vertices", where, len(vertices) - len(used))
        vertices, faces = vertices[used], remap[faces]
    tm = trimesh.Trimesh(vertices, faces, process=False)
    if not tm.is_watertight or not tm.is_winding_consistent:
        n_open = _open_edges(tm)
        if not repair:
            raise InputError(f"{where}: mesh is not watertight or not consistently wound ({n_open} open or "
                             f"non-manifold edges of {len(faces)} faces); a closed surface is required")
        tm = trimesh.Trimesh(vertices, faces, process=True)   # merges duplicate vertices
        tm.update_faces(tm.nondegenerate_faces())
        tm.update_faces(tm.unique_faces())
        v, f = np.asarray(tm.vertices, float), np.asarray(tm.faces, np.int64)
        loops = _boundary_loops(f)
        if loops is None or any(len(lp) > MAX_HOLE_EDGES for lp in loops):
            big = "non-manifold edges" if loops is None else \
                f"holes with up to {max(len(lp) for lp in loops)} boundary edges"
            raise InputError(f"{where}: mesh is not watertight ({n_open} open or non-manifold edges of "
                             f"{len(faces)} faces; {big}) and cannot be repaired safely (holes of at most "
                             f"{MAX_HOLE_EDGES} edges are filled); a closed surface is required")
        new_v, new_f = [v], [f]
        nv = len(v)
        for lp in loops:
            c = v[lp].mean(0)
            new_v.append(c[None])
            new_f.append(np.array([[lp[(k + 1) % len(lp)], lp[k], nv] for k in range(len(lp))], np.int64))
            nv += 1
        v, f = np.concatenate(new_v), np.concatenate(new_f)
        f = _orient_faces(f)
        tm = trimesh.Trimesh(v, f, process=False) if f is not None else None
        if tm is None or not tm.is_watertight or not tm.is_winding_consistent:
            raise InputError(f"{where}: mesh is not watertight ({n_open} open or non-manifold edges of "
                             f"{len(faces)} faces) and could not be repaired; a closed surface is required")
        log.warning("%s: mesh was not watertight or not consistently wound (%d open/non-manifold edges); "
                    "repaired: merged vertices, filled %d holes, fixed the winding (%d -> %d faces)",
                    where, n_open, len(loops), len(faces), len(f))
        vertices, faces = v, f
    vol, _ = mesh_volume_centroid(vertices, faces)
    if vol < 0:
        log.info("%s: faces point inward; flipped", where)
        faces = faces[:, ::-1].copy()
    elif vol == 0:
        raise InputError(f"{where}: mesh encloses zero volume")
    return np.ascontiguousarray(vertices), np.ascontiguousarray(faces)


def _open_edges(tm) -> int:
    e = np.sort(tm.edges, axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts != 2).sum())


def read_mesh(path, units: str = "km", repair: bool = True) -> Shape:
    """Read a closed triangle mesh; return a :class:`Shape` in metres (not centred).

    Formats by extension: .obj, .tab (PDS plate, see the .lbl), .txt/.dat ('nv nf'
    header; OBJ-like v/f rows also accepted), .ply/.stl/.off (trimesh).
    """
    path = Path(path)
    if units not in UNITS:
        raise InputError(f"shape.units = {units!r}: must be one of {list(UNITS)}")
    if not path.is_file():
        raise InputError(f"shape.path = {str(path)!r}: file not found")
    ext = path.suffix.lower()
    if ext in (".obj", ".tab", ".txt", ".dat", ".plt"):
        text = path.read_text(errors="replace")
        if _sniff_nvnf(text):
            v, f = _read_nvnf(text, path)
            f = _fix_index_base(f, len(v), path, one_based_default=False)
        else:
            v, f = _read_obj_like(text, path)
            f = _fix_index_base(f, len(v), path, one_based_default=True)
    elif ext in (".ply", ".stl", ".off", ".glb", ".gltf"):
        import trimesh
        try:
            tm = trimesh.load(str(path), force="mesh", process=True)
        except Exception as e:  # trimesh raises many types
            raise InputError(f"{path}: trimesh cannot read it: {e}") from None
        v, f = np.asarray(tm.vertices, float), np.asarray(tm.faces, np.int64)
    else:
        raise InputError(f"shape.path = {str(path)!r}: unknown mesh format {ext!r}; "
                         "use .obj, .tab, .txt (nv nf), .ply or .stl")
    v, f = check_mesh(v, f, str(path), repair=repair)
    v = v * UNITS[units]
    return Shape.from_mesh(v, f, name=path.stem, provenance=f"{path.name} ({units})")
