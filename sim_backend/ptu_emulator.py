"""A FLIR / Directed Perception pan-tilt unit played on a pseudo-terminal.

The emulator opens a pty pair (``os.openpty``) and answers, on the master
side, the unit's ASCII protocol as the PTU-D46 user's manual (v2.14, section
4) describes it, so that a driver talks to it through real pyserial on the
slave device (``/dev/pts/N``) exactly as it would to ``/dev/ttyUSB0``:

- a command is letters and an optional signed integer, ended by a delimiter
  (space or CR); case does not matter;
- success: ``*`` then CR; a query: ``* <result>`` then CR (terse feedback,
  ``FT``) or ``* <sentence>`` (verbose, ``FV``, the power-on default); a
  failure: ``! <message>`` then CR; an axis hitting its hard limit sends
  ``!P`` or ``!T`` asynchronously;
- echo of every received character is on at power-on (``ED``/``EE``);
- ``PP``/``TP`` absolute position (query or set), ``PO``/``TO`` offset from the
  current position (a query returns the desired position), ``PR``/``TR``
  resolution in arc-seconds per position, ``PN``/``PX``/``TN``/``TX`` limit
  positions, ``PS``/``TS`` speed in positions/s within ``PL``..``PU`` (and
  ``TL``..``TU``), ``A`` await completion (the reply comes once both axes
  stopped), ``H``/``HP``/``HT`` halt, ``I``/``S`` immediate or slaved
  execution (slaved: moves start at the next ``A``), ``LE``/``LD``/``L``
  limit enforcement, ``V`` version.

Motion takes real time: each axis moves to its desired position at its speed
(constant speed; the unit's trapezoidal ramps are not modelled). Faults for
tests: :meth:`PtuEmulator.unplug` closes the pty mid-session (the driver's
next read or write fails as on a pulled USB-serial cable),
:meth:`PtuEmulator.fail_next` makes the next matching command fail with a
``!`` reply, :meth:`PtuEmulator.stall` stops answering, and
:meth:`PtuEmulator.hit_limit` reports an axis limit hit.

The emulator runs in a thread of the test's process (nothing in pyserial
holds the GIL while waiting) or in its own process; ``python -m
sim_backend.ptu_emulator`` prints the device path and serves until killed.
Positions are the unit's integer steps; nothing here knows radians.
"""

from __future__ import annotations

import contextlib
import os
import re
import select
import threading
import time
import tty
from dataclasses import dataclass, field

D46_RESOLUTION_ARCSEC = 185.1428
"""PTU-D46-17: arc-seconds per position on both axes (manual, section 4.3.3)."""

D46_PAN_LIMITS = (-3090, 3090)
D46_TILT_LIMITS = (-907, 604)
"""Limit positions found at reset (the manual's example, section 4.3.4)."""

_COMMAND = re.compile(r"^([A-Z]+)([-+]?\d+)?$")


@dataclass
class PtuSpec:
    """What a unit is built with (positions, positions/s)."""

    pan_resolution_arcsec: float = D46_RESOLUTION_ARCSEC
    tilt_resolution_arcsec: float = D46_RESOLUTION_ARCSEC
    pan_limits: tuple[int, int] = D46_PAN_LIMITS
    tilt_limits: tuple[int, int] = D46_TILT_LIMITS
    speed_bounds: tuple[int, int] = (0, 2900)
    default_speed: int = 1000
    line_end: str = "\r"
    version: str = "Pan-Tilt Controller v2.14.0 (motioncal emulator)"


@dataclass
class _Axis:
    name: str  # "Pan" or "Tilt"
    limits: tuple[int, int]
    resolution: float
    speed: int
    position: float = 0.0
    target: int = 0
    pending: int | None = None  # slaved mode: set, not yet started
    last: float = field(default_factory=time.monotonic)

    def update(self, now: float) -> None:
        step = self.speed * (now - self.last)
        delta = self.target - self.position
        self.position = (
            float(self.target)
            if abs(delta) <= step
            else self.position + step * (1 if delta > 0 else -1)
        )
        self.last = now

    @property
    def moving(self) -> bool:
        return self.position != self.target

    @property
    def reported(self) -> int:
        return round(self.position)


class PtuEmulator:
    """A pan-tilt unit on a pty; :attr:`device` is the path a driver opens."""

    def __init__(self, spec: PtuSpec | None = None) -> None:
        self.spec = spec or PtuSpec()
        s = self.spec
        self._pan = _Axis("Pan", s.pan_limits, s.pan_resolution_arcsec, s.default_speed)
        self._tilt = _Axis("Tilt", s.tilt_limits, s.tilt_resolution_arcsec, s.default_speed)
        self.echo = True
        self.terse = False
        self.limits_enabled = True
        self.slaved = False
        self.received: list[str] = []  # every command token, for tests to inspect
        self._failures: list[tuple[str, str]] = []
        self._stalled = False
        self._state_lock = threading.Lock()
        self._stop = threading.Event()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.device = os.ttyname(self._slave)
        self._thread = threading.Thread(target=self._serve, name="ptu-emulator", daemon=True)

    # ------------------------------------------------------------------ control

    def start(self) -> PtuEmulator:
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop serving and close the pty (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._master = self._slave = -1

    def __enter__(self) -> PtuEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def unplug(self) -> None:
        """Pull the cable: close both ends of the pty now, mid-session."""
        self.close()

    def fail_next(self, prefix: str, message: str = "Illegal Command") -> None:
        """The next command starting with ``prefix`` fails with ``! message``."""
        with self._state_lock:
            self._failures.append((prefix.upper(), message))

    def stall(self, stalled: bool = True) -> None:
        """Stop (or resume) answering: commands are read and ignored."""
        self._stalled = stalled

    def hit_limit(self, axis: str) -> None:
        """The axis ("pan" or "tilt") runs into its hard limit: it stops where it
        is and the unit reports ``!P`` or ``!T`` asynchronously."""
        ax = self._pan if axis.lower().startswith("p") else self._tilt
        with self._state_lock:
            ax.update(time.monotonic())
            ax.target = ax.reported
            ax.position = float(ax.target)
        self._write("!" + ax.name[0])

    def positions(self) -> tuple[int, int]:
        """The true (reported) positions now."""
        now = time.monotonic()
        with self._state_lock:
            self._pan.update(now)
            self._tilt.update(now)
            return self._pan.reported, self._tilt.reported

    # ------------------------------------------------------------------ wire

    def _write(self, text: str) -> None:
        if self._master < 0:
            return
        with contextlib.suppress(OSError):
            os.write(self._master, text.encode("ascii"))

    def _serve(self) -> None:
        token = bytearray()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.05)
                if not ready:
                    continue
                data = os.read(self._master, 1024)
            except (OSError, ValueError):  # closed under us (unplugged)
                return
            for byte in data:
                ch = bytes([byte])
                if self.echo and not self._stalled:
                    self._write(ch.decode("ascii", "replace"))
                if ch in b" \r\n\t":
                    if token:
                        text = token.decode("ascii", "replace").upper()
                        token.clear()
                        self.received.append(text)
                        if not self._stalled:
                            self._write(self._handle(text) + self.spec.line_end)
                else:
                    token += ch

    # ------------------------------------------------------------------ commands

    def _handle(self, text: str) -> str:
        with self._state_lock:
            for i, (prefix, message) in enumerate(self._failures):
                if text.startswith(prefix):
                    del self._failures[i]
                    return f"! {message}"
        match = _COMMAND.match(text)
        if match is None:
            return "! Illegal Command"
        name, arg_text = match.group(1), match.group(2)
        arg = int(arg_text) if arg_text is not None else None
        if name == "A":
            return self._await()
        now = time.monotonic()
        with self._state_lock:
            self._pan.update(now)
            self._tilt.update(now)
            return self._dispatch(name, arg)

    def _reply(self, terse: str, verbose: str) -> str:
        return f"* {terse}" if self.terse else f"* {verbose}"

    def _dispatch(self, name: str, arg: int | None) -> str:
        axes = {"P": self._pan, "T": self._tilt}
        if len(name) == 2 and name[0] in axes:
            ax = axes[name[0]]
            op = name[1]
            if op == "P":
                if arg is None:
                    return self._reply(
                        str(ax.reported), f"Current {ax.name} position is {ax.reported}"
                    )
                return self._set_target(ax, arg)
            if op == "O":
                if arg is None:
                    return self._reply(str(ax.target), f"Current {ax.name} position is {ax.target}")
                return self._set_target(ax, ax.reported + arg)
            if op == "R" and arg is None:
                r = f"{ax.resolution:.4f}"
                return self._reply(r, f"{r} seconds arc per {ax.name} position")
            if op in "NX" and arg is None:
                value = ax.limits[0] if op == "N" else ax.limits[1]
                word = "Minimum" if op == "N" else "Maximum"
                return self._reply(str(value), f"{word} {ax.name} position is {value}")
            if op == "S":
                if arg is None:
                    return self._reply(
                        str(ax.speed), f"Desired {ax.name} speed is {ax.speed} positions/sec"
                    )
                lo, hi = self.spec.speed_bounds
                if arg > hi:
                    return f"! Maximum allowable {ax.name} speed is {hi}"
                if arg < lo:
                    return f"! Minimum allowable {ax.name} speed is {lo}"
                ax.speed = arg
                return "*"
            if op in "UL" and arg is None:
                value = self.spec.speed_bounds[1 if op == "U" else 0]
                word = "Maximum" if op == "U" else "Minimum"
                return self._reply(str(value), f"{word} {ax.name} speed is {value} positions/sec")
        if arg is not None:
            return "! Illegal Command Argument"
        if name == "H":
            for ax in axes.values():
                ax.target, ax.pending = ax.reported, None
                ax.position = float(ax.target)
            return "*"
        if name in ("HP", "HT"):
            ax = axes[name[1]]
            ax.target, ax.pending = ax.reported, None
            ax.position = float(ax.target)
            return "*"
        simple = {
            "ED": ("echo", False),
            "EE": ("echo", True),
            "FT": ("terse", True),
            "FV": ("terse", False),
            "LE": ("limits_enabled", True),
            "LD": ("limits_enabled", False),
            "I": ("slaved", False),
            "S": ("slaved", True),
        }
        if name in simple:
            attr, value = simple[name]
            setattr(self, attr, value)
            return "*"
        if name == "E":
            return f"* Echoing {'ON' if self.echo else 'OFF'}"
        if name == "F":
            return f"* ASCII {'terse' if self.terse else 'verbose'} mode"
        if name == "L":
            return f"* Limit bounds are {'ENABLED' if self.limits_enabled else 'DISABLED'}"
        if name == "V":
            return f"* {self.spec.version}"
        return "! Illegal Command"

    def _set_target(self, ax: _Axis, target: int) -> str:
        lo, hi = ax.limits
        if self.limits_enabled and target > hi:
            return f"! Maximum allowable {ax.name} position is {hi}"
        if self.limits_enabled and target < lo:
            return f"! Minimum allowable {ax.name} position is {lo}"
        if self.slaved:
            ax.pending = target
        else:
            ax.target = target
        return "*"

    def _await(self) -> str:
        """``A``: start slaved moves, then answer once both axes have stopped."""
        with self._state_lock:
            now = time.monotonic()
            for ax in (self._pan, self._tilt):
                ax.update(now)
                if ax.pending is not None:
                    ax.target, ax.pending = ax.pending, None
        while not self._stop.is_set():
            with self._state_lock:
                now = time.monotonic()
                self._pan.update(now)
                self._tilt.update(now)
                moving = self._pan.moving or self._tilt.moving
            if not moving:
                return "*"
            time.sleep(0.005)
        return "*"


def main() -> None:
    """Serve one unit on a pty until interrupted; print the device path."""
    with PtuEmulator() as emulator:
        print(emulator.device, flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            while True:
                time.sleep(1.0)


if __name__ == "__main__":
    main()
