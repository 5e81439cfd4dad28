"""The simulated camera's mount moved after the scene was laid out (a drift check's cell)."""

from __future__ import annotations

import numpy as np
import pytest

from sim_backend.arm import open_sim_arm
from sim_backend.camera import open_sim_camera


def test_mount_shift_moves_the_camera_not_the_scene() -> None:
    arm = open_sim_arm("sim", None)
    still = open_sim_camera("sim?seed=2", arm).ground_truth
    moved = open_sim_camera("sim?seed=2&mount_shift=1,-2,0.5&mount_turn=0,0,0.1", arm).ground_truth
    c_still = np.linalg.inv(still.T_camera_tcp)[:3, 3]
    c_moved = np.linalg.inv(moved.T_camera_tcp)[:3, 3]
    np.testing.assert_allclose((c_moved - c_still) * 1e3, [1.0, -2.0, 0.5], atol=1e-9)
    R = moved.T_camera_tcp[:3, :3] @ still.T_camera_tcp[:3, :3].T
    angle = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    assert angle == pytest.approx(0.1, abs=1e-9)
    # the same scene: a ray from above the table hits it at the same point
    origin, down = np.array([[0.4, -0.1, 0.5]]), np.array([[0.0, 0.0, -1.0]])
    hit_still, _ = still.scene.raycast(origin, down)
    hit_moved, _ = moved.scene.raycast(origin, down)
    assert np.all(np.isfinite(hit_still))
    np.testing.assert_array_equal(hit_still, hit_moved)


def test_mount_shift_needs_three_numbers() -> None:
    arm = open_sim_arm("sim", None)
    with pytest.raises(ValueError, match="mount_shift"):
        open_sim_camera("sim?mount_shift=1,2", arm)
