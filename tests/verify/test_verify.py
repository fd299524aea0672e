"""The verification suite on the reference engine, and its framework (records, skips, CLI)."""

from __future__ import annotations

import argparse
import json
import math

import pytest

from rubblebridge.verify import PROBLEMS, Record, Skipped, Unsupported, run_problem, run_suite
from rubblebridge.verify import cli
from rubblebridge.verify.base import all_passed, counts

FAST = ["kernel", "gravity_coupling", "conservation", "lithostatic_sphere", "grueneisen_release",
        "collins_intact_uniaxial", "collins_damaged_uniaxial", "ivanov_damage_uniaxial",
        "tension_damaged_no_tension", "tension_pmin_spall", "tension_principal_spall", "tension_grady_kipp"]
SLOW = ["elastic_wave", "elastic_wave_h_dx", "planar_shock_1kms", "planar_shock_2kms", "planar_shock_5kms",
        "tension_intact_spall"]
#: problems whose reference pass waits for the reference solver's corrected gradient (MODEL §8)
NEEDS_CORRECTED_GRADIENT = ["porous_gradient_identity"]
#: the issue's tolerances; the problems must not be looser
MAX_TOL = {"kernel": 1e-3, "elastic_wave": 0.02, "elastic_wave_h_dx": 0.03, "shock_speed_m_s": 0.03,
           "pressure_Pa": 0.05, "lithostatic_sphere": 0.10, "momentum": 1e-10, "energy": 0.01,
           "gravity_coupling": 1e-9, "grueneisen_release": 0.02, "collins_intact_uniaxial": 0.05,
           "collins_damaged_uniaxial": 0.05, "ivanov_damage_uniaxial": 0.02,
           "tension_damaged_no_tension": 0.05, "porous_gradient_identity": 0.02,
           "tension_intact_spall": 0.05,
           # sudden failure: two Courant steps of failure time (rubblebridge.verify.fracture)
           "tension_pmin_spall": 0.10, "tension_principal_spall": 0.10,
           # growth rate to round-off (1e-6); first activation to half a snapshot interval + a step
           "tension_grady_kipp": 0.03}


def reference_has_corrected_gradient() -> bool:
    from rubblebridge.plugins import get_registry

    cls = get_registry().get("solver", "reference")
    return "gradient_correction" in {f.name for f in __import__("dataclasses").fields(cls.Options)}


def test_registry_holds_the_issue_problems():
    assert set(PROBLEMS) == set(FAST + SLOW + NEEDS_CORRECTED_GRADIENT)


def _check_tolerance(r: Record):
    if r.problem.startswith("planar_shock"):
        limit = MAX_TOL.get(r.quantity, 0.05)
    elif r.problem == "conservation":
        limit = MAX_TOL["momentum" if "momentum" in r.quantity else "energy"]
    else:
        limit = MAX_TOL[r.problem]
    assert r.tolerance <= limit, r


@pytest.mark.parametrize("name", FAST)
def test_fast_problems_pass_on_reference(name, tmp_path):
    records = run_problem(name, "reference", tmp_path)
    assert records
    for r in records:
        _check_tolerance(r)
        assert r.passed, r


@pytest.mark.slow
@pytest.mark.parametrize("name", SLOW)
def test_slow_problems_pass_on_reference(name, tmp_path):
    records = run_problem(name, "reference", tmp_path)
    for r in records:
        _check_tolerance(r)
        assert r.passed, r


def test_porous_problem_on_reference(tmp_path):
    """Passes with the corrected gradient (the reference's default once it has the
    option); fails with the plain one (checked in test_verify_broken.py)."""
    records = run_problem("porous_gradient_identity", "reference", tmp_path)
    for r in records:
        _check_tolerance(r)
    if not reference_has_corrected_gradient():
        pytest.xfail("the reference solver has no gradient_correction option yet (plain gradient)")
    assert all(r.passed for r in records), records


def test_record_compare():
    r = Record.compare("p", "q", 1.02, 1.0, 0.03)
    assert r.passed and r.rel_error == pytest.approx(0.02)
    assert not Record.compare("p", "q", 1.05, 1.0, 0.03).passed
    assert not Record.compare("p", "q", math.nan, 1.0, 0.03).passed
    z = Record.compare("p", "q", 1e-11, 0.0, 1e-10, scale=1.0)
    assert z.passed and z.to_dict()["rel_error"] == 1e-11
    assert Record.compare("p", "q", math.nan, 1.0, 0.03).to_dict()["value"] is None  # valid JSON


def test_skip_is_neither_pass_nor_fail(tmp_path):
    with pytest.raises(Unsupported, match="own kernel"):
        run_problem("kernel", "some-engine", tmp_path)
    out = run_suite("some-engine", ["kernel"], tmp_path)
    assert len(out) == 1 and isinstance(out[0], Skipped)
    assert out[0].passed is None and out[0].skipped
    d = out[0].to_dict()
    assert d["skipped"] is True and d["passed"] is None and "kernel" in d["reason"]
    fail = Record.compare("x", "q", 2.0, 1.0, 0.1)
    ok = Record.compare("x", "q", 1.0, 1.0, 0.1)
    assert counts([ok, fail, out[0]]) == (1, 1, 1)
    assert all_passed([ok, out[0]]) and not all_passed([fail, out[0]])


def test_cli_json_records_skips_as_skipped(capsys, tmp_path):
    p = argparse.ArgumentParser()
    cli.configure(p)
    args = p.parse_args(["--json", "--problem", "kernel", "--problem", "gravity_coupling",
                         "--workdir", str(tmp_path)])
    assert cli.main(args) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["problem"] for r in rows} == {"kernel", "gravity_coupling"}
    assert set(rows[0]) >= {"problem", "quantity", "value", "expected", "rel_error", "tolerance", "passed",
                            "skipped"}
    assert all(r["skipped"] is False and r["passed"] is True for r in rows)
    args = p.parse_args(["--json", "--engine", "other", "--problem", "kernel"])
    assert cli.main(args) == 0  # a skip is not a failure ...
    rows = json.loads(capsys.readouterr().out)
    assert rows == [{"problem": "kernel", "skipped": True, "passed": None, "reason": rows[0]["reason"]}]
    args = p.parse_args(["--engine", "other", "--problem", "kernel"])
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert "SKIP (the reference engine runs this problem)" in out   # ... and not a pass
    assert "0 passed, 0 failed, 1 skipped" in out


def test_cli_fails_on_a_failed_record_beside_skips(monkeypatch, capsys):
    import rubblebridge.verify.cli as c

    monkeypatch.setattr(c, "run_suite", lambda *a: [Record.compare("x", "q", 2.0, 1.0, 0.1),
                                                    Skipped("y", "cannot")])
    p = argparse.ArgumentParser()
    c.configure(p)
    assert c.main(p.parse_args([])) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "0 passed, 1 failed, 1 skipped" in out
