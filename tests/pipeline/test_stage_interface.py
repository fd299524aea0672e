"""The stage interface (issue #25): a run-file value walks one way, file -> options -> stage ->
solver -> archive, and no stage calls back into the scheduler (Run) except to ask it for an
earlier stage's output (``StageServices.upstream``). Checked at run time with a profiler hook
that records every call of a Run method made while a stage function is on the stack."""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

TINY = Path(__file__).resolve().parents[1] / "data" / "tiny.toml"


def _traced(run, stage_codes: dict, **execute_kw) -> list[tuple[str, str]]:
    """Run ``run.execute(**execute_kw)``; every (stage, Run method) called while that stage's
    function (``stage_codes``: code object -> stage) is on the stack."""
    from rubblebridge.pipeline.run import Run

    run_codes = {f.__code__: name for name, f in vars(Run).items() if hasattr(f, "__code__")}
    active: list[str] = []
    calls: list[tuple[str, str]] = []

    def prof(frame, event, arg):
        code = frame.f_code
        if event == "call":
            if code in stage_codes:
                active.append(stage_codes[code])
            elif code in run_codes and active:
                calls.append((active[-1], run_codes[code]))
        elif event == "return" and code in stage_codes and active:
            active.pop()

    sys.setprofile(prof)
    try:
        run.execute(**execute_kw)
    finally:
        sys.setprofile(None)
    return calls


def _trace_run(tmp_path: Path, speed: float):
    from rubblebridge.archive import Archive
    from rubblebridge.pipeline import stages
    from rubblebridge.pipeline.run import Run

    data = tomllib.loads(TINY.read_text())
    data["impact"]["speed"] = speed
    run = Run.from_dict(data, base_dir=TINY.parent, output=tmp_path / "walk.h5md", progress=False)
    codes = {f.__code__: name for name, f in stages.STAGE_FUNCTIONS.items()}
    return run, Archive(tmp_path / "walk.h5md"), _traced(run, codes)


@pytest.mark.slow
def test_impact_speed_walks_one_way_from_the_run_file_into_the_archive(tmp_path):
    pytest.importorskip("rebound")
    speed = 1234.5
    run, archive, calls = _trace_run(tmp_path, speed)
    # the stages asked the scheduler only for earlier outputs; nothing else of Run was called
    assert calls and {name for _, name in calls} == {"_ensure"}
    assert {stage for stage, _ in calls} >= {"aggregate", "excise", "fill", "impact", "analysis"}
    # the value on its way: options -> the set-up the solver got -> the stage summary -> the trajectory
    assert run.config.options["impact"].speed == speed
    setup = archive.read_stage("impact")
    assert np.linalg.norm(setup.impact_velocity) == pytest.approx(speed, rel=1e-12)
    assert archive.summaries()["impact"]["speed_m_s"] == speed
    first = archive.snapshot(0)
    proj = np.asarray(setup.body.body_id) == 1
    assert np.allclose(np.linalg.norm(first.velocity[proj], axis=1), speed, rtol=1e-12)


def test_the_trace_sees_a_stage_that_reaches_into_the_scheduler(tmp_path, monkeypatch):
    """The check can fail: a stage function that calls a private Run method is reported."""
    pytest.importorskip("rebound")
    from rubblebridge.pipeline import stages
    from rubblebridge.pipeline.run import Run

    original = stages.STAGE_FUNCTIONS["pebbles"]

    def bad_pebbles(svc, resume):
        run = svc.upstream.__self__          # a stage that digs the scheduler out of its services
        run._write_provenance()               # and calls a private method of it
        return original(svc, resume)

    monkeypatch.setitem(stages.STAGE_FUNCTIONS, "pebbles", bad_pebbles)
    data = tomllib.loads(TINY.read_text())
    run = Run.from_dict(data, base_dir=TINY.parent, output=tmp_path / "bad.h5md", progress=False)
    seen = [name for _, name in _traced(run, {bad_pebbles.__code__: "pebbles"}, until="pebbles")]
    assert "_write_provenance" in seen
