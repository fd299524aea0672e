"""Cumulative fragment mass distribution N(>=m) and its power-law slope.

Convention: ``N(>=m) ~ m**slope``, so ``slope`` is negative for the usual
falling distribution (e.g. -0.8). The largest remnant is excluded.

Primary estimate: maximum likelihood for a power law (pdf ~ m**(slope-1)) on
[m_lo, inf), or truncated to [m_lo, m_hi] when an upper bound is given; uncertainty from the Fisher
information (1 sigma, the *statistical* error); fragments made of equal-mass
particles get a continuity correction (see :func:`fit_slope`). Two least-squares
estimators on the data's N(>=m) over the same range are reported too: a straight
line in log N vs log m (``slope_lsq``) and the fitted model's own shape
(``slope_lsq_model``: the truncated power law, normalised to the fragment count,
least squares in log N). Their points are correlated, so no error is quoted for
them; ``slope_spread`` = max - min of the three estimates is the systematic
(estimator) uncertainty, to be read next to ``slope_err``. :func:`model_n_ge` is
the fitted model N(>=m) itself (what the figure draws). Masses kg.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

log = logging.getLogger("rubblebridge.analysis.distribution")


@dataclass(frozen=True)
class SlopeFit:
    """slope (MLE), slope_err (1 sigma statistical, NaN when not fitted), slope_lsq (straight
    line on the CDF), slope_lsq_model (model shape on the CDF), slope_spread (max - min of the
    three); m_lo_kg/m_hi_kg: fit range; n: fragments in the range; n_above: fragments above it;
    a_kg/c_kg: the likelihood's truncation bounds (continuity-corrected when quantum_kg is set);
    quantum_kg: particle mass of equal-mass particles (NaN: continuous masses);
    reason: why it is NaN ('' when fitted)."""

    slope: float
    slope_err: float
    slope_lsq: float
    m_lo_kg: float
    m_hi_kg: float
    n: int
    reason: str = ""
    slope_lsq_model: float = float("nan")
    slope_spread: float = float("nan")
    n_above: int = 0
    a_kg: float = float("nan")
    c_kg: float = float("nan")
    quantum_kg: float = float("nan")


def cumulative(masses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(m sorted descending, N(>=m)) for the given fragment masses (kg); equal masses share
    one N (the number of fragments at least that massive)."""
    asc = np.sort(np.asarray(masses, float))
    n_ge = asc.size - np.searchsorted(asc, asc, side="left")
    return asc[::-1], n_ge[::-1].astype(float)


def _negloglike(b: float, lnx_sum: float, n: int, a: float, c: float) -> float:
    # pdf p(m) = b m^-(b+1) / (a^-b - c^-b) on [a, c] (b > 0 is -slope; c may be inf)
    if c > a:
        norm = math.log(a ** -b - c ** -b) if b > 1e-12 else math.log(math.log(c / a))
    else:
        norm = 0.0
    return -(n * math.log(b) - (b + 1.0) * lnx_sum - n * norm)


def _survival(b: float, x: np.ndarray, a: float, c: float) -> np.ndarray:
    """P(X >= x) of the power law p ~ x^-(b+1) truncated to [a, c]."""
    x = np.clip(np.asarray(x, float), a, c)
    if c <= a:
        return np.ones_like(x)
    if b > 1e-12:
        return (x ** -b - c ** -b) / (a ** -b - c ** -b)
    return np.log(c / x) / np.log(c / a)


def model_n_ge(fit: SlopeFit, m: np.ndarray, *, slope: float | None = None) -> np.ndarray:
    """The fitted model's N(>=m) at masses m (kg): n_above + n * P(X >= m'), with m' = m - quantum/2
    for equal-mass particles (a fragment of k particles is the continuous mass rounded to k).
    Outside the fit range it is clipped to the range's ends. ``slope``: evaluate another slope."""
    b = -(fit.slope if slope is None else slope)
    m = np.asarray(m, float)
    q = fit.quantum_kg if math.isfinite(fit.quantum_kg) else 0.0
    return fit.n_above + fit.n * _survival(b, m - 0.5 * q, fit.a_kg, fit.c_kg)


def fit_slope(masses: np.ndarray, *, m_lo: float, m_hi: float | None = None, min_fragments: int = 5,
              quantum: float | None = None) -> SlopeFit:
    """Fit N(>=m) ~ m**slope to the fragment masses within [m_lo, m_hi] (kg).

    quantum: the particle mass when fragment masses are whole multiples of it (equal-mass
    particles). The likelihood then uses the continuity-corrected bounds (k_lo - 1/2) and
    (k_hi + 1/2) particles, which removes the bias of a continuous fit to counts of a few
    particles (-1.03 instead of -0.80 for a synthetic N(>=k) ~ k^-0.8 from k = 2 without it).
    Fewer than ``min_fragments`` in the range gives NaN and the reason, not an error.
    The power law is truncated above at ``m_hi`` when given, else not at all.
    """
    m = np.asarray(masses, float)
    explicit_hi = m_hi is not None
    if m_hi is None:
        m_hi = float(m.max()) if m.size else float("nan")
    sel = m[(m >= m_lo * (1 - 1e-9)) & (m <= m_hi * (1 + 1e-9))]  # masses at the bounds count
    n = int(sel.size)
    n_above = int((m > m_hi * (1 + 1e-9)).sum())
    nan = float("nan")
    qk = float(quantum) if quantum is not None and quantum > 0 else nan
    if n < min_fragments:
        reason = (f"only {n} fragments in the fit range [{m_lo:.3g}, {m_hi:.3g}] kg "
                  f"(largest remnant excluded); at least {min_fragments} needed")
        return SlopeFit(nan, nan, nan, float(m_lo), float(m_hi), n, reason, n_above=n_above, quantum_kg=qk)
    if np.unique(sel).size < 2:
        return SlopeFit(nan, nan, nan, float(m_lo), float(m_hi), n,
                        "all fragments in the fit range have the same mass", n_above=n_above, quantum_kg=qk)
    # upper end: m_hi when given, else untruncated (truncating at the largest fragment makes the
    # model vanish there, leaving that fragment (N = 1) many Poisson errors above it)
    a, c = float(m_lo), float(m_hi) if explicit_hi else math.inf
    if math.isfinite(qk):
        a = (math.ceil(m_lo / qk - 1e-9) - 0.5) * qk
        if math.isfinite(c):
            c = (math.floor(c / qk + 1e-9) + 0.5) * qk
    lnx_sum = float(np.log(sel).sum())
    res = minimize_scalar(_negloglike, bounds=(1e-4, 20.0), args=(lnx_sum, n, a, c), method="bounded",
                          options={"xatol": 1e-8})
    b = float(res.x)
    # Fisher information by a central second difference of the log-likelihood
    eps = max(1e-5, 1e-4 * b)
    f0 = _negloglike(b, lnx_sum, n, a, c)
    d2 = (_negloglike(b + eps, lnx_sum, n, a, c) - 2 * f0 + _negloglike(max(b - eps, 1e-6), lnx_sum, n, a, c)) / eps**2
    err = 1.0 / math.sqrt(d2) if d2 > 0 else nan
    ms, N = cumulative(sel)
    slope_lsq = float(np.polyfit(np.log(ms), np.log(N), 1)[0])
    shift = 0.5 * qk if math.isfinite(qk) else 0.0
    lnN = np.log(N + n_above)

    def sq(bb: float) -> float:  # least squares of the model's log N(>=m) on the data's
        mod = n_above + n * _survival(bb, ms - shift, a, c)
        return float(np.sum((np.log(np.maximum(mod, 1e-300)) - lnN) ** 2))

    b_model = float(minimize_scalar(sq, bounds=(1e-4, 20.0), method="bounded", options={"xatol": 1e-8}).x)
    est = (-b, slope_lsq, -b_model)
    reason = ""
    if b >= 20.0 - 1e-3 or b <= 1e-4 + 1e-6:
        reason = "maximum-likelihood slope hit the search bound [1e-4, 20]"
    return SlopeFit(-b, err, slope_lsq, float(m_lo), float(m_hi), n, reason, slope_lsq_model=-b_model,
                    slope_spread=float(max(est) - min(est)), n_above=n_above, a_kg=a, c_kg=c, quantum_kg=qk)
