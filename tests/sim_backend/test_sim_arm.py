"""The simulated UR arm: real kinematics, caps and refusals, motion time, noise, stop."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers.interfaces import Arm, MotionError
from planner.kinematics import forward, within_limits
from planner.limits import MotionLimits
from sim_backend.arm import DEFAULT_START_POSE, SETTLE_TIME_S, PoseNoise, SimArm, profile_fraction
from solver.poses import matrix_to_pose, pose_to_matrix

NEAR = [0.45, -0.05, 0.45, 3.0, 0.3, 0.1]  # 8 cm and ~14 degrees from the start


def _pose_gap(a: list[float], b: list[float]) -> tuple[float, float]:
    Ta, Tb = pose_to_matrix(a), pose_to_matrix(b)
    angle = Rotation.from_matrix(Ta[:3, :3].T @ Tb[:3, :3]).magnitude()
    return float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3])), float(angle)


def test_implements_the_arm_protocol_and_starts_at_its_start_pose() -> None:
    arm = SimArm()
    assert isinstance(arm, Arm)
    dp, da = _pose_gap(arm.true_tcp_pose(), list(DEFAULT_START_POSE))
    assert dp < 1e-9 and da < 1e-9
    q = arm.joint_positions()
    assert within_limits(arm.model, q)
    np.testing.assert_allclose(
        forward(arm.model, q), pose_to_matrix(arm.true_tcp_pose()), atol=1e-9
    )
    assert arm.actual_tcp_pose() == arm.true_tcp_pose()  # no noise configured


def test_move_reaches_the_target_and_takes_the_trapezoid_time() -> None:
    arm = SimArm()
    start = arm.true_tcp_pose()
    arm.move_linear(NEAR, speed=0.1, acceleration=0.5)
    dp, da = _pose_gap(arm.true_tcp_pose(), NEAR)
    assert dp < 1e-9 and da < 1e-9
    # the longer of translation and rotation (10 cm lever arm), accelerating to 0.1 m/s
    dist, angle = _pose_gap(start, NEAR)
    d = max(dist, 0.10 * angle)
    assert d > 0.1**2 / 0.5  # long enough to reach full speed
    assert arm.clock == pytest.approx(d / 0.1 + 0.1 / 0.5, rel=1e-9)
    entry = arm.moves()[-1]
    assert entry["outcome"] == "done" and entry["pose"] == NEAR
    arm.settle()
    assert arm.clock == pytest.approx(d / 0.1 + 0.1 / 0.5 + SETTLE_TIME_S, rel=1e-9)


@pytest.mark.parametrize(
    ("pose", "speed", "acc", "words"),
    [
        ([1.2, 0.0, 0.5, math.pi, 0.0, 0.0], 0.1, 0.5, "workspace box"),
        ([0.0, 0.0, 0.1, 3.14, 0.0, 0.0], 0.1, 0.5, "path point at 70% of the way"),
        ([0.85, 0.6, 0.9, math.pi, 0.0, 0.0], 0.1, 0.5, "out of reach"),
        (NEAR, 0.2, 0.5, "speed"),
        (NEAR, 0.1, 2.0, "acceleration"),
        ([0.4, 0.0, 0.5], 0.1, 0.5, "6 finite numbers"),
        ([0.4, 0.0, float("nan"), 3.1, 0.0, 0.0], 0.1, 0.5, "6 finite numbers"),
    ],
)
def test_refused_moves_name_the_cause_and_move_nothing(
    pose: list[float], speed: float, acc: float, words: str
) -> None:
    arm = SimArm()
    before, clock = arm.true_tcp_pose(), arm.clock
    with pytest.raises(MotionError, match=words):
        arm.move_linear(pose, speed, acc)
    assert arm.true_tcp_pose() == before and arm.clock == clock
    assert arm.moves()[-1]["outcome"].startswith("refused")


def test_is_reachable_checks_the_kinematics_and_the_box() -> None:
    arm = SimArm(limits=MotionLimits(workspace_max=(0.9, 0.9, 0.48)))
    assert arm.is_reachable([0.45, -0.05, 0.45, 3.0, 0.3, 0.1])
    assert not arm.is_reachable([0.40, -0.10, 0.50, math.pi, 0.0, 0.0])  # above the box
    assert not arm.is_reachable([1.5, 0.0, 0.3, math.pi, 0.0, 0.0])  # beyond the reach
    assert not arm.is_reachable([0.4, 0.0])


def test_other_models_have_their_own_reach() -> None:
    far = [1.0, 0.0, 0.2, math.pi, 0.0, 0.0]
    big_box = MotionLimits(workspace_min=(-2, -2, -1), workspace_max=(2, 2, 2))
    assert not SimArm("ur5e", big_box).is_reachable(far)
    assert SimArm("ur10e", big_box).is_reachable(far)
    with pytest.raises(KeyError, match="ur3e"):
        SimArm("ur7")


def test_pose_noise_is_on_the_report_only() -> None:
    noise = PoseNoise(position_m=2e-4, rotation_rad=5e-4)
    arm = SimArm(pose_noise=noise, seed=3)
    truth = arm.true_tcp_pose()
    gaps = np.array([_pose_gap(arm.actual_tcp_pose(), truth) for _ in range(400)])
    # |N(0, s^2 I_3)| has mean s * 2 sqrt(2 / pi)
    mean_norm = 2 * math.sqrt(2 / math.pi)
    assert gaps[:, 0].mean() == pytest.approx(noise.position_m * mean_norm, rel=0.1)
    assert gaps[:, 1].mean() == pytest.approx(noise.rotation_rad * mean_norm, rel=0.1)
    assert arm.true_tcp_pose() == truth


def test_stop_from_another_thread_interrupts_a_move() -> None:
    arm = SimArm(time_scale=0.2)  # a ~1.3 s simulated move takes ~0.27 s
    start = arm.true_tcp_pose()
    timer = threading.Timer(0.08, arm.stop)
    timer.start()
    t0 = time.monotonic()
    with pytest.raises(MotionError, match="stopped"):
        arm.move_linear(NEAR, 0.1, 0.5)
    timer.join()
    assert time.monotonic() - t0 < 0.25
    travelled, _ = _pose_gap(start, arm.true_tcp_pose())
    remaining, _ = _pose_gap(arm.true_tcp_pose(), NEAR)
    assert travelled < _pose_gap(start, NEAR)[0] and remaining > 0.005
    assert arm.moves()[-1]["outcome"].startswith("stopped")
    assert [e["command"] for e in arm.log][-2:] == ["move_linear", "stop"]
    arm.move_linear(NEAR, 0.1, 0.5)  # a stop is not a protective stop: the next move runs
    assert _pose_gap(arm.true_tcp_pose(), NEAR)[0] < 1e-9


def test_closed_arm_refuses_everything() -> None:
    arm = SimArm()
    arm.close()
    with pytest.raises(MotionError, match="closed"):
        arm.move_linear(NEAR, 0.1, 0.5)
    with pytest.raises(MotionError, match="closed"):
        arm.actual_tcp_pose()


def test_profile_fraction_is_a_monotone_symmetric_profile() -> None:
    for distance in (0.01, 0.3):  # triangular and trapezoidal
        speed, acc = 0.1, 0.5
        total = (
            distance / speed + speed / acc
            if distance >= speed**2 / acc
            else 2 * math.sqrt(distance / acc)
        )
        t = np.linspace(0, total, 101)
        f = np.array([profile_fraction(x, total, distance, speed, acc) for x in t])
        assert f[0] == 0.0 and f[-1] == 1.0
        assert np.all(np.diff(f) >= -1e-12)
        np.testing.assert_allclose(f + f[::-1], 1.0, atol=1e-9)


def test_a_stop_at_any_point_of_a_move_is_never_lost(stop_at_line) -> None:
    """Issue 12, finding 2: the stop used to be cleared after the checks, so one that
    arrived during them was forgotten and the arm made the whole move. A stop sent at
    every line ``move_linear`` executes (its checks, the limits' check, the latch, the
    motion loop, after the motion), on an instantaneous arm and on one moving in real
    time, either refuses the move (the arm has not moved), or ends it at the next
    control tick (the arm advances one tick at most, a poll of ``STOP_POLL_S``), or,
    landing after the motion, refuses the next move; the move after that runs."""
    import planner.limits
    import sim_backend.arm
    from drivers import interfaces

    speed, acc = 0.1, 0.5
    far = [0.40, -0.10 + 0.30, 0.50, math.pi, 0.0, 0.0]  # 30 cm along y
    arm = SimArm()

    def where() -> tuple[list[float], int]:
        """The pose and the move's control ticks so far (without the lock the move holds)."""
        return matrix_to_pose(arm._T_base_tcp), arm.moves()[-1].get("ticks", 0)

    probe = stop_at_line(
        [sim_backend.arm.__file__, interfaces.__file__, planner.limits.__file__],
        arm.stop,
        arm._stop.pending,
        at_stop=where,
    )
    home = arm.true_tcp_pose()
    outcomes = {"refused": 0, "stopped": 0, "after": 0}
    for arm.time_scale in (0.0, 0.01):  # instantaneous; 30 ms of real time
        n_lines = probe.count(lambda: arm.move_linear(far, speed, acc))
        arm.move_linear(home, speed, acc)
        for k in range(1, n_lines + 1):
            error, at_stop = probe.run(lambda: arm.move_linear(far, speed, acc), k)
            end = arm.true_tcp_pose()
            if at_stop is None:  # this run's motion loop (real time) had fewer than k lines
                assert error is None
            elif error is None:  # the stop landed after the motion: the next move answers it
                outcomes["after"] += 1
                assert _pose_gap(end, far)[0] < 1e-9
                with pytest.raises(MotionError, match="stopped on request"):
                    arm.move_linear(home, speed, acc)
                assert arm.true_tcp_pose() == end
            else:
                assert isinstance(error, MotionError) and "stopped" in str(error), (k, error)
                pose_at_stop, ticks_at_stop = at_stop
                move = arm.moves()[-1]
                assert move.get("ticks", 0) <= ticks_at_stop + 1, k  # one tick after the stop
                if _pose_gap(end, pose_at_stop)[0] > 1e-12:
                    assert move.get("ticks", 0) >= 1, k  # it moved only inside the motion loop
                if _pose_gap(home, end)[0] < 1e-12:
                    outcomes["refused"] += 1
                else:
                    outcomes["stopped"] += 1
                    assert _pose_gap(end, far)[0] > 1e-9, k  # short of the target
            arm.move_linear(home, speed, acc)  # the stop was answered: the next move runs
            assert _pose_gap(arm.true_tcp_pose(), home)[0] < 1e-9
    assert min(outcomes.values()) > 0, outcomes  # every phase was hit
