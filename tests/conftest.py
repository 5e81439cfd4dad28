"""Fixtures shared across the test tree.

The UR tests (``tests/sim_backend/ur_emulator``, ``tests/drivers/ur``,
``tests/service/test_ur_routine.py``) each start one emulator process per module
and run under a watchdog that ends the run with a traceback instead of letting a
blocked ``ur_rtde`` call hang it.
"""

from __future__ import annotations

import faulthandler
from collections.abc import Iterator

import pytest

from sim_backend.ur_emulator import EmulatorProcess

UR_HANG_LIMIT_S = 90.0
"""Longest any one UR test may run before the watchdog dumps every thread and exits."""


@pytest.fixture
def ur_watchdog() -> Iterator[None]:
    """End the run with a traceback rather than hang."""
    faulthandler.dump_traceback_later(UR_HANG_LIMIT_S, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


@pytest.fixture(scope="module")
def emulator() -> Iterator[EmulatorProcess]:
    """One UR controller emulator process per test module."""
    with EmulatorProcess(unlock_hold_s=0.2) as emu:
        yield emu
