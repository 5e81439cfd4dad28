"""Board-based against target-free on the same views (solver/board_check.py, issue 13
item 6): a board whose stated size is wrong makes the two answers disagree, and the
result says so, naming the parameter, its disagreement in sigma and the robot-pose
error the target-free fit estimates; a right board gives no warning."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from service.presentation import present
from sim_backend.synthetic import seed000_pinhole_camera, seed000_scene
from solver.board_check import (
    DISAGREE_SIGMAS,
    DISAGREEMENT_WARNING,
    compare_results,
    disagreement_text,
)
from solver.documents.observations import parse_observations
from solver.poses import pose_to_matrix
from solver.target import solve_target

T_BASE_BOARD = pose_to_matrix([0.55, 0.05, 0.02, 0.2, -0.1, 0.3])
"""The board frame in the robot base (any rigid frame: the board's own coordinates)."""


def _board_scene(scale: float = 1.0) -> dict:
    """Seed 000's box scene, its points also given as a board (in a board frame), the
    board's stated geometry ``scale`` times the true one."""
    doc, truth = seed000_scene(
        np.random.default_rng(0), camera=seed000_pinhole_camera(), noise_px=0.3
    )
    local = (truth.points_base - T_BASE_BOARD[:3, 3]) @ T_BASE_BOARD[:3, :3]
    doc = copy.deepcopy(doc)
    points = {t: (scale * p).tolist() for t, p in zip(truth.track_ids, local, strict=True)}
    doc["target"] = {"name": "box", "points": points}
    return doc


def test_a_right_board_and_the_target_free_answer_agree() -> None:
    res = solve_target(parse_observations(_board_scene()))
    assert res["verdict"] == "ok"
    check = res["diagnostics"]["board_check"]
    assert check["compared"] and check["disagreeing"] == []
    assert DISAGREEMENT_WARNING not in res["warnings"]
    names = {r["name"] for r in check["rows"]}
    assert {"fx", "cy", "t_camera_tcp z", "rotation about camera x"} <= names
    assert all(abs(r["sigmas"]) <= DISAGREE_SIGMAS for r in check["rows"])


def test_a_board_of_the_wrong_size_gives_a_warning_naming_the_parameter() -> None:
    res = solve_target(parse_observations(_board_scene(scale=1.05)))
    assert res["verdict"] == "ok"
    assert DISAGREEMENT_WARNING in res["warnings"]
    check = res["diagnostics"]["board_check"]
    rows = {r["name"]: r for r in check["rows"]}
    assert "t_camera_tcp z" in check["disagreeing"]
    worst = rows[check["disagreeing"][0]]
    assert abs(worst["sigmas"]) > DISAGREE_SIGMAS
    assert worst["sigmas"] == pytest.approx(worst["difference"] / worst["sigma"])
    assert check["robot_pose_error"] is not None  # the target-free fit's estimate
    shown = {w.code: w.message for w in present(res).warnings}
    text = shown[DISAGREEMENT_WARNING]
    assert text == disagreement_text(check)
    assert "t_camera_tcp z differs by" in text and "sigma" in text


def test_the_comparison_divides_by_the_combined_sigma() -> None:
    def result(fx: float, sigma: float, t_z: float) -> dict:
        return {
            "hand_eye": {
                "R_camera_tcp": np.eye(3).tolist(),
                "t_camera_tcp": [0.0, 0.0, t_z],
                "uncertainty": {"rotation_axes_deg": [0.1] * 3, "t_camera_tcp_m": [1e-3] * 3},
            },
            "intrinsics": {"fx": fx, "fy": fx, "cx": 0.0, "cy": 0.0,
                           "uncertainty": {n: sigma for n in ("fx", "fy", "cx", "cy")}},
        }  # fmt: skip

    rows = {r["name"]: r for r in compare_results(result(503.0, 3.0, 0.01), result(500.0, 4.0, 0))}
    assert rows["fx"]["sigmas"] == pytest.approx(3.0 / 5.0)
    assert rows["t_camera_tcp z"]["sigmas"] == pytest.approx(10.0 / np.sqrt(2))
    assert rows["t_camera_tcp z"]["disagrees"] and not rows["fx"]["disagrees"]
