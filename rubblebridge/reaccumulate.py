"""Re-accumulation after an impact (MODEL.md §10): the ``reaccumulate`` stage.

The SPH end state is handed over to an N-body code as spheres (:func:`handoff`):

* each fragment (connected intact particles, the analysis stage's fragments, found by
  :func:`rubblebridge.analysis.fragments.find_fragments`) becomes one sphere, and so does
  each *free* particle (fully damaged, in no fragment); eroded particles are left out and
  count as escaped;
* mass: the sum of its particles' masses; radius: volume-equivalent,
  r = (3 V / (4 pi))^(1/3) with V = sum m_i / rho_i (each particle's own density, i.e. the
  material density; or m / ``density`` when that option is set);
* position and velocity: its centre of mass and centre-of-mass velocity. A rigid
  fragment's spin is ignored (the spheres carry no spin), as are its shape and internal
  strength: it is a hard sphere from then on.

A ``reaccumulator`` backend integrates the spheres under self-gravity with hard-sphere
collisions for ``t_ff_multiple`` free-fall times of the target, t_ff = sqrt(R^3 / (G M))
(M: target mass; R: its volume-equivalent radius sqrt(5/3) r_g, as the analysis stage),
and returns a :class:`Reaccumulation`. The largest remnant after re-accumulation is the
most massive cluster of touching spheres (surfaces closer than the backend's contact gap;
with merging on, merged spheres count once); its mass over the target mass,
``reaccumulate.m_lr_fraction``, gives Q*_D proper. Bodies bound to it
(:func:`bound_to_largest`) give ``bound_mass_fraction`` (of the total mass, eroded
particles included, as the analysis stage). SI units throughout.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .constants import G_SI
from .errors import InputError
from .model import FLAG_ERODED, TARGET, Body, HandOff, Reaccumulation, Snapshot  # noqa: F401 (re-exported)

log = logging.getLogger("rubblebridge.reaccumulate")

SPIN_NOTE = "rigid fragments enter as non-spinning hard spheres (their spin and shape are ignored)"


# --------------------------------------------------------------------------- hand-off


def target_scale(initial: Body, G: float = G_SI) -> tuple[float, float, float]:
    """(target mass kg, volume-equivalent radius sqrt(5/3) r_g m, free-fall time
    sqrt(R^3 / (G M)) s) of the target particles (body_id 0) of the t = 0 body."""
    tgt = initial.body_id == TARGET
    m = initial.mass[tgt]
    M = float(m.sum())
    if M <= 0:
        raise InputError("reaccumulate: the initial body has no target particles (body_id 0)")
    x = initial.position[tgt]
    c = (m[:, None] * x).sum(0) / M
    rg = math.sqrt(float((m * np.sum((x - c) ** 2, axis=1)).sum()) / M)
    R = math.sqrt(5.0 / 3.0) * rg
    if not R > 0:
        raise InputError("reaccumulate: the target has zero extent")
    return M, R, math.sqrt(R**3 / (G * M))


def handoff(initial: Body, final: Snapshot, *, fragment_id: np.ndarray | None = None,
            link_length_factor: float | None = None, damage_threshold: float = 1.0, damage_proxy: str = "damage",
            density: float = 0.0, G: float = G_SI) -> HandOff:
    """Fragments and free particles of ``final`` as spheres (see the module docstring).

    fragment_id (N,): fragment per particle as the analysis stage labelled them (-1: in no
    fragment); when None they are found here as the analysis finds them (:class:`BodyLinker`;
    link_length_factor None: its default). density kg/m^3: 0 uses each particle's own density."""
    from .analysis.fragments import DEFAULT_LINK_FACTOR, BodyLinker, eligible_mask

    n = initial.n
    if final.position.shape[0] != n:
        raise InputError(f"reaccumulate: final snapshot has {final.position.shape[0]} particles, the initial "
                         f"body {n}")
    if density < 0 or not math.isfinite(density):
        raise InputError(f"reaccumulate.density = {density}: must be >= 0 (0: the particles' own density)")
    m = np.asarray(initial.mass, float)
    eroded = (final.eroded if final.eroded is not None else np.zeros(n, bool)) | (
        (initial.flags & FLAG_ERODED) != 0)
    if fragment_id is None:
        mask = eligible_mask(final.damage, eroded, n, damage_proxy=damage_proxy, damage_threshold=damage_threshold)
        f = DEFAULT_LINK_FACTOR if link_length_factor is None else link_length_factor
        linker = BodyLinker.for_body(initial.position, initial.spacing, (initial.flags & FLAG_ERODED) != 0,
                                     initial.body_id, link_length_factor=f)
        fid = linker.label(final.position, m, mask)
    else:
        fid = np.asarray(fragment_id, np.int64)
        if fid.shape != (n,):
            raise InputError(f"reaccumulate: fragment_id has shape {fid.shape}, must be ({n},)")
    fid = np.where(eroded, -2, fid)  # -2: eroded, left out
    k = int(fid.max()) + 1 if (fid >= 0).any() else 0
    free = np.flatnonzero(fid == -1)
    label = np.full(n, -1, np.int64)
    label[fid >= 0] = fid[fid >= 0]
    label[free] = k + np.arange(free.size)
    keep = label >= 0
    lab = label[keep]
    nb = k + free.size
    mk = m[keep]
    vol = mk / (density if density > 0 else np.asarray(initial.density, float)[keep])
    M = np.bincount(lab, weights=mk, minlength=nb)
    V = np.bincount(lab, weights=vol, minlength=nb)
    safe = np.where(M > 0, M, 1.0)
    x = np.stack([np.bincount(lab, weights=mk * final.position[keep, d], minlength=nb) / safe for d in range(3)], 1)
    v = np.stack([np.bincount(lab, weights=mk * final.velocity[keep, d], minlength=nb) / safe for d in range(3)], 1)
    npart = np.bincount(lab, minlength=nb)
    src = np.concatenate([np.arange(k), np.full(free.size, -1)])
    good = M > 0
    M_t, R_t, t_ff = target_scale(initial, G)
    return HandOff(M[good], (3.0 * V[good] / (4.0 * np.pi)) ** (1.0 / 3.0), x[good], v[good], npart[good], src[good],
                   M_t, float(m.sum()), float(m[eroded].sum()), R_t, t_ff, float(final.time), G)


# --------------------------------------------------------------------------- geometry helpers


def contacts(x: np.ndarray, r: np.ndarray, gap: float = 0.0) -> np.ndarray:
    """Pairs (K,2), i < j, of spheres whose surfaces are closer than ``gap`` m (or overlap).
    Broad sizes: spheres above 1.5 x the median radius (fragments) are searched one by one, the
    rest by one fixed-radius search (at 4 x median the 30 m hand-off took 0.55 s a call)."""
    from scipy.spatial import cKDTree

    x = np.ascontiguousarray(x, float)
    r = np.asarray(r, float)
    n = r.size
    if n < 2:
        return np.zeros((0, 2), np.int64)
    tree = cKDTree(x)
    big = r > 1.5 * float(np.median(r))   # every fragment above the free particles: its own query
    rs = float(r[~big].max()) if (~big).any() else 0.0
    out = []
    if (~big).sum() >= 2:
        p = tree.query_pairs(2.0 * rs + gap, output_type="ndarray")
        if p.size:
            p = p[~big[p[:, 0]] & ~big[p[:, 1]]]
            out.append(p)
    bi = np.flatnonzero(big)
    for i in bi:   # a large sphere against the small ones: within r_i + (largest small radius)
        js = np.asarray(tree.query_ball_point(x[i], r[i] + rs + gap), np.int64)
        js = js[~big[js]]
        out.append(np.stack([np.minimum(i, js), np.maximum(i, js)], 1))
    if bi.size >= 2:   # the large ones among themselves
        btree = cKDTree(x[bi])
        rb = float(r[bi].max())
        for i in bi:
            js = bi[np.asarray(btree.query_ball_point(x[i], r[i] + rb + gap), np.int64)]
            js = js[js > i]
            out.append(np.stack([np.full(js.size, i), js], 1))
    if not out:
        return np.zeros((0, 2), np.int64)
    p = np.concatenate(out).astype(np.int64)
    if len(out) > 1:   # each pair once (a 1-D key: np.unique over rows is far slower)
        key = np.unique(p[:, 0] * n + p[:, 1])
        p = np.stack([key // n, key % n], 1)
    d = np.linalg.norm(x[p[:, 0]] - x[p[:, 1]], axis=1)
    return p[d < r[p[:, 0]] + r[p[:, 1]] + gap]


def components(n: int, pairs: np.ndarray) -> np.ndarray:
    """Connected-component label (n,) of a pair list."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if n == 0:
        return np.zeros(0, np.int64)
    if len(pairs) == 0:
        return np.arange(n, dtype=np.int64)
    a = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(a, directed=False)[1].astype(np.int64)


def clusters_by_mass(m: np.ndarray, lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cluster id per body renumbered by cluster mass, 0 = heaviest; cluster masses sorted)."""
    k = int(lab.max()) + 1 if lab.size else 0
    cm = np.bincount(lab, weights=m, minlength=k)
    order = np.lexsort((np.arange(k), -cm))
    rank = np.empty(k, np.int64)
    rank[order] = np.arange(k)
    return rank[lab], cm[order]


def push_apart(x: np.ndarray, r: np.ndarray, m: np.ndarray, tol: float, max_iter: int = 2000
               ) -> tuple[np.ndarray, int, float, float]:
    """Remove overlaps (Jacobi sweeps, as :func:`rubblebridge.packing.push_apart`: each
    overlapping pair moves apart along its line of centres, split inversely to mass, pushes
    averaged by 1/sqrt(count)) with the broad-size pair search of :func:`contacts`.
    Velocities untouched. Returns (positions, sweeps, final max overlap m, initial max overlap m).
    The 30 m body's hand-off (8254 bodies, free particles up to 24 radii deep inside the
    remnant's sphere): 840 sweeps, 11 s (the pair search was 0.55 s a sweep before it searched
    the fragments one by one)."""
    x = np.array(x, float, copy=True)
    first = None
    worst = 0.0
    for it in range(max_iter + 1):
        p = contacts(x, r, 0.0)
        if p.size == 0:
            return x, it, 0.0, (0.0 if first is None else first)
        i, j = p[:, 0], p[:, 1]
        dx = x[i] - x[j]
        d = np.linalg.norm(dx, axis=1)
        ov = r[i] + r[j] - d
        worst = float(max(ov.max(), 0.0))
        first = worst if first is None else first
        if worst <= tol or it == max_iter:
            return x, it, worst, first
        sel = ov > 0.5 * tol
        i, j, dx, d, ov = i[sel], j[sel], dx[sel], d[sel], ov[sel]
        nrm = dx / np.maximum(d, 1e-12 * float(r.min()))[:, None]
        zero = d == 0  # coincident centres: any direction
        if zero.any():
            nrm[zero] = np.array([1.0, 0.0, 0.0])
        wi = m[j] / (m[i] + m[j])
        s = ov + 0.25 * tol
        disp = np.zeros_like(x)
        np.add.at(disp, i, nrm * (s * wi)[:, None])
        np.add.at(disp, j, -nrm * (s * (1.0 - wi))[:, None])
        cnt = np.bincount(np.concatenate([i, j]), minlength=x.shape[0])
        x += disp / np.maximum(cnt, 1)[:, None] ** 0.5
    return x, max_iter, worst, first if first is not None else 0.0


def bound_to_largest(x: np.ndarray, v: np.ndarray, m: np.ndarray, seed: np.ndarray, G: float = G_SI,
                     max_iter: int = 1000) -> np.ndarray:
    """Bodies bound to the largest remnant (MODEL.md §10, iterative): start from ``seed``
    (bool mask, the remnant); a body is bound when 0.5 |v - V|^2 < G M / |x - X| with M, X, V
    the mass, centre of mass and its velocity of the remnant plus the bodies bound so far;
    repeat until nothing changes. Returns the bool mask (seed included)."""
    bound = np.asarray(seed, bool).copy()
    if not bound.any():
        return bound
    for _ in range(max_iter):
        M = float(m[bound].sum())
        X = (m[bound, None] * x[bound]).sum(0) / M
        V = (m[bound, None] * v[bound]).sum(0) / M
        d = np.linalg.norm(x - X, axis=1)
        e = 0.5 * np.sum((v - V) ** 2, axis=1) - G * M / np.maximum(d, 1e-300)
        new = bound | (e < 0.0)
        if np.array_equal(new, bound):
            break
        bound = new
    return bound


# --------------------------------------------------------------------------- figures


def _figure(size=(6.0, 4.5)):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _csv(path: Path, cols: Mapping[str, Sequence], header: Sequence[str] = ()) -> Path:
    names = list(cols)
    arrs = [np.asarray(cols[k]) for k in names]
    with path.open("w") as fh:
        for h in header:
            fh.write(f"# {h}\n")
        fh.write(",".join(names) + "\n")
        for i in range(len(arrs[0]) if arrs else 0):
            fh.write(",".join(repr(float(a[i])) if a.dtype.kind == "f" else str(a[i]) for a in arrs) + "\n")
    return path


def write_figures(res: Reaccumulation, ho: HandOff, outdir: str | Path) -> list[Path]:
    """``reaccumulate_growth`` (largest cluster and largest body, fraction of the target mass, vs
    t / t_ff) and ``reaccumulate_sizes`` (N(>=m) of the hand-off bodies and of the final clusters),
    each as PNG + CSV."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    h = res.history
    t = np.asarray(h.get("t_s", []), float) / ho.t_ff_s
    fig = _figure()
    ax = fig.add_subplot()
    ax.plot(t, h.get("m_lr_fraction", []), "-", label="largest cluster of touching bodies")
    ax.plot(t, h.get("largest_body_fraction", []), "--", label="largest single body")
    ax.set_xlabel("t / t_ff")
    ax.set_ylabel("M / M_target")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=8)
    ax.set_title(f"re-accumulation: M_lr/M_target = {res.summary.get('m_lr_fraction', float('nan')):.3f}", fontsize=9)
    paths = [out / "reaccumulate_growth.png"]
    fig.savefig(paths[0], dpi=120)
    paths.append(_csv(out / "reaccumulate_growth.csv",
                      {"t_s": np.asarray(h.get("t_s", []), float), "t_over_t_ff": t,
                       "m_lr_fraction": np.asarray(h.get("m_lr_fraction", []), float),
                       "largest_body_fraction": np.asarray(h.get("largest_body_fraction", []), float),
                       "n_bodies": np.asarray(h.get("n_bodies", []), np.int64)},
                      [f"t_ff_s = {ho.t_ff_s!r}", f"target_mass_kg = {ho.target_mass_kg!r}"]))
    live = res.cluster_id >= 0
    cm = np.bincount(res.cluster_id[live], weights=res.mass_kg[live]) if live.any() else np.zeros(0)
    final = np.sort(np.concatenate([cm, res.mass_kg[~live]]))[::-1] / ho.target_mass_kg
    start = np.sort(ho.mass_kg)[::-1] / ho.target_mass_kg
    fig = _figure()
    ax = fig.add_subplot()
    ax.step(start, np.arange(1, start.size + 1), where="post", lw=3.0, alpha=0.5,
            label="hand-off (fragments, free particles)")
    ax.step(final, np.arange(1, final.size + 1), where="post", lw=1.2, label="after re-accumulation (clusters)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("m / M_target")
    ax.set_ylabel("N(>= m)")
    ax.legend(fontsize=8)
    paths.append(out / "reaccumulate_sizes.png")
    fig.savefig(paths[-1], dpi=120)
    n = max(start.size, final.size)
    pad = lambda a: np.concatenate([a, np.full(n - a.size, np.nan)])  # noqa: E731
    paths.append(_csv(out / "reaccumulate_sizes.csv",
                      {"rank": np.arange(1, n + 1), "handoff_mass_fraction": pad(start),
                       "final_mass_fraction": pad(final)},
                      ["mass fractions of the target mass, sorted; final: contact clusters and escaped bodies"]))
    return paths
