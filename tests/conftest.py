import numpy as np
import pytest


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels():
    """The host's numba kernels compiled (a fresh clone's first run) or loaded once, before
    any test: not inside a test that times a live link."""
    from rig.pipeline import warm_up

    warm_up()


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


# Rows (fault, injected, counted, recovery) that tests/test_faults.py collects for its table.
FAULT_ROWS: list[tuple[str, str, str, str]] = []


@pytest.fixture(scope="session")
def fault_table():
    return FAULT_ROWS


def pytest_terminal_summary(terminalreporter):
    if not FAULT_ROWS:
        return
    tr = terminalreporter
    tr.section("fault injection")
    w = [max(len(r[i]) for r in [("fault", "injected", "counted"), *FAULT_ROWS]) for i in range(3)]
    tr.write_line(f"{'fault':<{w[0]}}  {'injected':<{w[1]}}  {'counted':<{w[2]}}  recovery")
    for row in FAULT_ROWS:
        tr.write_line(f"{row[0]:<{w[0]}}  {row[1]:<{w[1]}}  {row[2]:<{w[2]}}  {row[3]}")
