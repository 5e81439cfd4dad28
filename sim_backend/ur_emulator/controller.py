"""The emulated UR e-series controller: joint state, motion in real time, safety
and program state, RTDE registers.

Motion: ``movel`` is a straight line of the TCP (position linear, orientation
slerped) checked by :func:`planner.kinematics.linear_path` (IK at every path
step, refused through a singularity) and interpolated in joint space by a
cubic spline; ``movej`` is linear in joint space. Both follow a trapezoidal
speed profile along the path (speed and acceleration of the command; a tool
rotation of one radian counts as
:data:`planner.kinematics.ROTATION_LEVER_ARM_M` metres), in real time, ticked at
:data:`TICK_HZ`. The commanded joints are ``target_q``; the actual joints
follow them with a first-order lag of :data:`TRACKING_TAU_S` (a real arm
lags its target by a few milliseconds and comes to rest shortly after the
target does), and every TCP value is the forward kinematics of the joints it
goes with, so joints and TCP always agree. Stops (``stopl``/``stopj``, a
protective stop, a dashboard ``stop``) brake along the same path.

Kinematics: :mod:`planner.kinematics` (UR DH parameters, numeric IK within
joint limits). Frames: ``T_base_tcp`` in UR ``[x, y, z, rx, ry, rz]`` form;
the TCP is the flange composed with the TCP offset set by ``set_tcp``
(zero by default).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from planner.kinematics import HOME_JOINTS, URModel, forward, get_model, inverse, linear_path
from sim_backend.arm import DEFAULT_START_POSE
from sim_backend.ur_emulator.protocol import (
    N_REGISTERS,
    OUTPUT_FIELDS,
    RobotMode,
    RobotStatusBit,
    RuntimeState,
    SafetyBit,
    SafetyMode,
    register_of,
)
from solver.poses import matrix_to_pose, pose_to_matrix

TICK_HZ = 500.0
"""Rate of the motion update, the e-series servo-loop rate."""

TRACKING_TAU_S = 0.008
"""Time constant (s) of the actual joints' lag behind the target joints."""

PROTECTIVE_STOP_DECELERATION = 3.0
"""Path deceleration (m/s^2, or rad/s^2 for ``movej``) of a protective or emergency stop."""

PROGRAM_STOP_DECELERATION = 2.0
"""Path deceleration of the brake when a program is stopped (dashboard ``stop``)."""

SNAP_TOLERANCE = 1e-12
"""Actual joints closer than this to a resting target are set equal to it."""

REST_TOLERANCE = 1e-9
"""The arm is at rest (``is_steady``, the state's ``moving``) when no motion runs and
the actual joints are this close (rad) to the target."""

DEFAULT_VERSION = (5, 15, 0, 10000)
"""PolyScope 5.15: new enough for every command ``ur_rtde`` 1.6 uses."""


class ProgramError(RuntimeError):
    """A runtime error of the running program (the controller stops it)."""


class Program(Protocol):
    name: str

    def start(self) -> None: ...

    def kill(self, reason: str) -> None: ...

    def is_alive(self) -> bool: ...


# ---------------------------------------------------------------- motion profiles


@dataclass
class Trapezoid:
    """Trapezoidal (or triangular) speed profile over ``length`` starting at ``t0``."""

    length: float
    speed: float
    acceleration: float
    t0: float

    def __post_init__(self) -> None:
        v, a, L = self.speed, self.acceleration, self.length
        if L <= 0:
            self.t_acc, self.t_flat, self.v_peak = 0.0, 0.0, 0.0
        elif v * v / a <= L:
            self.t_acc, self.t_flat, self.v_peak = v / a, (L - v * v / a) / v, v
        else:
            self.t_acc = math.sqrt(L / a)
            self.t_flat, self.v_peak = 0.0, a * self.t_acc

    @property
    def end_time(self) -> float:
        return self.t0 + 2 * self.t_acc + self.t_flat

    def sample(self, t: float) -> tuple[float, float]:
        """Path position and speed at time ``t``."""
        a, ta, tf, vp = self.acceleration, self.t_acc, self.t_flat, self.v_peak
        tau = t - self.t0
        if tau <= 0:
            return 0.0, 0.0
        if t >= self.end_time:
            return self.length, 0.0
        if tau < ta:
            return 0.5 * a * tau * tau, a * tau
        if tau < ta + tf:
            return 0.5 * a * ta * ta + vp * (tau - ta), vp
        rest = 2 * ta + tf - tau
        if rest > 0:
            return self.length - 0.5 * a * rest * rest, a * rest
        return self.length, 0.0


@dataclass
class Brake:
    """Constant deceleration from (``u0``, ``v0``) at ``t0`` to rest, never past ``u_max``."""

    t0: float
    u0: float
    v0: float
    deceleration: float
    u_max: float

    @property
    def end_time(self) -> float:
        return self.t0 + self.v0 / self.deceleration

    def sample(self, t: float) -> tuple[float, float]:
        tau = min(max(t - self.t0, 0.0), self.v0 / self.deceleration)
        u = self.u0 + self.v0 * tau - 0.5 * self.deceleration * tau * tau
        v = self.v0 - self.deceleration * tau
        return min(u, self.u_max), max(v, 0.0)


@dataclass
class Motion:
    """One ``movel``/``movej`` in progress: joints as a function of the path position."""

    kind: str  # "movel" | "movej"
    length: float
    q_of_u: Callable[[float], np.ndarray]
    dq_du: Callable[[float], np.ndarray]
    profile: Trapezoid | Brake
    target: list[float]  # pose for movel, joints for movej
    finished: bool = False
    braking: bool = False
    listeners: list[Callable[[Motion], None]] = field(default_factory=list)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, bool]:
        """Joints, joint speeds, and whether the motion is over at ``t``."""
        u, v = self.profile.sample(t)
        return self.q_of_u(u), self.dq_du(u) * v, t >= self.profile.end_time

    def brake(self, t: float, deceleration: float) -> None:
        u, v = self.profile.sample(t)
        self.profile = Brake(t, u, v, max(deceleration, 1e-6), self.length)
        self.braking = True


def _linear_interpolant(
    u_knots: np.ndarray, q_knots: np.ndarray
) -> tuple[Callable[[float], np.ndarray], Callable[[float], np.ndarray]]:
    if len(u_knots) >= 3:
        spline = CubicSpline(u_knots, q_knots, axis=0, bc_type="natural")
        derivative = spline.derivative()
        return (lambda u: spline(u)), (lambda u: derivative(u))
    L = float(u_knots[-1]) if len(u_knots) > 1 else 0.0
    dq = q_knots[-1] - q_knots[0]
    slope = dq / L if L > 0 else np.zeros(6)
    return (lambda u: q_knots[0] + slope * u), (lambda u: slope)


# ---------------------------------------------------------------- the controller


class Controller:
    """State of one emulated controller; every method is thread-safe."""

    def __init__(
        self,
        model: str = "ur5e",
        *,
        version: tuple[int, int, int, int] = DEFAULT_VERSION,
        serial_number: str = "20235500001",
        start_pose: tuple[float, ...] = DEFAULT_START_POSE,
        unlock_hold_s: float = 5.0,
    ) -> None:
        self.model: URModel = get_model(model)
        self.version = version
        self.serial_number = serial_number
        self.unlock_hold_s = unlock_hold_s
        self.lock = threading.RLock()
        self.t_start = time.monotonic()
        q0 = inverse(self.model, pose_to_matrix(start_pose), HOME_JOINTS)
        if q0 is None:
            raise ValueError(f"start pose {start_pose} is out of reach of the {model}")
        self.T_flange_tcp = np.eye(4)
        self._q_start = np.array(q0, dtype=float)
        self.target_q = self._q_start.copy()
        self.target_qd = np.zeros(6)
        self.target_qdd = np.zeros(6)
        self.actual_q = self.target_q.copy()
        self.actual_qd = np.zeros(6)
        self._pose_cache: dict[str, tuple[bytes, np.ndarray]] = {}
        self.actual_T = self.fk(self.actual_q)
        self.target_T = self.actual_T.copy()
        self.actual_speed = np.zeros(6)
        self.target_speed = np.zeros(6)
        self.motion: Motion | None = None
        self.robot_mode = RobotMode.RUNNING
        self.safety_mode = SafetyMode.NORMAL
        self.protective_stop_time = 0.0
        self.runtime_state = RuntimeState.STOPPED
        self.program: Program | None = None
        self.program_name = "<unnamed>"
        self.in_int = [0] * N_REGISTERS
        self.in_double = [0.0] * N_REGISTERS
        self.out_int = [0] * N_REGISTERS
        self.out_double = [0.0] * N_REGISTERS
        self.in_bits: dict[int, bool] = {}
        self.out_bits: dict[int, bool] = {}
        self.io_inputs: dict[str, Any] = {}
        self.input_owners: dict[str, int] = {}  # input field -> RTDE connection id
        self.events: deque[dict[str, Any]] = deque(maxlen=2000)
        self.commands: list[dict[str, Any]] = []  # every script command executed
        self.motion_listeners: list[Callable[[Motion], None]] = []
        self._last_tick = time.monotonic()
        self._running = threading.Event()
        self._getters = self._field_getters()

    # ------------------------------------------------------------ kinematics

    def fk(self, q: np.ndarray) -> np.ndarray:
        """``T_base_tcp`` of joints ``q`` (TCP offset included)."""
        return forward(self.model, q) @ self.T_flange_tcp

    def ik(
        self, pose: list[float] | np.ndarray, q_near: np.ndarray | None = None
    ) -> np.ndarray | None:
        """Joints reaching TCP ``pose`` within limits, nearest ``q_near`` (default: actual)."""
        p = np.asarray(pose, dtype=float)
        if p.shape != (6,) or not np.all(np.isfinite(p)):
            return None
        T_base_flange = pose_to_matrix(p) @ np.linalg.inv(self.T_flange_tcp)
        near = self.actual_q.copy() if q_near is None else np.asarray(q_near, dtype=float)
        return inverse(self.model, T_base_flange, near)

    # ------------------------------------------------------------ log

    def now(self) -> float:
        """Controller time: seconds since it booted (RTDE ``timestamp``)."""
        return time.monotonic() - self.t_start

    def log(self, event: str, **info: Any) -> None:
        with self.lock:
            self.events.append({"t": round(self.now(), 4), "event": event, **info})

    def log_command(self, cmd: int, name: str, **args: Any) -> None:
        with self.lock:
            entry = {"t": round(self.now(), 4), "cmd": cmd, "name": name, **args}
            self.commands.append(entry)
            self.events.append({"t": entry["t"], "event": "command", "name": name})

    # ------------------------------------------------------------ motion planning

    def plan_linear(self, pose: list[float], speed: float, acceleration: float) -> Motion:
        """A ``movel`` from the current target to ``pose``; ProgramError if infeasible."""
        _check_speed(speed, acceleration)
        goal = np.asarray(pose, dtype=float)
        if goal.shape != (6,) or not np.all(np.isfinite(goal)):
            raise ProgramError(f"movel: invalid pose {pose!r}")
        with self.lock:
            q_start = self.target_q.copy()
            T_flange_inv = np.linalg.inv(self.T_flange_tcp)
        # a straight line of the flange: with a TCP offset and a change of orientation the
        # TCP's path bends slightly (a real controller keeps the TCP's path straight)
        T_start = forward(self.model, q_start)
        path = linear_path(self.model, T_start, q_start, pose_to_matrix(goal) @ T_flange_inv)
        if not path.feasible:
            raise ProgramError(f"movel: {path.failure}")
        length = path.distance
        u_knots = np.linspace(0.0, length, len(path.joints) + 1)
        q_of_u, dq_du = _linear_interpolant(u_knots, np.array([q_start, *path.joints]))
        if length > 0:
            # slow down where the joints would exceed their speed limit
            worst = max(float(np.max(np.abs(dq_du(u)))) for u in u_knots)
            if worst * speed > self.model.max_joint_speed:
                speed = self.model.max_joint_speed / worst
        profile = Trapezoid(length, speed, acceleration, time.monotonic())
        return Motion("movel", length, q_of_u, dq_du, profile, [float(v) for v in goal])

    def plan_joint(self, q_goal: list[float], speed: float, acceleration: float) -> Motion:
        """A ``movej`` from the current target joints to ``q_goal``."""
        _check_speed(speed, acceleration)
        q1 = np.asarray(q_goal, dtype=float)
        if q1.shape != (6,) or not np.all(np.isfinite(q1)):
            raise ProgramError(f"movej: invalid joints {q_goal!r}")
        if np.any(q1 < np.asarray(self.model.q_min)) or np.any(q1 > np.asarray(self.model.q_max)):
            raise ProgramError("movej: target joints outside the joint limits")
        with self.lock:
            q0 = self.target_q.copy()
        length = float(np.max(np.abs(q1 - q0)))
        speed = min(speed, self.model.max_joint_speed)
        q_of_u, dq_du = _linear_interpolant(np.array([0.0, length]), np.stack([q0, q1]))
        profile = Trapezoid(length, speed, acceleration, time.monotonic())
        return Motion("movej", length, q_of_u, dq_du, profile, [float(v) for v in q1])

    def start_motion(self, motion: Motion) -> None:
        """Execute ``motion`` now (it replaces one in progress)."""
        with self.lock:
            if self.safety_mode != SafetyMode.NORMAL or self.robot_mode != RobotMode.RUNNING:
                raise ProgramError(
                    f"cannot move: safety {self.safety_mode.name}, robot {self.robot_mode.name}"
                )
            if self.motion is not None:
                self._finish_motion(self.motion)
            # restart the profile clock now that planning (IK) is done
            motion.profile.t0 = time.monotonic()
            self.motion = motion
            self.log(
                motion.kind,
                target=[round(v, 6) for v in motion.target],
                duration=round(motion.profile.end_time - motion.profile.t0, 4),
            )
            listeners = list(self.motion_listeners)
        for listener in listeners:
            listener(motion)

    def brake(self, deceleration: float, reason: str) -> Motion | None:
        """Brake the motion in progress along its path; returns it (None if at rest)."""
        with self.lock:
            motion = self.motion
            if motion is not None and not motion.finished:
                motion.brake(time.monotonic(), deceleration)
                self.log("brake", reason=reason, deceleration=deceleration)
            return motion

    def _finish_motion(self, motion: Motion) -> None:
        motion.finished = True
        if self.motion is motion:
            self.motion = None
        for listener in motion.listeners:
            listener(motion)

    def is_steady(self) -> bool:
        with self.lock:
            lag = float(np.max(np.abs(self.actual_q - self.target_q)))
            return self.motion is None and lag < REST_TOLERANCE

    # ------------------------------------------------------------ the servo loop

    def run(self) -> None:
        """Tick the motion at :data:`TICK_HZ` until :meth:`shutdown`."""
        self._running.set()
        period = 1.0 / TICK_HZ
        next_tick = time.monotonic()
        while self._running.is_set():
            self.tick()
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_tick = time.monotonic()

    def shutdown(self) -> None:
        self._running.clear()
        with self.lock:
            program = self.program
        if program is not None:
            program.kill("controller shutdown")

    def tick(self) -> None:
        now = time.monotonic()
        with self.lock:
            dt = max(now - self._last_tick, 1e-6)
            self._last_tick = now
            motion = self.motion
            if motion is not None:
                q, qd, done = motion.sample(now)
                if done:
                    self._finish_motion(motion)
            else:
                q, qd = self.target_q, np.zeros(6)
            self.target_qdd = (qd - self.target_qd) / dt
            self.target_q, self.target_qd = np.array(q, dtype=float), np.array(qd, dtype=float)
            error = self.target_q - self.actual_q
            if self.motion is None and float(np.max(np.abs(error))) < SNAP_TOLERANCE:
                self.actual_q = self.target_q.copy()
                self.actual_qd = np.zeros(6)
            else:
                step = error * (1.0 - math.exp(-dt / TRACKING_TAU_S))
                self.actual_q = self.actual_q + step
                self.actual_qd = step / dt
            actual_T, target_T = (
                self._cached_fk("actual", self.actual_q),
                self._cached_fk("target", self.target_q),
            )
            self.actual_speed = _twist(self.actual_T, actual_T, dt)
            self.target_speed = _twist(self.target_T, target_T, dt)
            self.actual_T, self.target_T = actual_T, target_T

    def _cached_fk(self, key: str, q: np.ndarray) -> np.ndarray:
        k = q.tobytes() + self.T_flange_tcp.tobytes()
        cached = self._pose_cache.get(key)
        if cached is not None and cached[0] == k:
            return cached[1]
        T = self.fk(q)
        self._pose_cache[key] = (k, T)
        return T

    # ------------------------------------------------------------ programs

    def start_program(self, program: Program) -> bool:
        """Stop the running program and start ``program`` (if the robot can run one)."""
        self.stop_program("replaced by a new program", decel=PROGRAM_STOP_DECELERATION)
        with self.lock:
            if self.robot_mode != RobotMode.RUNNING or self.safety_mode != SafetyMode.NORMAL:
                self.log(
                    "program_refused",
                    name=program.name,
                    reason=f"robot {self.robot_mode.name}, safety {self.safety_mode.name}",
                )
                return False
            self.program = program
            self.program_name = program.name
            self.runtime_state = RuntimeState.PLAYING
            self.log("program_started", name=program.name)
        program.start()
        return True

    def program_ended(self, program: Program, reason: str) -> None:
        """Called by a program when it ends (normally, killed or on a runtime error)."""
        with self.lock:
            if self.program is not program:
                return
            self.program = None
            self.runtime_state = RuntimeState.STOPPED
            self.log("program_ended", name=program.name, reason=reason)
        # a program's threads end with it, and so does any motion they started
        self.brake(PROGRAM_STOP_DECELERATION, f"program ended: {reason}")

    def stop_program(self, reason: str, decel: float = PROGRAM_STOP_DECELERATION) -> None:
        with self.lock:
            program = self.program
            self.program = None
            self.runtime_state = RuntimeState.STOPPED
        self.brake(decel, reason)
        if program is not None:
            program.kill(reason)
            self.log("program_stopped", name=program.name, reason=reason)

    # ------------------------------------------------------------ safety

    def protective_stop(self, reason: str) -> None:
        with self.lock:
            if self.safety_mode == SafetyMode.NORMAL:
                self.safety_mode = SafetyMode.PROTECTIVE_STOP
                self.protective_stop_time = time.monotonic()
        self.log("protective_stop", reason=reason)
        self.stop_program(f"protective stop: {reason}", PROTECTIVE_STOP_DECELERATION)

    def emergency_stop(self, reason: str) -> None:
        with self.lock:
            self.safety_mode = SafetyMode.ROBOT_EMERGENCY_STOP
        self.log("emergency_stop", reason=reason)
        self.stop_program(f"emergency stop: {reason}", PROTECTIVE_STOP_DECELERATION)
        with self.lock:
            self.robot_mode = RobotMode.POWER_OFF

    def release_emergency_stop(self) -> None:
        """The e-stop button released and the safety system reset: powered off, normal."""
        with self.lock:
            if self.safety_mode in (
                SafetyMode.ROBOT_EMERGENCY_STOP,
                SafetyMode.SYSTEM_EMERGENCY_STOP,
            ):
                self.safety_mode = SafetyMode.NORMAL
                self.robot_mode = RobotMode.POWER_OFF
        self.log("emergency_stop_released")

    def unlock_protective_stop(self) -> str:
        """The dashboard's ``unlock protective stop``; returns its reply."""
        with self.lock:
            if self.safety_mode != SafetyMode.PROTECTIVE_STOP:
                return "Protective stop releasing"
            if time.monotonic() - self.protective_stop_time < self.unlock_hold_s:
                return (
                    f"Cannot unlock protective stop until {self.unlock_hold_s:g}s after "
                    "occurrence. Always inspect cause of protective stop before unlocking"
                )
            self.safety_mode = SafetyMode.NORMAL
        self.log("protective_stop_unlocked")
        return "Protective stop releasing"

    def set_power(self, on: bool) -> None:
        with self.lock:
            if not on:
                self.robot_mode = RobotMode.POWER_OFF
            elif self.robot_mode == RobotMode.POWER_OFF and self.safety_mode == SafetyMode.NORMAL:
                self.robot_mode = RobotMode.IDLE
        if not on:
            self.stop_program("power off", PROTECTIVE_STOP_DECELERATION)

    def release_brakes(self) -> None:
        with self.lock:
            if self.robot_mode in (RobotMode.IDLE, RobotMode.POWER_ON):
                self.robot_mode = RobotMode.RUNNING

    def safety_status_bits(self) -> int:
        mode = self.safety_mode
        bits = 0
        if mode == SafetyMode.NORMAL:
            bits |= 1 << SafetyBit.NORMAL_MODE
        if mode == SafetyMode.PROTECTIVE_STOP:
            bits |= 1 << SafetyBit.PROTECTIVE_STOPPED
        if mode == SafetyMode.ROBOT_EMERGENCY_STOP:
            bits |= (1 << SafetyBit.ROBOT_EMERGENCY_STOPPED) | (1 << SafetyBit.EMERGENCY_STOPPED)
        if mode == SafetyMode.SYSTEM_EMERGENCY_STOP:
            bits |= (1 << SafetyBit.SYSTEM_EMERGENCY_STOPPED) | (1 << SafetyBit.EMERGENCY_STOPPED)
        if mode != SafetyMode.NORMAL:
            bits |= 1 << SafetyBit.STOPPED_DUE_TO_SAFETY
        return bits

    def robot_status_bits(self) -> int:
        bits = 0
        if self.robot_mode in (RobotMode.POWER_ON, RobotMode.IDLE, RobotMode.RUNNING):
            bits |= 1 << RobotStatusBit.POWER_ON
        if self.runtime_state == RuntimeState.PLAYING:
            bits |= 1 << RobotStatusBit.PROGRAM_RUNNING
        return bits

    # ------------------------------------------------------------ RTDE fields

    def claim_inputs(self, owner: int, names: list[str]) -> list[str]:
        """Give ``owner`` the input fields; returns those another connection holds."""
        with self.lock:
            taken = [n for n in names if self.input_owners.get(n, owner) != owner]
            if not taken:
                for n in names:
                    self.input_owners[n] = owner
            return taken

    def release_inputs(self, owner: int) -> None:
        with self.lock:
            for name in [n for n, o in self.input_owners.items() if o == owner]:
                del self.input_owners[name]

    def write_inputs(self, values: dict[str, Any]) -> None:
        with self.lock:
            for name, value in values.items():
                reg = register_of(name)
                if reg is None:
                    self.io_inputs[name] = value
                elif reg[1] == "int":
                    self.in_int[reg[2]] = int(value)
                elif reg[1] == "double":
                    self.in_double[reg[2]] = float(value)
                else:
                    self.in_bits[reg[2]] = bool(value)

    def read_outputs(self, names: list[str]) -> list[Any]:
        """Current values of output fields (in the types :data:`OUTPUT_FIELDS` names)."""
        with self.lock:
            return [self._getters[n]() if n in self._getters else self._register(n) for n in names]

    def _register(self, name: str) -> Any:
        reg = register_of(name)
        if reg is None:
            raise KeyError(name)
        direction, kind, i = reg
        if kind == "bit":
            return (self.in_bits if direction == "input" else self.out_bits).get(i, False)
        if kind == "int":
            return (self.in_int if direction == "input" else self.out_int)[i]
        return (self.in_double if direction == "input" else self.out_double)[i]

    def _field_getters(self) -> dict[str, Callable[[], Any]]:
        zeros6 = [0.0] * 6

        def bits(d: dict[int, bool], lo: int) -> int:
            return sum(1 << (i - lo) for i, v in d.items() if v and lo <= i < lo + 32)

        g: dict[str, Callable[[], Any]] = {
            "timestamp": self.now,
            "target_q": lambda: self.target_q.tolist(),
            "target_qd": lambda: self.target_qd.tolist(),
            "target_qdd": lambda: self.target_qdd.tolist(),
            "actual_q": lambda: self.actual_q.tolist(),
            "actual_qd": lambda: self.actual_qd.tolist(),
            "actual_TCP_pose": lambda: matrix_to_pose(self.actual_T),
            "actual_TCP_speed": lambda: self.actual_speed.tolist(),
            "target_TCP_pose": lambda: matrix_to_pose(self.target_T),
            "target_TCP_speed": lambda: self.target_speed.tolist(),
            "robot_mode": lambda: int(self.robot_mode),
            "safety_mode": lambda: int(self.safety_mode),
            "safety_status": lambda: int(self.safety_mode),
            "joint_mode": lambda: [253 if self.robot_mode == RobotMode.RUNNING else 239] * 6,
            "runtime_state": lambda: int(self.runtime_state),
            "robot_status_bits": self.robot_status_bits,
            "safety_status_bits": self.safety_status_bits,
            "speed_scaling": lambda: 1.0,
            "target_speed_fraction": lambda: 1.0,
            "joint_temperatures": lambda: [30.0] * 6,
            "actual_main_voltage": lambda: 48.0,
            "actual_robot_voltage": lambda: 48.0,
            "actual_joint_voltage": lambda: [48.0] * 6,
            "actual_tool_accelerometer": lambda: [0.0, 0.0, 9.81],
            "payload_cog": lambda: [0.0, 0.0, 0.0],
            "elbow_position": lambda: [0.0, 0.0, 0.0],
            "elbow_velocity": lambda: [0.0, 0.0, 0.0],
            "output_bit_registers0_to_31": lambda: 0,
            "output_bit_registers32_to_63": lambda: 0,
            "input_bit_registers0_to_31": lambda: bits(self.in_bits, 0),
            "input_bit_registers32_to_63": lambda: bits(self.in_bits, 32),
        }
        defaults = {"DOUBLE": 0.0, "INT32": 0, "UINT32": 0, "UINT64": 0, "VECTOR6D": zeros6}
        for name, type_ in OUTPUT_FIELDS.items():
            if name not in g:
                value = defaults[type_]
                g[name] = lambda value=value: value
        return g

    def reset(self) -> None:
        """Back to the state after boot: no program, no motion, safety normal, robot
        running, joints at the start pose, registers cleared (the command log stays)."""
        self.stop_program("reset")
        with self.lock:
            if self.motion is not None:
                self._finish_motion(self.motion)
            self.safety_mode, self.robot_mode = SafetyMode.NORMAL, RobotMode.RUNNING
            self.target_q = self._q_start.copy()
            self.actual_q = self._q_start.copy()
            self.target_qd, self.actual_qd = np.zeros(6), np.zeros(6)
            self.T_flange_tcp = np.eye(4)
            for registers in (self.in_int, self.in_double, self.out_int, self.out_double):
                registers[:] = [0] * N_REGISTERS
        self.log("reset")

    # ------------------------------------------------------------ state for tests

    def snapshot(self) -> dict[str, Any]:
        with self.lock:
            return {
                "time": self.now(),
                "model": self.model.name,
                "actual_q": self.actual_q.tolist(),
                "target_q": self.target_q.tolist(),
                "actual_tcp_pose": matrix_to_pose(self.actual_T),
                "target_tcp_pose": matrix_to_pose(self.target_T),
                "actual_tcp_speed": self.actual_speed.tolist(),
                "moving": not self.is_steady(),
                "robot_mode": self.robot_mode.name,
                "safety_mode": self.safety_mode.name,
                "runtime_state": self.runtime_state.name,
                "program": self.program.name if self.program is not None else None,
                "n_commands": len(self.commands),
                "n_motions": sum(1 for c in self.commands if c["name"] in MOTION_COMMANDS),
            }


MOTION_COMMANDS = frozenset({"movej", "movej_ik", "movel", "movel_fk"})


def _check_speed(speed: float, acceleration: float) -> None:
    if not (
        math.isfinite(speed) and speed > 0 and math.isfinite(acceleration) and acceleration > 0
    ):
        raise ProgramError(f"invalid speed {speed} or acceleration {acceleration}")


def _twist(T0: np.ndarray, T1: np.ndarray, dt: float) -> np.ndarray:
    """Linear and angular velocity (base frame) taking ``T0`` to ``T1`` in ``dt``."""
    if np.array_equal(T0, T1):
        return np.zeros(6)
    v = (T1[:3, 3] - T0[:3, 3]) / dt
    w = Rotation.from_matrix(T1[:3, :3] @ T0[:3, :3].T).as_rotvec() / dt
    return np.concatenate([v, w])
