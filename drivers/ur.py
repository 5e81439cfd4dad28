"""A Universal Robots e-series arm over ``ur_rtde``: :class:`URArm` implements
:class:`drivers.interfaces.Arm` (selected by ``ur://HOST``, :func:`open_ur_arm`).

- ``RTDEReceiveInterface`` streams the actual TCP pose, joints, TCP speed,
  robot mode, safety status and runtime state; ``RTDEControlInterface``
  sends ``moveL``/``moveJ`` (asynchronously, so the driver watches the arm
  while it moves), ``stopL``, ``stopScript``, ``getInverseKinematics``
  (reachability) and ``getTCPOffset``; ``DashboardClient`` checks the
  robot mode and safety status before connecting and stops the program when
  the RTDE link cannot be trusted.
- Safety: every motion is checked before it is sent (finite pose inside the
  workspace box, speed and acceleration within :class:`MotionLimits`, target
  reachable by the controller's IK; for ``moveJ`` the whole joint path inside
  the box, by the model's kinematics and the controller's TCP offset);
  refused, never clamped. During a motion
  a protective stop, an emergency stop, a lost connection, a frozen data
  stream, a stopped control program or a timeout ends it with a
  :class:`MotionError` naming the cause, after which the arm is *latched*: no
  further motion is ever sent by this object. One owner per robot: an
  OS-level lock (``flock``) on a file per host refuses a second ``URArm`` on
  the same robot, in any process or thread. Every command sent is logged
  (:attr:`URArm.log`, the ``motioncal.drivers.ur`` logger, and optionally a
  JSON-lines file).
- After a move the driver waits until the arm is steady (actual TCP speed
  below :data:`SETTLE_LINEAR_SPEED` / :data:`SETTLE_ANGULAR_SPEED` for
  :data:`SETTLE_HOLD_S`) and checks the pose actually reached against the
  target; :meth:`URArm.actual_tcp_pose` reports the controller's actual pose.

Timeouts: ``ur_rtde`` calls that wait on the controller run in a worker
thread with a timeout (the library itself would wait up to 300 s on a dead
link). Its constructors hold the GIL while they wait, so before calling them
the driver probes the RTDE port itself with a socket timeout.

Frames: poses are ``T_base_tcp`` in UR's ``[x, y, z, rx, ry, rz]`` form, the
TCP as configured on the controller (the flange when no TCP offset is set).
"""

from __future__ import annotations

import concurrent.futures
import fcntl
import json
import logging
import math
import os
import queue
import socket
import struct
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.interfaces import MotionError
from drivers.url_options import split_device_url
from planner.kinematics import ROTATION_LEVER_ARM_M, URModel, forward, get_model, motion_duration
from planner.limits import MotionLimits
from solver.poses import matrix_to_pose, pose_to_matrix

logger = logging.getLogger("motioncal.drivers.ur")

RTDE_PORT = 30004
RTDE_FREQUENCY_HZ = 125.0
"""RTDE rate the driver asks for: plenty for point-to-point moves (e-series maximum: 500 Hz)."""

CONNECT_TIMEOUT_S = 5.0
"""Longest wait for the controller to answer while connecting."""

COMMAND_TIMEOUT_S = 5.0
"""Longest wait for the controller to acknowledge one command (not the motion itself)."""

STREAM_TIMEOUT_S = 1.0
"""No new RTDE timestamp for this long means the data stream is frozen (a
healthy controller sends one every 8 ms at 125 Hz; ``ur_rtde`` itself only
gives up after 2.5 s)."""

POLL_S = 0.01
"""Period of the driver's watch over a motion in progress."""

SETTLE_LINEAR_SPEED = 1e-4
"""TCP speed (m/s) below which the arm counts as steady (0.1 mm/s)."""

SETTLE_ANGULAR_SPEED = 1e-3
"""TCP angular speed (rad/s) below which the arm counts as steady."""

SETTLE_HOLD_S = 0.1
"""How long the arm must stay steady before a move returns."""

SETTLE_TIMEOUT_S = 3.0
"""Longest wait for the arm to become steady after the controller ends a move."""

REACHED_POSITION_TOLERANCE_M = 1e-3
REACHED_ROTATION_TOLERANCE_RAD = 0.01
"""A settled pose farther than this from the target means the controller
stopped short of it (a UR repeats to ~0.03 mm; 1 mm leaves margin for a TCP
offset rounding, not for a different pose)."""

MOTION_TIMEOUT_FACTOR = 2.0
MOTION_TIMEOUT_MARGIN_S = 3.0
"""A move taking longer than ``factor * expected + margin`` is stopped as timed out."""

START_GRACE_S = 0.5
"""Longest wait for an accepted move to show up as a running asynchronous operation."""

STOP_DECELERATION = 2.0
"""Tool deceleration (m/s^2) of :meth:`URArm.stop` (``stopL``)."""

STOP_TIMEOUT_S = 3.0
"""How long :meth:`URArm.stop` keeps trying the dashboard when RTDE cannot be used."""

JOINT_PATH_SAMPLES = 20
"""Points of a ``moveJ`` path (linear in joint space) checked against the workspace box."""

MAX_JOINT_SPEED = 1.0
MAX_JOINT_ACCELERATION = 1.4
"""Default caps of :meth:`URArm.move_joints` (rad/s, rad/s^2): a third of a UR5e's maximum."""

RECEIVE_VARIABLES = [
    "timestamp",
    "actual_q",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "target_TCP_pose",
    "robot_mode",
    "safety_mode",
    "safety_status_bits",
    "runtime_state",
    "robot_status_bits",
]

ROBOT_MODES = {
    -1: "NO_CONTROLLER",
    0: "DISCONNECTED",
    1: "CONFIRM_SAFETY",
    2: "BOOTING",
    3: "POWER_OFF",
    4: "POWER_ON",
    5: "IDLE",
    6: "BACKDRIVE",
    7: "RUNNING",
}
ROBOT_MODE_RUNNING = 7
RUNTIME_PLAYING = 2
SAFETY_MODES = {
    1: "NORMAL",
    2: "REDUCED",
    3: "PROTECTIVE_STOP",
    4: "RECOVERY",
    5: "SAFEGUARD_STOP",
    6: "SYSTEM_EMERGENCY_STOP",
    7: "ROBOT_EMERGENCY_STOP",
    8: "VIOLATION",
    9: "FAULT",
}
# safety_status_bits -> what the driver calls it (most severe first)
SAFETY_FAULT_BITS = (
    (7, "emergency stop"),
    (5, "emergency stop (system)"),
    (6, "emergency stop (robot)"),
    (2, "protective stop"),
    (4, "safeguard stop"),
    (8, "safety violation"),
    (9, "safety fault"),
)


class ArmBusyError(MotionError):
    """Another ``URArm`` (in this or another process) already owns the robot."""


class _CallTimeoutError(Exception):
    pass


class _Worker:
    """Runs blocking ``ur_rtde`` calls one at a time in a daemon thread, with a timeout.

    A call that never returns leaves the worker stuck; every later call then
    fails at once instead of piling up behind it.
    """

    def __init__(self, name: str) -> None:
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self.stuck: str | None = None
        threading.Thread(target=self._loop, name=name, daemon=True).start()

    def _loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            future, fn, args = item
            if future.set_running_or_notify_cancel():
                try:
                    future.set_result(fn(*args))
                except BaseException as exc:
                    future.set_exception(exc)

    def call(self, what: str, fn: Callable[..., Any], *args: Any, timeout: float) -> Any:
        if self.stuck is not None:
            raise _CallTimeoutError(
                f"{what} not sent: an earlier command ({self.stuck}) never returned"
            )
        future: concurrent.futures.Future[Any] = concurrent.futures.Future()
        self._queue.put((future, fn, args))
        try:
            return future.result(timeout)
        except concurrent.futures.TimeoutError:
            self.stuck = what
            raise _CallTimeoutError(
                f"the controller did not answer {what} within {timeout:g} s"
            ) from None

    def close(self) -> None:
        self._queue.put(None)


class HostLock:
    """An exclusive ``flock`` on ``<lock_dir>/ur-<host>.lock``: one owner per robot.

    ``flock`` locks belong to an open file, so a second lock on the same
    host from another thread of this process is refused too.
    """

    def __init__(self, host: str, lock_dir: str | Path | None = None) -> None:
        directory = Path(lock_dir) if lock_dir else Path(tempfile.gettempdir()) / "motioncal-locks"
        directory.mkdir(parents=True, exist_ok=True)
        safe = "".join(c if c.isalnum() or c in ".-" else "_" for c in host)
        self.path = directory / f"ur-{safe}.lock"
        self.host = host
        self._fd: int | None = None

    def acquire(self) -> None:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(fd, 200, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise ArmBusyError(
                f"the robot at {self.host} is already in use by another motioncal arm "
                f"({owner}); lock file {self.path}"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}, thread {threading.current_thread().name}".encode(), 0)
        self._fd = fd

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


def probe_controller(host: str, timeout: float) -> tuple[int, int, int, int]:
    """Ask the RTDE server its protocol and controller version over a plain socket.

    ``ur_rtde``'s constructors block (holding the GIL) on a controller that
    accepts but never answers; this fails first, with a timeout.
    """
    header = struct.Struct(">HB")

    def request(sock: socket.socket, msg: int, payload: bytes) -> bytes:
        sock.sendall(header.pack(header.size + len(payload), msg) + payload)
        size, reply = header.unpack(_recv_exact(sock, header.size))
        body = _recv_exact(sock, size - header.size)
        if reply != msg:
            raise MotionError(f"unexpected RTDE reply {reply} from {host}")
        return body

    try:
        with socket.create_connection((host, RTDE_PORT), timeout=timeout) as sock:
            if request(sock, ord("V"), struct.pack(">H", 2))[:1] != b"\x01":
                raise MotionError(f"the controller at {host} refuses RTDE protocol version 2")
            body = request(sock, ord("v"), b"")
            return struct.unpack(">IIII", body[:16])
    except (OSError, struct.error) as exc:
        raise MotionError(f"no RTDE answer from the robot at {host}:{RTDE_PORT}: {exc}") from None


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise OSError("connection closed")
        data += chunk
    return data


def pose_distance(a: list[float] | np.ndarray, b: list[float] | np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation angle (rad) between two UR poses."""
    pa, pb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    dp = float(np.linalg.norm(pa[:3] - pb[:3]))
    angle = (Rotation.from_rotvec(pa[3:]).inv() * Rotation.from_rotvec(pb[3:])).magnitude()
    return dp, float(angle)


def _fmt(values: Any) -> str:
    return "[" + ", ".join(f"{float(v):.4f}" for v in values) + "]"


def _check_vector(values: Any, what: str) -> list[float]:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (6,) or not np.all(np.isfinite(arr)):
        raise MotionError(f"{what} must be 6 finite numbers, got {values!r}")
    return [float(v) for v in arr]


class URArm:
    """A UR arm driven through ``ur_rtde`` (see the module docstring)."""

    def __init__(
        self,
        host: str,
        limits: MotionLimits | None = None,
        *,
        frequency: float = RTDE_FREQUENCY_HZ,
        connect_timeout: float = CONNECT_TIMEOUT_S,
        command_timeout: float = COMMAND_TIMEOUT_S,
        stream_timeout: float = STREAM_TIMEOUT_S,
        max_joint_speed: float = MAX_JOINT_SPEED,
        max_joint_acceleration: float = MAX_JOINT_ACCELERATION,
        lock_dir: str | Path | None = None,
        log_path: str | Path | None = None,
    ) -> None:
        self.host = host
        self.limits = limits or MotionLimits()
        self.frequency = frequency
        self.connect_timeout = connect_timeout
        self.command_timeout = command_timeout
        self.stream_timeout = stream_timeout
        self.max_joint_speed = max_joint_speed
        self.max_joint_acceleration = max_joint_acceleration
        self.log: list[dict[str, Any]] = []
        self._log_path = Path(log_path) if log_path else None
        self._fault: str | None = None
        self._closed = False
        self._stop_requested = threading.Event()
        self._cmd_lock = threading.Lock()
        self._last_ts = -1.0
        self._last_ts_wall = time.monotonic()
        self._rtde_r: Any = None
        self._rtde_c: Any = None
        self._dashboard: Any = None
        self._worker = _Worker(f"ur_rtde {host}")
        self._lock = HostLock(host, lock_dir)
        self._lock.acquire()
        try:
            self._connect()
        except BaseException:
            self._release_all()
            raise

    # ------------------------------------------------------------ connection

    def _connect(self) -> None:
        import dashboard_client
        import rtde_control
        import rtde_receive

        self.controller_version = probe_controller(self.host, self.connect_timeout)
        dash = dashboard_client.DashboardClient(self.host)
        try:
            dash.connect(int(self.connect_timeout * 1000))
        except RuntimeError as exc:
            raise MotionError(f"no dashboard server at {self.host}: {exc}") from None
        self._dashboard = dash
        mode, safety = self._dashboard_query("robotmode"), self._dashboard_query("safetystatus")
        if not mode.endswith("RUNNING"):
            raise MotionError(
                f"the robot at {self.host} is not ready to move ({mode}): power it on and "
                "release the brakes on the pendant"
            )
        if not (safety.endswith("NORMAL") or safety.endswith("REDUCED")):
            raise MotionError(
                f"the robot at {self.host} is stopped by its safety system ({safety}): inspect "
                "the cause and clear it on the pendant"
            )
        self._record("connect", version=list(self.controller_version), mode=mode, safety=safety)
        try:
            self._rtde_r = rtde_receive.RTDEReceiveInterface(
                self.host, self.frequency, RECEIVE_VARIABLES
            )
        except RuntimeError as exc:
            raise MotionError(f"RTDE receive connection to {self.host} failed: {exc}") from None
        probe_controller(self.host, self.connect_timeout)  # still answering?
        try:
            self._rtde_c = rtde_control.RTDEControlInterface(self.host, self.frequency)
        except RuntimeError as exc:
            text = str(exc)
            if "already in use" in text:
                raise ArmBusyError(
                    f"another program already controls the robot at {self.host} (its RTDE "
                    f"input registers are in use): {text}"
                ) from None
            raise MotionError(f"RTDE control connection to {self.host} failed: {text}") from None
        self._last_ts, self._last_ts_wall = self._rtde_r.getTimestamp(), time.monotonic()
        self._record("control_script_uploaded")
        self.model = self._robot_model()
        tcp_offset = self._send("getTCPOffset", self._rtde_c.getTCPOffset)
        self.T_flange_tcp = pose_to_matrix(_check_vector(tcp_offset, "the TCP offset"))

    def _robot_model(self) -> URModel:
        """The model, from the dashboard's name ("UR5") and the controller generation."""
        name = self._send("dashboard get robot model", self._dashboard.getRobotModel).strip()
        key = name.lower() + ("e" if self.controller_version[0] >= 5 else "")
        try:
            return get_model(key)
        except KeyError:
            raise MotionError(f"unsupported robot model {name!r} at {self.host}") from None

    def _dashboard_query(self, request: str) -> str:
        """``robotmode`` or ``safetystatus`` from the dashboard, e.g. "Robotmode: RUNNING"."""
        return self._send(f"dashboard {request}", getattr(self._dashboard, request)).strip()

    # ------------------------------------------------------------ logging

    def _record(self, command: str, **details: Any) -> dict[str, Any]:
        """Log a command (or event) as it is sent; :meth:`_outcome` adds how it ended."""
        entry = {"time": time.time(), "host": self.host, "command": command, **details}
        self.log.append(entry)
        logger.info("%s %s %s", self.host, command, json.dumps(details, default=str))
        self._write_log(entry)
        return entry

    def _outcome(self, entry: dict[str, Any], outcome: Any) -> None:
        entry["outcome"] = outcome
        logger.info("%s %s -> %s", self.host, entry["command"], outcome)
        self._write_log({"time": time.time(), "command": entry["command"], "outcome": outcome})

    def _write_log(self, line: dict[str, Any]) -> None:
        if self._log_path is not None:
            with self._log_path.open("a") as f:
                f.write(json.dumps(line, default=str) + "\n")

    def _send(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        """Send one command to the controller (logged, with a timeout)."""
        entry = self._record(what, args=[list(a) if isinstance(a, list) else a for a in args])
        try:
            result = self._worker.call(what, fn, *args, timeout=self.command_timeout)
        except _CallTimeoutError as exc:
            self._outcome(entry, str(exc))
            raise MotionError(str(exc)) from None
        except RuntimeError as exc:
            self._outcome(entry, f"error: {exc}")
            raise MotionError(f"{what} failed: {exc}") from None
        self._outcome(entry, result if isinstance(result, bool | int | float | list) else "ok")
        return result

    # ------------------------------------------------------------ health

    @property
    def fault(self) -> str | None:
        """Why the arm is latched (no motion is sent any more), or None."""
        return self._fault

    def _stream_problem(self) -> str | None:
        r = self._rtde_r
        if r is None or not r.isConnected():
            return f"lost connection to the robot at {self.host} (the RTDE stream closed)"
        ts, now = r.getTimestamp(), time.monotonic()
        if ts != self._last_ts:
            self._last_ts, self._last_ts_wall = ts, now
        elif now - self._last_ts_wall > self.stream_timeout:
            return (
                f"the RTDE data stream from {self.host} is frozen: no new robot state "
                f"for {now - self._last_ts_wall:.1f} s"
            )
        return None

    def _problem(self) -> str | None:
        """What prevents motion right now (connection, safety, program), or None."""
        problem = self._stream_problem()
        if problem is not None:
            return problem
        r = self._rtde_r
        bits = int(r.getSafetyStatusBits())
        for bit, name in SAFETY_FAULT_BITS:
            if bits & (1 << bit):
                mode = SAFETY_MODES.get(int(r.getSafetyMode()), str(r.getSafetyMode()))
                return f"{name} on the robot at {self.host} (safety mode {mode})"
        mode = int(r.getRobotMode())
        if mode != ROBOT_MODE_RUNNING:
            name = ROBOT_MODES.get(mode, str(mode))
            return f"the robot at {self.host} is not running (robot mode {name})"
        if int(r.getRuntimeState()) != RUNTIME_PLAYING:
            return f"the control program on the robot at {self.host} stopped"
        if not self._rtde_c.isConnected():
            return f"lost connection to the robot at {self.host} (the RTDE control link closed)"
        return None

    def _latch(self, reason: str) -> MotionError:
        """Remember the fault (no motion is ever sent again), stop, and return the error."""
        if self._fault is None:
            self._fault = reason
            self._record("fault", reason=reason)
        self.stop()
        return MotionError(reason)

    def _check_can_move(self) -> None:
        if self._closed:
            raise MotionError(f"the connection to the robot at {self.host} is closed")
        if self._fault is not None:
            raise MotionError(
                f"no motion sent: the arm at {self.host} is latched after a fault ({self._fault}); "
                "inspect the robot and reconnect"
            )
        problem = self._problem()
        if problem is not None:
            raise self._latch(problem)

    # ------------------------------------------------------------ reading

    def actual_tcp_pose(self) -> list[float]:
        """The TCP pose the controller reports now (the pose actually reached)."""
        if self._closed:
            raise MotionError(f"the connection to the robot at {self.host} is closed")
        problem = self._stream_problem()
        if problem is not None:
            raise MotionError(f"no current pose: {problem}")
        return [float(v) for v in self._rtde_r.getActualTCPPose()]

    def actual_joint_positions(self) -> list[float]:
        problem = None if self._closed else self._stream_problem()
        if self._closed or problem is not None:
            raise MotionError(f"no current joint positions: {problem or 'connection closed'}")
        return [float(v) for v in self._rtde_r.getActualQ()]

    def status(self) -> dict[str, Any]:
        """Robot mode and safety status from the dashboard, and the RTDE view of them."""
        out: dict[str, Any] = {"host": self.host, "fault": self._fault}
        try:
            out["robotmode"] = self._dashboard_query("robotmode")
            out["safetystatus"] = self._dashboard_query("safetystatus")
        except MotionError as exc:
            out["dashboard_error"] = str(exc)
        out["problem"] = None if self._closed else self._problem()
        return out

    def inverse_kinematics(self, pose: list[float]) -> list[float] | None:
        """Joints the controller's IK gives for ``pose`` (near the current ones), or None."""
        target = _check_vector(pose, "a pose [x, y, z, rx, ry, rz]")
        if self._closed or self._fault is not None or self._problem() is not None:
            raise MotionError(
                f"cannot ask the controller for IK: {self._fault or self._problem() or 'closed'}"
            )
        c = self._rtde_c
        with self._cmd_lock:
            if not self._send(
                "getInverseKinematicsHasSolution", c.getInverseKinematicsHasSolution, target
            ):
                return None
            q = self._send("getInverseKinematics", c.getInverseKinematics, target)
        if len(q) != 6:
            raise self._latch(
                f"the controller's IK failed for {_fmt(target)} and stopped the program"
            )
        return [float(v) for v in q]

    def is_reachable(self, pose: list[float]) -> bool:
        """Inside the workspace box and reachable by the controller's IK."""
        try:
            target = _check_vector(pose, "a pose")
        except MotionError:
            return False
        return self.limits.contains(target) and self.inverse_kinematics(target) is not None

    # ------------------------------------------------------------ moving

    def move_linear(self, pose: list[float], speed: float, acceleration: float) -> None:
        """Move the TCP in a straight line to ``pose`` (blocking, settled on return).

        Refused with :class:`MotionError` (nothing moves) when the pose is not
        finite, outside the workspace box or unreachable, or the speed or
        acceleration is outside ``(0, cap]``. A fault during the move stops it
        and latches the arm.
        """
        target = _check_vector(pose, "a pose [x, y, z, rx, ry, rz]")
        self._check_caps(
            speed, acceleration, self.limits.max_speed, self.limits.max_acceleration, "m/s"
        )
        if not self.limits.contains(target):
            raise MotionError(
                f"target position {_fmt(target[:3])} m is outside the workspace box "
                f"{list(self.limits.workspace_min)}..{list(self.limits.workspace_max)}"
            )
        self._check_can_move()
        if self.inverse_kinematics(target) is None:
            raise MotionError(
                f"target {_fmt(target)} is out of reach (the controller's IK has no solution)"
            )
        start = self.actual_tcp_pose()
        dp, angle = pose_distance(start, target)
        duration = motion_duration(max(dp, angle * ROTATION_LEVER_ARM_M), speed, acceleration)
        self._run_motion("moveL", target, [target, speed, acceleration, True], duration, target)

    def move_joints(self, q: list[float], speed: float, acceleration: float) -> None:
        """``moveJ`` to joints ``q`` (rad), capped by the joint speed and acceleration limits.

        The target's TCP pose (the controller's forward kinematics) must be
        inside the workspace box.
        """
        joints = _check_vector(q, "joint positions")
        self._check_caps(
            speed, acceleration, self.max_joint_speed, self.max_joint_acceleration, "rad/s"
        )
        self._check_can_move()
        start = np.asarray(self.actual_joint_positions())
        for s in np.linspace(0.0, 1.0, JOINT_PATH_SAMPLES + 1)[1:]:
            T = forward(self.model, start + s * (np.asarray(joints) - start)) @ self.T_flange_tcp
            if not self.limits.contains(T[:3, 3]):
                raise MotionError(
                    f"moveJ to {_fmt(joints)} takes the TCP to {_fmt(T[:3, 3])} m "
                    f"({100 * s:.0f}% of the way), outside the workspace box"
                )
        pose = matrix_to_pose(forward(self.model, joints) @ self.T_flange_tcp)
        distance = float(np.max(np.abs(np.asarray(joints) - start)))
        duration = motion_duration(distance, speed, acceleration)
        self._run_motion("moveJ", joints, [joints, speed, acceleration, True], duration, pose)

    def _check_caps(
        self, speed: float, acc: float, max_speed: float, max_acc: float, unit: str
    ) -> None:
        if not (math.isfinite(speed) and 0 < speed <= max_speed):
            raise MotionError(f"speed {speed} {unit} is outside (0, {max_speed}] {unit}")
        if not (math.isfinite(acc) and 0 < acc <= max_acc):
            raise MotionError(f"acceleration {acc} {unit}^2 is outside (0, {max_acc}] {unit}^2")

    def _run_motion(
        self,
        command: str,
        target: list[float],
        args: list[Any],
        duration: float,
        target_pose: list[float],
    ) -> None:
        c = self._rtde_c
        self._stop_requested.clear()
        with self._cmd_lock:
            op_before = c.getAsyncOperationProgressEx().operationId()
            accepted = self._send(command, getattr(c, command), *args)
        if not accepted:
            reason = self._problem() or "no reason given"
            raise self._latch(f"the controller refused {command} to {_fmt(target)}: {reason}")
        t0 = time.monotonic()
        deadline = t0 + MOTION_TIMEOUT_FACTOR * duration + MOTION_TIMEOUT_MARGIN_S
        seen_running = False
        while True:
            time.sleep(POLL_S)
            if self._stop_requested.is_set():
                self._settle(ignore_problems=True)
                raise MotionError(f"{command} to {_fmt(target)} stopped on request")
            problem = self._problem()
            if problem is not None:
                raise self._latch(f"{problem}, during {command} to {_fmt(target)}")
            status = c.getAsyncOperationProgressEx()
            running = status.isAsyncOperationRunning()
            new_op = status.operationId() != op_before
            seen_running = seen_running or (running and new_op)
            if not running and (seen_running or new_op):
                break
            now = time.monotonic()
            if not seen_running and now - t0 > START_GRACE_S:
                raise self._latch(
                    f"the controller accepted {command} to {_fmt(target)} but never started it"
                )
            if now > deadline:
                raise self._latch(
                    f"{command} to {_fmt(target)} timed out after {now - t0:.1f} s "
                    f"(expected {duration:.1f} s)"
                )
        self._settle()
        reached = self.actual_tcp_pose()
        dp, angle = pose_distance(reached, target_pose)
        entry = self._record(f"{command} reached", pose=reached, error_m=dp, error_rad=angle)
        if dp > REACHED_POSITION_TOLERANCE_M or angle > REACHED_ROTATION_TOLERANCE_RAD:
            self._outcome(entry, "short of target")
            raise self._latch(
                f"{command} ended at {_fmt(reached)}, {1000 * dp:.1f} mm and "
                f"{math.degrees(angle):.2f} deg from the target {_fmt(target_pose)}"
            )

    def settle(self) -> None:
        """Wait until the arm is steady (the routine calls this before each grab;
        :meth:`move_linear` has already done so when it returns)."""
        if self._closed:
            raise MotionError(f"the connection to the robot at {self.host} is closed")
        self._settle()

    def _settle(self, ignore_problems: bool = False) -> None:
        """Wait until the actual TCP speed has stayed ~0 for :data:`SETTLE_HOLD_S`."""
        t_end = time.monotonic() + SETTLE_TIMEOUT_S
        steady_since: float | None = None
        while True:
            problem = self._stream_problem() if ignore_problems else self._problem()
            if problem is not None:
                if ignore_problems:
                    return
                raise self._latch(f"{problem}, while settling")
            speed = np.asarray(self._rtde_r.getActualTCPSpeed(), dtype=float)
            now = time.monotonic()
            if (
                np.linalg.norm(speed[:3]) < SETTLE_LINEAR_SPEED
                and np.linalg.norm(speed[3:]) < SETTLE_ANGULAR_SPEED
            ):
                steady_since = now if steady_since is None else steady_since
                if now - steady_since >= SETTLE_HOLD_S:
                    return
            else:
                steady_since = None
            if now > t_end:
                if ignore_problems:
                    return
                raise self._latch(f"the arm did not come to rest within {SETTLE_TIMEOUT_S:g} s")
            time.sleep(POLL_S)

    # ------------------------------------------------------------ stopping

    def stop(self) -> None:
        """Stop any motion now (safe from any thread; never raises).

        ``stopL`` over RTDE when the link is healthy; otherwise (or if that
        fails) the dashboard's ``stop``, retried for :data:`STOP_TIMEOUT_S`.
        """
        self._stop_requested.set()
        if self._closed:
            return
        rtde_usable = (
            self._stream_problem() is None
            and self._rtde_c.isConnected()
            and self._worker.stuck is None
        )
        if rtde_usable and self._cmd_lock.acquire(timeout=1.0):
            try:
                self._send("stopL", self._rtde_c.stopL, STOP_DECELERATION)
                return
            except MotionError as exc:
                logger.warning("stopL failed (%s); stopping through the dashboard", exc)
            finally:
                self._cmd_lock.release()
        self._dashboard_stop()

    def _dashboard_stop(self) -> None:
        import dashboard_client

        entry = self._record("dashboard stop")
        t_end = time.monotonic() + STOP_TIMEOUT_S
        last_error = ""
        while True:
            dash = dashboard_client.DashboardClient(self.host)
            try:
                dash.connect(500)
                dash.stop()
                self._outcome(entry, "Stopped")
                return
            except RuntimeError as exc:
                last_error = str(exc)
            finally:
                dash.disconnect()
            if time.monotonic() > t_end:
                self._outcome(entry, f"failed: {last_error}")
                logger.error(
                    "could not stop the robot at %s: %s; it may finish its current move",
                    self.host,
                    last_error,
                )
                return
            time.sleep(0.1)

    # ------------------------------------------------------------ closing

    def close(self) -> None:
        """Stop the control script, disconnect, release the robot (idempotent)."""
        if self._closed:
            return
        self._record("close")
        try:
            if self._rtde_c is not None and self._fault is None and self._problem() is None:
                try:
                    with self._cmd_lock:
                        self._send("stopScript", self._rtde_c.stopScript)
                except MotionError as exc:
                    logger.warning("stopScript failed: %s", exc)
        finally:
            self._closed = True
            self._release_all()

    def _release_all(self) -> None:
        """Disconnect every client (in parallel, each with a timeout) and unlock the host."""
        clients = [x for x in (self._rtde_c, self._rtde_r, self._dashboard) if x is not None]
        if self._worker.stuck is not None and self._rtde_c is not None:
            # a command is still inside the control client: leave it alone rather than
            # tear it down under that thread
            clients.remove(self._rtde_c)
        threads = [
            threading.Thread(target=_quiet_disconnect, args=(x,), daemon=True) for x in clients
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join(self.command_timeout)
        self._worker.close()
        self._lock.release()

    def __enter__(self) -> URArm:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_ur_arm(url: str, limits: MotionLimits | None = None) -> URArm:
    """The registry's entry: ``ur://HOST[?frequency=HZ&stream_timeout=S&lock_dir=DIR]``."""
    host, options = split_device_url(url, "ur")
    if not host:
        raise ValueError(f"{url!r}: a UR arm URL names its controller, ur://HOST")
    kwargs: dict[str, Any] = {}
    if "frequency" in options:
        kwargs["frequency"] = options.pop_float("frequency")
    if "stream_timeout" in options:
        kwargs["stream_timeout"] = options.pop_float("stream_timeout")
    if "lock_dir" in options:
        kwargs["lock_dir"] = options.pop_str("lock_dir")
    options.finish()
    return URArm(host.rstrip("/"), limits, **kwargs)


def _quiet_disconnect(client: Any) -> None:
    try:
        client.disconnect()
    except RuntimeError as exc:
        logger.warning("disconnect failed: %s", exc)
