"""``drivers.ur.URArm`` through the real ``ur_rtde`` client against the UR emulator.

One emulator process serves the module (reset between tests). Faults are
injected a fixed delay after a motion starts, so they hit it mid-way; the
emulator's own command log shows what the driver sent.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from drivers.interfaces import Arm, MotionError
from drivers.ur import ArmBusyError, URArm
from planner.kinematics import forward, get_model, motion_duration
from planner.limits import MotionLimits
from sim_backend.ur_emulator import EmulatorProcess, control_request
from solver.poses import pose_to_matrix

pytestmark = pytest.mark.usefixtures("ur_watchdog")  # tests/conftest.py: no hang, one emulator


@pytest.fixture
def emu(emulator: EmulatorProcess) -> EmulatorProcess:
    return emulator


@pytest.fixture
def fresh(emulator: EmulatorProcess, tmp_path: Path) -> Iterator[URArm]:
    """An arm of its own on a reset controller (for the tests that break it)."""
    emulator.reset()
    a = URArm(emulator.host, lock_dir=tmp_path)
    yield a
    a.close()


def n_motions(emu: EmulatorProcess) -> int:
    return emu.state()["n_motions"]


def shifted(pose: list[float], dx: float = 0.0, dy: float = 0.0, dz: float = 0.0) -> list[float]:
    return [pose[0] + dx, pose[1] + dy, pose[2] + dz, *pose[3:]]


@pytest.fixture(scope="class")
def shared(emulator: EmulatorProcess, tmp_path_factory: pytest.TempPathFactory) -> Iterator[URArm]:
    emulator.reset()
    tmp = tmp_path_factory.mktemp("healthy")
    a = URArm(emulator.host, lock_dir=tmp, log_path=tmp / "commands.jsonl")
    yield a
    a.close()


class TestHealthyArm:
    """Tests that leave the arm healthy share one (each ``ur_rtde`` client costs 0.5 s
    to disconnect and 0.5 s more to destroy); it is closed before the fault tests,
    which need the controller's input registers free."""

    @pytest.fixture
    def arm(self, shared: URArm) -> URArm:
        assert shared.fault is None
        return shared

    def test_connect_and_read_the_pose(self, emu: EmulatorProcess, arm: URArm) -> None:
        assert isinstance(arm, Arm)
        pose = arm.actual_tcp_pose()
        assert np.allclose(pose, emu.state()["actual_tcp_pose"], atol=1e-12)
        q = arm.actual_joint_positions()
        assert np.allclose(pose_to_matrix(pose), forward(get_model("ur5e"), q), atol=1e-9)
        assert arm.model.name == "ur5e"
        status = arm.status()
        assert status["robotmode"] == "Robotmode: RUNNING" and status["problem"] is None

    def test_move_linear_settles_on_the_target(self, emu: EmulatorProcess, arm: URArm) -> None:
        start = arm.actual_tcp_pose()
        target = shifted(start, dx=0.08, dz=-0.04)
        t0 = time.monotonic()
        arm.move_linear(target, 0.1, 0.5)
        elapsed = time.monotonic() - t0
        expected = motion_duration(float(np.hypot(0.08, 0.04)), 0.1, 0.5)
        assert expected < elapsed < expected + 1.0
        assert not emu.state()["moving"]  # settled before returning
        assert np.allclose(arm.actual_tcp_pose(), target, atol=1e-9)
        sent = [c for c in emu.commands() if c["name"] == "movel"][-1]
        assert sent["pose"] == pytest.approx(target) and sent["v"] == 0.1 and sent["a"] == 0.5
        assert sent["asynchronous"] is True
        assert arm.log_path is not None
        lines = [json.loads(line) for line in arm.log_path.read_text().splitlines()]
        expected_log = {"getInverseKinematicsHasSolution", "getInverseKinematics", "moveL"}
        assert expected_log | {"moveL reached"} <= {line["command"] for line in lines}
        sent = [line for line in lines if line["command"] == "moveL"][-2:]
        assert sent[0]["args"][0] == pytest.approx(target) and sent[1]["outcome"] is True

    def test_move_joints(self, arm: URArm) -> None:
        q = arm.actual_joint_positions()
        q[0] += 0.15
        arm.move_joints(q, 0.5, 1.0)
        assert np.allclose(arm.actual_joint_positions(), q, atol=1e-12)
        with pytest.raises(MotionError, match="speed"):
            arm.move_joints(q, 2.0, 1.0)

    @pytest.mark.parametrize(
        ("change", "speed", "acc", "message"),
        [
            ({"dx": 0.05}, 0.2, 0.5, "speed 0.2"),
            ({"dx": 0.05}, 0.1, 0.8, "acceleration 0.8"),
            ({"dx": 0.05}, 0.0, 0.5, "speed 0.0"),
            ({"dz": -0.75}, 0.1, 0.5, "outside the workspace box"),
            ({"absolute": [0.5, -0.1, 1.15, math.pi, 0.0, 0.0]}, 0.1, 0.5, "out of reach"),
        ],
    )
    def test_refusals_send_no_motion(
        self, emu: EmulatorProcess, arm: URArm, change: dict, speed: float, acc: float, message: str
    ) -> None:
        before = n_motions(emu)
        with pytest.raises(MotionError, match=message):
            pose = change.get("absolute") or shifted(arm.actual_tcp_pose(), **change)
            arm.move_linear(pose, speed, acc)
        assert n_motions(emu) == before
        assert arm.fault is None  # a refusal is not a fault: the arm still moves

    def test_nan_pose_and_reachability(self, arm: URArm) -> None:
        with pytest.raises(MotionError, match="6 finite numbers"):
            arm.move_linear([0.4, float("nan"), 0.5, 3.14, 0, 0], 0.1, 0.5)
        pose = arm.actual_tcp_pose()
        assert arm.is_reachable(shifted(pose, dy=0.1))
        assert not arm.is_reachable([0.5, -0.1, 1.15, math.pi, 0.0, 0.0])  # beyond its reach
        assert not arm.is_reachable([0.4, 0.0, 0.5])

    def test_stop_from_another_thread_interrupts_a_move(
        self, emu: EmulatorProcess, arm: URArm
    ) -> None:
        start = arm.actual_tcp_pose()
        target = shifted(start, dy=0.3)
        threading.Timer(0.6, arm.stop).start()
        with pytest.raises(MotionError, match="stopped on request"):
            arm.move_linear(target, 0.1, 0.5)
        y = arm.actual_tcp_pose()[1]
        assert start[1] + 0.01 < y < target[1] - 0.1
        assert not emu.state()["moving"]
        assert arm.fault is None
        arm.move_linear(start, 0.1, 0.5)  # a requested stop does not latch
        assert np.allclose(arm.actual_tcp_pose(), start, atol=1e-9)


def test_a_stop_at_any_point_of_a_move_is_never_lost(
    emu: EmulatorProcess, fresh: URArm, stop_at_line
) -> None:
    """Issue 12, finding 2: ``move_linear`` cleared its stop flag after its checks, so a
    stop 0-15 ms after it was entered was lost (26 of 32 trials made the whole move). A
    stop sent at every line the driver executes before the ``moveL`` goes out, and at
    lines spread over the motion and the settling, and at every line of the check of the
    pose reached: before the send nothing is sent and the arm stays put; during the
    motion or the settling the move answers it and the arm goes no farther than one RTDE
    tick's travel (plus the ``stopL`` braking and the joints' lag) after the stop reached
    the controller; during the check of the pose reached the move has ended where it
    should and the next move answers it; the move after that runs."""
    import drivers.ur.arm
    import drivers.ur.checks
    import planner.limits
    from drivers import interfaces
    from drivers.ur.arm import STOP_DECELERATION
    from drivers.ur.checks import pose_distance
    from drivers.ur.link import RTDE_FREQUENCY_HZ
    from sim_backend.ur_emulator.controller import TRACKING_TAU_S

    arm, speed, acc = fresh, 0.1, 0.5
    braking_s = speed / STOP_DECELERATION
    stop_took: list[float] = []

    def stop() -> None:
        t0 = time.monotonic()
        arm.stop()
        stop_took.append(time.monotonic() - t0)

    probe = stop_at_line(
        [drivers.ur.arm.__file__, drivers.ur.checks.__file__, interfaces.__file__,
         planner.limits.__file__],
        stop, arm._stop.pending, at_stop=emu.state,
    )  # fmt: skip
    home = arm.actual_tcp_pose()

    def target() -> list[float]:  # 3 cm along y, back and forth around the start
        now = arm.actual_tcp_pose()
        return shifted(now, dy=0.03 if now[1] <= home[1] else -0.03)

    # the check of the pose reached, probed line by line on its own: its place in the
    # whole move's line count varies with the polling loops before it, so the stride of
    # the whole-move sweep can step over it
    reached = stop_at_line(
        probe.files, stop, arm._stop.pending, at_stop=emu.state,
        functions=frozenset({"_check_reached"}),
    )  # fmt: skip
    n_lines = probe.count(lambda: arm.move_linear(target(), speed, acc))
    n_reached = reached.count(lambda: arm.move_linear(target(), speed, acc))
    assert n_reached > 0
    outcomes = {"refused": 0, "stopped": 0, "after": 0}

    def sweep() -> Iterator[tuple[object, int]]:
        k = 0
        while k < n_lines:  # every line up to the first stopped motion, then a stride
            k += 1 if outcomes["stopped"] == 0 else max(1, n_lines // 30)
            yield probe, k
        yield from ((reached, k) for k in range(1, n_reached + 1))

    for which, k in sweep():
        motions, goal = n_motions(emu), target()
        error, at_stop = which.run(lambda: arm.move_linear(goal, speed, acc), k)  # noqa: B023
        end = emu.wait_until_still()
        if at_stop is None:  # this run had fewer than k lines
            continue
        assert which is probe or error is None, (k, error)  # the move had ended, on target
        if error is None:  # landed after the motion: the next move answers it, sends nothing
            outcomes["after"] += 1
            assert pose_distance(end["actual_tcp_pose"], goal)[0] < 1e-6
            with pytest.raises(MotionError, match="stopped on request"):
                arm.move_linear(target(), speed, acc)
            assert n_motions(emu) == motions + 1
            continue
        assert "stopped on request" in str(error), (k, error)
        assert arm.fault is None
        if n_motions(emu) == motions:  # before the moveL: nothing sent, nothing moved
            outcomes["refused"] += 1
            assert pose_distance(end["actual_tcp_pose"], at_stop["actual_tcp_pose"])[0] < 1e-9
            continue
        outcomes["stopped"] += 1
        latency = max(0.0, stop_took[-1] - braking_s)  # stopL returns once the arm is still
        bound = speed**2 / (2 * STOP_DECELERATION) + speed * (
            1 / RTDE_FREQUENCY_HZ + TRACKING_TAU_S + latency
        )
        travelled = pose_distance(at_stop["actual_tcp_pose"], end["actual_tcp_pose"])[0]
        assert travelled <= bound + 1e-4, (k, travelled, bound)
    assert min(outcomes.values()) > 0, outcomes
    arm.move_linear(home, speed, acc)  # every stop was answered: the next move runs


FAULTS = {
    "protective_stop": "protective stop",
    "emergency_stop": "emergency stop",
    "drop_connection": "lost connection",
    "freeze_stream": "frozen",
}


@pytest.mark.parametrize("kind", list(FAULTS))
def test_a_fault_mid_motion_ends_it_and_latches_the_arm(
    emu: EmulatorProcess, fresh: URArm, kind: str
) -> None:
    arm = fresh
    start = arm.actual_tcp_pose()
    target = shifted(start, dy=0.3)
    # the outage ends after 1 s, so the driver's dashboard stop (retried for 3 s) gets through
    emu.inject(kind, on_motion=True, delay=0.4, duration=1.0 if kind == "drop_connection" else None)
    with pytest.raises(MotionError, match=FAULTS[kind]) as info:
        arm.move_linear(target, 0.1, 0.5)
    assert "during moveL" in str(info.value)
    assert arm.fault is not None and FAULTS[kind] in arm.fault
    state = emu.wait_until_still()
    assert (
        state["runtime_state"] == "STOPPED"
    )  # the program was stopped, by safety or by the driver
    assert start[1] < state["actual_tcp_pose"][1] < target[1] - 0.05  # stopped short of the target
    motions = n_motions(emu)
    with pytest.raises(MotionError, match="latched"):
        arm.move_linear(start, 0.1, 0.5)
    assert n_motions(emu) == motions  # nothing more was sent
    emu.clear()


def test_a_robot_that_is_not_ready_is_refused(emu: EmulatorProcess, tmp_path: Path) -> None:
    import dashboard_client

    emu.reset()
    d = dashboard_client.DashboardClient(emu.host)
    d.connect(1000)
    d.powerOff()
    d.disconnect()
    with pytest.raises(MotionError, match="POWER_OFF"):
        URArm(emu.host, lock_dir=tmp_path)
    emu.reset()
    emu.inject("protective_stop")
    time.sleep(0.1)
    with pytest.raises(MotionError, match="PROTECTIVE_STOP"):
        URArm(emu.host, lock_dir=tmp_path)
    emu.reset()
    URArm(emu.host, lock_dir=tmp_path).close()  # the lock was released each time


def test_no_controller_fails_fast(tmp_path: Path) -> None:
    t0 = time.monotonic()
    with pytest.raises(MotionError, match="no RTDE answer"):
        URArm("127.0.0.254", lock_dir=tmp_path, connect_timeout=1.0)
    assert time.monotonic() - t0 < 2.0


def test_one_owner_per_robot(emu: EmulatorProcess, fresh: URArm, tmp_path: Path) -> None:
    errors: list[BaseException] = []

    def second() -> None:
        try:
            URArm(emu.host, lock_dir=tmp_path)
        except BaseException as exc:
            errors.append(exc)

    t = threading.Thread(target=second)
    t.start()
    t.join(10)
    assert len(errors) == 1 and isinstance(errors[0], ArmBusyError)
    assert "already in use" in str(errors[0])
    code = (
        "import sys; from drivers.ur import URArm, ArmBusyError\n"
        f"try:\n    URArm({emu.host!r}, lock_dir={str(tmp_path)!r})\n"
        "except ArmBusyError as e:\n    print(e); sys.exit(7)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 7 and "already in use" in proc.stdout
    # a second client that ignores the lock is refused by the controller itself
    with pytest.raises(ArmBusyError, match="input registers are in use"):
        URArm(emu.host, lock_dir=tmp_path / "elsewhere")


def test_limits_from_configuration(emu: EmulatorProcess, tmp_path: Path) -> None:
    emu.reset()
    before = emu.state()["n_motions"]
    limits = MotionLimits(max_speed=0.05, workspace_max=(0.9, 0.9, 0.52))
    with URArm(emu.host, limits, lock_dir=tmp_path) as arm:
        pose = arm.actual_tcp_pose()
        with pytest.raises(MotionError, match=r"speed 0\.08"):
            arm.move_linear(shifted(pose, dx=0.02), 0.08, 0.5)
        with pytest.raises(MotionError, match="workspace"):
            arm.move_linear(shifted(pose, dz=0.05), 0.05, 0.5)
        assert not arm.is_reachable(shifted(pose, dz=0.05))
        q = arm.actual_joint_positions()
        q[1] -= 0.3  # lifts the TCP by about 10 cm
        with pytest.raises(MotionError, match="outside the workspace box"):
            arm.move_joints(q, 0.5, 1.0)
        assert emu.state()["n_motions"] == before
    with pytest.raises(MotionError, match="closed"):
        arm.actual_tcp_pose()
    assert control_request(emu.host, {"op": "state"})["program"] is None  # stopScript on close


def test_ur_urls(tmp_path: Path) -> None:
    from service.registry import DeviceUrlError, open_arm

    with pytest.raises(DeviceUrlError, match="names its controller"):
        open_arm("ur://")
    with pytest.raises(DeviceUrlError, match="unknown options"):
        open_arm("ur://127.0.0.254?speed=3")
    with pytest.raises(DeviceUrlError, match="not a number"):
        open_arm("ur://127.0.0.254?frequency=fast")
    with pytest.raises(MotionError, match="no RTDE answer"):
        open_arm(f"ur://127.0.0.254?frequency=125&lock_dir={tmp_path}")
