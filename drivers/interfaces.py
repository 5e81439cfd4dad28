"""The interfaces every arm and camera implements, real or simulated.

The routine, the planner and the CLI talk to these and nothing else, so a
simulated arm (``sim_backend``), a UR arm over ``ur_rtde`` (``drivers.ur``)
and any camera are interchangeable.

Conventions: poses are ``T_base_tcp`` in UR's ``[x, y, z, rx, ry, rz]`` form
(metres, rotation vector in radians); speeds in m/s and m/s^2 for linear
moves; images are numpy arrays (``H x W`` uint8 for mono, ``H x W x 3`` BGR
for colour).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


class MotionError(RuntimeError):
    """A motion was refused or failed (unreachable, out of limits, protective
    stop, lost connection). The message names the cause."""


class StopLatch:
    """A stop request that can never be lost: every arm (UR, simulated, pan-tilt) keeps one.

    :meth:`request` (the arm's ``stop()``, from any thread, before it does anything
    else) latches the request. A command checks the latch at its start, before it
    sends a motion (atomically with the send: the arm's ``stop()`` cannot slip
    between the check and the send) and while the motion runs; the first check that
    finds it *answers* it (:meth:`answer`): nothing more is sent, the motion in
    progress is stopped, and the command raises :class:`MotionError` "stopped on
    request". Only that clears the latch, so the owner's next command is accepted
    and runs. A stop that arrives while no command runs is answered by the next one,
    and a stop during a command's pre-move checks by that command.
    """

    def __init__(self) -> None:
        self._event = threading.Event()

    def request(self) -> None:
        """Latch a stop request (safe from any thread; never blocks)."""
        self._event.set()

    def pending(self) -> bool:
        """Whether a stop is latched and not yet answered."""
        return self._event.is_set()

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for a stop request; whether one is pending."""
        return self._event.wait(timeout)

    def answer(self, what: str) -> MotionError:
        """Clear the latch: the error the command that answered it raises."""
        self._event.clear()
        return MotionError(f"{what} stopped on request")

    def check(self, what: str) -> None:
        """Answer a pending stop by raising :class:`MotionError` (``what`` names the command)."""
        if self._event.is_set():
            raise self.answer(what)


@runtime_checkable
class Arm(Protocol):
    """A robot arm that moves its TCP and reports where it really is."""

    def actual_tcp_pose(self) -> list[float]:
        """The TCP pose actually reached (not the one commanded)."""
        ...

    def is_reachable(self, pose: list[float]) -> bool:
        """Whether inverse kinematics finds a solution within joint limits."""
        ...

    def move_linear(self, pose: list[float], speed: float, acceleration: float) -> None:
        """Move the TCP to ``pose`` (blocking); raises :class:`MotionError`."""
        ...

    def stop(self) -> None:
        """Stop any motion now (from any thread); a stop is never lost: the command in
        progress, or else the next one, answers it (:class:`StopLatch`)."""
        ...

    def close(self) -> None:
        """Release the connection."""
        ...


@dataclass(frozen=True)
class Frame:
    """One grabbed frame: the image(s) and when it was taken (seconds)."""

    image: np.ndarray
    timestamp: float
    image_right: np.ndarray | None = None


@runtime_checkable
class Camera(Protocol):
    """A camera (mono, or a stereo pair when ``stereo`` is true)."""

    stereo: bool
    image_size: tuple[int, int]  # (width, height)

    def grab(self) -> Frame:
        """Grab one frame (both images of a stereo pair at once)."""
        ...

    def close(self) -> None: ...
