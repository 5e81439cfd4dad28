"""The real eye-in-hand set (tests/data/robot_cal_tools_10x10): a planar dot grid.

Seed 000's factorization needs a rank-3 affine shape; a planar target has rank
2, so the affine method must refuse with `planar_scene`, never return a
hand-eye rotation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim_backend.rct_dataset import load_rct_dataset
from solver.affine import solve_affine
from solver.affine import thresholds as th
from solver.documents.observations import parse_observations

DATA = Path(__file__).resolve().parents[2] / "data" / "robot_cal_tools_10x10"


@pytest.fixture(scope="module")
def recorded():
    assert DATA.is_dir(), f"the recorded data set is missing: {DATA}"
    return load_rct_dataset(DATA)


def test_grid_is_found_in_every_image_with_consistent_ids(recorded) -> None:
    obs = recorded.observations
    assert recorded.undetected == [] and len(obs["views"]) == 15
    assert obs["image_size"] == [640, 480]
    for view in obs["views"]:
        pts = np.array([view["points"][str(i)] for i in range(100)]).reshape(10, 10, 2)
        # ids consistent across views: the grid is right-handed in every image and
        # neighbouring ids are neighbouring dots
        along_row, along_col = pts[0, 1] - pts[0, 0], pts[1, 0] - pts[0, 0]
        assert along_row[0] * along_col[1] - along_row[1] * along_col[0] > 0
        steps = np.linalg.norm(np.diff(pts, axis=1), axis=2)
        assert steps.max() < 2.5 * steps.min()


def test_affine_method_refuses_the_planar_grid(recorded) -> None:
    result = solve_affine(parse_observations(recorded.observations))
    assert result["verdict"] == "planar_scene"
    assert result["hand_eye"] is None and result["points_tcp"] is None
    ratio = result["diagnostics"]["planar_ratio"]
    assert ratio < th.PLANAR_SINGULAR_RATIO
    # docs/seed_notes.md: real planar targets give 0.026-0.068
    assert 0.01 < ratio < 0.07
    # the motions themselves are fine: two distinct axes, so it is the scene that fails
    assert result["diagnostics"]["motions"]["max_axis_angle_deg"] > th.MIN_AXIS_ANGLE_DEG
