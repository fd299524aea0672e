"""Pebble sampler: a truncated power law of radii (MODEL.md §3).

Radii between ``r_min`` and ``r_max`` drawn by inverse transform with u ~ U[0, 1)::

    R = ((r_max^(1-alpha) - r_min^(1-alpha)) u + r_min^(1-alpha))^(1/(1-alpha))

written in a form that stays accurate near (and at) alpha = 1, where it becomes
R = r_min (r_max/r_min)^u.

Convention: this formula (MODEL.md §3, and the thesis) is the inverse CDF of
the *differential* law dN/dR ~ R^-alpha, i.e. N(>R) ~ R^-(alpha-1) well below
r_max; MODEL.md's prose calls alpha the cumulative index, but its formula and
its special case alpha = 1 fix this meaning, and the formula is what we
implement (see :func:`radius_cdf`). Optional initial speeds |v| = v_min (M_max/M)^eta in
random directions (M_max: mass of an r_max pebble). All SI: m, m/s, kg/m^3.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .model import PebbleSet
from .options import Options, opt

log = logging.getLogger("rubblebridge.pebbles")

#: below this |1 - alpha| the logarithmic (alpha = 1) form is used
_ALPHA_ONE_TOL = 1e-12


@dataclass(frozen=True)
class PebbleOptions(Options):
    """The ``[pebbles]`` table of a run file."""

    alpha: float = opt(gt=0.0, le=10.0, doc="power-law index: dN/dR ~ R^-alpha (MODEL.md §3 formula)", unit="1")
    r_min: float = opt(gt=0.0, doc="smallest pebble radius", unit="m")
    r_max: float = opt(gt=0.0, doc="largest pebble radius (> r_min)", unit="m")
    n: int | None = opt(None, ge=1, doc="number of pebbles (or give ``volume``)")
    v_min: float = opt(0.0, ge=0.0, doc="speed of an r_max pebble; |v| = v_min (M_max/M)^eta", unit="m/s")
    eta: float = opt(1.0 / 13.0, ge=0.0, le=1.0 / 6.0, doc="mass exponent of the initial speed", unit="1")
    density: float | None = opt(None, gt=0.0, doc="pebble (grain) density; None = the material's rho0",
                                unit="kg/m^3")

    volume: float | None = opt(None, gt=0.0, doc="total pebble volume instead of n: n = round(volume / <V>), "
                               "<V> the law's mean pebble volume (a study varying alpha, r_min, r_max keeps "
                               "the pile's size)", unit="m^3")

    def validate(self) -> None:
        if not self.r_max > self.r_min:
            raise InputError(f"pebbles.r_max = {self.r_max}: must be > r_min = {self.r_min}")
        if (self.n is None) == (self.volume is None):
            raise InputError(f"pebbles.n = {self.n!r}, pebbles.volume = {self.volume!r}: give exactly one "
                             "(n: number of pebbles >= 1; volume: their total volume in m^3)")
        if self.volume is not None:
            # the count is held to memory and 32-bit ids with n's own message (runfile checks)
            object.__setattr__(self, "n", pebble_count(self.volume, self.alpha, self.r_min, self.r_max))


def mean_cube(alpha: float, r_min: float, r_max: float) -> float:
    """<R^3> (m^3) of dN/dR ~ R^-alpha truncated to [r_min, r_max]."""
    def integral(k: float) -> float:   # int_{r_min}^{r_max} R^k dR
        if abs(k + 1.0) < _ALPHA_ONE_TOL:
            return float(np.log(r_max / r_min))
        return float((r_max ** (k + 1.0) - r_min ** (k + 1.0)) / (k + 1.0))

    return integral(3.0 - alpha) / integral(-alpha)


def pebble_count(volume: float, alpha: float, r_min: float, r_max: float) -> int:
    """Pebbles whose expected total volume is ``volume`` (m^3): round(volume / (4/3 pi <R^3>)), >= 1."""
    return max(1, int(round(volume / (4.0 / 3.0 * np.pi * mean_cube(alpha, r_min, r_max)))))


def _check_law(n: int, alpha: float, r_min: float, r_max: float) -> None:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"pebbles.n = {n!r}: must be an integer >= 1")
    if not (np.isfinite(alpha) and alpha > 0):
        raise InputError(f"pebbles.alpha = {alpha!r}: must be > 0")
    if not (np.isfinite(r_min) and r_min > 0):
        raise InputError(f"pebbles.r_min = {r_min!r}: must be > 0")
    if not (np.isfinite(r_max) and r_max > r_min):
        raise InputError(f"pebbles.r_max = {r_max!r}: must be > r_min = {r_min}")


def radius_from_uniform(u: np.ndarray, alpha: float, r_min: float, r_max: float) -> np.ndarray:
    """Inverse of :func:`radius_cdf`: radii (m) for u in [0, 1]."""
    u = np.asarray(u, dtype=np.float64)
    b = 1.0 - alpha
    L = np.log(r_max / r_min)
    if abs(b) < _ALPHA_ONE_TOL:
        return r_min * np.exp(u * L)
    # R = r_min (1 + u ((r_max/r_min)^b - 1))^(1/b), with expm1/log1p for accuracy near b = 0
    r = r_min * np.exp(np.log1p(u * np.expm1(b * L)) / b)
    return np.clip(r, r_min, r_max)


def radius_cdf(r: np.ndarray, alpha: float, r_min: float, r_max: float) -> np.ndarray:
    """Analytic CDF P(R <= r) = (r^(1-alpha) - r_min^(1-alpha)) / (r_max^(1-alpha) - r_min^(1-alpha))
    (log form at alpha = 1) of the truncated law dN/dR ~ R^-alpha; 0 below r_min, 1 above r_max."""
    r = np.clip(np.asarray(r, dtype=np.float64), r_min, r_max)
    b = 1.0 - alpha
    L = np.log(r_max / r_min)
    x = np.log(r / r_min)
    if abs(b) < _ALPHA_ONE_TOL:
        return x / L
    return np.expm1(b * x) / np.expm1(b * L)


def sample_radii(n: int, alpha: float, r_min: float, r_max: float, rng: np.random.Generator) -> np.ndarray:
    """n radii (m) from dN/dR ~ R^-alpha on [r_min, r_max], in sample order."""
    _check_law(n, alpha, r_min, r_max)
    if not isinstance(rng, np.random.Generator):
        raise InputError(f"rng: {type(rng).__name__}: must be a numpy.random.Generator")
    return radius_from_uniform(rng.random(int(n)), alpha, r_min, r_max)


def random_directions(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) isotropic unit vectors."""
    v = rng.standard_normal((n, 3))
    norm = np.linalg.norm(v, axis=1)
    bad = norm < 1e-12
    while np.any(bad):  # vanishingly rare
        v[bad] = rng.standard_normal((int(bad.sum()), 3))
        norm = np.linalg.norm(v, axis=1)
        bad = norm < 1e-12
    return v / norm[:, None]


def sample_pebbles(opts: PebbleOptions, density: float | None, rng: np.random.Generator) -> PebbleSet:
    """Draw the pebbles of a run.

    density: grain density (kg/m^3) used when ``opts.density`` is None (the
    run's material rho0). Radii come first from ``rng`` (so they do not depend
    on v_min), then the velocity directions. Positions are zero: the
    aggregator places the pebbles. Speeds |v| = v_min (r_max/R)^(3 eta).
    """
    rho = opts.density if opts.density is not None else density
    if rho is None or not (np.isfinite(rho) and rho > 0):
        raise InputError(f"pebbles.density = {rho!r}: must be > 0 (or give the material's rho0)")
    radius = sample_radii(opts.n, opts.alpha, opts.r_min, opts.r_max, rng)
    velocity = np.zeros((opts.n, 3))
    if opts.v_min > 0:
        speed = opts.v_min * (opts.r_max / radius) ** (3.0 * opts.eta)
        velocity = speed[:, None] * random_directions(opts.n, rng)
    return PebbleSet(radius=radius, density=float(rho), velocity=velocity)


def check_resolution(opts: PebbleOptions, h: float | None = None, target_radius: float | None = None) -> list[str]:
    """Warnings (also logged) for the practical limits of MODEL.md §3.

    h: SPH smoothing length (m); target_radius: (equivalent) target radius (m).
    R_min below 3 h makes pebbles indistinguishable from random voids; R_max
    above half the target radius leaves too few pebbles per body.
    """
    out = []
    if h is not None and opts.r_min < 3.0 * h:
        out.append(f"pebbles.r_min = {opts.r_min:g} m is below 3 h = {3.0 * h:g} m: pebbles will be hard to "
                   f"tell from random voids (each pebble should hold >= 32 SPH particles)")
    if target_radius is not None and opts.r_max > 0.5 * target_radius:
        out.append(f"pebbles.r_max = {opts.r_max:g} m exceeds half the target radius "
                   f"({0.5 * target_radius:g} m)")
    for w in out:
        log.warning(w)
    return out


def summarize(pebbles: PebbleSet) -> dict:
    """Flat summary numbers of a pebble set (units in the keys)."""
    r = pebbles.radius
    m = pebbles.mass
    return {"n_pebbles": pebbles.n, "r_min_m": float(r.min()), "r_max_m": float(r.max()),
            "r_median_m": float(np.median(r)), "mass_kg": float(m.sum()),
            "volume_m3": float((4.0 / 3.0) * np.pi * np.sum(r**3)),
            "speed_max_m_s": float(np.linalg.norm(pebbles.velocity, axis=1).max())}
