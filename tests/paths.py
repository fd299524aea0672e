"""Paths every test uses, wherever it sits in tests/ (``pythonpath = ["tests"]``)."""

from __future__ import annotations

from pathlib import Path

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
DATA = TESTS / "data"
TINY = DATA / "tiny.toml"
INPUTS = ROOT / "inputs"
