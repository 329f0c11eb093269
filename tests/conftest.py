import pytest
from hypothesis import Phase, settings

from benchio.bench_file import DEFAULT_BENCH, MATCHED_VALVE_BENCH, load_bench


# No test may fail for being slow on a shared machine (speed is judged by `make bench`):
# hypothesis's per-example deadline is off for the whole suite.
settings.register_profile("no-deadline", deadline=None)
settings.load_profile("no-deadline")
# Mutation testing (mutation/config.toml: --hypothesis-profile=mutation): a failing example kills the
# mutant, so hypothesis need not shrink it (that took minutes per mutant), and no example database
# carries one mutant's failures into the next run.
settings.register_profile("mutation", deadline=None, database=None,
                          phases=[Phase.explicit, Phase.reuse, Phase.generate])


@pytest.fixture(scope="session")
def bench():
    return load_bench(DEFAULT_BENCH)


@pytest.fixture(scope="session")
def matched_bench():
    return load_bench(MATCHED_VALVE_BENCH)


@pytest.fixture(scope="session")
def no_load_bench(bench):
    return bench.replace(k_s=0.0, b_p=0.0)


# tests/figures.json: the measured figures the tests hold to about 2x (tests/expected_figures.py).
def pytest_addoption(parser):
    parser.addoption("--update-figures", action="store_true",
                     help="record the measured figures into tests/figures.json instead of checking them")


def pytest_configure(config):
    import expected_figures

    expected_figures.UPDATING = config.getoption("--update-figures")


def pytest_sessionfinish(session):
    import expected_figures

    if expected_figures.UPDATING:
        for name, (old, new) in sorted(expected_figures.write().items()):
            print(f"\nfigures.json: {name}: {old} -> {new}", end="")
