"""Running the emulator in its own process, and talking to its control port.

``ur_rtde``'s constructors hold the GIL while they wait for the controller, so
an emulator in a thread of the same process would deadlock them: tests (and
anyone else) start it with :class:`EmulatorProcess`, which spawns
``python -m sim_backend.ur_emulator``, waits until its control port answers,
and stops it (politely, then by signal) with timeouts so nothing hangs.
"""

from __future__ import annotations

import json
import os
import random
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from sim_backend.ur_emulator.protocol import CONTROL_PORT, DASHBOARD_PORT, RTDE_PORT, SCRIPT_PORTS

START_TIMEOUT_S = 15.0
"""Longest wait for a new emulator process to answer (imports included, on a busy machine)."""

EXIT_PORT_IN_USE = 3
"""Exit status of the emulator process when one of its ports is taken."""


class EmulatorError(RuntimeError):
    """The emulator process could not be started or did not answer."""


def ports_free(host: str) -> bool:
    """Whether every port the emulator needs can be bound on ``host``."""
    for port in (RTDE_PORT, DASHBOARD_PORT, CONTROL_PORT, *SCRIPT_PORTS):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((host, port))
            except OSError:
                return False
    return True


def pick_loopback_host(rng: random.Random | None = None) -> str:
    """A loopback address (127.0.X.Y, away from 127.0.0.x) whose emulator ports are free."""
    rng = rng or random.Random()
    for _ in range(50):
        host = f"127.0.{rng.randint(2, 254)}.{rng.randint(2, 254)}"
        if ports_free(host):
            return host
    raise EmulatorError("no free loopback address found for an emulator")


def control_request(host: str, request: dict[str, Any], timeout: float = 5.0) -> dict[str, Any]:
    """One JSON request to an emulator's control port; raises EmulatorError on failure."""
    try:
        with socket.create_connection((host, CONTROL_PORT), timeout=timeout) as s:
            s.sendall((json.dumps(request) + "\n").encode())
            buffer = b""
            while not buffer.endswith(b"\n"):
                chunk = s.recv(65536)
                if not chunk:
                    break
                buffer += chunk
    except OSError as exc:
        raise EmulatorError(f"emulator control port {host}:{CONTROL_PORT}: {exc}") from None
    if not buffer:
        raise EmulatorError(f"emulator at {host} closed the control connection")
    reply = json.loads(buffer)
    if not reply.get("ok", False):
        raise EmulatorError(f"emulator at {host}: {reply.get('error')}")
    return reply


class EmulatorProcess:
    """A UR controller emulator in a child process (a context manager).

    ``host=None`` picks a free loopback address, so several can run at once.
    ``unlock_hold_s`` is how long a protective stop must last before the
    dashboard unlocks it (5 s on a real robot).
    """

    def __init__(
        self,
        host: str | None = None,
        model: str = "ur5e",
        *,
        unlock_hold_s: float = 5.0,
        start_timeout: float = START_TIMEOUT_S,
    ) -> None:
        self.host = host
        self.model = model
        self.unlock_hold_s = unlock_hold_s
        self.start_timeout = start_timeout
        self.proc: subprocess.Popen[bytes] | None = None
        self._log_file: Any = None

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> EmulatorProcess:
        fixed = self.host is not None
        for _ in range(1 if fixed else 5):
            host = self.host if fixed else pick_loopback_host()
            if self._spawn(host):
                self.host = host
                return self
        raise EmulatorError(f"could not start a UR emulator: {self.log_tail()}")

    def _spawn(self, host: str) -> bool:
        if self._log_file is not None:
            self._log_file.close()
        self._log_file = tempfile.NamedTemporaryFile(  # noqa: SIM115 (lives with the process)
            prefix="ur-emulator-", suffix=".log"
        )
        cmd = [
            sys.executable,
            "-m",
            "sim_backend.ur_emulator",
            "--host",
            host,
            "--model",
            self.model,
            "--unlock-hold",
            str(self.unlock_hold_s),
            "--parent-pid",
            str(os.getpid()),
        ]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            cmd, stdout=self._log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env
        )
        deadline = time.monotonic() + self.start_timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                if self.proc.returncode == EXIT_PORT_IN_USE:
                    return False
                raise EmulatorError(
                    f"UR emulator exited with status {self.proc.returncode}: {self.log_tail()}"
                )
            try:
                control_request(host, {"op": "ping"}, timeout=0.5)
                return True
            except EmulatorError:
                time.sleep(0.05)
        self._kill()
        raise EmulatorError(f"UR emulator on {host} did not answer within {self.start_timeout} s")

    def log_tail(self, n: int = 2000) -> str:
        if self._log_file is None:
            return ""
        try:
            return Path(self._log_file.name).read_text(errors="replace")[-n:]
        except OSError:
            return ""

    # ------------------------------------------------------------ control port

    def request(self, op: str, **args: Any) -> dict[str, Any]:
        if self.host is None:
            raise EmulatorError("the emulator is not started")
        return control_request(self.host, {"op": op, **args})

    def state(self) -> dict[str, Any]:
        return self.request("state")

    def commands(self, since: int = 0) -> list[dict[str, Any]]:
        return self.request("commands", since=since)["commands"]

    def inject(
        self,
        kind: str,
        *,
        delay: float = 0.0,
        on_motion: int = 0,
        duration: float | None = None,
    ) -> None:
        """Schedule a fault: ``protective_stop``, ``emergency_stop``, ``drop_connection``,
        ``freeze_stream``, ``delay`` s from now or after the ``on_motion``-th motion from
        now starts (see :meth:`sim_backend.ur_emulator.servers.Emulator.inject`)."""
        self.request("fault", kind=kind, delay=delay, on_motion=on_motion, duration=duration)

    def clear(self) -> None:
        self.request("clear")

    def reset(self) -> None:
        """Faults cleared, the controller as after boot (the command log stays)."""
        self.request("reset")

    def wait_until_still(self, timeout: float = 5.0) -> dict[str, Any]:
        """The emulator's state once the arm is at rest (EmulatorError after ``timeout``)."""
        deadline = time.monotonic() + timeout
        while True:
            state = self.state()
            if not state["moving"]:
                return state
            if time.monotonic() > deadline:
                raise EmulatorError(f"the emulated arm still moves after {timeout} s")
            time.sleep(0.02)

    # ------------------------------------------------------------ stopping

    def stop(self, timeout: float = 3.0) -> None:
        proc = self.proc
        if proc is None:
            return
        if proc.poll() is None:
            try:
                self.request("shutdown")
                proc.wait(timeout)
            except (EmulatorError, subprocess.TimeoutExpired):
                pass
        self._kill()

    def _kill(self) -> None:
        proc = self.proc
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(2.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(2.0)
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        self.proc = None
