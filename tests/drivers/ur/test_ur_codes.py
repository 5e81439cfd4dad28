"""What the UR controller's codes mean to the driver (drivers.ur.codes), without a controller."""

from __future__ import annotations

from drivers.ur.codes import (
    SAFETY_FAULT_BITS,
    robot_mode_name,
    safety_fault,
    safety_mode_name,
)


def test_no_safety_bit_is_no_fault() -> None:
    assert safety_fault(0) is None
    assert safety_fault(1 << 0 | 1 << 1) is None  # normal mode, reduced mode: not stops


def test_the_most_severe_stop_is_named() -> None:
    assert safety_fault(1 << 2) == "protective stop"
    assert safety_fault(1 << 2 | 1 << 7) == "emergency stop"  # both set: the e-stop wins
    for bit, name in SAFETY_FAULT_BITS:
        assert safety_fault(1 << bit) == name


def test_unknown_codes_are_shown_as_numbers() -> None:
    assert robot_mode_name(7) == "RUNNING" and robot_mode_name(42) == "42"
    assert safety_mode_name(3) == "PROTECTIVE_STOP" and safety_mode_name(99) == "99"
