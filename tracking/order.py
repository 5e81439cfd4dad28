"""The order to track the views in: a spanning tree of short steps over the robot poses.

Poses are ``T_base_tcp`` in UR's ``[x, y, z, rx, ry, rz]``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from solver.poses import pose_to_matrix

ORDER_DEPTH_M = 0.5
"""Typical scene depth converting a translation into the rotation angle (rad) that
moves the image about as much, for the :func:`tracking_order`."""


def tracking_order(tcp_poses: Sequence[list[float] | None]) -> list[tuple[int, int]]:
    """``(view, parent)`` pairs in the order to track them, the first ``(0, -1)``.

    The views form a minimum spanning tree rooted at view 0 (Prim's algorithm)
    over how far apart their poses are (rotation angle plus translation over
    :data:`ORDER_DEPTH_M`, both about proportional to the image motion they
    cause); each view is tracked from its parent, so no step is larger than it
    must be whatever order the poses were visited in. Without poses: in order.
    """
    n = len(tcp_poses)
    if n == 0:
        return []
    if any(p is None for p in tcp_poses):
        return [(i, i - 1) for i in range(n)]
    T = np.stack([pose_to_matrix(p) for p in tcp_poses])  # type: ignore[arg-type]
    cost = np.stack([_step_cost(T, i) for i in range(n)])
    order = [(0, -1)]
    in_tree = np.zeros(n, bool)
    in_tree[0] = True
    best, parent = cost[0].copy(), np.zeros(n, int)
    for _ in range(n - 1):
        j = int(np.argmin(np.where(in_tree, np.inf, best)))
        order.append((j, int(parent[j])))
        in_tree[j] = True
        closer = cost[j] < best
        best[closer], parent[closer] = cost[j][closer], j
    return order


def nearest_tracked(tcp_poses: Sequence[list[float] | None], view: int) -> int:
    """The parent of ``view`` when the views arrive one at a time: the view before it
    (``0..view-1``) whose pose is nearest by the :func:`tracking_order`'s step cost
    (-1 for the first view; the previous view when a pose is missing)."""
    if view == 0:
        return -1
    poses = tcp_poses[: view + 1]
    if any(p is None for p in poses):
        return view - 1
    T = np.stack([pose_to_matrix(p) for p in poses])  # type: ignore[arg-type]
    return int(np.argmin(_step_cost(T, view)[:view]))


def _step_cost(T: np.ndarray, i: int) -> np.ndarray:
    """How far pose ``i`` is from each of the poses ``T`` ``(n, 4, 4)``: rotation angle
    (rad) plus translation over :data:`ORDER_DEPTH_M`."""
    rot = Rotation.from_matrix(T[:, :3, :3])
    cost = (rot[i].inv() * rot).magnitude()
    return cost + np.linalg.norm(T[:, :3, 3] - T[i, :3, 3], axis=1) / ORDER_DEPTH_M
