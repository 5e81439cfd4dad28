"""Tests of planner/kinematics.py: UR e-series forward and closed-form inverse
kinematics, joint limits, straight-line path checks and motion timing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.kinematics import (
    HOME_JOINTS,
    IK_TOLERANCE,
    MAX_JOINT_STEP_RAD,
    UR_MODELS,
    forward,
    get_model,
    inverse,
    inverse_all,
    linear_path,
    motion_duration,
    within_limits,
)
from solver.documents.plan_request import ROBOT_MODELS
from solver.poses import pose_to_matrix

MODELS = sorted(UR_MODELS)
DOWN = (math.pi, 0.0, 0.0)  # tool z pointing down


def _pose_close(T_a: np.ndarray, T_b: np.ndarray) -> float:
    return float(np.max(np.abs(T_a - T_b)))


def test_get_model_is_case_insensitive_and_names_the_choices() -> None:
    assert get_model("UR5e").name == "ur5e"
    with pytest.raises(KeyError, match="ur10e"):
        get_model("ur7")


@pytest.mark.parametrize("name", MODELS)
def test_closed_form_solutions_are_exact_and_include_the_generating_joints(name: str) -> None:
    model = get_model(name)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, 6)
        q[4] = rng.choice([-1, 1]) * rng.uniform(0.3, 2.8)  # away from the wrist singularity
        T = forward(model, q)
        solutions = inverse_all(model, T)
        assert 1 <= len(solutions) <= 8
        for s in solutions:
            assert _pose_close(forward(model, s), T) < 1e-9
        # the joint angles that made the pose are among them
        wrapped = np.mod(q + math.pi, 2 * math.pi) - math.pi
        assert (
            min(
                np.max(np.abs(np.mod(s - wrapped + math.pi, 2 * math.pi) - math.pi))
                for s in solutions
            )
            < 1e-9
        )


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(MODELS),
    seed=st.integers(0, 2**32 - 1),
)
def test_inverse_returns_the_joints_it_came_from_within_limits(name: str, seed: int) -> None:
    model = get_model(name)
    rng = np.random.default_rng(seed)
    q = rng.uniform(model.q_min, model.q_max)
    T = forward(model, q)
    near = inverse(model, T, q)
    assert near is not None and within_limits(model, near)
    assert np.max(np.abs(near - q)) < 1e-7
    default = inverse(model, T)
    assert default is not None and within_limits(model, default)
    assert _pose_close(forward(model, default), T) < IK_TOLERANCE


@pytest.mark.parametrize("q5", [0.0, 1e-7, -3e-5])
def test_inverse_at_and_near_the_wrist_singularity(q5: float) -> None:
    model = get_model("ur5e")
    q = np.array([0.3, -1.2, 1.0, -0.5, q5, 0.7])
    T = forward(model, q)
    s = inverse(model, T, q)
    assert s is not None
    assert _pose_close(forward(model, s), T) < IK_TOLERANCE
    assert np.max(np.abs(s - q)) < 1e-6


@pytest.mark.parametrize("name", MODELS)
def test_out_of_reach_is_none(name: str) -> None:
    model = get_model(name)
    T = pose_to_matrix([model.reach + 0.2, 0.0, 0.3, *DOWN])
    assert inverse(model, T) is None
    # the wrist centre on the base axis (closer to it than the shoulder offset d4)
    T_axis = pose_to_matrix([0.0, 0.0, 0.3 + model.d[5], *DOWN])
    assert inverse_all(model, T_axis) == []


def test_elbow_limit_is_respected() -> None:
    model = get_model("ur5e")
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.uniform(model.q_min, model.q_max)
        s = inverse(model, forward(model, q), rng.uniform(-7, 7, 6))
        assert s is not None and abs(s[2]) <= math.pi and within_limits(model, s)


def test_linear_path_short_move_is_feasible_and_continuous() -> None:
    model = get_model("ur5e")
    T0 = pose_to_matrix([0.4, -0.1, 0.5, *DOWN])
    q0 = inverse(model, T0, HOME_JOINTS)
    assert q0 is not None
    T1 = pose_to_matrix([0.3, 0.1, 0.4, 2.8, 0.3, 0.1])
    path = linear_path(model, T0, q0, T1)
    assert path.feasible, path.failure
    assert _pose_close(forward(model, path.joints[-1]), T1) < IK_TOLERANCE
    steps = np.diff(np.vstack([q0, *path.joints]), axis=0)
    assert np.max(np.abs(steps)) <= MAX_JOINT_STEP_RAD
    assert path.distance == pytest.approx(float(np.linalg.norm(T1[:3, 3] - T0[:3, 3])))


def test_linear_path_across_the_base_axis_is_refused_with_where() -> None:
    model = get_model("ur5e")
    T0 = pose_to_matrix([0.35, 0.0, 0.4, *DOWN])
    q0 = inverse(model, T0, HOME_JOINTS)
    assert q0 is not None
    T1 = pose_to_matrix([-0.35, 0.0, 0.4, *DOWN])
    assert inverse(model, T1) is not None  # both ends reachable ...
    path = linear_path(model, T0, q0, T1)
    assert not path.feasible  # ... but not the straight line between them
    assert "% of the way" in (path.failure or "")


def test_linear_path_to_an_unreachable_target_names_the_target() -> None:
    model = get_model("ur3e")
    T0 = pose_to_matrix([0.3, 0.0, 0.3, *DOWN])
    q0 = inverse(model, T0, HOME_JOINTS)
    assert q0 is not None
    path = linear_path(model, T0, q0, pose_to_matrix([0.3, 0.0, 0.3 + 0.1 * 0.9, *DOWN]))
    assert path.feasible
    far = linear_path(model, T0, q0, pose_to_matrix([0.3 + model.reach, 0.0, 0.3, *DOWN]))
    assert not far.feasible and "out of reach" in (far.failure or "")


@given(
    distance=st.floats(0.0, 2.0),
    speed=st.floats(0.01, 1.0),
    acceleration=st.floats(0.1, 3.0),
)
def test_motion_duration_is_the_trapezoidal_profile(
    distance: float, speed: float, acceleration: float
) -> None:
    t = motion_duration(distance, speed, acceleration)
    assert t >= distance / speed - 1e-12  # never faster than the cap
    # integrate the profile: accelerate at the cap up to at most the speed cap
    t_ramp = min(speed / acceleration, t / 2)
    covered = acceleration * t_ramp**2 + min(speed, acceleration * t_ramp) * (t - 2 * t_ramp)
    assert covered == pytest.approx(distance, rel=1e-9, abs=1e-12)


def test_the_plan_request_names_the_robots_the_planner_has_kinematics_for() -> None:
    assert set(ROBOT_MODELS) == set(UR_MODELS)
