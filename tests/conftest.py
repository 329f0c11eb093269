import pytest
from hypothesis import settings

from plant_sim.bench_file import DEFAULT_BENCH, MATCHED_VALVE_BENCH, load_bench


# No test may fail for being slow on a shared machine (speed is judged by `make bench`):
# hypothesis's per-example deadline is off for the whole suite.
settings.register_profile("no-deadline", deadline=None)
settings.load_profile("no-deadline")


@pytest.fixture(scope="session")
def bench():
    return load_bench(DEFAULT_BENCH)


@pytest.fixture(scope="session")
def matched_bench():
    return load_bench(MATCHED_VALVE_BENCH)


@pytest.fixture(scope="session")
def no_load_bench(bench):
    return bench.replace(k_s=0.0, b_p=0.0)
