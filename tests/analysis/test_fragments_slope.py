"""The N(>=m) slope fit and the fragment-CDF figure's model line (MODEL.md §10).

The estimator is tested on fragment sets it did not generate: masses drawn from a *continuous*
power law (truncated at 1e4 particles, which the fit does not know) and binned onto particle
multiples by rounding and by flooring; and the fragments of a real run (the quickstart). The
figure's model line (its CSV column, what is drawn) must lie within the Poisson error sqrt(N) of
the data at every point of the fitted range; a slope off by 0.2 fails that check.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from rubblebridge.analysis import AnalysisOptions, analyse
from rubblebridge.analysis.distribution import fit_slope, model_n_ge
from rubblebridge.analysis.figures import plot_fragment_cdf
from rubblebridge.model import Body, Snapshot

B_TRUE = 0.8  # N(>=m) ~ m^-0.8

#: fragment sizes (particles, largest remnant excluded) of the quickstart end state (t = 10 ms,
#: link length 1.2 dx; run of 2026-12-14 with aggregate.allow_unsettled = true): 64 single particles
QUICKSTART_COUNTS = [16, 8, 8, 5, 5, 5, 5, 4, 4, 3, 3, 3, 2, 2, 2, 2, 2, 2, 2] + [1] * 64


def binned_power_law(seed: int, n: int = 3000, binning: str = "round") -> np.ndarray:
    """Particle counts of fragments whose continuous masses (in particles) follow the power law
    on [1, 1e4], rounded or floored to whole particles."""
    u = np.random.default_rng(seed).random(n)
    x = (1.0 - u * (1.0 - 1e4**-B_TRUE)) ** (-1.0 / B_TRUE)
    return np.round(x) if binning == "round" else np.floor(x)


def separated_fragments(counts) -> Body:
    """One 12^3 block (the largest remnant) and one well separated line of k particles per count."""
    g = np.arange(12.0)
    parts = [np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)]
    side = int(math.ceil(math.sqrt(len(counts))))
    for i, k in enumerate(counts):
        line = np.zeros((int(k), 3))
        line[:, 0] = np.arange(int(k))
        parts.append(line + [0.0, 20.0 + 3.0 * (i % side), 20.0 + 3.0 * (i // side)])
    return Body.from_arrays(np.concatenate(parts), 2.0, 1.0, 3000.0, spacing=1.0)  # 2 kg particles


def figure_columns(res, tmp_path) -> dict[str, np.ndarray]:
    plot_fragment_cdf(res, tmp_path)
    lines = [ln for ln in (tmp_path / "fragment_cdf.csv").open() if not ln.startswith("#")]
    rows = list(csv.DictReader(lines))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def poisson_z(cols: dict[str, np.ndarray], model: np.ndarray | None = None) -> np.ndarray:
    fit = cols["in_fit"] > 0
    mod = cols["model_n_greater_equal"][fit] if model is None else model[fit]
    return np.abs(cols["n_greater_equal"][fit] - mod) / np.sqrt(mod)


@pytest.mark.parametrize("binning", ["round", "floor"])
def test_slope_of_a_binned_continuous_power_law(binning):
    """From 10 particles up: the MLE recovers -0.8 within 3 sigma (measured over 40 seeds: pull
    -0.5 +- 1.1 rounded, 0.0 +- 1.1 floored; sigma ~ 0.037 for ~480 fragments), the estimator
    spread is of the order of the statistical error, and the old continuous fit from 2 particles
    with no correction is far off."""
    k = binned_power_law(11, binning=binning)
    fit = fit_slope(k * 2.0, m_lo=10 * 2.0, quantum=2.0)
    assert fit.reason == "" and fit.n == int((k >= 10).sum())
    assert abs(fit.slope + B_TRUE) < 3 * fit.slope_err
    assert 0.02 < fit.slope_err < 0.06                      # ~ b / sqrt(n) = 0.8 / sqrt(480)
    assert fit.slope_spread < 4 * fit.slope_err
    for s in (fit.slope_lsq, fit.slope_lsq_model):
        assert abs(s + B_TRUE) < fit.slope_spread + 3 * fit.slope_err
    crude = fit_slope(k * 2.0, m_lo=2 * 2.0)
    assert abs(crude.slope + B_TRUE) > 5 * crude.slope_err  # 1-4 particle fragments dominate it


def test_figure_model_line_within_poisson_error_on_the_fitted_range(tmp_path):
    counts = binned_power_law(3, n=1500)
    body = separated_fragments(counts)
    snap = Snapshot(step=1, time=1.0, position=body.position, velocity=body.velocity, density=body.density,
                    energy=body.energy, damage=body.damage)
    res = analyse(body, snap, AnalysisOptions(gravity_backend="none", figures=False))
    s = res.summary
    assert s["fragment_fit_min_particles"] == 10
    assert s["n_fragments_below_fit"] == int((counts < 10).sum())
    assert s["fragment_fit_n"] == int((counts >= 10).sum()) and s["n_fragments"] == len(counts) + 1
    assert abs(s["fragment_slope"] + B_TRUE) < 3 * s["fragment_slope_err"]
    cols = figure_columns(res, tmp_path)
    z = poisson_z(cols)
    assert z.size == s["fragment_fit_n"]                    # one CDF point per fitted fragment
    assert z.max() < 3.0 and (z < 2.0).mean() > 0.9          # within the Poisson error
    assert np.isnan(cols["model_n_greater_equal"][cols["in_fit"] == 0]).all()
    # broken on purpose: the same line with the slope off by +-0.2 leaves the data
    m = cols["mass_kg"]
    for ds in (-0.2, 0.2):
        wrong = model_n_ge(res.slope, m, slope=res.slope.slope + ds)
        assert poisson_z(cols, wrong).max() > 3.0


def test_real_run_fragments_fit_and_line(tmp_path):
    """The quickstart's fragments: only one has >= 10 particles, so the default fit refuses (and
    says why); from 2 particles the 19 fragments give -1.15 +- 0.26 (spread 0.24), and the model
    line is within the Poisson error of every point."""
    body = separated_fragments(QUICKSTART_COUNTS)
    snap = Snapshot(step=1, time=1.0, position=body.position, velocity=body.velocity, density=body.density,
                    energy=body.energy, damage=body.damage)
    res = analyse(body, snap, AnalysisOptions(gravity_backend="none", figures=False))
    assert math.isnan(res.summary["fragment_slope"]) and "only 1 fragments" in res.summary["notes"]
    assert res.summary["n_fragments_below_fit"] == len(QUICKSTART_COUNTS) - 1
    res2 = analyse(body, snap, AnalysisOptions(gravity_backend="none", figures=False, fit_min_particles=2))
    s = res2.summary
    assert s["fragment_fit_n"] == 19
    assert s["fragment_slope"] == pytest.approx(-1.15, abs=0.01)
    assert s["fragment_slope_err"] == pytest.approx(0.26, abs=0.01)
    assert s["fragment_slope_spread"] == pytest.approx(0.24, abs=0.01)
    z = poisson_z(figure_columns(res2, tmp_path))
    assert z.max() < 2.0
