"""The impact's stage data: ImpactSetup -> Snapshot / SolverResult.

Part of :mod:`rubblebridge.model` (import from there). All SI; arrays validated and read-only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..arrays import check_lengths as _check_n, freeze_fields as _freeze_fields, frozen_array as _arr  # noqa: F401
from ..errors import InputError
from ..material import Material
from .simulant import Body

# --------------------------------------------------------------------------- impact


@dataclass(frozen=True)
class ImpactSetup:
    """Target + projectile ready for a solver.

    body: all particles (body_id 0 target, 1 projectile); materials: indexed by
    Body.material_id; impact_point (3,) m on the target surface; velocity (3,)
    m/s of the projectile; q_J_per_kg: Q = 0.5 M_imp v^2 / M_target.
    """

    body: Body
    materials: tuple[Material, ...]
    impact_point: np.ndarray
    impact_velocity: np.ndarray
    target_mass: float
    projectile_mass: float
    q_J_per_kg: float
    #: particles whose velocity is held at its initial value (pistons, walls); None = none
    fixed_velocity: np.ndarray | None = None
    #: periodic axes (x, y, z); a periodic axis needs ``box``
    periodic: tuple[bool, bool, bool] = (False, False, False)
    #: ((xlo, ylo, zlo), (xhi, yhi, zhi)) m, or None for an open domain sized by the engine
    box: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    #: spatial dimension of the problem (1 for the reference solver's 1-D tests, else 3)
    dimension: int = 3

    def __post_init__(self) -> None:
        if self.fixed_velocity is not None:
            object.__setattr__(self, "fixed_velocity", _arr("fixed_velocity", self.fixed_velocity, np.bool_, (-1,)))
            if self.fixed_velocity.shape[0] != self.body.n:
                raise InputError("ImpactSetup.fixed_velocity: length must equal the number of particles")
        object.__setattr__(self, "periodic", tuple(bool(p) for p in self.periodic))
        if any(self.periodic) and self.box is None:
            raise InputError("ImpactSetup.periodic: a periodic axis needs a box")
        if self.dimension not in (1, 3):
            raise InputError(f"ImpactSetup.dimension = {self.dimension}: must be 1 or 3")
        object.__setattr__(self, "impact_point", _arr("impact_point", self.impact_point, np.float64, (3,)))
        object.__setattr__(self, "impact_velocity", _arr("impact_velocity", self.impact_velocity, np.float64, (3,)))
        object.__setattr__(self, "materials", tuple(self.materials))
        if self.body.material_id.size and int(self.body.material_id.max()) >= len(self.materials):
            raise InputError("ImpactSetup: body.material_id refers past the materials tuple")

    @property
    def q_erg_per_g(self) -> float:
        return self.q_J_per_kg * 1e4


@dataclass(frozen=True)
class Snapshot:
    """State at one output time. Arrays (N,...) in the order of the ImpactSetup body.

    damage: engine damage in [0,1] (TLSPH/PERI/reference; a documented proxy
    otherwise); pressure Pa (optional); eroded: particles removed by the engine.
    """

    step: int
    time: float
    position: np.ndarray
    velocity: np.ndarray
    density: np.ndarray
    energy: np.ndarray
    damage: np.ndarray
    pressure: np.ndarray | None = None
    plastic_strain: np.ndarray | None = None
    eroded: np.ndarray | None = None
    #: acceleration from self-gravity as the engine applied it (m s^-2), if recorded
    gravity_acceleration: np.ndarray | None = None
    #: deviatoric stress S (N,3,3) Pa after the step's radial return, if the engine records it
    deviatoric_stress: np.ndarray | None = None

    ARRAYS = {"gravity_acceleration": (np.float64, (-1, 3)), "position": (np.float64, (-1, 3)), "velocity": (np.float64, (-1, 3)),
              "density": (np.float64, (-1,)), "energy": (np.float64, (-1,)),
              "damage": (np.float64, (-1,)), "pressure": (np.float64, (-1,)),
              "plastic_strain": (np.float64, (-1,)), "eroded": (np.bool_, (-1,)),
              "deviatoric_stress": (np.float64, (-1, 3, 3))}

    def __post_init__(self) -> None:
        # positions of eroded particles may legitimately be anything; keep the finite check
        _freeze_fields(self, self.ARRAYS)
        _check_n(self, tuple(self.ARRAYS), self.position.shape[0])


@dataclass(frozen=True)
class SolverResult:
    """What a solver returns besides the snapshots it wrote.

    final: the last snapshot; n_steps; timeseries: named 1-D arrays of equal
    length (``time_s``, ``mass_kg``, ``momentum_x_kg_m_s``..., ``e_kin_J``,
    ``e_int_J``, ``e_grav_J``, ``e_tot_J``); summary: flat numbers with units in
    the keys; log: engine output worth keeping.
    """

    final: Snapshot
    n_steps: int
    timeseries: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)
    log: str = ""
