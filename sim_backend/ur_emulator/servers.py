"""The emulator's network side: the ports of a UR controller on one loopback address,
and the faults a test can inject.

- RTDE on 30004 (:class:`RTDEConnection`): protocol version 2, controller
  version, output recipes streamed at their requested frequency, input
  recipes (ids 1, 2, 3... per connection in set-up order; a field held by
  another connection's recipe answers ``IN_USE``), start/pause, data packages
  decoded by recipe into the controller's input registers.
- the dashboard server on 29999 (:func:`dashboard_reply`), one line per
  request and per reply, in the real server's wording.
- the script ports 30001-30003: a complete program (``def name():`` up to a
  top-level ``end``) replaces the running one.
- the emulator's own control port (:data:`CONTROL_PORT`): JSON lines
  ``{"op": ...}`` for state, command log and fault injection (see
  :meth:`Emulator.control`). A real controller has no such port.

Faults: ``protective_stop`` and ``emergency_stop`` (the safety system stops
the arm and the program), ``drop_connection`` (every socket is closed and new
connections are refused, for ``duration`` seconds or until ``clear``: a
network or controller outage), ``freeze_stream`` (the RTDE server hangs: the
RTDE connections open at that moment neither send data packages nor read
what the client sends, and new RTDE connections are refused, for
``duration`` seconds or until ``clear``; the dashboard and script ports keep
working and a motion in progress goes on). Each can fire now, after a delay,
or a delay after the N-th motion from now starts (``on_motion=N``), so a test
can hit a given motion in progress.

Refusing connections during an outage or a freeze matters for the client:
``ur_rtde``'s control interface reconnects by itself when its stream stops,
and a reconnection that succeeds leaves two threads reading one socket (it
crashes); a refused one ends its receive thread cleanly.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import socket
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

from sim_backend.ur_emulator.controller import Controller, Motion
from sim_backend.ur_emulator.protocol import (
    CONTROL_PORT,
    DASHBOARD_PORT,
    MAX_FREQUENCY_HZ,
    PROTOCOL_VERSION,
    RTDE_PORT,
    SCRIPT_PORTS,
    Msg,
    Recipe,
    RobotMode,
    RuntimeState,
    encode,
    input_type,
    output_type,
    parse_names,
    read_message,
)
from sim_backend.ur_emulator.script import program_for_script

log = logging.getLogger("motioncal.ur_emulator")

FAULT_KINDS = ("protective_stop", "emergency_stop", "drop_connection", "freeze_stream")
DASHBOARD_WELCOME = "Connected: Universal Robots Dashboard Server"
ROBOT_MODEL_NAMES = {"ur3e": "UR3", "ur5e": "UR5", "ur10e": "UR10", "ur16e": "UR16"}


class Listener:
    """One listening port; reopened after an outage."""

    def __init__(self, host: str, port: int, handler: Callable[[socket.socket], None]) -> None:
        self.host, self.port, self.handler = host, port, handler
        self.sock: socket.socket | None = None

    def open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, self.port))
        except OSError:
            sock.close()
            raise
        sock.listen(8)
        self.sock = sock
        threading.Thread(target=self._accept, args=(sock,), daemon=True).start()

    def close(self) -> None:
        sock, self.sock = self.sock, None
        if sock is not None:
            _close(sock)

    def _accept(self, sock: socket.socket) -> None:
        while True:
            try:
                conn, _ = sock.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            threading.Thread(target=self.handler, args=(conn,), daemon=True).start()


def _close(sock: socket.socket) -> None:
    with contextlib.suppress(OSError):
        sock.shutdown(socket.SHUT_RDWR)
    sock.close()


def _lines(conn: socket.socket):
    """Lines received on ``conn`` (without the newline) until it closes."""
    buffer = b""
    while True:
        try:
            chunk = conn.recv(4096)
        except OSError:
            return
        if not chunk:
            return
        buffer += chunk
        while b"\n" in buffer:
            line, buffer = buffer.split(b"\n", 1)
            yield line.decode("utf-8", "replace").rstrip("\r")


class Emulator:
    """A UR controller emulator serving on ``host`` (a loopback address)."""

    def __init__(self, host: str = "127.0.0.2", model: str = "ur5e", **controller_options: Any):
        self.host = host
        self.controller = Controller(model, **controller_options)
        self._conn_ids = itertools.count(1)
        self._connections: dict[socket.socket, str] = {}
        self._conn_lock = threading.Lock()
        self._freeze_upto = 0  # RTDE connections with an id up to this one are frozen
        self._freeze_until: float | None = None
        self._outage_until: float | None = None
        self._outage = False
        self._pending: list[dict[str, Any]] = []
        self._shutdown = threading.Event()
        handlers: list[tuple[int, Callable[[socket.socket], None]]] = [
            (RTDE_PORT, self._serve_rtde),
            (DASHBOARD_PORT, self._serve_dashboard),
            *[(port, self._serve_script) for port in SCRIPT_PORTS],
        ]
        self._listeners = [Listener(host, port, h) for port, h in handlers]
        self._control = Listener(host, CONTROL_PORT, self._serve_control)
        self.controller.motion_listeners.append(self._on_motion)

    # ------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Bind every port (OSError if one is taken) and start the controller."""
        opened: list[Listener] = []
        try:
            for listener in [*self._listeners, self._control]:
                listener.open()
                opened.append(listener)
        except OSError:
            for listener in opened:
                listener.close()
            raise
        threading.Thread(target=self.controller.run, name="servo", daemon=True).start()
        threading.Thread(target=self._fault_clock, name="faults", daemon=True).start()
        log.info("UR emulator (%s) serving on %s", self.controller.model.name, self.host)

    def wait(self, timeout: float | None = None) -> bool:
        """Block until :meth:`shutdown`; True if it happened."""
        return self._shutdown.wait(timeout)

    def shutdown(self) -> None:
        self._shutdown.set()
        for listener in [*self._listeners, self._control]:
            listener.close()
        self._close_connections()
        self.controller.shutdown()

    def _track(self, conn: socket.socket, kind: str) -> bool:
        with self._conn_lock:
            if self._outage or self._shutdown.is_set():
                _close(conn)
                return False
            self._connections[conn] = kind
            return True

    def _untrack(self, conn: socket.socket) -> None:
        with self._conn_lock:
            self._connections.pop(conn, None)
        _close(conn)

    def _close_connections(self) -> None:
        with self._conn_lock:
            conns = list(self._connections)
            self._connections.clear()
        for conn in conns:
            _close(conn)

    # ------------------------------------------------------------ faults

    def inject(
        self,
        kind: str,
        *,
        delay: float = 0.0,
        on_motion: int = 0,
        duration: float | None = None,
    ) -> None:
        """Schedule fault ``kind`` (one of :data:`FAULT_KINDS`): ``delay`` seconds from
        now, or with ``on_motion=N`` ``delay`` seconds after the N-th motion from now
        starts (``True`` counts as 1)."""
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {kind!r}; known: {', '.join(FAULT_KINDS)}")
        entry: dict[str, Any] = {"kind": kind, "duration": duration, "delay": float(delay)}
        with self._conn_lock:
            if int(on_motion) > 0:
                entry["motions_to_go"] = int(on_motion)
            else:
                entry["at"] = time.monotonic() + float(delay)
            self._pending.append(entry)
        self.controller.log("fault_scheduled", **{k: v for k, v in entry.items() if k != "at"})

    def _on_motion(self, motion: Motion) -> None:
        with self._conn_lock:
            for entry in self._pending:
                if "motions_to_go" in entry:
                    entry["motions_to_go"] -= 1
                    if entry["motions_to_go"] == 0:
                        del entry["motions_to_go"]
                        entry["at"] = time.monotonic() + entry["delay"]

    def _fault_clock(self) -> None:
        while not self._shutdown.wait(0.002):
            now = time.monotonic()
            with self._conn_lock:
                due = [e for e in self._pending if "at" in e and e["at"] <= now]
                self._pending = [e for e in self._pending if e not in due]
                outage_over = self._outage_until is not None and now >= self._outage_until
                freeze_over = self._freeze_until is not None and now >= self._freeze_until
                if freeze_over:
                    self._freeze_upto, self._freeze_until = 0, None
            for entry in due:
                self._fire(entry["kind"], entry["duration"])
            if outage_over:
                self._end_outage()
            elif freeze_over:
                self._update_listeners()
                self.controller.log("freeze_over")

    def _fire(self, kind: str, duration: float | None) -> None:
        ctl = self.controller
        ctl.log("fault", kind=kind, duration=duration)
        if kind == "protective_stop":
            ctl.protective_stop("injected fault")
        elif kind == "emergency_stop":
            ctl.emergency_stop("injected fault")
        elif kind == "drop_connection":
            with self._conn_lock:
                self._outage = True
                self._outage_until = None if duration is None else time.monotonic() + duration
            self._update_listeners()
            self._close_connections()
        elif kind == "freeze_stream":
            with self._conn_lock:
                self._freeze_upto = next(self._conn_ids)
                self._freeze_until = (
                    float("inf") if duration is None else time.monotonic() + duration
                )
            self._update_listeners()

    def _end_outage(self) -> None:
        with self._conn_lock:
            self._outage, self._outage_until = False, None
        self._update_listeners()
        self.controller.log("outage_over")

    def _update_listeners(self) -> None:
        """Ports closed during an outage (all) or a freeze (RTDE), open otherwise."""
        with self._conn_lock:
            outage, frozen = self._outage, self._freeze_until is not None
        for listener in self._listeners:
            closed = outage or (frozen and listener.port == RTDE_PORT)
            if closed and listener.sock is not None:
                listener.close()
            elif not closed and listener.sock is None and not self._shutdown.is_set():
                try:
                    listener.open()
                except OSError as exc:
                    log.error("cannot reopen port %d: %s", listener.port, exc)

    def clear_faults(self) -> None:
        """End an outage or a freeze, forget scheduled faults (safety stops stay)."""
        with self._conn_lock:
            self._pending.clear()
            self._freeze_upto, self._freeze_until = 0, None
            self._outage, self._outage_until = False, None
        self._update_listeners()
        self.controller.log("faults_cleared")

    def is_frozen(self, conn_id: int) -> bool:
        return conn_id <= self._freeze_upto and self._freeze_until is not None

    # ------------------------------------------------------------ RTDE

    def _serve_rtde(self, conn: socket.socket) -> None:
        if not self._track(conn, "rtde"):
            return
        RTDEConnection(self, conn, next(self._conn_ids)).run()

    # ------------------------------------------------------------ dashboard

    def _serve_dashboard(self, conn: socket.socket) -> None:
        if not self._track(conn, "dashboard"):
            return
        try:
            conn.sendall((DASHBOARD_WELCOME + "\n").encode())
            for line in _lines(conn):
                reply = dashboard_reply(self.controller, line)
                conn.sendall((reply + "\n").encode())
                if reply == "Disconnected":
                    break
        except OSError:
            pass
        finally:
            self._untrack(conn)

    # ------------------------------------------------------------ script ports

    def _serve_script(self, conn: socket.socket) -> None:
        if not self._track(conn, "script"):
            return
        program: list[str] = []
        try:
            for line in _lines(conn):
                if not program:
                    if line.startswith("def "):
                        program.append(line)
                    elif line.strip():
                        self.controller.log("script_line_ignored", line=line[:80])
                    continue
                program.append(line)
                if line.rstrip() == "end":  # a top-level end closes the program
                    text = "\n".join(program) + "\n"
                    program = []
                    ctl = self.controller
                    ctl.log("script_received", size=len(text))
                    ctl.start_program(program_for_script(ctl, text))
        finally:
            self._untrack(conn)

    # ------------------------------------------------------------ control port

    def _serve_control(self, conn: socket.socket) -> None:
        try:
            for line in _lines(conn):
                if not line.strip():
                    continue
                try:
                    reply = self.control(json.loads(line))
                except Exception as exc:
                    reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
                conn.sendall((json.dumps(reply) + "\n").encode())
                if reply.get("shutdown"):
                    threading.Thread(target=self.shutdown, daemon=True).start()
                    return
        except OSError:
            pass
        finally:
            _close(conn)

    def control(self, request: dict[str, Any]) -> dict[str, Any]:
        """One request of the control port (also callable in-process).

        ops: ``ping``; ``state`` (joints, poses, modes, command counts);
        ``commands`` (every script command executed, optional ``since`` index);
        ``events``; ``fault`` (``kind``, ``delay``, ``on_motion`` (a count of motions),
        ``duration``);
        ``clear``; ``reset`` (faults cleared, controller as after boot);
        ``release_emergency_stop``; ``shutdown``.
        """
        op = request.get("op")
        ctl = self.controller
        if op == "ping":
            return {"ok": True, "host": self.host, "model": ctl.model.name}
        if op == "state":
            with self._conn_lock:
                outage, frozen = self._outage, self._freeze_until is not None
            return {"ok": True, **ctl.snapshot(), "outage": outage, "frozen": frozen}
        if op == "commands":
            with ctl.lock:
                return {"ok": True, "commands": ctl.commands[int(request.get("since", 0)) :]}
        if op == "events":
            with ctl.lock:
                return {"ok": True, "events": list(ctl.events)}
        if op == "fault":
            self.inject(
                str(request.get("kind")),
                delay=float(request.get("delay", 0.0)),
                on_motion=int(request.get("on_motion", 0)),
                duration=request.get("duration"),
            )
            return {"ok": True}
        if op == "clear":
            self.clear_faults()
            return {"ok": True}
        if op == "reset":
            self.clear_faults()
            ctl.reset()
            return {"ok": True}
        if op == "release_emergency_stop":
            ctl.release_emergency_stop()
            return {"ok": True}
        if op == "shutdown":
            return {"ok": True, "shutdown": True}
        raise ValueError(f"unknown op {op!r}")


class RTDEConnection:
    """One RTDE client: set-up requests, its input recipes, and its output stream."""

    def __init__(self, emulator: Emulator, sock: socket.socket, conn_id: int) -> None:
        self.emulator, self.sock, self.id = emulator, sock, conn_id
        self.ctl = emulator.controller
        self.send_lock = threading.Lock()
        self.output: Recipe | None = None
        self.inputs: dict[int, Recipe] = {}
        self.streaming = threading.Event()
        self.closed = threading.Event()

    def send(self, msg: int, payload: bytes = b"") -> None:
        with self.send_lock:
            self.sock.sendall(encode(msg, payload))

    def run(self) -> None:
        threading.Thread(target=self._stream, daemon=True).start()
        try:
            while True:
                msg, payload = read_message(self.sock)
                while self.emulator.is_frozen(self.id):  # a hung server reads nothing
                    time.sleep(0.01)
                self.handle(msg, payload)
        except (ConnectionError, OSError, struct.error):
            pass
        finally:
            self.closed.set()
            self.streaming.clear()
            self.ctl.release_inputs(self.id)
            self.emulator._untrack(self.sock)

    def handle(self, msg: int, payload: bytes) -> None:
        if msg == Msg.REQUEST_PROTOCOL_VERSION:
            (version,) = struct.unpack(">H", payload[:2])
            self.send(msg, bytes([1 if version == PROTOCOL_VERSION else 0]))
        elif msg == Msg.GET_URCONTROL_VERSION:
            self.send(msg, struct.pack(">IIII", *self.ctl.version))
        elif msg == Msg.SETUP_OUTPUTS:
            (frequency,) = struct.unpack(">d", payload[:8])
            names = parse_names(payload[8:])
            types = [output_type(n) or "NOT_FOUND" for n in names]
            ok = "NOT_FOUND" not in types and 0 < frequency <= MAX_FREQUENCY_HZ
            if ok:
                self.output = Recipe(1, names, types, frequency)
            self.send(msg, bytes([1 if ok else 0]) + ",".join(types).encode())
        elif msg == Msg.SETUP_INPUTS:
            names = parse_names(payload)
            types = [input_type(n) or "NOT_FOUND" for n in names]
            if "NOT_FOUND" not in types:
                taken = set(self.ctl.claim_inputs(self.id, names))
                types = ["IN_USE" if n in taken else t for n, t in zip(names, types, strict=True)]
            recipe_id = 0
            if "NOT_FOUND" not in types and "IN_USE" not in types:
                recipe_id = len(self.inputs) + 1
                self.inputs[recipe_id] = Recipe(recipe_id, names, types)
                self.ctl.log("rtde_input_recipe", connection=self.id, id=recipe_id, names=names)
            self.send(msg, bytes([recipe_id]) + ",".join(types).encode())
        elif msg == Msg.START:
            self.streaming.set()
            self.send(msg, b"\x01")
        elif msg == Msg.PAUSE:
            self.streaming.clear()
            self.send(msg, b"\x01")
        elif msg == Msg.DATA_PACKAGE:
            recipe = self.inputs.get(payload[0]) if payload else None
            if recipe is None or len(payload) - 1 != recipe.size:
                self.ctl.log(
                    "rtde_package_ignored",
                    recipe=payload[0] if payload else None,
                    size=len(payload) - 1,
                    expected=None if recipe is None else recipe.size,
                )
                return
            self.ctl.write_inputs(recipe.unpack(payload[1:]))
        else:
            self.ctl.log("rtde_message_ignored", type=msg)

    def _stream(self) -> None:
        next_time = time.monotonic()
        while not self.closed.is_set():
            if not self.streaming.wait(0.05):
                next_time = time.monotonic()
                continue
            recipe = self.output
            if recipe is None:
                time.sleep(0.01)
                continue
            if not self.emulator.is_frozen(self.id):
                try:
                    values = self.ctl.read_outputs(recipe.names)
                    self.send(Msg.DATA_PACKAGE, bytes([recipe.recipe_id]) + recipe.pack(values))
                except OSError:
                    return
            next_time += 1.0 / recipe.frequency
            delay = next_time - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_time = time.monotonic()


def dashboard_reply(ctl: Controller, line: str) -> str:
    """The dashboard server's reply to one request line."""
    request = line.strip()
    cmd = request.lower()
    major, minor, bugfix, build = ctl.version
    with ctl.lock:
        mode, safety, runtime = ctl.robot_mode, ctl.safety_mode, ctl.runtime_state
        program = ctl.program_name
    if cmd == "polyscopeversion":
        return f"URSoftware {major}.{minor}.{bugfix}.{build} (Jan 01 2024)"
    if cmd == "get serial number":
        return ctl.serial_number
    if cmd == "is in remote control":
        return "true"
    if cmd == "get robot model":
        return ROBOT_MODEL_NAMES.get(ctl.model.name, ctl.model.name.upper())
    if cmd == "robotmode":
        return f"Robotmode: {mode.name}"
    if cmd == "safetymode":
        return f"Safetymode: {safety.name}"
    if cmd == "safetystatus":
        return f"Safetystatus: {safety.name}"
    if cmd == "programstate":
        return f"{runtime.name} {program}"
    if cmd == "running":
        return f"Program running: {'true' if runtime == RuntimeState.PLAYING else 'false'}"
    if cmd == "stop":
        ctl.stop_program("dashboard stop")
        return "Stopped"
    if cmd == "unlock protective stop":
        return ctl.unlock_protective_stop()
    if cmd == "close safety popup":
        return "closing safety popup"
    if cmd == "close popup":
        return "closing popup"
    if cmd.startswith("popup"):
        return "showing popup"
    if cmd.startswith("addtolog"):
        return "Added log message"
    if cmd == "power on":
        ctl.set_power(True)
        return "Powering on"
    if cmd == "power off":
        ctl.set_power(False)
        return "Powering off"
    if cmd == "brake release":
        ctl.release_brakes()
        return "Brake releasing"
    if cmd == "restart safety":
        ctl.release_emergency_stop()
        return "Restarting safety"
    if cmd in ("play", "pause"):
        return f"Failed to execute: {cmd}"
    if cmd == "get loaded program":
        return "No program loaded"
    if cmd == "isprogramsaved":
        return f"false {program}"
    if cmd.startswith("setuserrole"):
        return f"Setting user role: {request[12:]}"
    if cmd == "quit":
        return "Disconnected"
    if cmd == "shutdown":
        return "Shutting down"
    if mode == RobotMode.NO_CONTROLLER:
        return "Failed to execute: no controller"
    return f"could not understand: '{request}'"
