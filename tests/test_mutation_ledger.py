"""mutation/run.py's ledger (mutation/RESULTS.json): which results a report takes, and how.

`make mutation` runs for hours here, module by module; the ledger keeps each module's last result
so that the runs add up to one report. These tests drive the scoring with a made-up project (a
module, a ledger, EQUIVALENT.txt and a work directory in tmp_path), without mutmut.
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

import pytest

RUN_PY = Path(__file__).resolve().parent.parent / "mutation" / "run.py"
CONFIG = {"safety": ["pkg/guard.py"], "rest_goal": 0.9, "tests": {}, "defaults": {}}
GROUPS = {"guard": (("tests/test_guard.py",), ["pkg/guard.py"])}


@pytest.fixture
def run(tmp_path, monkeypatch):
    """mutation/run.py as a module, its project root, ledger and EQUIVALENT.txt in tmp_path."""
    spec = importlib.util.spec_from_file_location("mutation_run_under_test", RUN_PY)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)  # its dataclass looks itself up there
    spec.loader.exec_module(module)
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "guard.py").write_text("def guard(x):\n    return x > 0\n")
    monkeypatch.setattr(module, "ROOT", tmp_path)
    monkeypatch.setattr(module, "LEDGER", tmp_path / "RESULTS.json")
    monkeypatch.setattr(module, "EQUIVALENT", tmp_path / "EQUIVALENT.txt")
    return module


def _entry(run, tmp_path, *, epoch=100.0, digest=None, equivalents=True):
    """A ledger entry of pkg/guard.py: 10 mutants, 8 killed, one survivor and one equivalent."""
    entry = {"source_sha256": digest or run.source_digest(tmp_path / "pkg" / "guard.py"),
             "measured": "2026-12-22 09:00 UTC", "measured_epoch": epoch, "group": "guard", "seconds": 60.0,
             "total": 10, "killed": 8,
             "survivors": [["pkg.guard.x_guard__mutmut_1", "survived", "aaaaaaaaaa", ["-    return x > 0",
                                                                                     "+    return x >= 0"]]]}
    if equivalents:
        entry["equivalents"] = [["pkg.guard.x_guard__mutmut_2", "survived", "bbbbbbbbbb",
                                 ["-    return x > 0", "+    return x > 1"]]]
    else:  # an entry of the first ledger: its equivalent mutants only as a count
        entry["equivalent"] = 1
    return entry


def _score(run, tmp_path, ledger):
    return run.score(CONFIG, GROUPS, {"guard": tmp_path / ".work" / "guard"}, {}, ledger)


def test_a_module_is_scored_from_the_ledger_and_its_mutants_judged_against_equivalent_txt_as_it_is_now(run, tmp_path):
    (tmp_path / "EQUIVALENT.txt").write_text("bbbbbbbbbb pkg.guard.x_guard__mutmut_2 | x > 1 is x > 0 here\n")
    scores, _, stale, updates = _score(run, tmp_path, {"pkg/guard.py": _entry(run, tmp_path)})
    (s,) = scores
    assert (s.ran, s.stale, s.total, s.killed, s.equivalent, s.counted) == (True, False, 10, 8, 1, 9)
    assert [name for name, *_ in s.survivors] == ["pkg.guard.x_guard__mutmut_1"] and s.survivors[0][3]  # safety
    assert stale == [] and updates == {}  # nothing new to save
    assert run.goals(CONFIG, scores) == ["pkg/guard.py: 1 mutant(s) of a safety path survived",
                                         "pkg/guard.py: 88.9 % killed < 90 %"]

    # the equivalent line removed: that mutant is a survivor again, without running anything
    (tmp_path / "EQUIVALENT.txt").write_text("")
    (s,) = _score(run, tmp_path, {"pkg/guard.py": _entry(run, tmp_path)})[0]
    assert (s.equivalent, s.counted, len(s.survivors)) == (0, 10, 2)
    # a line added for the survivor: it counts as equivalent, and the module meets its goal
    (tmp_path / "EQUIVALENT.txt").write_text("aaaaaaaaaa pkg.guard.x_guard__mutmut_1 | reason\n"
                                             "bbbbbbbbbb pkg.guard.x_guard__mutmut_2 | reason\n")
    scores = _score(run, tmp_path, {"pkg/guard.py": _entry(run, tmp_path)})[0]
    assert (scores[0].killed, scores[0].counted, scores[0].score) == (8, 8, 1.0)
    assert run.goals(CONFIG, scores) == []


def test_a_line_that_matches_no_mutant_of_a_module_known_by_name_is_reported_stale(run, tmp_path):
    (tmp_path / "EQUIVALENT.txt").write_text("bbbbbbbbbb pkg.guard.x_guard__mutmut_2 | reason\n"
                                             "cccccccccc pkg.guard.x_guard__mutmut_9 | no longer a survivor\n")
    stale = _score(run, tmp_path, {"pkg/guard.py": _entry(run, tmp_path)})[2]
    assert stale == ["cccccccccc pkg.guard.x_guard__mutmut_9 | no longer a survivor"]
    # an entry of the first ledger has only a count of its equivalent mutants: no line is judged stale
    scores, _, stale, _ = _score(run, tmp_path, {"pkg/guard.py": _entry(run, tmp_path, equivalents=False)})
    assert stale == [] and scores[0].equivalent == 1


def test_a_module_changed_since_its_mutants_were_made_is_stale_and_fails_its_goal(run, tmp_path):
    (tmp_path / "EQUIVALENT.txt").write_text("aaaaaaaaaa pkg.guard.x_guard__mutmut_1 | reason\n"
                                             "bbbbbbbbbb pkg.guard.x_guard__mutmut_2 | reason\n")
    ledger = {"pkg/guard.py": _entry(run, tmp_path)}
    assert run.goals(CONFIG, _score(run, tmp_path, ledger)[0]) == []
    (tmp_path / "pkg" / "guard.py").write_text("def guard(x):\n    return x >= 0\n")
    scores, diffs, *_ = _score(run, tmp_path, ledger)
    assert scores[0].stale
    assert run.goals(CONFIG, scores) == ["pkg/guard.py: changed since its mutants were made: run it again"]
    assert "2026-12-22 09:00 UTC, STALE: the module changed since" in run.report(CONFIG, GROUPS, scores, diffs, [], 2)


def test_a_module_in_neither_place_is_not_run(run, tmp_path):
    scores = _score(run, tmp_path, {})[0]
    assert not scores[0].ran
    assert run.goals(CONFIG, scores) == ["pkg/guard.py: not run (no results in mutation/.work/guard; none in "
                                         "RESULTS.json)"]


def _workdir_results(tmp_path, codes: dict, mtime: float) -> Path:
    workdir = tmp_path / ".work" / "guard"
    meta = workdir / "mutants" / "pkg" / "guard.py.meta"
    meta.parent.mkdir(parents=True)
    meta.write_text(json.dumps({"exit_code_by_key": codes}))
    os.utime(meta, (mtime, mtime))
    return workdir


def test_a_work_directory_older_than_the_ledger_or_unfinished_or_under_way_does_not_replace_it(run, tmp_path):
    (tmp_path / "EQUIVALENT.txt").write_text("")
    ledger = {"pkg/guard.py": _entry(run, tmp_path, epoch=2000.0)}
    workdir = _workdir_results(tmp_path, {"pkg.guard.x_guard__mutmut_1": 1}, mtime=1000.0)  # older: a pulled ledger
    s = _score(run, tmp_path, ledger)[0][0]
    assert (s.total, s.measured, s.note) == (10, "2026-12-22 09:00 UTC", "")

    meta = workdir / "mutants" / "pkg" / "guard.py.meta"
    meta.write_text(json.dumps({"exit_code_by_key": {"pkg.guard.x_guard__mutmut_1": None}}))  # newer, cut off
    scores, diffs, _, updates = _score(run, tmp_path, ledger)
    assert (scores[0].total, scores[0].note, updates) == (10, "the run in mutation/.work/guard did not finish", {})
    assert "from RESULTS.json: the run in mutation/.work/guard did not finish" in run.report(
        CONFIG, GROUPS, scores, diffs, [], 2)
    del ledger["pkg/guard.py"]
    scores = _score(run, tmp_path, ledger)[0]
    assert run.goals(CONFIG, scores) == ["pkg/guard.py: not run (the run in mutation/.work/guard did not finish; "
                                         "none in RESULTS.json)"]

    meta.write_text(json.dumps({"exit_code_by_key": {"pkg.guard.x_guard__mutmut_1": 1}}))  # a --retest rewriting it
    (workdir / run.RUNNING).write_text(f"{os.getpid()}\n")  # a live process holds the marker
    s = _score(run, tmp_path, {"pkg/guard.py": _entry(run, tmp_path, epoch=0.0)})[0][0]
    assert (s.total, s.note) == (10, "a run in mutation/.work/guard is under way")


def test_saving_merges_into_the_ledger_as_it_is_on_disk_and_leaves_no_partial_file(run, tmp_path):
    ledger = tmp_path / "RESULTS.json"
    ledger.write_text(json.dumps({"a.py": {"total": 1}, "b.py": {"total": 2}}))
    run.save_ledger({"b.py": {"total": 3}, "c.py": {"total": 4}}, tmp_path / ".work")
    assert json.loads(ledger.read_text()) == {"a.py": {"total": 1}, "b.py": {"total": 3}, "c.py": {"total": 4}}
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("RESULTS")) == ["RESULTS.json"]
    before = ledger.read_text()
    run.save_ledger({}, tmp_path / ".work")  # nothing new: the file is not rewritten
    assert ledger.read_text() == before
