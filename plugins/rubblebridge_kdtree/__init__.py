"""``kdtree`` gravity: balanced k-D tree with monopole + quadrupole cells (MODEL.md §9).

Algorithm (numba, parallel over leaves, ``cache=True``, no jitclass):

* **Build.** Median split (quickselect) of each cell along its longest side
  (``split="longest"``) or along axis = level mod 3 (``split="cycle"``), down to
  a common depth where every leaf holds <= ``n_emax`` particles (between
  n_emax/2 and n_emax). Particles are sorted into tree order; leaves are
  index ranges.
* **Cells.** Mass, centre of mass x_cm, traceless quadrupole
  Q_ab = sum m (3 y_a y_b - |y|^2 delta_ab), cell centre x_cell (centre of the
  tight bounding box), rcell = max|x_i - x_cell| and bmax = max|x_i - x_cm|
  (both exact, over the members), aspect ratio = longest / shortest
  non-degenerate side of the box (a zero-thickness side, as in a flat sheet,
  does not count as elongated).
* **Opening criterion.** The published opening radius is
  R_theta = (2/sqrt 3) bmax + rcell. ``theta`` divides its centre-of-mass
  (size) term, in the form of Barnes' (1994) offset criterion l/theta + delta::

      R_open(B) = (2 / sqrt(3)) * bmax(B) / theta + rcell(B)      (= R_theta at theta = 1)

  A cell B that does not contain the target X (centre x_cell(X), radius
  rcell(X)) is accepted as a particle-cell (PC) interaction for X when
  aspect(B) <= c_max and  |x_cm(B) - x_cell(X)| - rcell(X) > R_open(B),
  i.e. when *every* particle of X is farther than R_open(B) from x_cm(B); else
  B is opened, and an opened leaf joins the particle-particle (PP) list.
  R_open falls monotonically as theta grows, so a smaller theta is always at
  least as accurate (it opens every cell the larger one opens).
* **Walk, in two phases.** Phase 1 walks from the root once per group node X
  (the node 2 levels above the leaves, 4 leaves): cells accepted for X are
  accepted for each of its leaves; a failing cell larger than X is opened; a
  failing cell of X's size or smaller, and X itself, go to the group's
  frontier. Phase 2 continues from the frontier for each leaf A alone, with
  X = A in the test. A cell accepted for the group satisfies the particle-level
  statement above for A too, so the accuracy is that of the per-leaf walk or
  better (measured on the clumpy set at N = 1e6: 3 % more PC cells, the walk
  2x cheaper). Cells larger than the group are decided by the group test only.
  Stored lists (:func:`make_lists`, for tree reuse) come from one walk that writes
  them into per-thread buffers sized from the last lists' length per leaf; only the
  leaves that did not fit are walked again (measured at 1e5: 32-35 ms, against
  51-65 ms for a counting walk followed by a filling one; the same lists).
* **Evaluation.** Per leaf (numba ``prange``, groups of 4 leaves interleaved over
  the threads): PP sums within the leaf in double precision; PP sums with
  other leaves and PC sums in single precision on coordinates relative to the
  leaf, added in double (measured: same errors as all-double down to
  theta = 0.3, p99 8e-5 on the clumpy set at N = 1e5).
  Positions are scaled internally to the unit box and masses to the total.
* **Softening.** Plummer: F_ij = G m_i m_j x_ij / (|x_ij|^2 + zeta)^(3/2),
  Phi_i = -G sum_{j != i} m_j / sqrt(|x_ij|^2 + zeta), zeta = ``softening``
  (m^2); PC terms use the same softened distance. Coincident points with
  zeta = 0 exert no force on each other (no NaN).
* **Tree reuse** (:meth:`KDTreeGravity.evaluate`): the tree (membership) and
  the lists of the last build are kept; a later call reuses them, with cell
  moments recomputed from the new positions, while (a) the particle count is
  unchanged, (b) the build has served fewer than ``n_steps`` evaluations
  (the building call included), and (c) at most ``n_direct`` particles are
  farther than ``r_save`` x (their leaf's size = longest side of the leaf's
  bounding box at build time) from that box. Otherwise it rebuilds. Those few
  *escapees* (fast ejecta, projectile fragments) are taken out of the tree
  (mass 0 in the moments and the sums) and summed directly, in double
  precision: their pull on every target and, for an escapee that is a target,
  its whole field (the plain sum over all particles). So every particle in the
  tree keeps the geometry that its lists were built for, and the accuracy is
  that of the tree before the escapees left (measured in a 1e5-particle impact
  at 5 km/s, 150 steps: 12 of the 13 rebuilds were for 1-26 escapees).
  ``n_direct`` = 0 rebuilds on the first escapee. ``last_reused``, ``n_builds``,
  ``n_reuses``, ``last_excursion`` (the largest, escapees included) and
  ``last_direct`` (escapees) report what happened; the result then equals
  :func:`evaluate_lists` over the kept lists with the escapees' masses set to 0,
  plus the direct terms (:func:`_sums.add_direct`).
* **Targets** (:meth:`KDTreeGravity.compute_on`, ``evaluate(..., targets=)``): the
  tree is built over all particles, but only the leaves that hold a target are
  walked (their groups' phase 1 included), and in them only the targets are summed
  (a hot set of 4.8e3 particles of a 1e5 impact sits in 607 leaves holding 7.4e3).
  A leaf's lists and a particle's sums do not depend on which others are evaluated,
  so every target gets the same bits
  as in the full evaluation: a field split over MPI ranks (each rank its own atoms,
  the same tree on every rank) does not depend on the number of ranks. Stored lists
  cover the leaves evaluated so far since the build; a call that needs more leaves
  walks the union (same lists for the old leaves).

Defaults as MODEL.md §9 except ``n_emax`` = 16 (MODEL: 8; published optimum
4-16): measured 1.4x faster at equal or lower error on uniform and clumpy sets.

Units SI: positions m, masses kg, accelerations m s^-2, potentials J/kg.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

import rubblebridge
from rubblebridge.backends import GravityBackend, GravityOptions, check_particles, check_targets
from rubblebridge.options import opt
from rubblebridge.threads import numba_threads_at_most

log = logging.getLogger("rubblebridge.kdtree")


@dataclass(frozen=True)
class KDTreeOptions(GravityOptions):
    """Options of the k-D tree (plus G, softening, t_ramp of every gravity backend)."""

    theta: float = opt(0.6, gt=0.0, le=2.0, doc="opening parameter: R_open = (2/sqrt3) bmax/theta + rcell; "
                       "smaller is more accurate", unit="1")
    n_emax: int = opt(16, ge=1, doc="max particles per leaf (published optimum 4-16; leaves hold "
                      "n_emax/2..n_emax)")
    c_max: float = opt(10.0, ge=1.0, doc="cells with aspect ratio (longest/shortest side) above this are opened",
                       unit="1")
    r_save: float = opt(0.4, ge=0.0, doc="tree reuse while every particle (but n_direct) stays within r_save x "
                        "leaf size of its leaf's box", unit="1")
    n_steps: int = opt(20, ge=1, doc="a build serves at most this many evaluate() calls")
    n_direct: int = opt(16, ge=0, doc="tree reuse while at most this many particles left their leaf "
                        "(beyond r_save); they are summed directly meanwhile (0: rebuild)")
    split: Literal["longest", "cycle"] = opt("longest", choices=("longest", "cycle"),
                                             doc="split axis: longest side, or level mod 3 (published)")
    quadrupole: bool = opt(True, doc="quadrupole terms of the cells (else monopole only)")
    reuse: bool = opt(True, doc="allow evaluate() to reuse the tree between steps")


@dataclass(frozen=True)
class Tree:
    """A built tree over N particles (tree order ``idx``) with its cell data.

    Geometry is stored in scaled coordinates x' = (x - origin) / scale (m / m),
    which keeps the single-precision reciprocal-root estimate in range.
    lo, hi: (nnodes,) member index ranges in tree order; box: (nnodes, 6) tight
    boxes at build time; node: (nnodes, 10) mass (kg), centre of mass, traceless
    quadrupole (kg); ropen: (nnodes,) opening radius R_open."""

    n: int
    depth: int
    origin: np.ndarray
    scale: float
    idx: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    box: np.ndarray
    node: np.ndarray
    ctr: np.ndarray
    rcell: np.ndarray
    bmax: np.ndarray
    aspect: np.ndarray
    ropen: np.ndarray
    openflag: np.ndarray
    wk: np.ndarray

    def scaled(self, x: np.ndarray) -> np.ndarray:
        return (x - self.origin) * (1.0 / self.scale)

    @functools.cached_property
    def slot(self) -> np.ndarray:
        """Tree slot of each particle (N,): the inverse of ``idx``."""
        inv = np.empty(self.n, dtype=np.int64)
        inv[self.idx] = np.arange(self.n)
        return inv


@dataclass(frozen=True)
class Lists:
    """Per-leaf interaction lists in CSR form: leaf q's PP leaves are
    ``pp[pp_ptr[q]:pp_ptr[q+1]]`` and its PC cells ``pc[pc_ptr[q]:pc_ptr[q+1]]`` (node ids)."""

    pp_ptr: np.ndarray
    pp: np.ndarray
    pc_ptr: np.ndarray
    pc: np.ndarray

    @property
    def n_pp_leaves(self) -> int:
        return int(self.pp.shape[0])

    @property
    def n_pc(self) -> int:
        return int(self.pc.shape[0])


def _nthreads() -> int:
    import numba

    return int(numba.get_num_threads())


#: particles per thread below which the backend's calls use fewer threads
MIN_PARTICLES_PER_THREAD = 10_000


@contextlib.contextmanager
def _thread_budget(n: int):
    """numba threads for a call on n particles: at most one per
    MIN_PARTICLES_PER_THREAD. Small sets gain nothing from threads, and with
    numba's OpenMP layer an oversubscribed machine (several runs at once) makes
    every parallel launch spin: measured 30x slower for a 250-pebble
    aggregation beside another run on 2 cores."""
    import numba  # noqa: F401 - loaded, so the limit applies to the first call too

    with numba_threads_at_most(n // MIN_PARTICLES_PER_THREAD):
        yield


def tree_depth(n: int, n_emax: int) -> int:
    """Smallest depth at which ceil(n / 2**depth) <= n_emax."""
    d = 0
    while -(-n // (1 << d)) > n_emax:
        d += 1
    return d


def build_tree(x: np.ndarray, m: np.ndarray, options: KDTreeOptions) -> tuple[Tree, np.ndarray, np.ndarray]:
    """Build the tree over positions x (N, 3) m and masses m (N,) kg.
    Returns (tree, P, ms): P (3, N) scaled positions and ms (N,) masses in tree order."""
    from . import _tree

    n = x.shape[0]
    lo_x = x.min(axis=0)
    hi_x = x.max(axis=0)
    origin = 0.5 * (lo_x + hi_x)
    scale = float(np.max(hi_x - lo_x))
    if not scale > 0.0:
        scale = 1.0
    xs = (x - origin) * (1.0 / scale)
    depth = tree_depth(n, options.n_emax)
    P, idx, lo, hi, box = _tree.build(xs, depth, options.split == "cycle")
    ms = m[idx]
    node, ctr, rcell, bmax, aspect = _tree.moments(P, ms, lo, hi, box, depth, True)
    ropen = (2.0 / math.sqrt(3.0)) * bmax / options.theta + rcell
    openflag = aspect > options.c_max
    wk = np.empty((node.shape[0], 4))
    wk[:, :3] = node[:, 1:4]
    wk[:, 3] = np.where(openflag, np.inf, ropen)
    wk[hi == lo, 3] = -1.0
    tree = Tree(n, depth, origin, scale, idx, lo, hi, box, node, ctr, rcell, bmax, aspect, ropen, openflag, wk)
    return tree, P, ms


def all_leaves(tree: Tree) -> np.ndarray:
    """Leaf mask (2**depth,) uint8 selecting every leaf."""
    return np.ones(1 << tree.depth, dtype=np.uint8)


def target_masks(tree: Tree, targets: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(leaf mask (2**depth,), particle mask (N,) by tree slot), uint8, of the particles
    ``targets`` (original indices; None: all) and the leaves holding them."""
    if targets is None:
        return all_leaves(tree), np.ones(tree.n, dtype=np.uint8)
    slots = tree.slot[targets]
    first = (1 << tree.depth) - 1
    leaf = np.searchsorted(tree.lo[first:], slots, side="right") - 1
    mask = np.zeros(1 << tree.depth, dtype=np.uint8)
    mask[leaf] = 1
    pm = np.zeros(tree.n, dtype=np.uint8)
    pm[slots] = 1
    return mask, pm


#: list entries per leaf assumed by :func:`make_lists` before any lists are known (PP leaves,
#: PC cells): at the defaults 93 and 560 per leaf were measured in a 1e5-particle ball
LIST_GUESS = (128, 768)


def make_lists(tree: Tree, leafmask: np.ndarray | None = None,
               per_leaf: tuple[float, float] | None = None) -> Lists:
    """Interaction lists of the leaves of ``tree`` selected by ``leafmask`` (default: every
    leaf; the others get empty lists). One walk stores them in per-thread buffers sized for
    ``per_leaf`` (PP leaves, PC cells) entries per leaf (default :data:`LIST_GUESS`; 1.25x
    and a margin are added), the leaves beyond that are walked again: the guess changes the
    cost, never the lists (measured at 1e5: 60 ms with a counting walk first, ~35 ms in one)."""
    from . import _interact

    t = tree
    mask = all_leaves(t) if leafmask is None else leafmask
    nth = _nthreads()
    gpp, gpc = LIST_GUESS if per_leaf is None else per_leaf
    nl = int(np.count_nonzero(mask))
    cap = [int(1.25 * g * nl / nth) + 4 * int(g) + 64 for g in (gpp, gpc)]
    *arrays, _ = _interact.make_lists(t.lo, t.hi, t.wk, t.ctr, t.rcell, t.depth, nth, mask, *cap)
    return Lists(*arrays)


def _mass_scale(m: np.ndarray) -> float:
    """Total mass (kg), the unit of the internal sums (keeps single precision in range)."""
    s = float(np.sum(m))
    return s if s > 0.0 else 1.0


def _finish(acc, pot, scale, mscale, options):
    acc *= options.G * mscale / scale**2
    pot *= options.G * mscale / scale
    return acc, pot


def evaluate_lists(tree: Tree, lists: Lists, x: np.ndarray, m: np.ndarray,
                   options: KDTreeOptions, leafmask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Fresh evaluation over given lists: the tree's membership and lists, cell
    moments recomputed from positions x (N, 3) m and masses m (N,) kg.
    Returns accelerations (N, 3) m s^-2 and potentials (N,) J/kg (0 outside
    ``leafmask``, default every leaf)."""
    from . import _sums, _tree

    mscale = _mass_scale(m)
    P, ms = _tree.gather(tree.scaled(x), m / mscale, tree.idx)
    node = _tree.moments(P, ms, tree.lo, tree.hi, tree.box, tree.depth, False)[0]
    mask = all_leaves(tree) if leafmask is None else leafmask
    acc, pot = _sums.eval_lists(P, ms, tree.idx, tree.lo, tree.hi, node, tree.depth,
                                options.softening / tree.scale**2, options.quadrupole,
                                lists.pp_ptr, lists.pp, lists.pc_ptr, lists.pc, _nthreads(), mask,
                                np.ones(tree.n, dtype=np.uint8))
    return _finish(acc, pot, tree.scale, mscale, options)


class KDTreeGravity(GravityBackend):
    """k-D tree self-gravity: ``compute(x, m) -> (acc, pot)``, ``evaluate(x, m, t)``
    with tree reuse and ramp. See the module docstring for the algorithm."""

    name = "kdtree"
    requires = ("numba",)
    default_priority = 10
    Options = KDTreeOptions

    def __init__(self, options=None, **kwargs):
        super().__init__(options, **kwargs)
        self.reset()

    def reset(self) -> None:
        """Forget the kept tree; the next :meth:`evaluate` rebuilds."""
        self.tree: Tree | None = None
        self.lists: Lists | None = None
        self.listed: np.ndarray | None = None   # leaf mask of the stored lists
        self._per_leaf: tuple[float, float] | None = None   # list entries per leaf, last lists made
        self._served = 0
        self.last_reused = False
        self.last_excursion = math.nan
        self.last_direct = 0
        self.n_builds = 0
        self.n_reuses = 0
        self.last_stats: dict[str, float] = {}

    # ------------------------------------------------------------------ fresh
    def compute(self, positions, masses):
        """Fresh build and fused evaluation (keeps no state).

        positions (N, 3) m, masses (N,) kg -> accelerations (N, 3) m s^-2,
        specific potentials (N,) J/kg (each particle's potential from all others)."""
        x, m = check_particles(positions, masses)
        with _thread_budget(x.shape[0]):
            return self._compute(x, m)

    def compute_on(self, positions, masses, targets):
        """Fresh field on the particles ``targets`` (k,) only: accelerations (k, 3) m s^-2
        and potentials (k,) J/kg, bit-identical to the rows of :meth:`compute`. Only the
        leaves holding targets are walked and evaluated (the tree is built over all)."""
        x, m = check_particles(positions, masses)
        tg = check_targets(targets, x.shape[0])
        with _thread_budget(x.shape[0]):
            acc, pot = self._compute(x, m, tg)
        return acc[tg], pot[tg]

    def _compute(self, x, m, targets=None):
        from . import _sums

        n = x.shape[0]
        if n == 0:
            return np.zeros((0, 3)), np.zeros(0)
        o = self.options
        mscale = _mass_scale(m)
        t, P, ms = build_tree(x, m / mscale, o)
        mask, pm = target_masks(t, targets)
        acc, pot, npp, npc = _sums.fused(P, ms, t.idx, t.lo, t.hi, t.node, t.wk, t.ctr, t.rcell, t.depth,
                                         o.softening / t.scale**2, o.quadrupole, _nthreads(), mask, pm)
        self.last_stats = self._stats(t, npp, npc, mask)
        return _finish(acc, pot, t.scale, mscale, o)

    @staticmethod
    def _stats(t: Tree, npp: np.ndarray, npc: np.ndarray, mask: np.ndarray) -> dict[str, float]:
        first = (1 << t.depth) - 1
        sel = mask.astype(bool)
        counts = (t.hi - t.lo)[first:][sel]
        npp, npc = npp[sel], npc[sel]
        n = max(int(counts.sum()), 1)
        # PP pairs per particle (sources over all PP leaves, own leaf included)
        sizes = counts.astype(np.float64)
        return {"n_leaves": float(1 << t.depth), "depth": float(t.depth), "n_leaves_evaluated": float(sel.sum()),
                "pc_per_particle": float(np.sum(npc * counts)) / n,
                "pp_leaves_per_leaf": float(np.mean(npp)),
                "mean_leaf_size": float(np.mean(sizes))}

    # --------------------------------------------------------------- per step
    def evaluate(self, positions, masses, t=None, targets=None):
        """Per-step evaluation with tree reuse (see module docstring) and the
        ramp factor min(1, t / t_ramp). Sets ``last_reused``. With ``targets``
        (k,) the rows of those particles only, bit-identical to the full call's
        (the reuse decision depends on all positions, not on the targets)."""
        x, m = check_particles(positions, masses)
        tg = None if targets is None else check_targets(targets, x.shape[0])
        with _thread_budget(x.shape[0]):
            acc, pot = self._evaluate(x, m, t, tg)
        return (acc, pot) if tg is None else (acc[tg], pot[tg])

    def _lists_for(self, tr: Tree, mask: np.ndarray) -> Lists:
        """Stored lists covering the leaves of ``mask`` (walks the union with the leaves listed so far)."""
        if self.lists is not None and self.listed is not None and not np.any(mask & ~self.listed):
            return self.lists
        union = mask if self.listed is None else (mask | self.listed)
        self.lists, self.listed = self._make_lists(tr, union), union
        return self.lists

    def _make_lists(self, tr: Tree, mask: np.ndarray) -> Lists:
        """:func:`make_lists` with its buffers sized by the last lists' entries per leaf."""
        L = make_lists(tr, mask, self._per_leaf)
        nl = max(int(np.count_nonzero(mask)), 1)
        self._per_leaf = (L.n_pp_leaves / nl, L.n_pc / nl)
        return L

    def _evaluate(self, x, m, t, targets=None):
        o = self.options
        n = x.shape[0]
        if n == 0:
            return np.zeros((0, 3)), np.zeros(0)
        reused = False
        mscale = _mass_scale(m)
        m = m / mscale
        if (o.reuse and self.tree is not None and self.tree.n == n and self._served < o.n_steps):
            from . import _sums, _tree

            tr = self.tree
            P, ms = _tree.gather(tr.scaled(x), m, tr.idx)
            exc = _tree.excursions(P, tr.lo, tr.hi, tr.box, tr.depth)
            esc = np.flatnonzero(exc > o.r_save)
            self.last_excursion = float(exc.max())
            if len(esc) <= o.n_direct:
                mt = ms
                if len(esc):
                    mt = ms.copy()
                    mt[esc] = 0.0
                node = _tree.moments(P, mt, tr.lo, tr.hi, tr.box, tr.depth, False)[0]
                mask, pm = target_masks(tr, targets)
                L = self._lists_for(tr, mask)
                zeta = o.softening / tr.scale**2
                acc, pot = _sums.eval_lists(P, mt, tr.idx, tr.lo, tr.hi, node, tr.depth, zeta, o.quadrupole,
                                            L.pp_ptr, L.pp, L.pc_ptr, L.pc, _nthreads(), mask, pm)
                if len(esc):
                    _sums.add_direct(P, ms, tr.idx, tr.lo, tr.hi, tr.depth, mask, esc, zeta, acc, pot, pm)
                acc, pot = _finish(acc, pot, tr.scale, mscale, o)
                self.last_direct = len(esc)
                reused = True
                self._served += 1
                self.n_reuses += 1
        if not reused:
            from . import _sums

            tr, P, ms = build_tree(x, m, o)
            mask, pm = target_masks(tr, targets)
            L = self._make_lists(tr, mask)
            acc, pot = _sums.eval_lists(P, ms, tr.idx, tr.lo, tr.hi, tr.node, tr.depth,
                                        o.softening / tr.scale**2, o.quadrupole,
                                        L.pp_ptr, L.pp, L.pc_ptr, L.pc, _nthreads(), mask, pm)
            acc, pot = _finish(acc, pot, tr.scale, mscale, o)
            self.tree, self.lists, self.listed = (tr, L, mask) if o.reuse else (None, None, None)
            self._served = 1
            self.n_builds += 1
            self.last_excursion = 0.0
            self.last_direct = 0
        self.last_reused = reused
        f = self.ramp(t)
        if f != 1.0:
            acc *= f
            pot *= f
        return acc, pot

    # ------------------------------------------------------------- diagnostics
    def potential_energy(self, positions, masses) -> float:
        """Total gravitational potential energy W = (1/2) sum_i m_i Phi_i (J)."""
        x, m = check_particles(positions, masses)
        _, pot = self.compute(x, m)
        return 0.5 * float(np.dot(m, pot))


@rubblebridge.hookimpl
def rubblebridge_add_backends(register):
    register.add_gravity(KDTreeGravity)
