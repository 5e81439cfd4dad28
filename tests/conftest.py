"""Fixtures shared across the test tree.

The UR tests (``tests/sim_backend/ur_emulator``, ``tests/drivers/ur``,
``tests/service/test_ur_routine.py``) each start one emulator process per module
and run under a watchdog that ends the run with a traceback instead of letting a
blocked ``ur_rtde`` call hang it.
"""

from __future__ import annotations

import faulthandler
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType
from typing import Any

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


class StopAtLine:
    """Runs one command of an arm with a stop sent, from another thread, at the ``k``-th
    line the command executes in ``files`` (the driver's own modules): before, during and
    after its checks, before the motion is sent, during the motion. The command's thread
    waits at that line until ``latched()`` says the stop has landed, so the stop arrives
    exactly there (what a stop from another thread at the worst moment does);
    ``at_stop()`` is called then, to note where the arm is. With ``functions``, only the
    lines of the functions of those names count (a phase of the command whose place in
    the whole command's line count varies with the polling loops before it)."""

    def __init__(
        self,
        files: list[str],
        stop: Callable[[], None],
        latched: Callable[[], bool],
        at_stop: Callable[[], Any] = lambda: None,
        functions: frozenset[str] | None = None,
    ) -> None:
        self.files = {str(Path(f).resolve()) for f in files}
        self.stop, self.latched, self.at_stop = stop, latched, at_stop
        self.functions = functions

    def _trace(self, on_line: Callable[[], None]) -> Callable[..., Any]:
        files, functions = self.files, self.functions

        def local(frame: FrameType, event: str, arg: Any) -> Any:
            if event == "line":
                on_line()
            return local

        def global_(frame: FrameType, event: str, arg: Any) -> Any:
            if event != "call" or frame.f_code.co_filename not in files:
                return None
            return local if functions is None or frame.f_code.co_name in functions else None

        return global_

    def count(self, command: Callable[[], Any]) -> int:
        """How many lines of ``files`` ``command`` executes (run without a stop)."""
        n = 0

        def on_line() -> None:
            nonlocal n
            n += 1

        sys.settrace(self._trace(on_line))
        try:
            command()
        finally:
            sys.settrace(None)
        return n

    def run(self, command: Callable[[], Any], k: int) -> tuple[BaseException | None, Any]:
        """``command`` with the stop at its ``k``-th line: what it raised (None if it
        returned) and what ``at_stop`` said (None if the command ended before line k)."""
        n, noted = 0, None

        def on_line() -> None:
            nonlocal n, noted
            n += 1
            if n != k:
                return
            threading.Thread(target=self.stop, daemon=True).start()
            deadline = time.monotonic() + 10.0
            while not self.latched():
                assert time.monotonic() < deadline, "the stop was never latched"
                time.sleep(0.0002)
            noted = self.at_stop()

        sys.settrace(self._trace(on_line))
        try:
            command()
        except Exception as exc:
            return exc, noted
        finally:
            sys.settrace(None)
        return None, noted


@pytest.fixture
def stop_at_line() -> type[StopAtLine]:
    """:class:`StopAtLine`, for the drivers' "a stop is never lost" tests."""
    return StopAtLine
