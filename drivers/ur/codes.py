"""What a UR e-series controller's state codes mean, and the UR driver's own error.

The codes are those of the RTDE outputs ``robot_mode``, ``safety_mode``,
``safety_status_bits`` and ``runtime_state`` (UR's RTDE guide). The driver
refuses to move unless the robot mode is RUNNING, no safety bit of
:data:`SAFETY_FAULT_BITS` is set and the control program is playing (the
latch rule of :mod:`drivers.ur`).
"""

from __future__ import annotations

from drivers.interfaces import MotionError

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


def safety_fault(bits: int) -> str | None:
    """The most severe stop or fault that ``safety_status_bits`` report, or None."""
    for bit, name in SAFETY_FAULT_BITS:
        if bits & (1 << bit):
            return name
    return None


def safety_mode_name(code: int) -> str:
    return SAFETY_MODES.get(int(code), str(code))


def robot_mode_name(code: int) -> str:
    return ROBOT_MODES.get(code, str(code))
