"""The documentation: the run-file reference generated from the option declarations is current,
the README stays short and true, and the Sphinx site builds with warnings as errors."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from rubblebridge.runfile import docs

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"


def test_runfile_reference_is_current():
    text = (DOCS / "runfile.md").read_text()
    block = text[text.index(docs.BEGIN) + len(docs.BEGIN): text.index(docs.END)].strip()
    assert block == docs.reference().strip(), "run `python -m rubblebridge.runfile.docs --update docs/runfile.md`"


def test_readme_is_short_with_a_figure_and_links_that_exist():
    text = README.read_text()
    assert len(text.splitlines()) < 200
    figures = re.findall(r'src="([^"]+\.png)"', text)
    assert figures and all((ROOT / f).is_file() for f in figures)
    links = re.findall(r"\]\((docs/[^)#]+)\)", text)
    assert len(links) >= 10 and all((ROOT / link).is_file() for link in links), links


@pytest.mark.slow
def test_docs_build_with_warnings_as_errors(tmp_path):
    """The README's docs command (Sphinx, -W): a broken cross-reference or docstring fails it."""
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(DOCS), str(tmp_path / "html")]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    html = (tmp_path / "html" / "api.html").read_text()
    assert "check_particles" in html and "ImpactSetup" in html   # autodoc ran on the public API
    assert (tmp_path / "html" / "runfile.html").is_file()
    assert "-m sphinx -W -b html docs docs/_build/html" in README.read_text()


def test_readme_commands_match_ci():
    ci = (README.parent / ".ci" / "run").read_text()
    test_cmd = 'bash setup.sh && .venv/bin/python -m pytest -q -m "not very_slow"'
    assert test_cmd in README.read_text() and test_cmd in ci
    assert "bash setup.sh && .venv/bin/rubblebridge run inputs/quickstart.toml" in README.read_text()
