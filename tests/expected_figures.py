"""The measured figures the tests hold to about 2x, kept in one file: tests/figures.json.

A deterministic figure (an accuracy against Radau, a tracking error, a fixed-vs-float difference)
is checked against what it measured when it was last recorded, not against a round number far
above it: ``at_most(name, x)`` holds x <= 2 x recorded (errors, which may shrink), ``about(name,
x)`` also x >= recorded / 2 (figures a bug could zero). A figure that changes on purpose is
recorded again by one command, and the diff of figures.json shows the change:

    .venv/bin/python -m tests.update_figures      # = pytest --update-figures on the tests using it
"""

from __future__ import annotations

import json
from pathlib import Path

PATH = Path(__file__).with_name("figures.json")
FACTOR = 2.0
UPDATING = False  # set by conftest.py from --update-figures
_measured: dict[str, float] = {}
_recorded: dict[str, float] | None = None


def recorded(name: str) -> float:
    global _recorded
    if _recorded is None:
        _recorded = json.loads(PATH.read_text())["figures"]
    if name not in _recorded:
        raise KeyError(f"no figure {name!r} in {PATH.name}: record it with `python -m tests.update_figures`")
    return _recorded[name]


def _record(name: str, measured: float) -> bool:
    """In update mode, keep the measurement (the check then passes); else False."""
    if UPDATING:
        _measured[name] = float(measured)
    return UPDATING


def at_most(name: str, measured: float, factor: float = FACTOR) -> None:
    """measured <= factor x the recorded figure (an error: smaller is fine)."""
    if _record(name, measured):
        return
    limit = factor * recorded(name)
    assert measured <= limit, (f"{name} = {measured:.6g} > {factor:g} x {recorded(name):.6g} recorded in "
                               f"{PATH.name} (if on purpose: python -m tests.update_figures)")


def about(name: str, measured: float, factor: float = FACTOR) -> None:
    """recorded / factor <= measured <= factor x recorded (a positive figure)."""
    if _record(name, measured):
        return
    want = recorded(name)
    assert want / factor <= measured <= factor * want, (
        f"{name} = {measured:.6g}, recorded {want:.6g} in {PATH.name}: not within {factor:g}x "
        f"(if on purpose: python -m tests.update_figures)")


def write() -> dict[str, tuple[float | None, float]]:
    """Merge this session's measurements into figures.json; {name: (old, new)} of the changes."""
    data = json.loads(PATH.read_text()) if PATH.exists() else {"figures": {}}
    old = data.setdefault("figures", {})
    new = {name: float(f"{value:.4g}") for name, value in _measured.items()}  # 4 digits: a 2x check
    changes = {name: (old.get(name), value) for name, value in new.items() if old.get(name) != value}
    data["figures"] = dict(sorted({**old, **new}.items()))
    PATH.write_text(json.dumps(data, indent=2) + "\n")
    return changes
