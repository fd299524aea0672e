"""A small deterministic run of the run-file fuzzer (benchmarks/fuzz_runfile.py): 100
mutated copies of the shipped run files through ``validate`` (in-process), 3 of them
also through the CLI subprocess. Properties: no traceback, never exit 1, every refusal
one line naming its key in <= 300 characters; invalid-by-construction files refused."""

from pathlib import Path

import pytest
from benchmark_module import load_benchmark

F = load_benchmark("fuzz_runfile")


def test_fuzz_subset(tmp_path):
    s = F.fuzz(100, seed=2016, cli_sample=3, workdir=tmp_path)
    assert s["failures"] == [] and s["cli_mismatch"] == [], s["failures"][:5]
    assert s["tracebacks"] == 0 and s["exit1"] == 0 and s["other_exit"] == 0
    assert s["longest_message"] <= F.MESSAGE_LIMIT
    # the subset is not trivial: most mutations are refused, and every kind is drawn
    assert s["exit2"] >= 60 and s["expected_invalid"] >= 50
    assert len(s["by_kind"]) >= 12


def _judge(content, keys, expect="invalid", rc=2, stderr=None):
    m = F.Mutation("t", "t", content, keys, expect)
    return F.judge(m, rc, stderr if stderr is not None else "")


def test_judge_fails_on_what_it_must_catch():
    """The checker itself: each property failing on purpose is reported."""
    assert "exit 1" in _judge("", ["impact.speed"], rc=1, stderr="rubblebridge: failed: TypeError: x\n").problems
    assert "traceback" in _judge("", ["x"], stderr="Traceback (most recent call last):\n").problems
    assert "message does not name the key" in _judge(
        "", ["impact.speed"], stderr="rubblebridge: error: must be a number\n").problems
    long = "rubblebridge: error: impact.speed = " + "9" * 400 + "\n"
    assert any("characters" in p for p in _judge("", ["impact.speed"], stderr=long).problems)
    assert "invalid file accepted" in _judge("", ["impact.speed"], rc=0).problems
    assert "valid file refused" in _judge("", [], expect="valid",
                                          stderr="rubblebridge: error: x: bad\n").problems
    ok = _judge("", ["impact.speed"], stderr="rubblebridge: error: impact.speed = 3e8: must be below c\n")
    assert ok.problems == []


@pytest.mark.parametrize("content, key", [
    ("seed = " + "9" * 5000 + "\n", "line 1"),
    ("[impact]\nspeed = " + "[" * 500 + "]" * 500 + "\n", "impact.speed"),
    (b"seed = 1\n\xff\n", "line 2"),
])
def test_hostile_files_named(tmp_path, content, key):
    p = tmp_path / "r.toml"
    p.write_bytes(content if isinstance(content, bytes) else content.encode())
    rc, err = F.validate_in_process(p)
    assert rc == 2 and key in err and "Traceback" not in err, err


def test_fuzz_catches_a_broken_reader(tmp_path, monkeypatch):
    """With the plain reader of before (no guard for 4300-digit integers, deep nesting or bad
    UTF-8) the same fuzz subset reports exit-1 failures: the properties can fail."""
    import tomllib

    from rubblebridge.runfile import config

    def plain(path, what="run file"):
        text = Path(path).read_text()
        return text, tomllib.loads(text)

    monkeypatch.setattr(config, "read_toml", plain)   # the reader runfile.load calls
    s = F.fuzz(100, seed=2016, cli_sample=0, workdir=tmp_path)
    assert s["exit1"] >= 3 and any("exit 1" in f["problems"] for f in s["failures"])
