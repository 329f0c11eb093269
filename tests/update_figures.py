"""Record the tests' measured figures again: `.venv/bin/python -m tests.update_figures [pytest args]`.

Runs the tests that hold figures (those using tests/expected_figures.py) with --update-figures,
which writes what they measure into tests/figures.json; the diff of that file shows what changed.
Do it when a figure changes on purpose (a retuned law, a new integrator), not to make a test pass.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent


def figure_test_files() -> list[str]:
    return sorted(str(p) for p in TESTS.glob("test_*.py") if "expected_figures" in p.read_text())


def main(argv: list[str]) -> int:
    return int(pytest.main(["-q", "-p", "no:cacheprovider", "--update-figures", *figure_test_files(), *argv]))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
