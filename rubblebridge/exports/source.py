"""What an export reads: a run file (its stages up to the fill are run or reused and the
projectile placed, as the impact stage would) or a run archive (the impact stage's setup; an
archive that stops at the fill gives the body alone)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..model import ImpactSetup, Material


def load_setup(source: str | os.PathLike) -> ImpactSetup:
    """The target + projectile (body_id 0 / 1) of ``source`` (``*.toml`` or a run archive), SI."""
    p = Path(source)
    if not p.exists():
        raise InputError(f"{source}: no such run file or run archive")
    if p.suffix.lower() == ".toml":
        from ..pipeline.run import Run

        return Run.from_toml(p).build_impact_setup()
    from ..archive import Archive

    a = Archive(p)
    if not a.has_hdf5_signature():
        raise InputError(f"{source}: neither a run file (*.toml) nor a run archive (HDF5)")
    stages = a.summaries()
    if stages.get("impact", {}).get("complete", False):
        return a.read_stage("impact")
    if stages.get("fill", {}).get("complete", False):
        body = a.read_stage("fill")
        mats = (_archived_material(a.provenance()),)
        return ImpactSetup(body=body, materials=mats, impact_point=np.zeros(3), impact_velocity=np.zeros(3),
                           target_mass=float(body.mass.sum()), projectile_mass=0.0, q_J_per_kg=0.0)
    raise InputError(f"{source}: the archive has no complete fill or impact stage to export")


def _archived_material(prov: dict) -> Material:
    """The ``[material]`` table of the run file recorded in the archive (with its --set overrides)."""
    import json
    import tomllib

    from ..runfile import _material

    table = dict(tomllib.loads(str(prov.get("run_file", ""))).get("material", {}))
    over = prov.get("overrides") or {}
    if isinstance(over, str):
        over = json.loads(over or "{}")
    table.update({k.split(".", 1)[1]: v for k, v in over.items() if k.startswith("material.")})
    return _material(table)
