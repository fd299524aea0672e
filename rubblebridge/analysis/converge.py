"""Run an impact to convergence (MODEL.md §10 "When to analyse").

With ``solver.stop_when_converged = true`` the host watches every snapshot and stops the
solver when the outcome has converged: over the last ``converge_window`` sound-crossing
times of the target (R_equiv / C1) the damaged mass fraction of the target changed by
less than ``converge_tol`` (absolute), the largest remnant's mass fraction by less than
``converge_tol`` (relative), and the number of resolved fragments (>= 10 particles) not at
all. ``t_end`` and ``max_steps`` stay as caps; the impact summary says why the run stopped
(``stop_reason``: ``converged``, ``t_end``, ``max_steps``) and when the outcome converged.

Fragments are linked as in the analysis (``link_length_factor`` lattice spacings of the
initial body); damaged = D >= 1 or eroded. Every solver backend calls
:attr:`StageContext.should_stop` after each snapshot (rank 0 decides under MPI).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..model import FLAG_ERODED, ImpactSetup, Snapshot
from .fragments import DEFAULT_LINK_FACTOR, BodyLinker

#: smallest fragment (particles) counted in the fragment set
RESOLVED_PARTICLES = 10


@dataclass
class ConvergenceMonitor:
    """Callable ``(snapshot) -> stop reason or None``; keeps the history it decided on."""

    setup: ImpactSetup
    window_s: float
    tol: float = 0.01
    link_length_factor: float = DEFAULT_LINK_FACTOR
    history: list[tuple[float, float, float, int]] = field(default_factory=list)
    converged_at_s: float | None = None

    def __post_init__(self) -> None:
        b = self.setup.body
        self.target = np.asarray(b.body_id) == 0
        self.m = np.asarray(b.mass, float)
        self.m_target = float(self.m[self.target].sum())
        eroded0 = (np.asarray(b.flags) & FLAG_ERODED) != 0
        self.linker = BodyLinker.for_body(b.position, b.spacing, eroded0, b.body_id,
                                          link_length_factor=self.link_length_factor)

    @classmethod
    def for_setup(cls, setup: ImpactSetup, window_crossings: float, tol: float,
                  link_length_factor: float = DEFAULT_LINK_FACTOR) -> "ConvergenceMonitor":
        b = setup.body
        tgt = np.asarray(b.body_id) == 0
        vol = float(np.sum(np.asarray(b.mass)[tgt] / np.asarray(b.density)[tgt]))
        r_eq = (3.0 * vol / (4.0 * math.pi)) ** (1.0 / 3.0)
        c = max(mat.C1 for mat in setup.materials)
        return cls(setup, window_crossings * r_eq / c, tol, link_length_factor)

    def measure(self, snap: Snapshot) -> tuple[float, float, int]:
        """(damaged target mass fraction, M_lr / M_target, resolved fragments) of a snapshot."""
        dead = np.asarray(snap.damage) >= 1.0
        if snap.eroded is not None:
            dead |= np.asarray(snap.eroded, bool)
        damaged = float(self.m[self.target & dead].sum()) / self.m_target
        fid = self.linker.label(snap.position, self.m, ~dead)
        ok = fid >= 0
        if not ok.any():
            return damaged, 0.0, 0
        fmass = np.bincount(fid[ok], weights=self.m[ok])
        count = np.bincount(fid[ok])
        return damaged, float(fmass[0]) / self.m_target, int(np.sum(count >= RESOLVED_PARTICLES))

    def __call__(self, snap: Snapshot | None) -> str | None:
        if snap is None:
            return None
        t = float(snap.time)
        # a resumed solver may emit again the snapshot it resumes from: it replaces the old entry
        while self.history and self.history[-1][0] >= t * (1 - 1e-12):
            self.history.pop()
        d, mlr, nf = self.measure(snap)
        self.history.append((t, d, mlr, nf))
        if t < self.window_s:
            return None
        old = [h for h in self.history if h[0] <= t - self.window_s * (1 - 1e-9)]
        if not old:
            return None
        t0, d0, m0, n0 = old[-1]
        window = [h for h in self.history if h[0] >= t0]
        steady = all(abs(h[1] - d0) < self.tol and abs(h[2] - m0) <= self.tol * max(m0, 1e-12) and h[3] == n0
                     for h in window)
        if steady:
            self.converged_at_s = t0
            return "converged"
        return None

    def summary(self) -> dict:
        out = {"converge_window_s": self.window_s, "converge_tol": self.tol,
               "n_convergence_checks": len(self.history)}
        if self.converged_at_s is not None:
            out["converged_since_s"] = self.converged_at_s
        if self.history:
            t, d, mlr, nf = self.history[-1]
            out.update(converge_damaged_fraction=d, converge_m_lr_fraction=mlr, converge_n_fragments=nf)
        return out
