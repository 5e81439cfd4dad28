"""How the UR link names a data stream it cannot trust (drivers/ur/link.py): a stream
that stopped before it closed is a freeze, one that closed while it was flowing a lost
connection, whichever look comes first (the flaky test_ur_routine.py[freeze_stream]:
under load the freeze's own detector missed its window and the close was reported).
A clock and an RTDE receive client of the test's own make the timing exact."""

from __future__ import annotations

import pytest

import drivers.ur.link as link_module
from drivers.ur.command_log import CommandLog
from drivers.ur.link import STALE_BEFORE_CLOSE_S, STREAM_TIMEOUT_S, RTDELink


class Receive:
    """The controller's stream as the link sees it: a timestamp, connected or not."""

    def __init__(self) -> None:
        self.ts, self.connected = 0.0, True

    def isConnected(self) -> bool:  # ur_rtde's names
        return self.connected

    def getTimestamp(self) -> float:
        return self.ts


@pytest.fixture
def stream(monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(link_module.time, "monotonic", lambda: clock[0])
    link = RTDELink("emulator", CommandLog("emulator"))
    link.receive = Receive()

    def flowing(seconds: float, look_every: float = 0.05) -> None:
        """The stream sends a new timestamp every 8 ms; the link looks every ``look_every``."""
        end = clock[0] + seconds
        while clock[0] < end:
            clock[0] += look_every
            link.receive.ts += look_every
            assert link.stream_problem() is None

    def wait(seconds: float) -> None:
        clock[0] += seconds

    return link, flowing, wait


def test_a_stream_that_stopped_and_then_closed_is_frozen(stream) -> None:
    link, flowing, wait = stream
    flowing(1.0)
    wait(0.4)  # frozen: a look sees no new timestamp, not yet for the stream timeout
    assert link.stream_problem() is None
    wait(2.1)  # ur_rtde gives up 2.5 s after the freeze; the next look is after that
    link.receive.connected = False
    problem = link.stream_problem()
    assert problem is not None and "frozen" in problem and "before the stream closed" in problem


def test_a_stream_closed_while_flowing_is_a_lost_connection(stream) -> None:
    link, flowing, wait = stream
    flowing(1.0)
    link.receive.connected = False  # dropped right after a look that saw a new timestamp
    wait(2.5)  # seen late (a loaded machine): still a lost connection, not a freeze
    assert "lost connection" in link.stream_problem()


def test_a_look_just_after_a_healthy_one_does_not_make_a_drop_a_freeze(stream) -> None:
    link, flowing, wait = stream
    flowing(1.0)
    wait(STALE_BEFORE_CLOSE_S / 2)  # a look within the stream's period: no new timestamp
    assert link.stream_problem() is None
    link.receive.connected = False
    wait(1.0)
    assert "lost connection" in link.stream_problem()


def test_a_frozen_stream_still_connected_is_frozen(stream) -> None:
    link, flowing, wait = stream
    flowing(0.5)
    wait(STREAM_TIMEOUT_S + 0.1)
    assert "frozen" in link.stream_problem()
