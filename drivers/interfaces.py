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

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


class MotionError(RuntimeError):
    """A motion was refused or failed (unreachable, out of limits, protective
    stop, lost connection). The message names the cause."""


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
        """Stop any motion now."""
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
