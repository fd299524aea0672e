"""benchmarks/thesis_reproduction.py: the report/table code on synthetic member results (fast),
and the whole script on a tiny geometry (slow): report files, every member in the tables, Q*_S
as a hand interpolation of the CSV gives it, a rerun that skips every member."""

import csv
import json
import math
from pathlib import Path

import pytest
from benchmark_module import load_benchmark

T = load_benchmark("thesis_reproduction")


def _row(variant, set_name, member, speed, q, m, study="series", case="", status="ran", **kw):
    r = {"study": study, "variant": variant, "set": set_name, "case": case, "member": member, "speed_m_s": speed,
         "q_J_per_kg": q, "q_erg_per_g": q * 1e4, "m_lr_fraction": m, "status": status, "error": "",
         "wall_s": 1.0, "target_mass_kg": 1e8, "projectile_mass_kg": 1e5, "n_particles": 23457, "n_projectile": 123,
         "bulk_porosity": 0.3, "void_fraction": 0.15, "fill_k": 0.109, "t_end_s": 0.03, "stop_reason": "t_end",
         "damaged_target_mass_fraction": 0.2, "n_fragments": 3, "archive": f"/x/{member}.h5md"}
    r.update(kw)
    return r


def _hand_qstar(points, level=0.5):
    """The first crossing of level by linear interpolation in Q, from (Q, M_lr) pairs."""
    pts = sorted(points)
    for (q0, m0), (q1, m1) in zip(pts[:-1], pts[1:]):
        if (m0 - level) * (m1 - level) < 0:
            return q0 + (m0 - level) / (m0 - m1) * (q1 - q0), (q0, q1)
    return math.nan, None


META = {"base_file": "inputs/study_body_30m.toml", "radius_m": 30.0, "dx_m": 1.5, "h_factor": 1.0,
        "impactor_radius_m": 3.0, "pebbles": {"n": 150, "alpha": 2.5, "r_min": 4.5, "r_max": 12.0},
        "target_void_fraction": 0.15, "bulk_porosity": 0.3, "profile": "solid-inside", "lattice": "cubic",
        "solver": "lammps-rubble", "t_end_s": 0.15, "stop_when_converged": True, "converge_window": 2.0,
        "gravity": "none", "seed": 2016, "extra_overrides": {}, "angle_deg": 0.0,
        "reference_q_erg_per_g": 2.2e6, "reference_speed_m_s": 559.25, "speeds_m_s": [150.0, 500.0, 2000.0]}


def test_report_tables_from_synthetic_members(tmp_path):
    """Bracketed series (rubble: Q*_S by hand), a series that never falls below 0.5 (solid: 'not
    bracketed', the bound '> max Q' and the ratio bound), a failed member left out of the
    interpolation, the sensitivities' changes in points; all four files written."""
    v = [T.parse_variant("thesis:"), T.parse_variant("gk:material.weibull_m=9,impact.direction=[1, 0, 0]")]
    assert v[1].overrides == {"material.weibull_m": 9, "impact.direction": [1, 0, 0]}
    rows = []
    for var, scale in (("thesis", 1.0), ("gk", 0.1)):
        rows += [_row(var, "rubble", f"0{i}_speed_{s}", s, q * scale, m) for i, (s, q, m) in
                 enumerate([(150, 16.0, 0.99), (500, 180.0, 0.81), (800, 460.0, 0.62), (1200, 1030.0, 0.41),
                            (2000, 2860.0, 0.12)])]
        rows.append(_row(var, "rubble", "05_speed_3000", 3000, math.nan, math.nan, status="failed",
                         error="SolverError: boom"))
        rows += [_row(var, "monolith-solid", f"0{i}_speed_{s}", s, q, m) for i, (s, q, m) in
                 enumerate([(150, 11.0, 1.0), (2000, 2000.0, 0.93)])]
        base_m = 0.95
        for case, m, extra in (("base", base_m, {}), ("Y_i0_div10", 0.88, {}), ("mu_i_0", 0.94, {}),
                               ("solid_outside", 0.90, {"n_particles": 23100, "fill_k": 0.2})):
            rows.append(_row(var, "rubble", case, 559.25, 220.0, m, study="sensitivity", case=case, **extra))
    res = T.summarise(rows, v, dict(META))
    paths = T.write_outputs(res, tmp_path)
    assert {p.name for p in paths} == {"report.md", "results.csv", "results.json", "mlr_vs_q.png"}
    assert all(p.stat().st_size > 0 for p in paths)

    rub = res["variants"][0]["series"]["rubble"]["qstar"]
    q_hand, br = _hand_qstar([(460.0, 0.62), (1030.0, 0.41), (16.0, 0.99), (180.0, 0.81), (2860.0, 0.12)])
    assert rub["bracketed"] and rub["q_star_J_per_kg"] == pytest.approx(q_hand, rel=1e-12)
    assert (rub["q_star_lo_J_per_kg"], rub["q_star_hi_J_per_kg"]) == br == (460.0, 1030.0)
    assert rub["ratio_to_thesis"] == pytest.approx([q_hand * 1e4 / 5.1e6, q_hand * 1e4 / 6.1e6])
    sol = res["variants"][0]["series"]["monolith-solid"]["qstar"]
    assert not sol["bracketed"] and sol["bound"] == ">" and sol["bound_erg_per_g"] == pytest.approx(2000.0 * 1e4)
    assert sol["ratio_to_thesis"] == pytest.approx([2e7 / 1.29e6])
    assert res["n_failed"] == 2

    sens = {c["case"]: c for c in res["variants"][0]["sensitivities"]}
    assert sens["Y_i0_div10"]["delta_points"] == pytest.approx(-7.0)
    assert sens["mu_i_0"]["delta_points"] == pytest.approx(-1.0)
    assert sens["solid_outside"]["delta_points"] == pytest.approx(-5.0)
    assert sens["Y_i0_div10"]["same_body_as_base"] is True and sens["solid_outside"]["same_body_as_base"] is False
    assert sens["solid_outside"]["same_excised_pile_as_base"] is True

    md = (tmp_path / "report.md").read_text()
    for needle in ("164 m", "R_imp 4 m", "5.5 km/s", "2.54", "6.86-32.8", "7e5", "## Sensitivities",
                   "**not bracketed**: > 2e+07", "> 15.50", "SolverError: boom", "-7.0", "M_lr -14 %",
                   "93.3 % vs 97.6 %", "Self-gravity is off", f"{q_hand * 1e4:.3g}", "[4.6e+06, 1.03e+07]"):
        assert needle in md, needle
    for r in rows:  # every member in the report's tables
        if r["study"] == "series":
            assert f"| {r['member']} |" in md
    # CSV and JSON hold every member; the JSON's Q*_S is the hand value
    with (tmp_path / "results.csv").open() as fh:
        got = list(csv.DictReader(fh))
    assert len(got) == len(rows) and set(got[0]) == set(T.CSV_COLUMNS)
    js = json.loads((tmp_path / "results.json").read_text())
    assert js["variants"][0]["series"]["rubble"]["qstar"]["q_star_J_per_kg"] == pytest.approx(q_hand, rel=1e-12)
    assert js["variants"][1]["series"]["rubble"]["qstar"]["q_star_J_per_kg"] == pytest.approx(q_hand * 0.1, rel=1e-12)
    assert js["thesis_q_star_erg_per_g"]["rubble"] == [5.1e6, 6.1e6]


def test_variant_and_geometry_helpers():
    from rubblebridge.errors import InputError

    with pytest.raises(InputError, match="NAME"):
        T.parse_variant("a/b:material.mu_i=0")
    with pytest.raises(InputError, match="KEY=VALUE"):
        T.parse_variant("x:material.mu_i")
    assert T.parse_variant("x").overrides == {}
    peb = {"n": 150, "alpha": 2.5, "r_min": 4.5, "r_max": 12.0}
    assert T.scale_pebbles(peb, 30.0, 30.0, 1.5) == peb  # the quickstart's own geometry is unchanged
    small = T.scale_pebbles(peb, 30.0, 7.0, 1.0)
    assert small["r_min"] >= 3.0 and small["r_max"] <= 3.5 and small["r_max"] > small["r_min"]
    with pytest.raises(InputError, match="6 dx"):
        T.scale_pebbles(peb, 30.0, 6.0, 1.0)
    # Q = 1/2 M_imp v^2 / M_tar at the reference speed, masses from the lattice projectile and the porosity
    data = {"fill": {"dx": 1.5, "bulk_porosity": 0.3}, "impact": {"radius": 3.0}, "shape": {"radius": 30.0}}
    v = T.reference_speed(data, 2.2e6)
    n_p = len(T.sites_in_ball(3.0, 1.5, "cubic"))
    q = 0.5 * n_p * 1.5**3 * v**2 / (0.7 * 4 / 3 * math.pi * 30.0**3)
    assert q * 1e4 == pytest.approx(2.2e6, rel=1e-12) and 500 < v < 600


def test_similarity_scales_the_flaw_density_of_grady_kipp_variants_only():
    """--physical-radius: weibull_k x (R_phys / R)^3 for a Grady-Kipp material (the default),
    nothing for the model as written; recorded in meta; without the option nothing changes."""
    from rubblebridge import runfile
    from rubblebridge.runfile import read_toml

    _, base = read_toml(T.DEFAULT_BASE)
    base_dir = T.DEFAULT_BASE.parent
    meta = {"radius_m": 30.0}
    k0 = runfile.parse(base, base_dir=base_dir).material.weibull_k
    gk = T.similarity_flaws(base, base_dir, meta, "default", 164.0)
    assert runfile.parse(gk, base_dir=base_dir).material.weibull_k == pytest.approx(k0 * (164.0 / 30.0) ** 3, rel=1e-12)
    assert meta["similarity"]["default"]["k_factor"] == pytest.approx(163.4, rel=1e-3)
    thesis = T.apply_overrides(base, {"material.name": "olivine-thesis"})
    assert T.similarity_flaws(thesis, base_dir, meta, "thesis", 164.0) == thesis and "thesis" not in meta["similarity"]
    assert T.similarity_flaws(base, base_dir, {"radius_m": 30.0}, "default", None) == base


@pytest.mark.slow
def test_tiny_study_end_to_end(tmp_path, capsys):
    """R 7 m, dx 1 m (the smallest sphere with 3 dx <= r_min < r_max <= R/2), 2 m projectile at 300 and
    4000 m/s on the reference solver for 3 ms, and the 4 sensitivity runs: 10 members, ~20-35 s on 2
    busy cores. Measured: M_lr 1.0 at 300 m/s and <= 0.01 at 4000 m/s on every body."""
    pytest.importorskip("rebound")
    out = tmp_path / "study"
    argv = ["--output", str(out), "--radius", "7", "--dx", "1", "--impactor-radius", "2", "--speeds", "300,4000",
            "--solver", "reference", "--t-end", "3e-3", "--variant", "thesis:"]
    assert T.main(argv) == 0
    first = capsys.readouterr().out
    assert first.count("wall ") == 10 and "skipped" not in first
    for name in ("report.md", "results.csv", "results.json", "mlr_vs_q.png"):
        assert (out / name).stat().st_size > 0, name
    with (out / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    series = [r for r in rows if r["study"] == "series"]
    assert len(series) == 6 and len([r for r in rows if r["study"] == "sensitivity"]) == 4
    assert all(r["status"] == "ran" and Path(r["archive"]).exists() for r in rows)
    md = (out / "report.md").read_text()
    js = json.loads((out / "results.json").read_text())
    for set_name in ("monolith-solid", "monolith-random", "rubble"):
        pts = [(float(r["q_J_per_kg"]), float(r["m_lr_fraction"])) for r in series if r["set"] == set_name]
        q_hand, br = _hand_qstar(pts)
        e = js["variants"][0]["series"][set_name]["qstar"]
        if br is None:
            assert not e["bracketed"]
        else:
            assert e["q_star_J_per_kg"] == pytest.approx(q_hand, rel=1e-9)
            assert [e["q_star_lo_J_per_kg"], e["q_star_hi_J_per_kg"]] == pytest.approx(list(br))
        for r in series:
            if r["set"] == set_name:
                assert f"| {r['member']} |" in md
    # the three sets share one excised pile, the speeds of a set one body, Y_i0 / mu_i rebuild the same body
    assert len({r["void_fraction"] for r in rows}) == 1
    sens = {c["case"]: c for c in js["variants"][0]["sensitivities"]}
    assert sens["Y_i0_div10"]["same_body_as_base"] and sens["mu_i_0"]["same_body_as_base"]
    assert js["meta"]["y_i0_Pa"]["thesis"] == pytest.approx(9e7)
    assert float(next(r for r in rows if r["case"] == "base")["q_erg_per_g"]) == pytest.approx(2.2e6, rel=0.01)
    # a rerun skips every member and gives the same table
    assert T.main(argv) == 0
    second = capsys.readouterr().out
    assert second.count("complete, skipped") == 10 and "wall " not in second
    with (out / "results.csv").open() as fh:
        again = list(csv.DictReader(fh))
    assert [(r["member"], r["q_J_per_kg"], r["m_lr_fraction"]) for r in again] == \
        [(r["member"], r["q_J_per_kg"], r["m_lr_fraction"]) for r in rows]
