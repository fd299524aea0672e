"""The plugin contract of issue #15: stage data in rubblebridge.model, Unsupported a
RubbleBridgeError, the filler options base the host reads (dx, h, site volume, porosity),
the registry refusing a backend whose Options do not derive from its role's options base,
the default verify_options, and a StageContext docstring that names exactly its fields."""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import rubblebridge
from rubblebridge.backends import (FillerBackend, FillerOptions, GravityBackend, SolverBackend, StageContext,
                                   contract_problem)
from rubblebridge.errors import InputError, PluginError, RubbleBridgeError, Unsupported
from rubblebridge.options import Options, opt
from rubblebridge.plugins import build_registry, get_registry
from rubblebridge.testing import backends_plugin

DATA = Path(__file__).parent / "data"


def test_stage_data_live_in_model_and_stay_importable():
    import rubblebridge.excise as ex
    import rubblebridge.model as model

    assert ex.Excised is model.Excised and model.Excised.__module__ == "rubblebridge.model"
    assert (ex.INSIDE, ex.GRAZING, ex.OUTSIDE) == (model.INSIDE, model.GRAZING, model.OUTSIDE) == (1, 2, 0)
    with pytest.raises(InputError, match="Excised.status: must be 1"):
        model.Excised(shape=None, position=np.zeros((1, 3)), radius=[1.0], status=[0], inside_volume=[1.0],
                      equivalent_radius=[1.0], pebble_id=[0])


def test_unsupported_is_a_rubblebridge_error_found_where_authors_look():
    from rubblebridge.backends import Unsupported as from_backends
    from rubblebridge.verify.base import Unsupported as from_verify

    assert issubclass(Unsupported, RubbleBridgeError) and not issubclass(Unsupported, InputError)
    assert from_backends is Unsupported is from_verify


def test_cli_reports_unsupported_as_bad_input(monkeypatch, tmp_path, capsys):
    from rubblebridge.cli import main
    from rubblebridge.run import Run

    def refuse(self, until=None, from_stage=None):
        raise Unsupported("dimension = 1: this engine runs 3-D problems only")

    monkeypatch.setattr(Run, "execute", refuse)
    assert main(["run", str(DATA / "tiny.toml"), "--output", str(tmp_path / "t.h5md")]) == 2
    err = capsys.readouterr().err
    assert "not supported by the chosen backend: dimension = 1" in err and "Traceback" not in err


def test_filler_options_base_declares_the_resolution():
    o = FillerOptions(dx=0.5, h_factor=1.5)
    assert (o.h, o.site_volume(), o.expected_porosity()) == (0.75, 0.125, 0.0)
    with pytest.raises(InputError, match=r"fill.dx: required key missing"):
        FillerOptions.from_mapping({}, where="fill")
    with pytest.raises(InputError, match=r"fill.h_factor = 0.0: must be > 0.0 and <= 4.0"):
        FillerOptions.from_mapping({"dx": 1.0, "h_factor": 0}, where="fill")

    @dataclass(frozen=True)
    class Needs(FillerOptions):  # keyword-only base: a subclass may add a required key
        seed_file: str = opt(doc="a required key of the subclass")

    n = Needs.from_mapping({"dx": 2.0, "seed_file": "x"})
    assert n.h == 2.0 and [f.name for f in dataclasses.fields(Needs)] == ["dx", "h_factor", "seed_file"]


def test_lattice_options_derive_from_the_base():
    L = get_registry().get("filler", "lattice").Options
    assert issubclass(L, FillerOptions)
    assert [f.name for f in dataclasses.fields(L)][:3] == ["dx", "h_factor", "lattice"]
    hcp = L(dx=2.0, lattice="hcp", bulk_porosity=0.3)
    assert hcp.site_volume() == pytest.approx(8.0 / math.sqrt(2.0), rel=1e-15) and hcp.h == 2.0
    assert hcp.expected_porosity() == 0.3
    assert L(dx=2.0, body="monolith-solid", bulk_porosity=0.3).expected_porosity() == 0.0


def test_host_estimates_particles_from_the_filler_options():
    """runfile.particle_estimate reads site_volume() and expected_porosity(), not lattice keys."""
    from rubblebridge.runfile import particle_estimate

    @dataclass(frozen=True)
    class Fcc(FillerOptions):
        def site_volume(self) -> float:  # fcc, dx = nearest-neighbour distance
            return self.dx**3 / math.sqrt(2.0)

        def expected_porosity(self) -> float:
            return 0.25

    n_t, n_p = particle_estimate({"fill": Fcc(dx=0.5)}, shape_volume=1000.0)
    assert n_t == pytest.approx(1000.0 * 0.75 / (0.125 / math.sqrt(2.0)), rel=1e-12) and n_p == 0.0
    assert particle_estimate({"fill": None}, shape_volume=1000.0) is None


@dataclass(frozen=True)
class _PlainOptions(Options):
    dx: float = opt(1.0, gt=0.0, unit="m")   # the key alone is not the contract: the base is


class GoodFiller(FillerBackend):
    name = "good-filler-rb-test"
    Options = FillerOptions

    def fill(self, excised, material, ctx):  # pragma: no cover - registration only
        raise AssertionError


class BadFiller(FillerBackend):
    name = "bad-filler-rb-test"
    Options = _PlainOptions

    def fill(self, excised, material, ctx):  # pragma: no cover - registration only
        raise AssertionError


class BadGravity(GravityBackend):
    name = "bad-gravity-rb-test"
    Options = _PlainOptions

    def compute(self, positions, masses):  # pragma: no cover - registration only
        raise AssertionError


_plugin = backends_plugin


def test_registry_refuses_options_outside_the_role_base():
    reg = build_registry(extra_plugins=[_plugin(GoodFiller)], autoload=False)
    assert reg.get("filler", "good-filler-rb-test") is GoodFiller
    with pytest.raises(PluginError, match=r"filler backend 'bad-filler-rb-test': BadFiller.Options = _PlainOptions "
                                          r"does not derive from rubblebridge.backends.FillerOptions"):
        build_registry(extra_plugins=[_plugin(BadFiller)], autoload=False)
    with pytest.raises(PluginError, match=r"BadGravity.Options = _PlainOptions does not derive from "
                                          r"rubblebridge.backends.GravityOptions"):
        build_registry(extra_plugins=[_plugin(BadGravity)], autoload=False)
    assert all(contract_problem(i.cls) is None for i in get_registry().infos())


def test_default_verify_options_returns_the_overrides():
    from rubblebridge.verify.base import make_solver

    ov = {"t_end": 2e-4, "n_snapshots": 3, "alpha": 1.0}
    out = SolverBackend.verify_options("sound_wave", ov)
    assert out == ov and out is not ov
    solver = make_solver("reference", "sound_wave", ov)   # reference keeps the default
    assert "verify_options" not in type(solver).__dict__
    assert (solver.options.t_end, solver.options.n_snapshots, solver.options.alpha) == (2e-4, 3, 1.0)


def test_stage_context_docstring_names_exactly_its_fields():
    documented = re.findall(r"^\s*\* ``(\w+)``", StageContext.__doc__, flags=re.M)
    assert documented == [f.name for f in dataclasses.fields(StageContext)]
