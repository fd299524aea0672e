"""``rubblebridge crossval``: the report files, the side-by-side table, skips shown as skips."""

from __future__ import annotations

import csv

import pytest

from rubblebridge.verify import Record, Skipped
from rubblebridge.verify import crossval as cv


def test_crossval_writes_the_report(tmp_path):
    res = cv.crossval(["reference"], tmp_path, ["kernel", "grueneisen_release"], impact=True)
    for f in ("report.md", "records.csv", "impact.csv", "ejecta_speeds.csv", "curves.csv", "impact.png"):
        assert (tmp_path / f).is_file(), f
    text = (tmp_path / "report.md").read_text()
    assert "| grueneisen_release | pass" in text and "## Small impact" in text
    rows = list(csv.DictReader(open(tmp_path / "records.csv")))
    g = [r for r in rows if r["problem"] == "grueneisen_release"]
    assert len(g) == 1 and g[0]["status"] == "pass" and float(g[0]["rel_error"]) < 0.02
    imp = {r["metric"]: float(r["value"]) for r in csv.DictReader(open(tmp_path / "impact.csv"))
           if r["engine"] == "reference" and r["metric"] != "error"}
    # the reference conserves energy in the impact to its integration error (problem `conservation`)
    assert abs(imp["energy_change_rel"]) < 3e-3
    assert imp["n_particles"] == res["impacts"]["reference"]["n_particles"]


def test_unknown_engine_is_an_input_error(tmp_path):
    from rubblebridge.errors import InputError

    with pytest.raises(InputError, match="not an available solver engine"):
        cv.crossval(["no-such-engine"], tmp_path, ["kernel"], impact=False)


def test_report_shows_a_skip_where_the_reference_passes(tmp_path):
    ok = Record.compare("grueneisen_release", "centre_pressure_from_momentum_Pa", 1.0, 1.0, 0.02)
    bad = Record.compare("grueneisen_release", "centre_pressure_from_momentum_Pa", 0.7, 1.0, 0.02)
    results = {
        "reference": [{"problem": "grueneisen_release", "records": [ok], "artifacts": {}, "wall_s": 1.0},
                      {"problem": "kernel", "records": [ok], "artifacts": {}, "wall_s": 0.1}],
        "eng-a": [{"problem": "grueneisen_release", "records": [bad], "artifacts": {}, "wall_s": 1.0},
                  {"problem": "kernel", "records": [Skipped("kernel", "own kernel")], "artifacts": {},
                   "wall_s": 0.0}],
    }
    text = cv.write_markdown(results, {}, [], tmp_path, 2.0)
    assert "**SKIP, reference passes**: own kernel" in text
    assert "**FAIL** 0.3/0.02" in text
    assert "Grueneisen term off the Hugoniot (fails: `grueneisen_release`)" in text
    assert "callable kernel (reference only) (skipped: `kernel`)" in text
    # the spread between the engines, relative to the analytic answer
    assert "| grueneisen_release | centre_pressure_from_momentum_Pa | 1 | 1 | 0.7 | 0.3 |" in text


def test_a_hung_engine_fails_its_problem_at_the_time_limit(tmp_path, monkeypatch):
    import time as _time

    from rubblebridge.verify.base import Problem

    class Hang(Problem):
        name = "hang"

        def setup(self, engine):  # pragma: no cover - run() is overridden
            raise NotImplementedError

        def evaluate(self, snapshots, result, setup):  # pragma: no cover
            return []

        def run(self, engine, workdir):
            while True:
                _time.sleep(0.01)

    monkeypatch.setattr(cv, "get_problem", lambda name: Hang())
    t0 = _time.perf_counter()
    (entry,) = cv.run_problems("reference", ["hang"], tmp_path, limit_s=0.5)
    assert _time.perf_counter() - t0 < 5.0
    (r,) = entry["records"]
    assert not r.skipped and not r.passed and "per-problem limit" in r.note
