"""The wire formats a UR e-series controller speaks, as the emulator needs them.

RTDE (port 30004, protocol version 2): every message is a big-endian header
``uint16 size`` (header included) + ``uint8 type`` followed by a payload.
Types: ``V`` request protocol version, ``v`` controller version, ``O`` set up
an output recipe (``double frequency`` + comma-separated names), ``I`` set up
an input recipe (comma-separated names), ``S`` start, ``P`` pause, ``U`` a data
package (``uint8 recipe id`` + the fields packed in recipe order), ``M`` a
text message. Field types (``DOUBLE``, ``VECTOR6D``, ``UINT32``, ...) are those
of Universal Robots' RTDE guide; the tables below list the fields the
emulator serves and accepts, with the types ``ur_rtde``'s own ``RobotState``
table decodes them with (a mismatch there silently garbles every field after
it, so this table is the one place they are written down).

Also the numeric codes the dashboard and RTDE report: robot modes, safety
modes, safety-status and robot-status bits, runtime states.
"""

from __future__ import annotations

import re
import socket
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

RTDE_PORT = 30004
DASHBOARD_PORT = 29999
SCRIPT_PORTS = (30001, 30002, 30003)  # primary, secondary, real-time: all take URScript
CONTROL_PORT = 30099
"""The emulator's own side channel (fault injection, state); no real controller has it."""

PROTOCOL_VERSION = 2
HEADER = struct.Struct(">HB")
MAX_FREQUENCY_HZ = 500.0  # e-series RTDE output rate


class Msg(IntEnum):
    REQUEST_PROTOCOL_VERSION = 86  # V
    GET_URCONTROL_VERSION = 118  # v
    TEXT_MESSAGE = 77  # M
    DATA_PACKAGE = 85  # U
    SETUP_OUTPUTS = 79  # O
    SETUP_INPUTS = 73  # I
    START = 83  # S
    PAUSE = 80  # P


class RobotMode(IntEnum):
    NO_CONTROLLER = -1
    DISCONNECTED = 0
    CONFIRM_SAFETY = 1
    BOOTING = 2
    POWER_OFF = 3
    POWER_ON = 4
    IDLE = 5
    BACKDRIVE = 6
    RUNNING = 7


class SafetyMode(IntEnum):
    NORMAL = 1
    REDUCED = 2
    PROTECTIVE_STOP = 3
    RECOVERY = 4
    SAFEGUARD_STOP = 5
    SYSTEM_EMERGENCY_STOP = 6
    ROBOT_EMERGENCY_STOP = 7
    VIOLATION = 8
    FAULT = 9


class SafetyBit(IntEnum):
    """Bit numbers of ``safety_status_bits``."""

    NORMAL_MODE = 0
    REDUCED_MODE = 1
    PROTECTIVE_STOPPED = 2
    RECOVERY_MODE = 3
    SAFEGUARD_STOPPED = 4
    SYSTEM_EMERGENCY_STOPPED = 5
    ROBOT_EMERGENCY_STOPPED = 6
    EMERGENCY_STOPPED = 7
    VIOLATION = 8
    FAULT = 9
    STOPPED_DUE_TO_SAFETY = 10


class RobotStatusBit(IntEnum):
    POWER_ON = 0
    PROGRAM_RUNNING = 1
    TEACH_BUTTON_PRESSED = 2
    POWER_BUTTON_PRESSED = 3


class RuntimeState(IntEnum):
    STOPPING = 0
    STOPPED = 1
    PLAYING = 2
    PAUSING = 3
    PAUSED = 4
    RESUMING = 5


# struct codes of the RTDE types (all big-endian)
TYPE_CODES: dict[str, str] = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}
TYPE_WIDTH = {"VECTOR3D": 3, "VECTOR6D": 6, "VECTOR6INT32": 6, "VECTOR6UINT32": 6}

_V6 = "VECTOR6D"
OUTPUT_FIELDS: dict[str, str] = {
    "timestamp": "DOUBLE",
    "target_q": _V6,
    "target_qd": _V6,
    "target_qdd": _V6,
    "target_current": _V6,
    "target_moment": _V6,
    "actual_q": _V6,
    "actual_qd": _V6,
    "actual_qdd": _V6,
    "actual_current": _V6,
    "actual_current_as_torque": _V6,
    "actual_moment": _V6,
    "joint_control_output": _V6,
    "actual_TCP_pose": _V6,
    "actual_TCP_speed": _V6,
    "actual_TCP_force": _V6,
    "target_TCP_pose": _V6,
    "target_TCP_speed": _V6,
    "actual_digital_input_bits": "UINT64",
    "joint_temperatures": _V6,
    "actual_execution_time": "DOUBLE",
    "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D",
    "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE",
    "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE",
    "actual_joint_voltage": _V6,
    "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32",
    "elbow_position": "VECTOR3D",
    "elbow_velocity": "VECTOR3D",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "analog_io_types": "UINT32",
    "standard_analog_input0": "DOUBLE",
    "standard_analog_input1": "DOUBLE",
    "standard_analog_output0": "DOUBLE",
    "standard_analog_output1": "DOUBLE",
    "io_current": "DOUBLE",
    "tool_mode": "UINT32",
    "tool_analog_input_types": "UINT32",
    "tool_analog_input0": "DOUBLE",
    "tool_analog_input1": "DOUBLE",
    "tool_output_voltage": "INT32",
    "tool_output_current": "DOUBLE",
    "tool_temperature": "DOUBLE",
    "tcp_force_scalar": "DOUBLE",
    "ft_raw_wrench": _V6,
    "payload": "DOUBLE",
    "payload_cog": "VECTOR3D",
    "payload_inertia": _V6,
    "script_control_line": "UINT32",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
}
INPUT_FIELDS: dict[str, str] = {
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": _V6,
}
N_REGISTERS = 48
_REGISTER = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")
_REGISTER_TYPES = {"int": "INT32", "double": "DOUBLE", "bit": "BOOL"}


def register_of(name: str) -> tuple[str, str, int] | None:
    """``("input", "int", 3)`` for ``input_int_register_3``; None for other names."""
    m = _REGISTER.match(name)
    if not m:
        return None
    direction, kind, index = m.group(1), m.group(2), int(m.group(3))
    limit = 128 if kind == "bit" else N_REGISTERS
    low = 64 if kind == "bit" else 0
    return (direction, kind, index) if low <= index < limit else None


def output_type(name: str) -> str | None:
    """The RTDE type of an output field (registers of both directions can be read)."""
    reg = register_of(name)
    if reg is not None:
        return _REGISTER_TYPES[reg[1]]
    return OUTPUT_FIELDS.get(name)


def input_type(name: str) -> str | None:
    """The RTDE type of a field a client may write; None if it cannot."""
    reg = register_of(name)
    if reg is not None:
        return _REGISTER_TYPES[reg[1]] if reg[0] == "input" else None
    return INPUT_FIELDS.get(name)


@dataclass
class Recipe:
    """An input or output recipe: names, their types, and the packing of a data package."""

    recipe_id: int
    names: list[str]
    types: list[str]
    frequency: float = 0.0
    _struct: struct.Struct = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._struct = struct.Struct(">" + "".join(TYPE_CODES[t] for t in self.types))

    @property
    def size(self) -> int:
        return self._struct.size

    def pack(self, values: Sequence[Any]) -> bytes:
        flat: list[Any] = []
        for value, type_ in zip(values, self.types, strict=True):
            if type_ in TYPE_WIDTH:
                flat.extend(value)
            else:
                flat.append(value)
        return self._struct.pack(*flat)

    def unpack(self, payload: bytes) -> dict[str, Any]:
        flat = list(self._struct.unpack(payload))
        out: dict[str, Any] = {}
        for name, type_ in zip(self.names, self.types, strict=True):
            n = TYPE_WIDTH.get(type_, 1)
            out[name] = flat[:n] if n > 1 else flat[0]
            del flat[:n]
        return out


def parse_names(text: bytes) -> list[str]:
    """Comma-separated field names (``ur_rtde`` ends the list with a comma)."""
    return [n.strip() for n in text.decode("ascii", "replace").split(",") if n.strip()]


def encode(msg: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(HEADER.size + len(payload), msg) + payload


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    chunks = bytearray()
    while len(chunks) < n:
        chunk = sock.recv(n - len(chunks))
        if not chunk:
            raise ConnectionError("peer closed the connection")
        chunks += chunk
    return bytes(chunks)


def read_message(sock: socket.socket) -> tuple[int, bytes]:
    """One RTDE message (blocking); ``ConnectionError`` when the peer is gone."""
    size, msg = HEADER.unpack(_recv_exact(sock, HEADER.size))
    if size < HEADER.size:
        raise ConnectionError(f"malformed RTDE header (size {size})")
    return msg, _recv_exact(sock, size - HEADER.size)
