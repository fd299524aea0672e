"""Figure of the excision stage: pebble size histogram against the power law (MODEL.md §3, §5).

Inside pebbles are counted with their radius, grazing ones with the volume-equivalent
radius of their part inside the shape (these fall below R_min). The sampler's power law
dN/dR ~ R^-alpha (MODEL.md §3 formula; N(>R) ~ R^(1-alpha)) between R_min and R_max is
drawn normalised to the number of inside
pebbles; alpha, R_min and R_max are the sampler's when given, otherwise alpha is the
maximum-likelihood estimate of the truncated power law from the inside radii.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..model import GRAZING, INSIDE  # noqa: E402
from ..pebbles import radius_cdf  # noqa: E402


def _cdf(r: np.ndarray, alpha: float, r_min: float, r_max: float) -> np.ndarray:
    """P(R <= r) of the sampler's truncated law dN/dR ~ R^-alpha."""
    return radius_cdf(r, alpha, r_min, r_max)


def fit_alpha(r: np.ndarray, r_min: float, r_max: float) -> float:
    """Maximum-likelihood alpha (sampler convention, dN/dR ~ R^-alpha, alpha > 1) of the
    truncated power law; the score is solved for the cumulative index a = alpha - 1."""
    r = np.asarray(r, float)
    r = r[(r >= r_min) & (r <= r_max)]
    if len(r) < 2 or r_max <= r_min * (1 + 1e-9):
        return float("nan")
    mlog = np.mean(np.log(r / r_min))
    lr = np.log(r_max / r_min)

    def score(a: float) -> float:  # d/da of the mean log-likelihood
        q = (r_min / r_max) ** a
        return 1.0 / a - mlog - lr * q / (1.0 - q)

    lo, hi = 1e-3, 50.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if score(mid) > 0:
            lo = mid
        else:
            hi = mid
    return 1.0 + 0.5 * (lo + hi)


def plot_size_histogram(excised: Any, path: str | Path, *, alpha: float | None = None,
                        r_min: float | None = None, r_max: float | None = None, n_bins: int = 30,
                        dpi: int = 120) -> Path:
    """Write the size histogram PNG of an :class:`~rubblebridge.model.Excised`; returns its path.

    alpha, r_min, r_max (m): the sampler's power law (radii as sampled, i.e. before the
    common radius scale, which is applied here); defaults: fitted / observed.
    """
    path = Path(path)
    s = float(getattr(excised, "radius_scale", 1.0))
    st = np.asarray(excised.status)
    r_in = np.asarray(excised.radius)[st == INSIDE]
    r_gr = np.asarray(excised.equivalent_radius)[st == GRAZING]
    r_gr = r_gr[r_gr > 0]
    rmin = s * r_min if r_min is not None else (r_in.min() if len(r_in) else 1.0)
    rmax = s * r_max if r_max is not None else (r_in.max() if len(r_in) else 2.0)
    fitted = alpha is None
    a = fit_alpha(r_in, rmin, rmax) if fitted else float(alpha)

    allr = np.concatenate([r_in, r_gr])
    lo = max(allr.min() if len(allr) else rmin, 1e-3 * rmax) * 0.9
    edges = np.geomspace(lo, rmax * 1.1, n_bins + 1)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    ax1.hist([r_in, r_gr], bins=edges, stacked=True, label=[f"inside ({len(r_in)})",
                                                            f"grazing, inside part ({len(r_gr)})"],
             color=["tab:blue", "tab:orange"])
    n_ref = np.count_nonzero((r_in >= rmin) & (r_in <= rmax))
    if np.isfinite(a) and n_ref:
        expected = n_ref * np.diff(_cdf(edges, a, rmin, rmax))
        ax1.stairs(expected, edges, color="k", lw=1.5,
                   label=f"power law alpha = {a:.3g}{' (fit)' if fitted else ''}")
    ax1.set_xscale("log")
    ax1.set_yscale("log")
    ax1.set_xlabel("radius / equivalent radius (m)")
    ax1.set_ylabel("pebbles per bin")
    ax1.legend(fontsize=8)
    # cumulative N(>R)
    for r, lab, col in ((r_in, "inside", "tab:blue"), (allr, "inside + grazing", "tab:orange")):
        if len(r):
            rs = np.sort(r)[::-1]
            ax2.step(rs, np.arange(1, len(rs) + 1), where="post", color=col, label=lab)
    if np.isfinite(a) and n_ref:
        rr = np.geomspace(rmin, rmax, 200)
        nn = n_ref * (1 - _cdf(rr, a, rmin, rmax))
        ax2.plot(rr[nn >= 0.5], nn[nn >= 0.5], "k-", lw=1.2, label="power law")
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_ylim(bottom=0.8)
    ax2.set_xlabel("R (m)")
    ax2.set_ylabel("N(>R)")
    ax2.legend(fontsize=8)
    summ = getattr(excised, "summary", {}) or {}
    fig.suptitle(f"pebble sizes in the body: void fraction {summ.get('void_fraction', float('nan')):.3f}, "
                 f"radius scale {s:.4g}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
