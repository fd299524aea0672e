"""Q*_D: the specific impact energy at which M_lr / M_target = 0.5 (MODEL.md §10).

Linear interpolation in Q between the two runs bracketing the crossing (the
value interpolated in log Q is given too, as a check on wide brackets); a
non-monotone series reports every crossing (sorted by Q). Without a
re-accumulation stage the largest remnant is the *shattered* one, so the value
is strictly Q*_S (``kind = "Q*_S"``; :data:`QSTAR_NOTE` says so in every output);
from the largest remnant after re-accumulation (``reaccumulate.m_lr_fraction``)
it is Q*_D proper (``kind = "Q*_D"``, :data:`QSTAR_D_NOTE`). Q in J/kg
(erg/g = 1e4 J/kg).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

log = logging.getLogger("rubblebridge.analysis.qstar")

QSTAR_NOTE = ("Q*_D from the largest remnant without re-accumulation: strictly this is Q*_S "
              "(the shattering threshold); a re-accumulation stage is needed for a true Q*_D.")
QSTAR_D_NOTE = ("Q*_D from the largest remnant after gravitational re-accumulation of the fragments "
                "(reaccumulate.m_lr_fraction): the catastrophic disruption threshold proper.")
KINDS = {"Q*_S": QSTAR_NOTE, "Q*_D": QSTAR_D_NOTE}


@dataclass(frozen=True)
class Crossing:
    """q_J_per_kg at the crossing; bracket (q_lo, q_hi) J/kg of the runs around it;
    m_lo/m_hi: their M_lr / M_target; direction: -1 falling through the level, +1 rising, 0 touching."""

    q_J_per_kg: float
    q_lo_J_per_kg: float
    q_hi_J_per_kg: float
    m_lo: float
    m_hi: float
    direction: int
    #: the same crossing interpolated linearly in log Q (a check on wide brackets; NaN if Q <= 0)
    q_log_J_per_kg: float = float("nan")

    @property
    def q_erg_per_g(self) -> float:
        return self.q_J_per_kg * 1e4


@dataclass(frozen=True)
class QStar:
    """crossings (sorted by Q); q_star_J_per_kg: the first (lowest-Q) crossing or NaN;
    monotone: the series crosses once; reason: why there is none ('' otherwise); note: QSTAR_NOTE;
    kind: "Q*_S" (shattered largest remnant) or "Q*_D" (after re-accumulation, note QSTAR_D_NOTE)."""

    crossings: tuple[Crossing, ...]
    q_star_J_per_kg: float
    q_lo_J_per_kg: float
    q_hi_J_per_kg: float
    level: float
    reason: str = ""
    note: str = QSTAR_NOTE
    kind: str = "Q*_S"

    @property
    def q_star_erg_per_g(self) -> float:
        return self.q_star_J_per_kg * 1e4

    def summary(self) -> dict:
        """Flat numbers (units in keys) plus the note."""
        out = {"q_star_J_per_kg": self.q_star_J_per_kg, "q_star_erg_per_g": self.q_star_erg_per_g,
               "q_star_lo_J_per_kg": self.q_lo_J_per_kg, "q_star_hi_J_per_kg": self.q_hi_J_per_kg,
               "q_star_lo_erg_per_g": self.q_lo_J_per_kg * 1e4, "q_star_hi_erg_per_g": self.q_hi_J_per_kg * 1e4,
               "q_star_log_interp_J_per_kg": self.crossings[0].q_log_J_per_kg if self.crossings else float("nan"),
               "n_crossings": len(self.crossings), "level_m_lr_fraction": self.level,
               "crossings_J_per_kg": [c.q_J_per_kg for c in self.crossings],
               "kind": self.kind, "note": self.note}
        if self.reason:
            out["reason"] = self.reason
        return out


def q_star(q: np.ndarray, m_lr_fraction: np.ndarray, level: float = 0.5, kind: str = "Q*_S") -> QStar:
    """Crossings of ``m_lr_fraction`` through ``level`` as a function of Q (J/kg).
    ``kind``: "Q*_S" (M_lr of the impact) or "Q*_D" (M_lr after re-accumulation); it sets the note.

    Runs at equal Q are averaged. Fewer than 2 distinct Q values, or no crossing,
    give NaN with the reason (e.g. 'all runs above 0.5: Q*_D > max Q').
    """
    q = np.asarray(q, float).ravel()
    f = np.asarray(m_lr_fraction, float).ravel()
    if kind not in KINDS:
        raise InputError(f"q_star: kind = {kind!r}: must be one of {', '.join(KINDS)}")
    tag = {"note": KINDS[kind], "kind": kind}
    if q.shape != f.shape:
        raise InputError(f"q_star: {q.size} Q values but {f.size} M_lr fractions")
    ok = np.isfinite(q) & np.isfinite(f)
    if not ok.all():
        log.warning("q_star: %d runs with NaN Q or M_lr left out", int((~ok).sum()))
    q, f = q[ok], f[ok]
    uq, inv = np.unique(q, return_inverse=True)
    uf = np.bincount(inv, weights=f) / np.bincount(inv)
    if uq.size < q.size:
        log.info("q_star: runs at equal Q averaged (%d runs -> %d values)", q.size, uq.size)
    nan = float("nan")
    if uq.size < 2:
        return QStar((), nan, nan, nan, level, f"need runs at >= 2 distinct Q values, got {uq.size}", **tag)
    d = uf - level
    cr: list[Crossing] = []
    for i in range(uq.size):
        if d[i] == 0.0:
            prev = d[i - 1] if i > 0 else 0.0
            nxt = d[i + 1] if i + 1 < uq.size else 0.0
            direction = int(np.sign(nxt - prev)) if prev * nxt < 0 else 0
            cr.append(Crossing(float(uq[i]), float(uq[i]), float(uq[i]), float(uf[i]), float(uf[i]), direction,
                               float(uq[i])))
        if i + 1 < uq.size and d[i] * d[i + 1] < 0.0:
            t = d[i] / (d[i] - d[i + 1])
            qc = float(uq[i] + t * (uq[i + 1] - uq[i]))
            ql = float(np.exp(np.log(uq[i]) + t * (np.log(uq[i + 1]) - np.log(uq[i])))) if uq[i] > 0 else nan
            cr.append(Crossing(qc, float(uq[i]), float(uq[i + 1]), float(uf[i]), float(uf[i + 1]),
                               1 if d[i + 1] > d[i] else -1, ql))
    if not cr:
        if (d > 0).all():
            reason = (f"all runs have M_lr/M_target > {level}: Q*_D > {uq[-1]:.4g} J/kg "
                      f"({uq[-1] * 1e4:.4g} erg/g), the largest Q run")
            return QStar((), nan, float(uq[-1]), nan, level, reason, **tag)
        reason = (f"all runs have M_lr/M_target < {level}: Q*_D < {uq[0]:.4g} J/kg "
                  f"({uq[0] * 1e4:.4g} erg/g), the smallest Q run")
        return QStar((), nan, nan, float(uq[0]), level, reason, **tag)
    if len(cr) > 1:
        log.warning("q_star: M_lr/M_target is not monotone in Q; %d crossings of %g reported", len(cr), level)
    c0 = cr[0]
    return QStar(tuple(cr), c0.q_J_per_kg, c0.q_lo_J_per_kg, c0.q_hi_J_per_kg, level, **tag)
