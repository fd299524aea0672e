"""The published numbers each thesis experiment is compared with (MODEL.md §11; Deller 2016,
thesis Table 3.2 and Figs 3.7-3.10, chapter 4). Q in erg/g, fractions of the target mass."""

from __future__ import annotations

#: experiment -> {quantity: (published value or None, the thesis's words)}
PUBLISHED: dict[str, dict[str, tuple[float | None, str]]] = {
    "exp1": {
        "m_lr_range": (None, "M_lr / M_target between ~0.80 and 1.00 over the 18 sets"),
        "void_correlation": (-1.0, "only the void fraction correlates clearly with M_lr: more void, smaller M_lr "
                                   "(sign -)"),
        "contact_correlation": (None, "contact area follows the void fraction (Fig 3.10)"),
        "r_max_void": (1.0, "R_max = 82 m keeps more void than 32.8 m (sign +)"),
        "r_min_random": (None, "R_min = 6.86 m (2.7 h) behaves like random porosity"),
    },
    "exp2": {
        "scatter_range": (0.04, "impact-location scatter of M_lr <= 4 %"),
        "scatter_sd": (0.01, "standard deviation ~1 % (so +/- 2 % per run)"),
    },
    "exp3": {
        "qstar_a": (5.1e6, "Q*_D of rubble-pile set (a), void fraction 0.055, smooth transition"),
        "qstar_b": (6.1e6, "Q*_D of rubble-pile set (b), void fraction 0.045, smooth transition"),
        "qstar_c": (5.2e6, "Q*_D of random porosity (c), smooth transition"),
        "qstar_d": (1.29e6, "Q*_D of the non-porous monolith (d), sharp transition"),
        "jutzi_porous": (3.05e6, "Jutzi et al. 2010, porous, this size"),
        "jutzi_solid": (1.89e6, "Jutzi et al. 2010, solid, this size"),
    },
    "steins": {
        "q_80m": (5e6, "80 m impactor at 5.5 km/s: Q = 5e6 erg/g, body disrupted"),
        "escaped": (0.081, "with gravity 8.1 % of the mass escaped (7.8 % without)"),
        "binding": (2.2e4, "binding energy (3/5) G M^2 / R: 2.2e4 erg/g"),
        "hill": (None, "no hill rose; the high-void model (Sa) grew ~2 km radial fractures along pebble contacts"),
    },
}
