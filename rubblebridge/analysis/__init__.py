"""Impact analysis over the data model (engine-agnostic) and its standard figures.

    from rubblebridge.analysis import analyse, AnalysisOptions
    res = analyse(initial_body, final_snapshot, AnalysisOptions(link_length_factor=1.0))
    res.summary["m_lr_fraction"], res.fragments.mass_kg

Modules: ``fragments`` (connected components), ``distribution`` (N(>=m) slope),
``escape`` (bound/unbound, binding energy), ``displacement`` (bands, slices),
``qstar`` (Q*_D interpolation), ``converge`` (the stop rule), ``bridges``, ``figures``
(matplotlib, imported lazily). The analysis *stage* over a run archive and the Q*_D campaigns
are :mod:`rubblebridge.pipeline` (``analyse``, ``campaign``).
"""

from .core import AnalysisOptions, AnalysisResult, analyse, estimate_impact_point, specific_impact_energy
from .escape import binding_energy_J, specific_binding_energy_erg_per_g, specific_binding_energy_J_per_kg
from .fragments import FragmentTable, find_fragments, fragment_table
from .qstar import QSTAR_NOTE, QStar, q_star

__all__ = ["AnalysisOptions", "AnalysisResult", "analyse", "estimate_impact_point", "specific_impact_energy",
           "binding_energy_J", "specific_binding_energy_J_per_kg", "specific_binding_energy_erg_per_g",
           "FragmentTable", "find_fragments", "fragment_table", "QSTAR_NOTE", "QStar", "q_star"]

