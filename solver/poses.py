"""Robot poses and rigid transforms: UR's pose vector and the seeds' motions.

A pose is UR's ``[x, y, z, rx, ry, rz]`` (``ur_rtde``'s ``getActualTCPPose()``):
metres, then a rotation vector in radians. As a 4x4 homogeneous matrix it is
``T_base_tcp``, which maps TCP-frame coordinates to base-frame ones
(docs/observations.md). Rotations go through scipy's
:class:`~scipy.spatial.transform.Rotation`; no conversion is written by hand.

scipy's ``RigidTransform.from_components`` gives the same matrices (to 2e-16)
but took 130 us per pose against 17 us for ``Rotation`` alone (scipy 1.17,
measured for issue 11); the planner converts poses in its inner loops, so the
matrices are assembled from ``Rotation`` here.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

POSITION_LIMIT_M = 100.0
"""|x|, |y|, |z| of a TCP pose: the largest UR reaches 1.3 m; 100 m is a unit error."""

ROTATION_LIMIT_RAD = 100.0
"""Norm of a pose's rotation vector: any angle needs at most pi; past 100 rad the
conversion loses the precision the solvers need."""


def pose_to_matrix(pose: tuple[float, ...] | list[float] | np.ndarray) -> np.ndarray:
    """UR pose(s) ``[..., 6]`` to homogeneous ``T_base_tcp`` ``[..., 4, 4]``."""
    pose = np.asarray(pose, dtype=float)
    T = np.zeros((*pose.shape[:-1], 4, 4))
    T[..., :3, :3] = Rotation.from_rotvec(pose[..., 3:6]).as_matrix()
    T[..., :3, 3] = pose[..., :3]
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose(T: np.ndarray) -> list[Any]:
    """4x4 homogeneous transform to a UR pose ``[x, y, z, rx, ry, rz]``; a stack
    ``(n, 4, 4)`` to a list of them (one conversion: scipy's costs ~60 us a call)."""
    T = np.asarray(T, dtype=float)
    rotvec = Rotation.from_matrix(T[..., :3, :3]).as_rotvec()
    pose = np.concatenate([T[..., :3, 3], rotvec], axis=-1)
    return pose.tolist()


def motion_tcp1_to_tcpi(T_base_tcp: np.ndarray) -> np.ndarray:
    """The seeds' motions ``B_1i = T_i^-1 T_1`` for a stack ``(n, 4, 4)``.

    ``B_1i`` maps TCP-frame coordinates of view 1 to those of view *i*
    (section 3 of seed 000, ``Y_i = Y_1 B_1i^-1``); ``B_11`` is the identity.
    """
    return np.linalg.inv(T_base_tcp) @ T_base_tcp[0]


def pose_problem(pose: tuple[float, ...] | list[float] | np.ndarray) -> str | None:
    """Why ``pose`` is no pose a robot reports (a unit or sign error), or ``None``."""
    pose = np.asarray(pose, dtype=float)
    if np.any(np.abs(pose[:3]) > POSITION_LIMIT_M):
        return f"a position beyond {POSITION_LIMIT_M:g} m (poses are in metres: millimetres?)"
    if np.linalg.norm(pose[3:6]) > ROTATION_LIMIT_RAD:
        return (
            f"a rotation vector beyond {ROTATION_LIMIT_RAD:g} rad "
            "(rotations are rotation vectors in radians: degrees?)"
        )
    return None
