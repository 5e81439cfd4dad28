"""The UR controller emulator against the real ``ur_rtde`` client, and on the wire.

One emulator process serves the module (reset between tests); every call that
could block runs with a timeout, and a faulthandler watchdog ends the run
with a traceback rather than letting it hang.
"""

from __future__ import annotations

import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import dashboard_client
import numpy as np
import pytest
import rtde_control
import rtde_receive

from planner.kinematics import forward, get_model, motion_duration
from sim_backend.ur_emulator import (
    EmulatorError,
    EmulatorProcess,
    control_request,
    pick_loopback_host,
)
from sim_backend.ur_emulator.controller import Brake, Controller, Trapezoid
from sim_backend.ur_emulator.protocol import HEADER, OUTPUT_FIELDS, Msg, read_message
from solver.poses import matrix_to_pose, pose_to_matrix

pytestmark = pytest.mark.usefixtures("ur_watchdog")  # tests/conftest.py
MODEL = get_model("ur5e")


@pytest.fixture
def emu(emulator: EmulatorProcess) -> EmulatorProcess:
    emulator.reset()
    return emulator


def timed(fn: Callable[..., Any], *args: Any, timeout: float = 10.0) -> Any:
    """``fn(*args)`` in a thread (ur_rtde calls release the GIL); fails after ``timeout``."""
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["value"] = fn(*args)
        except BaseException as exc:
            box["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    assert not t.is_alive(), f"{getattr(fn, '__name__', fn)} did not return within {timeout} s"
    if "error" in box:
        raise box["error"]
    return box["value"]


@pytest.fixture(scope="class")
def clients(emulator: EmulatorProcess) -> Iterator[tuple[Any, Any]]:
    """One receive/control pair for a class of tests (each costs 0.5 s to disconnect
    and 0.5 s more to destroy); the emulator is not reset between its tests."""
    emulator.reset()
    r = rtde_receive.RTDEReceiveInterface(emulator.host, 125.0)
    c = rtde_control.RTDEControlInterface(emulator.host, 125.0)
    yield r, c
    disconnect_all(c, r)


def disconnect_all(*clients: Any) -> None:
    """Disconnect in parallel (each ``disconnect`` ends with a 0.5 s sleep)."""
    threads = [threading.Thread(target=x.disconnect, daemon=True) for x in clients]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
        assert not t.is_alive(), "disconnect did not return"


def wait_steady(r: Any, timeout: float = 3.0) -> None:
    deadline = time.monotonic() + timeout
    while np.linalg.norm(r.getActualTCPSpeed()) > 0 or np.linalg.norm(r.getActualQd()) > 0:
        assert time.monotonic() < deadline, "the arm did not come to rest"
        time.sleep(0.01)


# ---------------------------------------------------------------- in-process model


def test_trapezoid_matches_the_planner_duration_and_ends_exactly() -> None:
    for length, v, a in [(0.3, 0.1, 0.5), (0.01, 0.1, 0.5), (1.2, 0.25, 1.2)]:
        p = Trapezoid(length, v, a, t0=10.0)
        assert p.end_time - 10.0 == pytest.approx(motion_duration(length, v, a), abs=1e-12)
        assert p.sample(p.end_time) == (length, 0.0)
        u_mid, v_mid = p.sample(10.0 + (p.end_time - 10.0) / 2)
        assert u_mid == pytest.approx(length / 2, abs=1e-12)
        assert v_mid <= v + 1e-12
    brake = Brake(t0=0.0, u0=0.1, v0=0.2, deceleration=2.0, u_max=1.0)
    assert brake.end_time == pytest.approx(0.1)
    assert brake.sample(1.0) == (pytest.approx(0.1 + 0.2**2 / 4), 0.0)


def test_linear_motion_is_straight_and_joints_agree_with_the_tcp() -> None:
    ctl = Controller("ur5e")
    start = matrix_to_pose(ctl.fk(ctl.target_q))
    goal = [start[0] + 0.12, start[1] - 0.08, start[2] + 0.05, *start[3:]]
    motion = ctl.plan_linear(goal, 0.1, 0.5)
    p0, p1 = np.array(start[:3]), np.array(goal[:3])
    worst = 0.0
    for u in np.linspace(0.0, motion.length, 200):
        T = ctl.fk(motion.q_of_u(u))
        d = T[:3, 3] - p0
        along = p1 - p0
        off = d - along * (d @ along) / (along @ along)
        worst = max(worst, float(np.linalg.norm(off)))
    assert worst < 2e-4  # the spline between IK samples stays within 0.2 mm of the line
    T_end = ctl.fk(motion.q_of_u(motion.length))
    assert np.allclose(T_end, pose_to_matrix(goal), atol=1e-9)


def test_a_straight_path_through_the_base_singularity_is_a_program_error() -> None:
    ctl = Controller("ur5e")
    start = matrix_to_pose(ctl.fk(ctl.target_q))
    through_base = [-start[0], -start[1], start[2], *start[3:]]
    with pytest.raises(Exception, match="movel: "):
        ctl.plan_linear(through_base, 0.1, 0.5)


# ---------------------------------------------------------------- the wire


def _rtde(sock: socket.socket, msg: int, payload: bytes = b"") -> bytes:
    sock.sendall(HEADER.pack(HEADER.size + len(payload), msg) + payload)
    while True:
        reply, body = read_message(sock)
        if reply == msg:
            return body


def test_rtde_wire_protocol(emu: EmulatorProcess) -> None:
    with socket.create_connection((emu.host, 30004), timeout=5) as s:
        assert _rtde(s, Msg.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)) == b"\x01"
        assert struct.unpack(">IIII", _rtde(s, Msg.GET_URCONTROL_VERSION)) == (5, 15, 0, 10000)
        bad = _rtde(s, Msg.SETUP_OUTPUTS, struct.pack(">d", 50.0) + b"timestamp,no_such_field,")
        assert bad[0] == 0 and bad[1:].decode() == "DOUBLE,NOT_FOUND"
        names = [
            "timestamp",
            "actual_TCP_pose",
            "runtime_state",
            "joint_mode",
            "input_int_register_5",
        ]
        reply = _rtde(s, Msg.SETUP_OUTPUTS, struct.pack(">d", 50.0) + ",".join(names).encode())
        assert reply[0] == 1
        assert reply[1:].decode().split(",") == [
            "DOUBLE",
            "VECTOR6D",
            "UINT32",
            "VECTOR6INT32",
            "INT32",
        ]
        ids = [
            _rtde(s, Msg.SETUP_INPUTS, b"input_int_register_5,input_double_register_0,")[0],
            _rtde(s, Msg.SETUP_INPUTS, b"input_int_register_5,")[0],
            _rtde(s, Msg.SETUP_INPUTS, b"speed_slider_mask,speed_slider_fraction")[0],
        ]
        assert ids == [1, 2, 3]  # in set-up order, per connection
        with socket.create_connection((emu.host, 30004), timeout=5) as other:
            taken = _rtde(other, Msg.SETUP_INPUTS, b"input_int_register_5,input_int_register_6")
            assert taken[0] == 0 and taken[1:].decode() == "IN_USE,INT32"
        s.sendall(
            HEADER.pack(HEADER.size + 5, Msg.DATA_PACKAGE) + bytes([2]) + struct.pack(">i", 42)
        )
        assert _rtde(s, Msg.START) == b"\x01"
        fmt = struct.Struct(">B d 6d I 6i i")
        t0, n, last = time.monotonic(), 0, None
        while time.monotonic() - t0 < 1.0:
            msg, body = read_message(s)
            if msg == Msg.DATA_PACKAGE:
                n += 1
                last = fmt.unpack(body)
        assert 40 <= n <= 55  # streamed at the requested 50 Hz
        assert last is not None and last[0] == 1 and last[-1] == 42  # our input, read back
        assert last[8] == 1  # runtime_state STOPPED: no program yet
        assert _rtde(s, Msg.PAUSE) == b"\x01"


def test_output_field_types_match_the_ur_rtde_table() -> None:
    # what ur_rtde's RobotState decodes each field as (robot_state.cpp); any other
    # packing shifts every field after it
    client_table = {
        "timestamp": "DOUBLE",
        "actual_q": "VECTOR6D",
        "actual_TCP_pose": "VECTOR6D",
        "actual_digital_input_bits": "UINT64",
        "robot_mode": "INT32",
        "joint_mode": "VECTOR6INT32",
        "safety_mode": "INT32",
        "actual_tool_accelerometer": "VECTOR3D",
        "runtime_state": "UINT32",
        "robot_status_bits": "UINT32",
        "safety_status_bits": "UINT32",
        "payload_cog": "VECTOR3D",
        "payload_inertia": "VECTOR6D",
        "elbow_position": "VECTOR3D",
        "output_bit_registers0_to_31": "UINT32",
    }
    assert {k: OUTPUT_FIELDS[k] for k in client_table} == client_table


def test_dashboard_replies(emu: EmulatorProcess) -> None:
    d = dashboard_client.DashboardClient(emu.host)
    timed(d.connect, 1000)
    try:
        assert timed(d.robotmode) == "Robotmode: RUNNING"
        assert timed(d.safetystatus) == "Safetystatus: NORMAL"
        assert timed(d.polyscopeVersion) == "5.15.0.10000"
        assert timed(d.getSerialNumber).isdigit()
        assert timed(d.isInRemoteControl) is True
        timed(d.stop)  # raises unless the reply is exactly "Stopped"
        timed(d.send, "no such request\n")
        assert timed(d.receive) == "could not understand: 'no such request'"
    finally:
        d.disconnect()


def test_a_foreign_program_runs_and_ends(emu: EmulatorProcess) -> None:
    with socket.create_connection((emu.host, 30002), timeout=5) as s:
        s.sendall(b'def hello():\n  textmsg("hi")\nend\n')
        deadline = time.monotonic() + 3
        while True:
            events = [e["event"] for e in emu.request("events")["events"]]
            if "program_ended" in events:
                break
            assert time.monotonic() < deadline
            time.sleep(0.02)
    assert "program_not_interpreted" in events


# ---------------------------------------------------------------- the ur_rtde client


class TestTheClient:
    """``rtde_receive`` and ``rtde_control`` against the emulator, in this order (the
    last test's failing IK stops the control program)."""

    def test_connect_and_read_a_pose_consistent_with_the_joints(
        self, emulator: EmulatorProcess, clients: tuple[Any, Any]
    ) -> None:
        r, c = clients
        assert c.isProgramRunning()
        pose, q = r.getActualTCPPose(), r.getActualQ()
        assert np.allclose(pose, emulator.state()["actual_tcp_pose"], atol=1e-12)
        assert np.allclose(pose_to_matrix(pose), forward(MODEL, q), atol=1e-9)
        assert r.getRobotMode() == 7 and r.getSafetyMode() == 1 and r.getRuntimeState() == 2
        t0 = r.getTimestamp()
        time.sleep(0.2)
        assert r.getTimestamp() - t0 == pytest.approx(0.2, abs=0.05)

    def test_moveL_reaches_the_target_in_real_time(
        self, emulator: EmulatorProcess, clients: tuple[Any, Any]
    ) -> None:
        r, c = clients
        start = r.getActualTCPPose()
        target = [start[0] + 0.10, start[1] + 0.05, start[2] - 0.05, *start[3:]]
        distance = float(np.linalg.norm(np.subtract(target[:3], start[:3])))
        t0 = time.monotonic()
        assert timed(c.moveL, target, 0.1, 0.5)
        elapsed = time.monotonic() - t0
        expected = motion_duration(distance, 0.1, 0.5)
        assert expected <= elapsed < expected + 0.4
        wait_steady(r)
        assert np.allclose(r.getActualTCPPose(), target, atol=1e-9)
        assert np.allclose(pose_to_matrix(target), forward(MODEL, r.getActualQ()), atol=1e-9)
        moves = [cmd for cmd in emulator.commands() if cmd["name"] == "movel"]
        assert moves[-1]["pose"] == pytest.approx(target) and moves[-1]["v"] == 0.1

    def test_stop_mid_motion(self, emulator: EmulatorProcess, clients: tuple[Any, Any]) -> None:
        r, c = clients
        start = r.getActualTCPPose()
        target = [start[0], start[1] + 0.3, *start[2:]]
        assert timed(c.moveL, target, 0.1, 0.5, True)
        assert c.getAsyncOperationProgressEx().isAsyncOperationRunning()
        time.sleep(0.6)
        timed(c.stopL, 2.0)
        wait_steady(r)
        y = r.getActualTCPPose()[1]
        assert start[1] + 0.01 < y < target[1] - 0.1  # stopped about a third of the way
        assert not c.getAsyncOperationProgressEx().isAsyncOperationRunning()
        assert [cmd["name"] for cmd in emulator.commands()[-2:]] == ["movel", "stopl"]
        assert not emulator.state()["moving"]

    def test_inverse_kinematics(self, emulator: EmulatorProcess, clients: tuple[Any, Any]) -> None:
        r, c = clients
        pose = list(r.getActualTCPPose())
        pose[0] += 0.08
        q = timed(c.getInverseKinematics, pose)
        assert np.allclose(forward(MODEL, q), pose_to_matrix(pose), atol=1e-9)
        assert timed(c.getInverseKinematicsHasSolution, pose) is True
        far = [1.5, 0.0, 0.5, *pose[3:]]
        assert timed(c.getInverseKinematicsHasSolution, far) is False
        assert c.isProgramRunning()
        # like the real controller, a failing get_inverse_kin is a runtime error of the script
        assert timed(c.getInverseKinematics, far) == []
        assert not c.isProgramRunning()
        assert emulator.state()["runtime_state"] == "STOPPED"


def test_moveJ_and_the_upper_register_range(emu: EmulatorProcess) -> None:
    r = rtde_receive.RTDEReceiveInterface(emu.host, 125.0)
    flags = rtde_control.RTDEControlInterface
    c = rtde_control.RTDEControlInterface(
        emu.host, 125.0, flags.FLAG_UPLOAD_SCRIPT | flags.FLAG_UPPER_RANGE_REGISTERS
    )
    try:
        q = list(r.getActualQ())
        q[0] += 0.2
        q[4] -= 0.1
        t0 = time.monotonic()
        assert timed(c.moveJ, q, 0.5, 1.0)
        assert time.monotonic() - t0 >= motion_duration(0.2, 0.5, 1.0)
        wait_steady(r)
        assert np.allclose(r.getActualQ(), q, atol=1e-12)
    finally:
        disconnect_all(c, r)


def test_motioncal_sim_ur_runs_in_the_foreground() -> None:
    host = pick_loopback_host()
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "sim", "ur", "--host", host, "--model", "ur10e"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + 15
        while True:
            try:
                assert control_request(host, {"op": "ping"}, timeout=0.5)["model"] == "ur10e"
                break
            except EmulatorError:
                assert proc.poll() is None and time.monotonic() < deadline
                time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
        assert proc.stdout is not None
        assert f"UR emulator (ur10e) on {host}" in proc.stdout.read().decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
