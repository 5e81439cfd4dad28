"""The nominal scenes the planner predicts with: a box's faces, and the tracked image.

Seed 000's experiment (section 6) tracked 132 points on three faces of a
5 x 4 x 4 cm parallelepiped about 50 cm from the camera; the planner's
prediction (:mod:`planner.predict`) puts the same kind of scene, a cube
inscribed in the stated scene ball, where the request says the scene is, and
the simulator (:mod:`sim_backend.synthetic`) builds its test scenes from it.
The refinement's bound (:mod:`planner.bound`) assumes instead what the routine's
tracker tracks: points over the start image on a table at the scene's distance, with
relief (:func:`image_scene`). Points are in the robot base frame (metres).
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


def image_scene(
    rng: np.random.Generator,
    n_points: int,
    K: np.ndarray,
    image_size: tuple[int, int],
    T_base_camera_start: np.ndarray,
    distance: float,
    fraction: float,
    relief: float,
) -> np.ndarray:
    """What the routine's tracker tracks over the start image, ``(k, 3)`` base frame: the
    points seen through pixels uniform over the central ``fraction`` of the image's width
    and height, on the plane facing the start camera at ``distance`` (metres, along its
    optical axis: a table under the scene), each raised towards the camera by up to
    ``relief`` (metres: objects standing on the table).
    """
    w, h = image_size
    half = 0.5 * fraction * np.array([w, h], float)
    centre_px = np.array([(w - 1) / 2, (h - 1) / 2])
    uv = centre_px + rng.uniform(-1.0, 1.0, (n_points, 2)) * half
    rays = np.column_stack([uv, np.ones(n_points)]) @ np.linalg.inv(np.asarray(K, float)).T
    depth = distance - rng.uniform(0.0, relief, n_points)  # raised towards the camera
    x_camera = rays * depth[:, None]  # rays have z = 1: depth along the optical axis
    T = np.asarray(T_base_camera_start, float)
    return x_camera @ T[:3, :3].T + T[:3, 3]
