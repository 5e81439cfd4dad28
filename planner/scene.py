"""The nominal scene the planner predicts with: points on three faces of a box.

Seed 000's experiment (section 6) tracked 132 points on three faces of a
5 x 4 x 4 cm parallelepiped about 50 cm from the camera; the planner's
prediction (:mod:`planner.predict`) puts the same kind of scene, a cube
inscribed in the stated scene ball, where the request says the scene is, and
the simulator (:mod:`sim_backend.synthetic`) builds its test scenes from it.
Points are in the robot base frame (metres).
"""

from __future__ import annotations

import numpy as np

SEED000_BOX_M = (0.05, 0.04, 0.04)  # seed 000, section 6: a 5 x 4 x 4 cm parallelepiped
SEED000_POINTS = 132  # ... 132 tracked points on three faces


def box_faces_scene(
    rng: np.random.Generator,
    n_points: int = SEED000_POINTS,
    size: tuple[float, float, float] = SEED000_BOX_M,
    centre: np.ndarray | None = None,
) -> np.ndarray:
    """Random points on three mutually orthogonal faces of a box, ``(k, 3)``, base frame.

    The faces are those meeting at the box corner nearest the base origin
    side (``-x, -y, +z``), as on seed 000's parallelepiped (section 6).
    """
    size_arr = np.asarray(size, dtype=float)
    centre = np.array([0.6, 0.0, 0.0]) if centre is None else np.asarray(centre, dtype=float)
    face = rng.integers(0, 3, n_points)
    local = rng.uniform(-0.5, 0.5, (n_points, 3))
    local[face == 0, 0] = -0.5  # the -x face
    local[face == 1, 1] = -0.5  # the -y face
    local[face == 2, 2] = +0.5  # the top face
    return centre + local * size_arr


def tracked_scene(
    rng: np.random.Generator,
    n_points: int,
    radius: float,
    centre: np.ndarray,
    T_base_camera_start: np.ndarray,
    rms_radius: float,
    relief: float,
) -> np.ndarray:
    """What the tracker tracks of a scene ball, ``(k, 3)`` base frame: points uniform over
    the square facing the start camera (its sides along the start image's ``x`` and
    ``y``, the routine tracks such a square round the ball's image) with an RMS distance
    of ``rms_radius`` scene radii from the centre, each raised towards the start camera by
    up to ``relief`` scene radii (objects standing on a table).
    """
    R = np.asarray(T_base_camera_start, float)[:3, :3]
    half = rms_radius * radius / np.sqrt(2.0 / 3.0)  # a square of half-side a: RMS a*sqrt(2/3)
    across = rng.uniform(-half, half, (n_points, 2))
    height = rng.uniform(0.0, relief * radius, n_points)
    # camera x, y span the square; -z (towards the camera) is up
    return np.asarray(centre, float) + across @ R[:, :2].T - np.outer(height, R[:, 2])
