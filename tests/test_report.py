"""``python -m hil report --quick``: the page is written and its figures are the runs' own.

The quick report runs a subset of the experiments (hil/report.py); its figures are deterministic
and are checked here against what the same runs give elsewhere in the suite (the README's table,
tests/test_kv_adaptation.py, tests/test_amplitude_control.py), and the seed's values against the
seed's report.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    done = subprocess.run([sys.executable, "-m", "hil", "report", "--quick", "--out", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    figures = {f["experiment"]: f for f in json.loads((out / "figures.json").read_text())}
    return out, figures, (out / "index.html").read_text()


def _by_start(figures: dict, start: str) -> dict:
    (found,) = [f for name, f in figures.items() if name.startswith(start)]
    return found


def test_the_page_has_a_row_and_a_plot_per_experiment(report):
    out, figures, page = report
    assert len(re.findall(r"<tr><td>", page)) == len(figures) >= 9
    plots = re.findall(r'<img src="([^"]+)"', page)
    assert len(plots) >= 5 and all((out / p).stat().st_size > 5_000 for p in plots)
    assert "fig. 5.6" in page and "figs. 6.9-6.10" in page and "not run in a quick report" in page


def test_the_seeds_figures_are_the_seeds_and_ours_are_the_runs(report):
    _, figures, _ = report
    step = _by_start(figures, "10 % valve step")
    assert step["seed"].startswith("6.7 kN") and step["measured"]["steady_load_force_n"] == pytest.approx(7495, abs=10)
    pi = _by_start(figures, "PI, 30 kN 1 Hz sine, 250 bar")
    assert pi["seed"].startswith("1311 N") and pi["measured"]["mean_abs_error_n"] == pytest.approx(1852, abs=2)
    ff = _by_start(figures, "flow feed-forward")
    assert ff["measured"]["mean_abs_error_n"] == pytest.approx(29.2, abs=0.5)
    kvc = _by_start(figures, "k_vC from")["measured"]
    assert kvc["mean_abs_error_n"]["1.0"] == pytest.approx(753, abs=2)
    assert kvc["saturated_fraction"]["0.5"] > 0.2  # the seed's 0.5x is unstable; ours is in a limit cycle
    # the experiments a quick report leaves out say so (the full report: docs/report/index.html)
    assert _by_start(figures, "ff on a valve off its datasheet")["ours"] == "not run in a quick report"
