"""A simulated Universal Robots arm: the stand-in for ``drivers.ur`` in tests and the demo.

Implements :class:`drivers.interfaces.Arm` the way the real UR driver does:
``move_linear`` to a TCP pose with speed and acceleration caps (blocking),
``actual_tcp_pose``, ``is_reachable``, ``stop`` (from another thread, it
interrupts a motion in progress) and ``close``. Behind it are the real UR
e-series kinematics and joint limits of :mod:`planner.kinematics`: a pose out
of reach, outside the workspace box, or a straight-line path that leaves the
reachable set is refused with a :class:`MotionError` naming the cause, and
nothing moves.

Motion time is that of a trapezoidal speed profile (the caps), on a simulated
clock (:attr:`SimArm.clock`); ``time_scale`` says how much real time one
simulated second takes (0: none, for tests). The pose reported by
``actual_tcp_pose`` can carry noise, as a real robot's does; the true pose is
:meth:`SimArm.true_tcp_pose`, for the simulated camera and for tests only,
never for a solver. Every command is logged in :attr:`SimArm.log`.

Frames: ``T_base_tcp`` in UR's ``[x, y, z, rx, ry, rz]`` form (metres,
rotation vector in radians), the TCP being the tool flange (no tool offset).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.interfaces import MotionError, StopLatch
from drivers.url_options import parse_device_url
from planner.kinematics import (
    HOME_JOINTS,
    URModel,
    forward,
    get_model,
    inverse,
    linear_path,
    motion_duration,
)
from planner.limits import MotionLimits
from solver.poses import matrix_to_pose, pose_to_matrix

DEFAULT_START_POSE = (0.40, -0.10, 0.50, math.pi, 0.0, 0.0)
"""TCP 50 cm above the base plane, tool z pointing straight down (UR5e)."""

START_POSES = {
    "ur3e": (0.25, -0.10, 0.30, math.pi, 0.0, 0.0),
    "ur5e": DEFAULT_START_POSE,
    "ur10e": (0.55, -0.15, 0.60, math.pi, 0.0, 0.0),
    "ur16e": (0.50, -0.15, 0.55, math.pi, 0.0, 0.0),
}
"""Each model's default start: tool down, well inside its reach."""

SETTLE_TIME_S = 0.3
"""Simulated time a real UR needs after a linear move for vibrations to die
down before grabbing a frame."""

STOP_POLL_S = 0.005
"""Real-time slice in which a move in progress checks for a stop request."""


@dataclass(frozen=True)
class PoseNoise:
    """Noise of the reported pose: Gaussian, per axis, drawn at every read."""

    position_m: float = 0.0
    rotation_rad: float = 0.0


def profile_fraction(t: float, total: float, distance: float, speed: float, acc: float) -> float:
    """Fraction of the path covered at time ``t`` of a trapezoidal profile lasting ``total``."""
    if total <= 0 or t >= total:
        return 1.0
    if distance >= speed * speed / acc:
        t_acc = speed / acc
        if t < t_acc:
            s = 0.5 * acc * t * t
        elif t < total - t_acc:
            s = 0.5 * acc * t_acc * t_acc + speed * (t - t_acc)
        else:
            s = distance - 0.5 * acc * (total - t) ** 2
    else:
        half = total / 2
        s = 0.5 * acc * t * t if t < half else distance - 0.5 * acc * (total - t) ** 2
    return min(max(s / distance, 0.0), 1.0)


class SimArm:
    """A simulated UR e-series arm (see the module docstring)."""

    def __init__(
        self,
        model: str = "ur5e",
        limits: MotionLimits | None = None,
        start_pose: list[float] | tuple[float, ...] | None = None,
        pose_noise: PoseNoise | None = None,
        time_scale: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.model: URModel = get_model(model)
        self.limits = limits or MotionLimits()
        self.pose_noise = pose_noise or PoseNoise()
        self.time_scale = float(time_scale)
        self.clock = 0.0  # simulated seconds
        self.log: list[dict[str, Any]] = []
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._stop = StopLatch()
        self._closed = False
        start_pose = START_POSES[self.model.name] if start_pose is None else start_pose
        T_start = pose_to_matrix(_check_pose(start_pose))
        q = inverse(self.model, T_start, HOME_JOINTS)
        if q is None:
            raise MotionError(f"start pose {_fmt(start_pose)} is out of reach of the {model}")
        self._q = q
        self._T_base_tcp = forward(self.model, q)

    # ------------------------------------------------------------------ reading

    def true_tcp_pose(self) -> list[float]:
        """Where the TCP really is (ground truth: simulated camera and tests only)."""
        with self._lock:
            return matrix_to_pose(self._T_base_tcp)

    def joint_positions(self) -> list[float]:
        with self._lock:
            return [float(v) for v in self._q]

    def actual_tcp_pose(self) -> list[float]:
        """The reported TCP pose: the true one plus the configured noise."""
        with self._lock:
            self._check_open()
            T = self._T_base_tcp.copy()
            n = self.pose_noise
            if n.position_m > 0:
                T[:3, 3] += self._rng.normal(0.0, n.position_m, 3)
            if n.rotation_rad > 0:
                dR = Rotation.from_rotvec(self._rng.normal(0.0, n.rotation_rad, 3))
                T[:3, :3] = (dR * Rotation.from_matrix(T[:3, :3])).as_matrix()
            return matrix_to_pose(T)

    def is_reachable(self, pose: list[float]) -> bool:
        """Inverse kinematics within joint limits, and inside the workspace box."""
        try:
            T = pose_to_matrix(_check_pose(pose))
        except MotionError:
            return False
        return self.limits.contains(pose) and inverse(self.model, T, self._q) is not None

    # ------------------------------------------------------------------ moving

    def move_linear(self, pose: list[float], speed: float, acceleration: float) -> None:
        """Move the TCP in a straight line to ``pose``; blocking.

        Refused (``MotionError``, nothing moves) when a cap is exceeded, the
        target is outside the workspace box or out of reach, or the straight
        path to it is not feasible. During the motion the arm is at the last
        checked path point it has passed (updated every :data:`STOP_POLL_S` of
        real time). A :meth:`stop` latched before the motion starts (during the
        checks too) refuses it; one during the motion stops the arm where it is,
        within one :data:`STOP_POLL_S`; ``MotionError`` says so.
        """
        entry: dict[str, Any] = {
            "command": "move_linear",
            "pose": [float(v) for v in pose],
            "speed": float(speed),
            "acceleration": float(acceleration),
            "clock": self.clock,
        }
        self.log.append(entry)
        try:
            self._check_open()
            self._stop.check("move_linear")
            path_q, duration, distance = self._plan_move(pose, speed, acceleration)
            self._run_move(entry, path_q, duration, distance, speed, acceleration)
        except MotionError as exc:
            entry.setdefault("outcome", f"refused: {exc}")
            raise

    def _plan_move(
        self, pose: list[float], speed: float, acceleration: float
    ) -> tuple[list[np.ndarray], float, float]:
        """The joint path of a straight-line move (checked), its duration and length."""
        self._check_open()
        target = _check_pose(pose)
        problem = self.limits.motion_problem(speed, acceleration)
        if problem is not None:
            raise MotionError(problem)
        if not self.limits.contains(target):
            raise MotionError(
                f"target position {np.round(target[:3], 4).tolist()} m is outside the workspace "
                f"box {list(self.limits.workspace_min)}..{list(self.limits.workspace_max)}"
            )
        with self._lock:
            T_start, q = self._T_base_tcp.copy(), self._q.copy()
        path = linear_path(self.model, T_start, q, pose_to_matrix(target))
        if path.failure is not None:
            raise MotionError(
                f"move to {_fmt(target)} refused on the {self.model.name}: {path.failure}"
            )
        return path.joints, motion_duration(path.distance, speed, acceleration), path.distance

    def _run_move(
        self,
        entry: dict[str, Any],
        path_q: list[np.ndarray],
        duration: float,
        distance: float,
        speed: float,
        acceleration: float,
    ) -> None:
        """The motion along ``path_q`` in (scaled) real time; a stop latched before it starts
        refuses it, one during it ends it at the last path point passed."""
        entry["duration"] = duration
        what = f"move to {_fmt(entry['pose'])}"
        real_total = duration * self.time_scale
        t0 = time.monotonic()
        while real_total > 0:
            elapsed = time.monotonic() - t0
            if elapsed >= real_total:
                break
            self._stop.wait(min(STOP_POLL_S, real_total - elapsed))
            entry["ticks"] = entry.get("ticks", 0) + 1  # position updates so far
            stopped = self._stop.pending()
            t_sim = (time.monotonic() - t0) / self.time_scale
            f = profile_fraction(t_sim, duration, distance, speed, acceleration)
            k = min(len(path_q) - 1, int(f * len(path_q)))
            with self._lock:
                # between two checked path points: at the last one passed
                self._q = path_q[k - 1] if k > 0 else self._q
                self._T_base_tcp = forward(self.model, self._q)
                if stopped:
                    self.clock += t_sim
            if stopped:
                entry["outcome"] = f"stopped after {t_sim:.2f} s of {duration:.2f} s"
                raise self._stop.answer(what)
        with self._lock:
            if real_total <= 0:  # an instantaneous move: a stop latched before it refuses it
                self._stop.check(what)
            self._q = path_q[-1]
            self._T_base_tcp = forward(self.model, self._q)
            self.clock += duration
        entry["outcome"] = "done"

    def settle(self) -> None:
        """Wait for the arm to come to rest after a move: :data:`SETTLE_TIME_S` of
        simulated time (``SETTLE_TIME_S * time_scale`` of real time)."""
        self.clock += SETTLE_TIME_S
        if self.time_scale > 0:
            time.sleep(SETTLE_TIME_S * self.time_scale)

    def stop(self) -> None:
        """Stop any motion now (safe from any thread): the request is latched
        (:class:`~drivers.interfaces.StopLatch`), the move in progress or else the
        next one answers it."""
        self._stop.request()
        self.log.append({"command": "stop", "clock": self.clock})

    def close(self) -> None:
        self._stop.request()
        self.log.append({"command": "close", "clock": self.clock})
        self._closed = True

    def _check_open(self) -> None:
        if self._closed:
            raise MotionError("the arm connection is closed")

    # ------------------------------------------------------------------ log

    def moves(self) -> list[dict[str, Any]]:
        """The ``move_linear`` commands sent so far (refused ones included)."""
        return [e for e in self.log if e["command"] == "move_linear"]


def open_sim_arm(url: str, limits: MotionLimits | None = None) -> SimArm:
    """The device registry's entry:
    ``sim[:MODEL][?time_scale=S&pose_noise_m=M&pose_noise_rad=R&seed=N]``, a
    :class:`SimArm` (UR3e/5e/10e/16e, default UR5e) at its default start pose;
    ``time_scale`` real seconds per simulated second (0: instantaneous, the
    default). A bad option or model is a ``ValueError`` naming the URL."""
    _, model, options = parse_device_url(url)
    noise = PoseNoise(
        options.pop_float("pose_noise_m") if "pose_noise_m" in options else 0.0,
        options.pop_float("pose_noise_rad") if "pose_noise_rad" in options else 0.0,
    )
    time_scale = options.pop_float("time_scale") if "time_scale" in options else 0.0
    seed = options.pop_int("seed") if "seed" in options else 0
    options.finish()
    try:
        return SimArm(model or "ur5e", limits, pose_noise=noise, time_scale=time_scale, seed=seed)
    except KeyError as exc:
        raise ValueError(f"{url!r}: {exc.args[0]}") from None


def _check_pose(pose: Any) -> np.ndarray:
    arr = np.asarray(pose, dtype=float).reshape(-1)
    if arr.shape != (6,) or not np.all(np.isfinite(arr)):
        raise MotionError(f"a pose must be 6 finite numbers [x, y, z, rx, ry, rz], got {pose!r}")
    return arr


def _fmt(pose: Any) -> str:
    return "[" + ", ".join(f"{float(v):.4f}" for v in pose) + "]"
