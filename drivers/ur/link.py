"""The RTDE link to a UR e-series controller: the three ``ur_rtde`` clients, each
blocking call behind a timeout.

A timeout around every blocking call (the rule of :mod:`drivers.ur`):
``ur_rtde`` calls that wait on the controller run one at a time in a worker
thread with a timeout (:class:`Worker`; the library itself would wait up to
300 s on a dead link). Its constructors hold the GIL while they wait, so
before calling them :func:`probe_controller` asks the RTDE port itself, with
a socket timeout. :class:`RTDELink` owns the clients (``DashboardClient``,
``RTDEReceiveInterface``, ``RTDEControlInterface``), logs every command it
sends (:class:`~drivers.ur.command_log.CommandLog`), and says what prevents
motion right now (:meth:`RTDELink.problem`: a closed or frozen stream, a
safety stop, a robot not running, a stopped program); deciding what to do
about it (refuse, latch) is the arm's job.
"""

from __future__ import annotations

import concurrent.futures
import logging
import queue
import socket
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

from drivers.interfaces import MotionError
from drivers.ur.codes import (
    ROBOT_MODE_RUNNING,
    RUNTIME_PLAYING,
    ArmBusyError,
    robot_mode_name,
    safety_fault,
    safety_mode_name,
)
from drivers.ur.command_log import CommandLog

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

STALE_BEFORE_CLOSE_S = 0.1
"""A stream that closed after we last saw it connected but already this long without a
new timestamp had frozen first (the controller hung, then ``ur_rtde`` gave up on it):
the fault is the freeze, not a lost connection. A healthy stream sends a timestamp
every 8 ms, so a dropped connection seen right after a look that found none new is
under this (12 periods); a freeze is seen as one whenever a look fell in the 2.5 s
between the freeze and ``ur_rtde``'s close (the flaky
test_ur_routine.py[freeze_stream]: under load the freeze's 1 s detector missed that
window and the close was reported)."""

STOP_TIMEOUT_S = 3.0
"""How long :meth:`RTDELink.dashboard_stop` keeps trying the dashboard when RTDE cannot
be used."""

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


class CallTimeoutError(Exception):
    """A ``ur_rtde`` call did not return in time (or an earlier one never did)."""


class Worker:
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
            raise CallTimeoutError(
                f"{what} not sent: an earlier command ({self.stuck}) never returned"
            )
        future: concurrent.futures.Future[Any] = concurrent.futures.Future()
        self._queue.put((future, fn, args))
        try:
            return future.result(timeout)
        except concurrent.futures.TimeoutError:
            self.stuck = what
            raise CallTimeoutError(
                f"the controller did not answer {what} within {timeout:g} s"
            ) from None

    def close(self) -> None:
        self._queue.put(None)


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


class RTDELink:
    """The dashboard, RTDE receive and RTDE control clients of the controller at ``host``."""

    def __init__(
        self,
        host: str,
        log: CommandLog,
        *,
        frequency: float = RTDE_FREQUENCY_HZ,
        connect_timeout: float = CONNECT_TIMEOUT_S,
        command_timeout: float = COMMAND_TIMEOUT_S,
        stream_timeout: float = STREAM_TIMEOUT_S,
    ) -> None:
        self.host = host
        self.log = log
        self.frequency = frequency
        self.connect_timeout = connect_timeout
        self.command_timeout = command_timeout
        self.stream_timeout = stream_timeout
        self.receive: Any = None
        self.control: Any = None
        self.dashboard: Any = None
        self._last_ts = -1.0
        self._last_ts_wall = time.monotonic()
        self._last_connected_wall = self._last_ts_wall  # the last look that saw it connected
        self._worker = Worker(f"ur_rtde {host}")

    # ------------------------------------------------------------ connecting

    def connect_dashboard(self) -> tuple[int, int, int, int]:
        """Probe the RTDE port (the controller version), then connect the dashboard."""
        import dashboard_client

        version = probe_controller(self.host, self.connect_timeout)
        dash = dashboard_client.DashboardClient(self.host)
        try:
            dash.connect(int(self.connect_timeout * 1000))
        except RuntimeError as exc:
            raise MotionError(f"no dashboard server at {self.host}: {exc}") from None
        self.dashboard = dash
        return version

    def connect_rtde(self) -> None:
        """Connect the receive client, then (the controller still answering) the control one,
        which uploads the control script."""
        import rtde_control
        import rtde_receive

        try:
            self.receive = rtde_receive.RTDEReceiveInterface(
                self.host, self.frequency, RECEIVE_VARIABLES
            )
        except RuntimeError as exc:
            raise MotionError(f"RTDE receive connection to {self.host} failed: {exc}") from None
        probe_controller(self.host, self.connect_timeout)  # still answering?
        try:
            self.control = rtde_control.RTDEControlInterface(self.host, self.frequency)
        except RuntimeError as exc:
            text = str(exc)
            if "already in use" in text:
                raise ArmBusyError(
                    f"another program already controls the robot at {self.host} (its RTDE "
                    f"input registers are in use): {text}"
                ) from None
            raise MotionError(f"RTDE control connection to {self.host} failed: {text}") from None
        self._last_ts, self._last_ts_wall = self.receive.getTimestamp(), time.monotonic()
        self._last_connected_wall = self._last_ts_wall
        self.log.record("control_script_uploaded")

    # ------------------------------------------------------------ commands

    def send(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        """Send one command to the controller (logged, with a timeout)."""
        entry = self.log.record(what, args=[list(a) if isinstance(a, list) else a for a in args])
        try:
            result = self._worker.call(what, fn, *args, timeout=self.command_timeout)
        except CallTimeoutError as exc:
            self.log.outcome(entry, str(exc))
            raise MotionError(str(exc)) from None
        except RuntimeError as exc:
            self.log.outcome(entry, f"error: {exc}")
            raise MotionError(f"{what} failed: {exc}") from None
        self.log.outcome(entry, result if isinstance(result, bool | int | float | list) else "ok")
        return result

    def dashboard_query(self, request: str) -> str:
        """``robotmode`` or ``safetystatus`` from the dashboard, e.g. "Robotmode: RUNNING"."""
        return self.send(f"dashboard {request}", getattr(self.dashboard, request)).strip()

    @property
    def stuck(self) -> str | None:
        """The command that never returned (no command can be sent any more), or None."""
        return self._worker.stuck

    # ------------------------------------------------------------ health

    def stream_problem(self) -> str | None:
        """Why the RTDE data stream cannot be trusted (closed, frozen), or None. A stream
        that stopped before it closed is reported frozen (:data:`STALE_BEFORE_CLOSE_S`)."""
        r, now = self.receive, time.monotonic()
        if r is None or not r.isConnected():
            stale = self._last_connected_wall - self._last_ts_wall
            if r is not None and stale > STALE_BEFORE_CLOSE_S:
                return (
                    f"the RTDE data stream from {self.host} is frozen: no new robot state "
                    f"for {now - self._last_ts_wall:.1f} s (it stopped {stale:.1f} s before "
                    "the stream closed)"
                )
            return f"lost connection to the robot at {self.host} (the RTDE stream closed)"
        ts = r.getTimestamp()
        self._last_connected_wall = now
        if ts != self._last_ts:
            self._last_ts, self._last_ts_wall = ts, now
        elif now - self._last_ts_wall > self.stream_timeout:
            return (
                f"the RTDE data stream from {self.host} is frozen: no new robot state "
                f"for {now - self._last_ts_wall:.1f} s"
            )
        return None

    def problem(self) -> str | None:
        """What prevents motion right now (connection, safety, program), or None."""
        problem = self.stream_problem()
        if problem is not None:
            return problem
        r = self.receive
        # each getter reads the newest packet, which may change between the calls: the
        # effects (robot mode, program state) are read before their cause (the safety
        # bits), so a stopped program seen is never blamed on itself when a protective
        # stop stopped it (the cause is in the same packet or an earlier one)
        mode_code = int(r.getRobotMode())
        runtime = int(r.getRuntimeState())
        fault = safety_fault(int(r.getSafetyStatusBits()))
        if fault is not None:
            mode = safety_mode_name(r.getSafetyMode())
            return f"{fault} on the robot at {self.host} (safety mode {mode})"
        if mode_code != ROBOT_MODE_RUNNING:
            name = robot_mode_name(mode_code)
            return f"the robot at {self.host} is not running (robot mode {name})"
        if runtime != RUNTIME_PLAYING:
            return f"the control program on the robot at {self.host} stopped"
        if not self.control.isConnected():
            return f"lost connection to the robot at {self.host} (the RTDE control link closed)"
        return None

    def rtde_usable(self) -> bool:
        """A fresh stream, the control client connected and no command stuck in it."""
        return self.stream_problem() is None and self.control.isConnected() and self.stuck is None

    # ------------------------------------------------------------ stopping, closing

    def dashboard_stop(self) -> None:
        """The dashboard's ``stop`` on a fresh connection, retried for :data:`STOP_TIMEOUT_S`
        (never raises; a failure is logged)."""
        import dashboard_client

        entry = self.log.record("dashboard stop")
        t_end = time.monotonic() + STOP_TIMEOUT_S
        last_error = ""
        while True:
            dash = dashboard_client.DashboardClient(self.host)
            try:
                dash.connect(500)
                dash.stop()
                self.log.outcome(entry, "Stopped")
                return
            except RuntimeError as exc:
                last_error = str(exc)
            finally:
                dash.disconnect()
            if time.monotonic() > t_end:
                self.log.outcome(entry, f"failed: {last_error}")
                logger.error(
                    "could not stop the robot at %s: %s; it may finish its current move",
                    self.host,
                    last_error,
                )
                return
            time.sleep(0.1)

    def release(self) -> None:
        """Disconnect every client (in parallel, each with a timeout) and end the worker."""
        clients = [x for x in (self.control, self.receive, self.dashboard) if x is not None]
        if self.stuck is not None and self.control is not None:
            # a command is still inside the control client: leave it alone rather than
            # tear it down under that thread
            clients.remove(self.control)
        threads = [
            threading.Thread(target=_quiet_disconnect, args=(x,), daemon=True) for x in clients
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join(self.command_timeout)
        self._worker.close()


def _quiet_disconnect(client: Any) -> None:
    try:
        client.disconnect()
    except RuntimeError as exc:
        logger.warning("disconnect failed: %s", exc)
