import numpy as np
import pytest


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
    tr.write_line(f"{'fault':<36} {'injected':<38} {'counted':<58} recovery")
    for row in FAULT_ROWS:
        tr.write_line(f"{row[0]:<36} {row[1]:<38} {row[2]:<58} {row[3]}")
