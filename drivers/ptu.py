"""A FLIR / Directed Perception pan-tilt unit over a serial port (pyserial).

Safety contract: refuse, never clamp (a position outside the configured
limits or the unit's own is refused before anything is sent, and a whole
plan can be validated before the first motion); one owner per unit (the
serial port is locked); a cancel, a stop, a limit hit, a lost connection, a
timeout or any exception during a move halts the unit (``H``) and raises
:class:`PtuError`; a stop is never lost (latched first, it is answered by the
move it lands in, during its checks too, or else by the next one:
:class:`~drivers.interfaces.StopLatch`); a timeout around every reply; every
command and its reply is logged. Details under "Safety" below.

The active head of seed 000's introduction as a second kind of controlled
motion: :class:`PanTiltUnit` moves a camera head to pan/tilt angles in
radians through the unit's ASCII protocol (PTU-D46 user's manual v2.14,
section 4; the E series keeps the same commands), and :class:`PanTiltArm`
presents it as a :class:`drivers.interfaces.Arm` whose "TCP" is the camera
mounting plate, with poses from the head's kinematics
(:mod:`planner.pan_tilt`), so the routine, the observations and the solvers
take it unchanged.

Protocol, as used here: commands are sent followed by a space delimiter;
replies end in CR (the E series adds LF, which is skipped): ``*`` success,
``* <value>`` a query result (terse feedback, ``FT``), ``! <message>`` a
failure; ``!P`` / ``!T`` arrive asynchronously when an axis hits its limit.
At opening: ``ED`` (no echo), ``FT`` (terse), ``I`` (immediate execution),
``LE`` (the unit enforces its own limits too); then ``PR``/``TR``
(arc-seconds per position), ``PN``/``PX``/``TN``/``TX`` (limit positions) and
``PU``/``TU`` (speed bounds) are read; speeds are set with ``PS``/``TS``.
A move is ``PP<n>`` and ``TP<n>``, then the positions are polled (so that a
cancel or :meth:`PanTiltUnit.stop` from another thread halts it with ``H``
mid-move), then ``A`` confirms that the controller has finished.

Safety: a position is checked against the configured limits and the unit's
own before anything is sent, a whole plan can be validated before the first
motion (:meth:`PanTiltUnit.validate`), the port is locked for one owner at a
time (``exclusive=True``: a second routine on the same unit is refused), a
cancel, a lost connection or any exception during a move sends ``H`` (when
the port still works) and raises :class:`PtuError`, and every command and its
reply is logged (:attr:`PanTiltUnit.command_log`, and a JSON-lines file if
asked).

URL: ``ptu:///dev/ttyUSB0?baud=9600&timeout=1`` (``timeout``: seconds to wait
for a reply), opened with ``serial.serial_for_url``; head geometry options
``tilt_height``, ``axis_offset`` (m) and ``camera_offset=x,y,z`` (m, see
:func:`planner.pan_tilt.head_geometry`), ``speed`` (deg/s), and limits
``max_speed`` (deg/s, default 30), ``pan_range`` / ``tilt_range`` (``lo,hi``
degrees), tightening the unit's own.

Hardware check (not run by the test suite, which uses
``sim_backend.ptu_emulator``): ``MOTIONCAL_HARDWARE=ptu
MOTIONCAL_PTU_URL=ptu:///dev/ttyUSB0?baud=9600 pytest tests/test_ptu.py``.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import serial

from drivers.interfaces import MotionError, StopLatch
from drivers.url_options import UrlOptions, split_device_url
from planner.limits import MotionLimits, PanTiltLimits
from planner.pan_tilt import (
    PanTiltGeometry,
    forward,
    head_geometry,
    inverse,
)
from solver.poses import matrix_to_pose, pose_to_matrix

ARCSEC_PER_RAD = 180.0 * 3600.0 / np.pi

DEFAULT_BAUD = 9600
"""The PTU-D46's factory baud rate (manual, section 2)."""

REPLY_TIMEOUT_S = 1.0
"""Longest wait for the reply to one command. At 9600 baud a 40-character
reply takes 42 ms; the controller answers within a few ms more. A second is
long enough never to fire on a working unit and short enough to report a dead
one quickly."""

POLL_INTERVAL_S = 0.02
"""Position polling period during a move: two short queries at 9600 baud take
about 10 ms, so 20 ms keeps the line half idle and reacts to a stop within
one period."""

MOVE_TIMEOUT_FACTOR = 2.0
MOVE_TIMEOUT_MARGIN_S = 2.0
"""A move that takes longer than twice its time at the commanded speed plus
2 s (acceleration ramps, a slow start) is declared stuck: the unit is halted
and the move fails."""


class PtuError(MotionError):
    """The pan-tilt unit refused or failed a command; the message says which."""


class PtuBusyError(PtuError):
    """Another routine or program already has the unit's serial port."""


class PtuDisconnectedError(PtuError):
    """The serial connection to the unit is lost (unplugged, powered off)."""


@dataclass(frozen=True)
class CommandRecord:
    """One exchange with the unit (``time`` is ``time.time()``)."""

    time: float
    command: str
    reply: str | None
    error: str | None = None


@dataclass(frozen=True)
class SerialSettings:
    """Where and how to reach a unit."""

    port: str
    baudrate: int = DEFAULT_BAUD
    reply_timeout: float = REPLY_TIMEOUT_S


def parse_ptu_url(url: str) -> tuple[SerialSettings, UrlOptions]:
    """``ptu:///dev/ttyUSB0?baud=9600`` -> serial settings and the other options."""
    port, options = split_device_url(url, "ptu")
    if not port:
        raise ValueError(f"ptu URL {url!r} names no serial port (ptu:///dev/ttyUSB0)")
    baud = options.pop_int("baud") if "baud" in options else DEFAULT_BAUD
    timeout = options.pop_float("timeout") if "timeout" in options else REPLY_TIMEOUT_S
    return SerialSettings(port, baud, timeout), options


class PtuConnection:
    """The unit's ASCII protocol over an open pyserial port (thread-safe)."""

    def __init__(
        self,
        port: serial.SerialBase,
        reply_timeout: float = REPLY_TIMEOUT_S,
        log_path: Path | None = None,
    ) -> None:
        self._port = port
        self._reply_timeout = reply_timeout
        self._lock = threading.RLock()
        self._log_path = log_path
        self.log: list[CommandRecord] = []
        self.limit_events: list[str] = []  # "pan" / "tilt", from async !P / !T
        self.disconnected: str | None = None

    @classmethod
    def open(cls, settings: SerialSettings, log_path: Path | None = None) -> PtuConnection:
        kwargs: dict[str, Any] = {"baudrate": settings.baudrate, "timeout": settings.reply_timeout}
        kwargs["write_timeout"] = settings.reply_timeout
        if "://" not in settings.port:
            kwargs["exclusive"] = True  # one owner per unit (a POSIX flock on the device)
        try:
            port = serial.serial_for_url(settings.port, **kwargs)
        except serial.SerialException as exc:
            if "lock" in str(exc).lower():
                raise PtuBusyError(
                    f"cannot open pan-tilt unit on {settings.port}: it is in use by another "
                    "routine or program"
                ) from exc
            raise PtuError(f"cannot open pan-tilt unit on {settings.port}: {exc}") from exc
        return cls(port, settings.reply_timeout, log_path)

    def close(self) -> None:
        with self._lock, contextlib.suppress(OSError, serial.SerialException):
            self._port.close()

    def _record(self, command: str, reply: str | None, error: str | None = None) -> None:
        rec = CommandRecord(time.time(), command, reply, error)
        self.log.append(rec)
        if self._log_path is not None:
            with open(self._log_path, "a", encoding="utf-8") as fh:
                fh.write(json.dumps(asdict(rec)) + "\n")

    def _strip_limit_events(self, text: str) -> str:
        """Take the asynchronous ``!P`` / ``!T`` off the front of ``text``."""
        while len(text) >= 2 and text[0] == "!" and text[1] in "PT" and text[2:3] != " ":
            self.limit_events.append("pan" if text[1] == "P" else "tilt")
            text = text[2:].lstrip("\r\n")
        return text

    def transact(self, command: str, timeout: float | None = None) -> str:
        """Send one command; return what follows ``*`` (stripped).

        Raises :class:`PtuError` with the unit's message on a ``!`` reply or
        no reply in time, :class:`PtuDisconnectedError` when the port fails.
        """
        with self._lock:
            if self.disconnected is not None:
                raise PtuDisconnectedError(self.disconnected)
            raw = self._exchange(command, timeout)
            return self._read_reply(command, raw)

    def _exchange(self, command: str, timeout: float | None) -> bytes:
        """Write ``command`` and read up to the reply's CR (limit events before it kept)."""
        try:
            pending = self._port.read(self._port.in_waiting) if self._port.in_waiting else b""
            if pending:
                self._strip_limit_events(pending.decode("ascii", "replace").strip())
            self._port.write((command + " ").encode("ascii"))
            wait = self._reply_timeout if timeout is None else timeout
            if self._port.timeout != wait:  # the setter reconfigures the port
                self._port.timeout = wait
            return self._port.read_until(b"\r")
        except (OSError, serial.SerialException) as exc:
            self.disconnected = (
                f"pan-tilt unit on {self._port.port} disconnected (cable unplugged or unit "
                f"powered off?) during {command!r}: {exc}"
            )
            self._record(command, None, self.disconnected)
            raise PtuDisconnectedError(self.disconnected) from exc

    def _read_reply(self, command: str, raw: bytes) -> str:
        """The value of a ``*`` reply; :class:`PtuError` for ``!``, garbage or no reply."""
        text = raw.decode("ascii", "replace").lstrip("\r\n")
        if not raw.endswith(b"\r"):
            msg = f"no reply to {command!r} from the pan-tilt unit within {self._port.timeout} s"
            self._record(command, text or None, msg)
            raise PtuError(msg)
        text = text.strip()
        if text.upper().startswith(command.upper()):  # echo still on (before ED)
            text = text[len(command) :].strip()
        text = self._strip_limit_events(text)
        self._record(command, text)
        if text.startswith("*"):
            return text[1:].strip()
        if text.startswith("!"):
            raise PtuError(f"pan-tilt unit refused {command!r}: {text[1:].strip()}")
        raise PtuError(f"unexpected reply {text!r} to {command!r}")

    def query_number(self, command: str) -> float:
        reply = self.transact(command)
        try:
            return float(reply.split()[0])
        except (IndexError, ValueError):
            raise PtuError(f"reply {reply!r} to {command!r} is not a number") from None


@dataclass(frozen=True)
class UnitInfo:
    """What the unit reports about itself at opening (positions, positions/s)."""

    pan_resolution_arcsec: float
    tilt_resolution_arcsec: float
    pan_limits: tuple[int, int]
    tilt_limits: tuple[int, int]
    pan_max_speed: int
    tilt_max_speed: int

    def limits(self) -> PanTiltLimits:
        """The unit's own limits in radians and rad/s."""
        rp = self.pan_resolution_arcsec / ARCSEC_PER_RAD
        rt = self.tilt_resolution_arcsec / ARCSEC_PER_RAD
        return PanTiltLimits(
            (self.pan_limits[0] * rp, self.pan_limits[1] * rp),
            (self.tilt_limits[0] * rt, self.tilt_limits[1] * rt),
            self.pan_max_speed * rp,
            self.tilt_max_speed * rt,
        )

    def to_positions(self, pan: float, tilt: float) -> tuple[int, int]:
        """Radians (or rad/s) -> the unit's positions (or positions/s), rounded."""
        return (
            round(pan * ARCSEC_PER_RAD / self.pan_resolution_arcsec),
            round(tilt * ARCSEC_PER_RAD / self.tilt_resolution_arcsec),
        )

    def to_radians(self, pan_pos: float, tilt_pos: float) -> tuple[float, float]:
        """The unit's positions -> radians."""
        return (
            pan_pos * self.pan_resolution_arcsec / ARCSEC_PER_RAD,
            tilt_pos * self.tilt_resolution_arcsec / ARCSEC_PER_RAD,
        )


class PanTiltUnit:
    """A pan-tilt head moved in radians; see the module docstring for safety."""

    def __init__(
        self,
        connection: PtuConnection,
        geometry: PanTiltGeometry | None = None,
        limits: PanTiltLimits | None = None,
        speed: float | None = None,
    ) -> None:
        self.connection = connection
        self.geometry = geometry or head_geometry()
        self._stop = StopLatch()
        self._moving = threading.Event()
        try:
            self.info = self._initialise()
            self.limits = (limits or PanTiltLimits()).intersect(self.info.limits())
            # Default speed: the configured cap (never above what the unit allows).
            cap = min(self.limits.max_pan_speed, self.limits.max_tilt_speed)
            self.set_speed(cap if speed is None else speed)
        except BaseException:
            connection.close()
            raise

    # ------------------------------------------------------------------ set-up

    def _initialise(self) -> UnitInfo:
        c = self.connection
        for command in ("ED", "FT", "I", "LE"):
            c.transact(command)

        def q(cmd: str) -> float:
            return c.query_number(cmd)

        return UnitInfo(
            q("PR"),
            q("TR"),
            (int(q("PN")), int(q("PX"))),
            (int(q("TN")), int(q("TX"))),
            int(q("PU")),
            int(q("TU")),
        )

    @property
    def command_log(self) -> list[CommandRecord]:
        return self.connection.log

    def set_speed(self, speed: float, tilt_speed: float | None = None) -> None:
        """Axis speeds in rad/s (tilt = pan unless given), checked against the caps."""
        tilt_speed = speed if tilt_speed is None else tilt_speed
        for name, value, cap in (
            ("pan", speed, self.limits.max_pan_speed),
            ("tilt", tilt_speed, self.limits.max_tilt_speed),
        ):
            if not 0.0 < value <= cap * (1 + 1e-9):
                raise MotionError(
                    f"{name} speed {np.degrees(value):.3f} deg/s outside (0, "
                    f"{np.degrees(cap):.3f}] deg/s"
                )
        pan_pos, tilt_pos = self.info.to_positions(speed, tilt_speed)
        pan_pos, tilt_pos = max(pan_pos, 1), max(tilt_pos, 1)
        self.connection.transact(f"PS{pan_pos}")
        self.connection.transact(f"TS{tilt_pos}")
        self._speed_positions = (pan_pos, tilt_pos)

    # ------------------------------------------------------------------ state

    def positions(self) -> tuple[float, float]:
        """The current pan and tilt (rad), as the unit reports them."""
        return self.info.to_radians(*self._raw_positions())

    def _raw_positions(self) -> tuple[int, int]:
        c = self.connection
        return int(c.query_number("PP")), int(c.query_number("TP"))

    def tcp_pose(self) -> list[float]:
        """``T_base_tcp`` of the mounting plate at the current position (UR pose)."""
        return matrix_to_pose(forward(self.geometry, *self.positions()))

    # ------------------------------------------------------------------ checks

    def violation(self, pan: float, tilt: float) -> str | None:
        """Why ``(pan, tilt)`` may not be commanded, or None (no I/O)."""
        why = self.limits.violation(pan, tilt)
        if why is not None:
            return why
        p, t = self.info.to_positions(pan, tilt)
        (pn, px), (tn, tx) = self.info.pan_limits, self.info.tilt_limits
        if not (pn <= p <= px and tn <= t <= tx):
            return f"positions ({p}, {t}) outside the unit's [{pn}, {px}] x [{tn}, {tx}]"
        return None

    def validate(self, angles: list[tuple[float, float]]) -> list[str]:
        """Dry run of a whole plan: one reason per position that may not be sent."""
        reasons = []
        for i, (pan, tilt) in enumerate(angles):
            why = self.violation(pan, tilt)
            if why is not None:
                reasons.append(f"position {i}: {why}")
        return reasons

    # ------------------------------------------------------------------ motion

    def move_to(
        self, pan: float, tilt: float, cancel: threading.Event | None = None
    ) -> tuple[float, float]:
        """Move to ``(pan, tilt)`` rad and wait; return the angles reached.

        Refused before anything is sent when out of limits. Halts the unit and
        raises :class:`PtuError` on cancel, :meth:`stop`, a limit hit, a
        timeout or any other failure during the move.
        """
        self._check_stop()
        why = self.violation(pan, tilt)
        if why is not None:
            raise MotionError(f"pan-tilt move refused: {why}")
        target = self.info.to_positions(pan, tilt)
        self._moving.set()
        try:
            start = self._raw_positions()
            c = self.connection
            self._check_stop()  # a stop during the checks: nothing is sent
            c.transact(f"PP{target[0]}")
            self._check_stop()
            c.transact(f"TP{target[1]}")
            duration = max(
                abs(target[0] - start[0]) / self._speed_positions[0],
                abs(target[1] - start[1]) / self._speed_positions[1],
            )
            self._wait_until_reached(
                target, MOVE_TIMEOUT_FACTOR * duration + MOVE_TIMEOUT_MARGIN_S, cancel
            )
            c.transact("A", timeout=MOVE_TIMEOUT_MARGIN_S)
            return self.positions()
        except BaseException:
            self.halt()
            raise
        finally:
            self._moving.clear()

    def _wait_until_reached(
        self, target: tuple[int, int], allowed: float, cancel: threading.Event | None
    ) -> None:
        """Poll the positions until ``target``; :class:`PtuError` on cancel, :meth:`stop`,
        a limit hit or after ``allowed`` seconds."""
        c = self.connection
        deadline = time.monotonic() + allowed
        while True:
            if cancel is not None and cancel.is_set():
                raise PtuError("pan-tilt move cancelled")
            self._check_stop()
            if c.limit_events:
                axis = c.limit_events[-1]
                raise PtuError(
                    f"{axis} axis hit its limit: the unit lost its position and needs a "
                    "reset (R) before further use"
                )
            if self._raw_positions() == target:
                return
            if time.monotonic() > deadline:
                raise PtuError(
                    f"pan-tilt unit did not reach positions {target} within {allowed:.1f} s"
                )
            time.sleep(POLL_INTERVAL_S)

    def halt(self) -> bool:
        """Send ``H`` (stop both axes) if the port still works; never raises."""
        try:
            self.connection.transact("H")
            return True
        except PtuError:
            return False

    def _check_stop(self) -> None:
        """Answer a latched stop (:class:`~drivers.interfaces.StopLatch`) with a
        :class:`PtuError`; the move halts the unit on the way out."""
        if self._stop.pending():
            raise PtuError(str(self._stop.answer("pan-tilt move")))

    def stop(self) -> None:
        """Stop any motion now (from any thread): the request is latched first; the move
        in progress (during its checks too) or else the next one halts and fails."""
        self._stop.request()
        if not self._moving.is_set():
            self.halt()

    def __enter__(self) -> PanTiltUnit:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._moving.is_set():
            self.stop()
        self.connection.close()


class PanTiltArm:
    """A :class:`PanTiltUnit` as an :class:`~drivers.interfaces.Arm`.

    The "TCP" is the mounting plate; only poses the head's kinematics reach
    (within :data:`planner.pan_tilt.IK_ROTATION_TOL_RAD` and
    ``IK_POSITION_TOL_M``) are accepted. ``speed`` and ``acceleration`` of
    :meth:`move_linear` are checked against the :class:`MotionLimits` caps
    like an arm's; the head itself moves at its configured angular speed.
    """

    def __init__(self, unit: PanTiltUnit, limits: MotionLimits | None = None) -> None:
        self.unit = unit
        self.limits = limits or MotionLimits()

    def actual_tcp_pose(self) -> list[float]:
        return self.unit.tcp_pose()

    def _solve(self, pose: list[float]) -> tuple[float, float]:
        sol = inverse(self.unit.geometry, pose_to_matrix(pose))
        if not sol.reachable:
            raise MotionError(
                f"pose {np.round(pose, 4).tolist()} is not reachable by the pan-tilt head "
                f"(closest: {np.degrees(sol.rotation_error_rad):.3f} deg, "
                f"{sol.position_error_m * 1000:.2f} mm away)"
            )
        why = self.unit.violation(sol.pan, sol.tilt)
        if why is not None:
            raise MotionError(f"pose needs {why}")
        return sol.pan, sol.tilt

    def is_reachable(self, pose: list[float]) -> bool:
        try:
            self._solve(pose)
        except MotionError:
            return False
        return self.limits.contains(pose)

    def move_linear(self, pose: list[float], speed: float, acceleration: float) -> None:
        problem = self.limits.motion_problem(speed, acceleration)
        if problem is not None:
            raise MotionError(problem)
        if not self.limits.contains(pose):
            raise MotionError(f"pose {np.round(pose, 4).tolist()} outside the workspace box")
        self.unit.move_to(*self._solve(pose))

    def stop(self) -> None:
        self.unit.stop()

    def close(self) -> None:
        self.unit.close()


def _geometry_from_options(options: UrlOptions) -> PanTiltGeometry:
    kwargs: dict[str, Any] = {}
    for key in ("tilt_height", "axis_offset"):
        if key in options:
            kwargs[key] = options.pop_float(key)
    if "camera_offset" in options:
        kwargs["camera_offset"] = options.pop_floats("camera_offset", 3)
    return head_geometry(**kwargs)


def _limits_from_options(options: UrlOptions) -> PanTiltLimits:
    default = PanTiltLimits()
    pan = options.pop_floats("pan_range", 2) if "pan_range" in options else None
    tilt = options.pop_floats("tilt_range", 2) if "tilt_range" in options else None
    speed = np.deg2rad(options.pop_float("max_speed")) if "max_speed" in options else None
    return PanTiltLimits(
        default.pan if pan is None else (np.deg2rad(pan[0]), np.deg2rad(pan[1])),
        default.tilt if tilt is None else (np.deg2rad(tilt[0]), np.deg2rad(tilt[1])),
        default.max_pan_speed if speed is None else speed,
        default.max_tilt_speed if speed is None else speed,
    )


def open_ptu(
    url: str,
    geometry: PanTiltGeometry | None = None,
    limits: PanTiltLimits | None = None,
    log_path: Path | None = None,
) -> PanTiltUnit:
    """Open ``ptu:///dev/ttyUSB0?baud=9600[&timeout=..][&speed=deg/s][&geometry...]``;
    ``limits`` (or the URL's ``max_speed`` in deg/s, ``pan_range`` and ``tilt_range``
    as ``lo,hi`` in degrees) tighten the unit's own limits."""
    settings, options = parse_ptu_url(url)
    speed = np.deg2rad(options.pop_float("speed")) if "speed" in options else None
    url_geometry = _geometry_from_options(options)
    url_limits = _limits_from_options(options)
    options.finish()
    connection = PtuConnection.open(settings, log_path)
    return PanTiltUnit(connection, geometry or url_geometry, limits or url_limits, speed)


def open_ptu_arm(url: str, limits: MotionLimits | None = None) -> PanTiltArm:
    """The registry's entry: a pan-tilt unit as an arm."""
    return PanTiltArm(open_ptu(url), limits)
