"""The UR arm: :class:`URArm` implements :class:`drivers.interfaces.Arm` over the RTDE link.

Safety contract (the package's, :mod:`drivers.ur`): refuse, never clamp
(every motion is checked before it is sent, :mod:`drivers.ur.checks`, and
the target must be reachable by the controller's IK); latch after a fault
(a protective or emergency stop, a lost connection, a frozen data stream, a
stopped control program or a timeout during a motion ends it with a
:class:`MotionError` naming the cause, and no further motion is ever sent by
this object); a stop is never lost (:meth:`URArm.stop` latches it before
anything else, and the move it lands in, during its checks or its motion, or
else the next one, answers it: :class:`~drivers.interfaces.StopLatch`); one
owner per robot (:class:`~drivers.ur.lock.HostLock`, taken before
connecting); a timeout around every blocking call (every command goes through
:meth:`~drivers.ur.link.RTDELink.send`).

After a move the arm waits until it is steady (actual TCP speed below
:data:`SETTLE_LINEAR_SPEED` / :data:`SETTLE_ANGULAR_SPEED` for
:data:`SETTLE_HOLD_S`) and checks the pose actually reached against the
target; :meth:`URArm.actual_tcp_pose` reports the controller's actual pose.

Frames: poses are ``T_base_tcp`` in UR's ``[x, y, z, rx, ry, rz]`` form, the
TCP as configured on the controller (the flange when no TCP offset is set);
``T_flange_tcp`` is that offset.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from drivers.interfaces import MotionError, StopLatch
from drivers.ur.checks import (
    check_caps,
    check_in_box,
    check_joint_path,
    check_vector,
    fmt,
    pose_distance,
)
from drivers.ur.command_log import CommandLog
from drivers.ur.link import (
    COMMAND_TIMEOUT_S,
    CONNECT_TIMEOUT_S,
    RTDE_FREQUENCY_HZ,
    STREAM_TIMEOUT_S,
    RTDELink,
)
from drivers.ur.lock import HostLock
from drivers.url_options import split_device_url
from planner.kinematics import ROTATION_LEVER_ARM_M, URModel, forward, get_model, motion_duration
from planner.limits import MotionLimits
from solver.poses import matrix_to_pose, pose_to_matrix

logger = logging.getLogger("motioncal.drivers.ur")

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

MAX_JOINT_SPEED = 1.0
MAX_JOINT_ACCELERATION = 1.4
"""Default caps of :meth:`URArm.move_joints` (rad/s, rad/s^2): a third of a UR5e's maximum."""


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
        self.max_joint_speed = max_joint_speed
        self.max_joint_acceleration = max_joint_acceleration
        self._log = CommandLog(host, log_path)
        self.log: list[dict[str, Any]] = self._log.entries
        self.log_path = self._log.path
        self._fault: str | None = None
        self._closed = False
        self._stop = StopLatch()
        self._cmd_lock = threading.Lock()
        self._link = RTDELink(
            host,
            self._log,
            frequency=frequency,
            connect_timeout=connect_timeout,
            command_timeout=command_timeout,
            stream_timeout=stream_timeout,
        )
        self._lock = HostLock(host, lock_dir)
        self._lock.acquire()
        try:
            self._connect()
        except BaseException:
            self._release_all()
            raise

    # ------------------------------------------------------------ connection

    def _connect(self) -> None:
        link = self._link
        self.controller_version = link.connect_dashboard()
        mode, safety = link.dashboard_query("robotmode"), link.dashboard_query("safetystatus")
        self._check_ready(mode, safety)
        self._log.record("connect", version=list(self.controller_version), mode=mode, safety=safety)
        link.connect_rtde()
        self.model = self._robot_model()
        tcp_offset = link.send("getTCPOffset", link.control.getTCPOffset)
        self.T_flange_tcp = pose_to_matrix(check_vector(tcp_offset, "the TCP offset"))

    def _check_ready(self, mode: str, safety: str) -> None:
        """Refuse a robot that is not powered and released, or stopped by its safety system."""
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

    def _robot_model(self) -> URModel:
        """The model, from the dashboard's name ("UR5") and the controller generation."""
        link = self._link
        name = link.send("dashboard get robot model", link.dashboard.getRobotModel).strip()
        key = name.lower() + ("e" if self.controller_version[0] >= 5 else "")
        try:
            return get_model(key)
        except KeyError:
            raise MotionError(f"unsupported robot model {name!r} at {self.host}") from None

    # ------------------------------------------------------------ health

    @property
    def fault(self) -> str | None:
        """Why the arm is latched (no motion is sent any more), or None."""
        return self._fault

    def _latch(self, reason: str) -> MotionError:
        """Remember the fault (no motion is ever sent again), stop, and return the error."""
        if self._fault is None:
            self._fault = reason
            self._log.record("fault", reason=reason)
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
        problem = self._link.problem()
        if problem is not None:
            raise self._latch(problem)

    # ------------------------------------------------------------ reading

    def actual_tcp_pose(self) -> list[float]:
        """The TCP pose the controller reports now (the pose actually reached)."""
        if self._closed:
            raise MotionError(f"the connection to the robot at {self.host} is closed")
        problem = self._link.stream_problem()
        if problem is not None:
            raise MotionError(f"no current pose: {problem}")
        return [float(v) for v in self._link.receive.getActualTCPPose()]

    def actual_joint_positions(self) -> list[float]:
        problem = None if self._closed else self._link.stream_problem()
        if self._closed or problem is not None:
            raise MotionError(f"no current joint positions: {problem or 'connection closed'}")
        return [float(v) for v in self._link.receive.getActualQ()]

    def status(self) -> dict[str, Any]:
        """Robot mode and safety status from the dashboard, and the RTDE view of them."""
        out: dict[str, Any] = {"host": self.host, "fault": self._fault}
        try:
            out["robotmode"] = self._link.dashboard_query("robotmode")
            out["safetystatus"] = self._link.dashboard_query("safetystatus")
        except MotionError as exc:
            out["dashboard_error"] = str(exc)
        out["problem"] = None if self._closed else self._link.problem()
        return out

    def inverse_kinematics(self, pose: list[float]) -> list[float] | None:
        """Joints the controller's IK gives for ``pose`` (near the current ones), or None."""
        target = check_vector(pose, "a pose [x, y, z, rx, ry, rz]")
        link = self._link
        if self._closed or self._fault is not None or link.problem() is not None:
            raise MotionError(
                f"cannot ask the controller for IK: {self._fault or link.problem() or 'closed'}"
            )
        c = link.control
        with self._cmd_lock:
            if not link.send(
                "getInverseKinematicsHasSolution", c.getInverseKinematicsHasSolution, target
            ):
                return None
            q = link.send("getInverseKinematics", c.getInverseKinematics, target)
        if len(q) != 6:
            raise self._latch(
                f"the controller's IK failed for {fmt(target)} and stopped the program"
            )
        return [float(v) for v in q]

    def is_reachable(self, pose: list[float]) -> bool:
        """Inside the workspace box and reachable by the controller's IK."""
        try:
            target = check_vector(pose, "a pose")
        except MotionError:
            return False
        return self.limits.contains(target) and self.inverse_kinematics(target) is not None

    # ------------------------------------------------------------ moving

    def move_linear(self, pose: list[float], speed: float, acceleration: float) -> None:
        """Move the TCP in a straight line to ``pose`` (blocking, settled on return).

        Refused with :class:`MotionError` (nothing moves) when the pose is not
        finite, outside the workspace box or unreachable, the speed or
        acceleration is outside the limits (:meth:`MotionLimits.motion_problem`),
        or a stop is latched. A fault during the move stops it and latches the arm.
        """
        self._check_can_move()
        self._stop.check("moveL")
        target = check_vector(pose, "a pose [x, y, z, rx, ry, rz]")
        problem = self.limits.motion_problem(speed, acceleration)
        if problem is not None:
            raise MotionError(problem)
        check_in_box(self.limits, target)
        if self.inverse_kinematics(target) is None:
            raise MotionError(
                f"target {fmt(target)} is out of reach (the controller's IK has no solution)"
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
        self._check_can_move()
        self._stop.check("moveJ")
        joints = check_vector(q, "joint positions")
        check_caps(speed, acceleration, self.max_joint_speed, self.max_joint_acceleration, "rad/s")
        start = np.asarray(self.actual_joint_positions())
        check_joint_path(self.model, self.T_flange_tcp, self.limits, start, joints)
        pose = matrix_to_pose(forward(self.model, joints) @ self.T_flange_tcp)
        distance = float(np.max(np.abs(np.asarray(joints) - start)))
        duration = motion_duration(distance, speed, acceleration)
        self._run_motion("moveJ", joints, [joints, speed, acceleration, True], duration, pose)

    def _run_motion(
        self,
        command: str,
        target: list[float],
        args: list[Any],
        duration: float,
        target_pose: list[float],
    ) -> None:
        """Send ``command``, watch it to its end, settle, check the pose reached."""
        op_before = self._start_motion(command, target, args)
        self._watch_motion(command, target, op_before, duration)
        self._settle()
        # a stop that landed while the arm settled may have braked its last fraction of a
        # millimetre (within the reached tolerance): this move answers it, not the next one
        self._stop.check(f"{command} to {fmt(target_pose)}")
        self._check_reached(command, target_pose)

    def _start_motion(self, command: str, target: list[float], args: list[Any]) -> int:
        """Send the asynchronous move; the controller's operation id from before it. A stop
        latched before this (during the checks) is answered here, under the command lock
        :meth:`stop` takes too: nothing is sent."""
        c = self._link.control
        with self._cmd_lock:
            self._stop.check(f"{command} to {fmt(target)}")
            op_before = c.getAsyncOperationProgressEx().operationId()
            accepted = self._link.send(command, getattr(c, command), *args)
        if not accepted:
            reason = self._link.problem() or "no reason given"
            raise self._latch(f"the controller refused {command} to {fmt(target)}: {reason}")
        return op_before

    def _watch_motion(
        self, command: str, target: list[float], op_before: int, duration: float
    ) -> None:
        """Poll until the controller ends the move; a stop request, a problem, a move that
        never starts or overruns its time ends it with a :class:`MotionError`."""
        c = self._link.control
        t0 = time.monotonic()
        deadline = t0 + MOTION_TIMEOUT_FACTOR * duration + MOTION_TIMEOUT_MARGIN_S
        seen_running = False
        while True:
            time.sleep(POLL_S)
            if self._stop.pending():
                self._settle(ignore_problems=True)
                raise self._stop.answer(f"{command} to {fmt(target)}")
            problem = self._link.problem()
            if problem is not None:
                raise self._latch(f"{problem}, during {command} to {fmt(target)}")
            status = c.getAsyncOperationProgressEx()
            running = status.isAsyncOperationRunning()
            new_op = status.operationId() != op_before
            seen_running = seen_running or (running and new_op)
            if not running and (seen_running or new_op):
                return
            now = time.monotonic()
            if not seen_running and now - t0 > START_GRACE_S:
                raise self._latch(
                    f"the controller accepted {command} to {fmt(target)} but never started it"
                )
            if now > deadline:
                raise self._latch(
                    f"{command} to {fmt(target)} timed out after {now - t0:.1f} s "
                    f"(expected {duration:.1f} s)"
                )

    def _check_reached(self, command: str, target_pose: list[float]) -> None:
        """Latch when the settled pose is not the target (the controller stopped short)."""
        reached = self.actual_tcp_pose()
        dp, angle = pose_distance(reached, target_pose)
        entry = self._log.record(f"{command} reached", pose=reached, error_m=dp, error_rad=angle)
        if dp > REACHED_POSITION_TOLERANCE_M or angle > REACHED_ROTATION_TOLERANCE_RAD:
            # a stop latched after the watch's last look is what ended the move short:
            # that stop, answered here, not a controller that fell short of the target
            self._stop.check(f"{command} to {fmt(target_pose)}")
            self._log.outcome(entry, "short of target")
            raise self._latch(
                f"{command} ended at {fmt(reached)}, {1000 * dp:.1f} mm and "
                f"{math.degrees(angle):.2f} deg from the target {fmt(target_pose)}"
            )

    def settle(self) -> None:
        """Wait until the arm is steady (the routine calls this before each grab;
        :meth:`move_linear` has already done so when it returns)."""
        if self._closed:
            raise MotionError(f"the connection to the robot at {self.host} is closed")
        self._settle()

    def _settle(self, ignore_problems: bool = False) -> None:
        """Wait until the actual TCP speed has stayed ~0 for :data:`SETTLE_HOLD_S`."""
        link = self._link
        t_end = time.monotonic() + SETTLE_TIMEOUT_S
        steady_since: float | None = None
        while True:
            problem = link.stream_problem() if ignore_problems else link.problem()
            if problem is not None:
                if ignore_problems:
                    return
                raise self._latch(f"{problem}, while settling")
            speed = np.asarray(link.receive.getActualTCPSpeed(), dtype=float)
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

        The request is latched first (:class:`~drivers.interfaces.StopLatch`: the
        command in progress, or else the next one, answers it and sends no motion);
        then ``stopL`` over RTDE when the link is healthy; otherwise (or if that
        fails) the dashboard's ``stop``, retried for
        :data:`~drivers.ur.link.STOP_TIMEOUT_S`.
        """
        self._stop.request()
        if self._closed:
            return
        link = self._link
        if link.rtde_usable() and self._cmd_lock.acquire(timeout=1.0):
            try:
                link.send("stopL", link.control.stopL, STOP_DECELERATION)
                return
            except MotionError as exc:
                logger.warning("stopL failed (%s); stopping through the dashboard", exc)
            finally:
                self._cmd_lock.release()
        link.dashboard_stop()

    # ------------------------------------------------------------ closing

    def close(self) -> None:
        """Stop the control script, disconnect, release the robot (idempotent)."""
        if self._closed:
            return
        self._log.record("close")
        link = self._link
        try:
            if link.control is not None and self._fault is None and link.problem() is None:
                try:
                    with self._cmd_lock:
                        link.send("stopScript", link.control.stopScript)
                except MotionError as exc:
                    logger.warning("stopScript failed: %s", exc)
        finally:
            self._closed = True
            self._release_all()

    def _release_all(self) -> None:
        """Disconnect every client (in parallel, each with a timeout) and unlock the host."""
        self._link.release()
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
